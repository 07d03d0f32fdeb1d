"""Configuration of frustum extraction (frozen dataclasses, loadable with `core.config.from_dict`).

Units: metres for depths and sizes, pixels for the map size and context padding.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from frustum.targets import BoxScale

# Fixed heuristic maxima (metres), the default normalisers. Chosen from KITTI's statistics so that
# nearly every object maps into [0, 1]: widths are below 3 m (trucks 2.6 m on average), heights below
# 4 m (trams 3.5 m), lengths below 20 m for everything but the longest trams (16 m on average), and the
# labelled objects lie within 80 m of the LiDAR. Larger values simply give targets > 1 (no clipping).
FIXED_NORMALISERS = BoxScale(w_max=3.0, l_max=20.0, h_max=4.0, d_max=80.0)


@dataclass(frozen=True)
class FrustumConfig:
    """Geometry of the depth / intensity maps.

    size: S, maps are S x S pixels. context: p, pixels of context padding on each side after warping
    (the proposal box maps onto the inner (S-2p) x (S-2p) square, as in R-CNN).
    min_depth: metres; only points with rectified-camera depth z > min_depth are used ("in front of the
    camera"); 0.1 m keeps every real return and avoids the blow-up of the projection near z = 0.
    depth_max: metres; channel 0 holds min(z / depth_max, 1) (0 marks an empty pixel).
    clip_to_image: keep only points whose projection lies inside the image [0, W) x [0, H) (the
    camera's field of view), so the context padding of a box at the image border stays empty there,
    like R-CNN's padding outside the image.
    """

    size: int = 100
    context: int = 5
    min_depth: float = 0.1
    depth_max: float = 80.0
    clip_to_image: bool = True

    def __post_init__(self) -> None:
        if self.size < 1:
            raise ValueError(f"frustum.size must be >= 1, got {self.size}")
        if self.context < 0 or 2 * self.context >= self.size:
            raise ValueError(
                f"frustum.context must be in [0, size/2), got {self.context} for size {self.size}"
            )
        if self.depth_max <= 0:
            raise ValueError(f"frustum.depth_max must be > 0, got {self.depth_max}")
        if self.min_depth < 0:
            raise ValueError(f"frustum.min_depth must be >= 0, got {self.min_depth}")


@dataclass(frozen=True)
class MiningConfig:
    """Labelling of detector proposals (the paper's second setting, Sec. IV-C).

    pos_iou: IoU >= pos_iou with a ground-truth object makes a positive of that object's class (or
    Background when the class is not one of the store's classes).
    neg_iou: in the training pool, IoU < neg_iou is Background and [neg_iou, pos_iou) is left out.
    In the test set every IoU < pos_iou is Background.
    dontcare_frac: a proposal that is not a positive and has at least this fraction of its area inside
    one DontCare region is neither positive nor Background (dropped, counted).
    """

    pos_iou: float = 0.5
    neg_iou: float = 0.2
    dontcare_frac: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.neg_iou <= self.pos_iou <= 1.0:
            raise ValueError(
                f"mining: need 0 <= neg_iou <= pos_iou <= 1, got neg_iou={self.neg_iou}, "
                f"pos_iou={self.pos_iou}"
            )
        if not 0.0 < self.dontcare_frac <= 1.0:
            raise ValueError(f"mining.dontcare_frac must be in (0, 1], got {self.dontcare_frac}")


@dataclass(frozen=True)
class ExtractConfig:
    """Everything `frustal extract` needs besides the data and the proposal source.

    setting: "perfect" (ground-truth boxes as proposals, the 5 paper classes, no Background) or
    "pretrained" (detector proposals matched to ground truth; Small Vehicle, Human, Background).
    role: "pool" (training-pool mining: IoU band left out), "test" (IoU < pos_iou is Background),
    "auto" (test for a split whose name ends in "test", pool otherwise) or "unlabelled" (frames without
    label_2, a pool a person labels: no mining, every proposal is a sample of unknown label). "pool" and
    "test" are used by "pretrained" only.
    min_points: drop samples with fewer points than this inside the unpadded box (0 keeps empty
    frustums, flagged ``empty``); drops are counted either way.
    normalisers: "fixed" (`FIXED_NORMALISERS`) or "max" (the largest w, l, h, d of the labelled objects
    of the extracted frames, rounded up to 0.5 m). Overridden by ``--normalisers-from STORE``.
    taxonomy: "paper" (the paper's five classes, the default) or "kitti" (KITTI's eight types, Car ...
    Misc, so that a network tells Pedestrian, Cyclist and Van apart; plus Background in "pretrained").
    """

    setting: str = "perfect"
    role: str = "auto"
    min_points: int = 0
    normalisers: str = "fixed"
    taxonomy: str = "paper"
    frustum: FrustumConfig = field(default_factory=FrustumConfig)
    mining: MiningConfig = field(default_factory=MiningConfig)

    def __post_init__(self) -> None:
        if self.setting not in ("perfect", "pretrained"):
            raise ValueError(f"extract.setting must be 'perfect' or 'pretrained', got {self.setting!r}")
        if self.role not in ("auto", "pool", "test", "unlabelled"):
            raise ValueError(
                f"extract.role must be 'auto', 'pool', 'test' or 'unlabelled', got {self.role!r}"
            )
        if self.min_points < 0:
            raise ValueError(f"extract.min_points must be >= 0, got {self.min_points}")
        if self.taxonomy not in ("paper", "kitti"):
            raise ValueError(f"extract.taxonomy must be 'paper' or 'kitti', got {self.taxonomy!r}")
        if self.normalisers not in ("fixed", "max"):
            raise ValueError(f"extract.normalisers must be 'fixed' or 'max', got {self.normalisers!r}")


def resolve_role(role: str, split: str | None) -> str:
    """'auto' -> 'test' for a split named ``*test`` (e.g. ``test``, ``al_test``), else 'pool'."""
    if role != "auto":
        return role
    name = (split or "").rsplit("/", 1)[-1].removesuffix(".txt")
    return "test" if name.endswith("test") else "pool"
