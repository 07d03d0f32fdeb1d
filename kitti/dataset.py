"""A KITTI-layout dataset on disk and its frames.

Layout: ``ROOT/training/{calib,image_2,label_2,velodyne}/%06d.{txt,png,txt,bin}`` (``testing/`` the
same without label_2) and ``ROOT/ImageSets/{train,val,...}.txt``, one frame id a line.
`KittiDataset` also accepts ROOT pointing straight at a ``training`` folder.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from kitti.calib import Calibration, read_calib
from kitti.errors import KittiFormatError
from kitti.image import image_size, read_image
from kitti.labels import Labels, read_labels
from kitti.velodyne import read_velodyne


@dataclass(frozen=True)
class Frame:
    """One frame. image: (H,W,3) uint8 RGB; points: (N,4) float32 velodyne frame; labels: None when
    the frame has no label file (testing data)."""

    id: str
    image: np.ndarray
    points: np.ndarray
    calib: Calibration
    labels: Labels | None

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


def read_split(path: str | Path) -> list[str]:
    """Frame ids of an ImageSets file, in file order (blank lines skipped)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise KittiFormatError(path, f"cannot read split file ({e.strerror})") from None
    return [line.strip() for line in text.splitlines() if line.strip()]


def write_split(path: str | Path, ids: list[str]) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("".join(f"{i}\n" for i in ids))


class KittiDataset:
    """Frames of one KITTI-layout folder.

    root: the dataset root (holding ``training/`` and ``ImageSets/``) or a ``training``/``testing``
    folder itself. part: ``"training"`` or ``"testing"``.
    """

    def __init__(self, root: str | Path, part: str = "training") -> None:
        root = Path(root)
        if (root / "velodyne").is_dir() and (root / "calib").is_dir():
            self.part_dir = root
            self.root = root.parent
        else:
            self.part_dir = root / part
            self.root = root
        if not self.part_dir.is_dir():
            raise FileNotFoundError(f"{self.part_dir}: no KITTI '{part}' folder here")

    def path(self, kind: str, frame_id: str) -> Path:
        ext = {"calib": "txt", "label_2": "txt", "image_2": "png", "velodyne": "bin"}[kind]
        return self.part_dir / kind / f"{frame_id}.{ext}"

    @cached_property
    def all_ids(self) -> list[str]:
        """Every frame id with a velodyne file, sorted."""
        return sorted(p.stem for p in (self.part_dir / "velodyne").glob("*.bin"))

    def split_names(self) -> list[str]:
        return sorted(p.stem for p in (self.root / "ImageSets").glob("*.txt"))

    def ids(self, split: str | None = None) -> list[str]:
        """Frame ids of a split (an ImageSets name, a path to a split file, or None/'all' for every
        frame). An id listed in the split but absent on disk is a `KittiFormatError` naming both."""
        if split in (None, "all"):
            return self.all_ids
        p = Path(split)
        if not p.is_file():
            p = self.root / "ImageSets" / f"{split}.txt"
        if not p.is_file():
            known = ", ".join(self.split_names()) or "none"
            raise FileNotFoundError(f"split {split!r}: no file {p} (ImageSets here: {known}, or 'all')")
        ids = read_split(p)
        present = set(self.all_ids)
        for lineno, fid in enumerate(ids, start=1):
            if fid not in present:
                raise KittiFormatError(p, f"frame id {fid!r} is not in {self.part_dir}/velodyne", lineno)
        return ids

    def has_labels(self, frame_id: str) -> bool:
        return self.path("label_2", frame_id).is_file()

    def calib(self, frame_id: str) -> Calibration:
        return read_calib(self.path("calib", frame_id))

    def labels(self, frame_id: str) -> Labels | None:
        p = self.path("label_2", frame_id)
        return read_labels(p) if p.is_file() else None

    def points(self, frame_id: str) -> np.ndarray:
        return read_velodyne(self.path("velodyne", frame_id))

    def image(self, frame_id: str) -> np.ndarray:
        return read_image(self.path("image_2", frame_id))

    def image_size(self, frame_id: str) -> tuple[int, int]:
        """(width, height) read from the PNG header (no decoding)."""
        return image_size(self.path("image_2", frame_id))

    def frame(self, frame_id: str) -> Frame:
        return Frame(
            id=frame_id,
            image=self.image(frame_id),
            points=self.points(frame_id),
            calib=self.calib(frame_id),
            labels=self.labels(frame_id),
        )

    def __len__(self) -> int:
        return len(self.all_ids)
