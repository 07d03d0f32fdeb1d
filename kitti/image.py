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


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write an (H,W,3) uint8 RGB image (PNG by the suffix)."""
    import cv2

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"write_image: need (H,W,3) uint8, got {img.shape} {img.dtype}")
    ok, buf = cv2.imencode(Path(path).suffix or ".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"{path}: cannot encode image")
    buf.tofile(str(path))
