"""Camera images (image_2/NNNNNN.png) as (H,W,3) uint8 **RGB** arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kitti.errors import KittiFormatError


def read_image(path: str | Path) -> np.ndarray:
    """(H,W,3) uint8 RGB. An unreadable or undecodable file is a `KittiFormatError` naming it."""
    import cv2  # imported here: cv2 import costs ~0.1 s and many callers only need labels

    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise KittiFormatError(path, f"cannot read image ({e.strerror})") from None
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise KittiFormatError(path, "image cannot be decoded (corrupt or not an image)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of a PNG from its header, without decoding; falls back to decoding."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(24)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    h, w = read_image(path).shape[:2]
    return w, h


def encode_png(image: np.ndarray) -> bytes:
    """An (H,W,3) uint8 RGB image as PNG bytes (8-bit RGB, not interlaced).

    With ISA-L's deflate (the `isal` package) every row is Sub-filtered (each byte minus the one a
    pixel to its left) and the rows compressed at its level 1 in one IDAT chunk: several times faster
    than OpenCV's PNG encoder for files of about the same size (benchmarks/README.md). Without `isal`,
    OpenCV's encoder (its default level). Either way the file decodes to the same pixels."""
    img = np.ascontiguousarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"encode_png: need (H,W,3) uint8, got {img.shape} {img.dtype}")
    try:
        from isal import isal_zlib
    except ImportError:
        import cv2

        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if not ok:
            raise OSError("cannot encode image as PNG") from None
        return buf.tobytes()
    import struct

    H, W = img.shape[:2]
    rows = img.reshape(H, 3 * W)
    filtered = np.empty((H, 3 * W + 1), dtype=np.uint8)
    filtered[:, 0] = 1  # filter type Sub
    filtered[:, 1:4] = rows[:, :3]
    np.subtract(rows[:, 3:], rows[:, :-3], out=filtered[:, 4:])  # modulo 256, as PNG's filters are
    # ISA-L's level 1 of 0-3 (0 compresses far less) with a 512-byte window (zlib's smallest): faster,
    # and no larger on the generator's images, than the 32 KiB default
    idat = isal_zlib.compress(filtered, 1, 9)

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = isal_zlib.crc32(data, isal_zlib.crc32(kind))
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    head = struct.pack(">IIBBBBB", W, H, 8, 2, 0, 0, 0)  # 8-bit RGB, deflate, adaptive filters, no interlace
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", head) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write an (H,W,3) uint8 RGB image: PNG (`encode_png`) for a .png path or none, else the format
    OpenCV reads from the suffix."""
    import cv2

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"write_image: need (H,W,3) uint8, got {img.shape} {img.dtype}")
    suffix = Path(path).suffix.lower() or ".png"
    if suffix == ".png":
        Path(path).write_bytes(encode_png(img))
        return
    ok, buf = cv2.imencode(suffix, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"{path}: cannot encode image")
    buf.tofile(str(path))
