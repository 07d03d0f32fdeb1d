"""``frustal viz DATA FRAME_ID --out PNG``: look at one KITTI(-format) frame.

Left: the camera image with the 2D boxes and class names (top) and with the LiDAR points projected
into it, coloured by depth (bottom). Right: a bird's-eye view of the point cloud (velodyne frame,
x forward = up in the picture, y left = left) with the labels' 3D boxes, their headings and the
camera's field of view. Works on real KITTI frames and on `frustal synth` output alike.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kitti.classes import PAPER_CLASSES, paper_class
from kitti.dataset import Frame, KittiDataset

# BGR-free: colours are RGB tuples, the canvas is RGB
CLASS_COLOURS: dict[str, tuple[int, int, int]] = {
    "Small Vehicle": (0, 220, 90),
    "Human": (255, 60, 60),
    "Truck": (255, 170, 0),
    "Tram": (200, 80, 255),
    "Misc": (0, 200, 255),
}
DONTCARE_COLOUR = (170, 170, 170)


def _depth_colours(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """(N,3) uint8 RGB of depths (metres): near red -> far blue (OpenCV's jet, reversed)."""
    import cv2

    v = np.clip(255 - depth / max_depth * 255, 0, 255).astype(np.uint8)
    bgr = cv2.applyColorMap(v.reshape(-1, 1), cv2.COLORMAP_JET).reshape(-1, 3)
    return bgr[:, ::-1]


def draw_image_panels(frame: Frame, max_depth: float = 70.0) -> tuple[np.ndarray, np.ndarray]:
    """(boxes panel, LiDAR panel): two (H,W,3) uint8 RGB copies of the frame's image."""
    import cv2

    img = frame.image
    H, W = img.shape[:2]
    boxes = img.copy()
    lidar = (img * 0.55).astype(np.uint8)
    pts = frame.points
    uv, depth = frame.calib.project_velo(pts[:, :3])
    ok = (depth > 0.5) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    order = np.argsort(-depth[ok])  # far first, near on top
    u = uv[ok][order].astype(np.int32)
    col = _depth_colours(depth[ok][order], max_depth)
    for (x, y), c in zip(u, col):
        lidar[max(y - 1, 0) : y + 1, max(x - 1, 0) : x + 1] = c
    labels = frame.labels
    if labels is not None:
        for b in labels.dontcare:
            x1, y1, x2, y2 = (int(round(v)) for v in b)
            for panel in (boxes, lidar):
                cv2.rectangle(panel, (x1, y1), (x2, y2), DONTCARE_COLOUR, 1, cv2.LINE_AA)
        for i in range(len(labels)):
            c = CLASS_COLOURS[paper_class(labels.type[i])]
            x1, y1, x2, y2 = (int(round(v)) for v in labels.box2d[i])
            for panel in (boxes, lidar):
                cv2.rectangle(panel, (x1, y1), (x2, y2), c, 2, cv2.LINE_AA)
            text = f"{labels.type[i]} {labels.location[i, 2]:.0f}m o{int(labels.occlusion[i])}"
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
            ty = y1 - 4 if y1 - th - 6 > 0 else y2 + th + 4
            cv2.rectangle(boxes, (x1, ty - th - 3), (x1 + tw + 4, ty + 3), c, -1)
            cv2.putText(boxes, text, (x1 + 2, ty), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for panel, title in ((boxes, f"{frame.id}: labels"), (lidar, "LiDAR points by depth")):
        cv2.putText(panel, title, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(panel, title, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return boxes, lidar


def draw_bev(frame: Frame, size: int = 750, x_range: tuple[float, float] = (-5.0, 75.0)) -> np.ndarray:
    """(size,size,3) uint8 RGB bird's-eye view: x (forward) up, y (left) left, metres per pixel =
    (x_range span) / size; points grey by intensity, boxes in class colours."""
    import cv2

    span = x_range[1] - x_range[0]
    scale = size / span  # px per metre

    def to_px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.stack([size / 2 - y * scale, size - (x - x_range[0]) * scale], axis=-1)

    bev = np.full((size, size, 3), 18, dtype=np.uint8)
    for r in range(10, int(x_range[1]) + 1, 10):  # range rings
        c = to_px(np.array([0.0]), np.array([0.0]))[0]
        cv2.circle(bev, (int(c[0]), int(c[1])), int(r * scale), (45, 45, 45), 1, cv2.LINE_AA)
    pts = frame.points
    p = to_px(pts[:, 0], pts[:, 1]).astype(np.int32)
    ok = (p[:, 0] >= 0) & (p[:, 0] < size) & (p[:, 1] >= 0) & (p[:, 1] < size)
    shade = (70 + 185 * np.clip(pts[ok, 3], 0, 1)).astype(np.uint8)
    bev[p[ok, 1], p[ok, 0]] = shade[:, None]
    # camera field of view (image_2's left/right image borders at depth 80 m)
    W = frame.image.shape[1]
    calib = frame.calib
    for u in (0.0, W - 1.0):
        far = calib.image_to_velo(np.array([[u, calib.P2[1, 2]]]), np.array([80.0]))[0]
        a, b = to_px(np.array([0.0, far[0]]), np.array([0.0, far[1]])).astype(np.int32)
        cv2.line(bev, tuple(int(v) for v in a), tuple(int(v) for v in b), (90, 90, 40), 1, cv2.LINE_AA)
    labels = frame.labels
    if labels is not None and len(labels):
        corners = labels.corners_rect()
        for i in range(len(labels)):
            c = CLASS_COLOURS[paper_class(labels.type[i])]
            cv = calib.rect_to_velo(corners[i])[:4]  # bottom face
            poly = to_px(cv[:, 0], cv[:, 1]).astype(np.int32)
            cv2.polylines(bev, [poly.reshape(-1, 1, 2)], True, c, 2, cv2.LINE_AA)
            # heading: from the centre to the middle of the front face (corners 0, 1 at +l/2)
            ctr = to_px(np.array([cv[:, 0].mean()]), np.array([cv[:, 1].mean()]))[0]
            front = to_px(np.array([cv[:2, 0].mean()]), np.array([cv[:2, 1].mean()]))[0]
            cv2.line(bev, (int(ctr[0]), int(ctr[1])), (int(front[0]), int(front[1])), c, 2, cv2.LINE_AA)
    cv2.circle(bev, tuple(int(v) for v in to_px(np.array([0.0]), np.array([0.0]))[0]), 4, (255, 255, 255), -1)
    cv2.putText(
        bev,
        "bird's-eye view (10 m rings)",
        (8, 20),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.6,
        (230, 230, 230),
        1,
        cv2.LINE_AA,
    )
    y0 = 44
    for name in PAPER_CLASSES:
        cv2.rectangle(bev, (10, y0 - 10), (24, y0 + 2), CLASS_COLOURS[name], -1)
        cv2.putText(bev, name, (30, y0), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (230, 230, 230), 1, cv2.LINE_AA)
        y0 += 20
    return bev


def render_frame(frame: Frame) -> np.ndarray:
    """The full picture: (2H, 2W-ish, 3) uint8 RGB (image panels left, bird's-eye view right)."""
    boxes, lidar = draw_image_panels(frame)
    left = np.concatenate([boxes, lidar], axis=0)
    bev = draw_bev(frame, size=left.shape[0])
    return np.concatenate([left, bev], axis=1)


def configure_viz(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", type=Path, help="dataset root (holding training/) or a training folder")
    parser.add_argument("frame_id", help="frame id, e.g. 000001 (an integer is zero-padded)")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument("--part", default="training", help="training or testing (default training)")


def run_viz(args: argparse.Namespace) -> int:
    from kitti.image import write_image

    ds = KittiDataset(args.data, part=args.part)
    fid = args.frame_id
    if fid.isdigit() and len(fid) < 6:
        fid = fid.zfill(6)
    if not ds.path("velodyne", fid).is_file():
        raise FileNotFoundError(f"{ds.path('velodyne', fid)}: no frame {fid!r} in {ds.part_dir}")
    picture = render_frame(ds.frame(fid))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_image(args.out, picture)
    print(f"frustal viz: wrote {args.out} ({picture.shape[1]}x{picture.shape[0]})")
    return 0
