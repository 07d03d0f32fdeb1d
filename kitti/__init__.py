"""KITTI object-benchmark data layer: frames on disk <-> typed numpy objects.

Frames and units, stated once for the whole package:

- **velodyne frame**: x forward, y left, z up, metres, origin at the LiDAR (1.73 m above the road).
- **rectified camera frame** ("rect"): x right, y down, z forward, metres, origin at camera 0 after
  rectification (R0_rect). KITTI label locations live here and are the *bottom centre* of the 3D box.
- **image**: pixel coordinates (u right, v down) of the left colour camera (image_2), 0-based.

Torch and Open3D are never imported here, so the data layer loads fast.
"""

from kitti.calib import Calibration, read_calib, write_calib
from kitti.classes import (
    BACKGROUND,
    DIFFICULTY_NAMES,
    KITTI_TYPES,
    PAPER_CLASSES,
    paper_class,
    paper_class_id,
)
from kitti.dataset import Frame, KittiDataset, read_split, write_split
from kitti.errors import KittiFormatError
from kitti.image import read_image, write_image
from kitti.labels import Labels, box3d_corners, difficulty, read_labels, write_labels
from kitti.structures import Boxes2D
from kitti.velodyne import read_velodyne, write_velodyne

__all__ = [
    "BACKGROUND",
    "DIFFICULTY_NAMES",
    "KITTI_TYPES",
    "PAPER_CLASSES",
    "Boxes2D",
    "Calibration",
    "Frame",
    "KittiDataset",
    "KittiFormatError",
    "Labels",
    "box3d_corners",
    "difficulty",
    "paper_class",
    "paper_class_id",
    "read_calib",
    "read_image",
    "read_labels",
    "read_split",
    "read_velodyne",
    "write_calib",
    "write_image",
    "write_labels",
    "write_split",
    "write_velodyne",
]
