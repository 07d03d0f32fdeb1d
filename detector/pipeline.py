"""The detection pipeline: proposals -> frustum maps -> ConvNet(s) -> 3D objects -> KITTI result files.

`Detector` holds the network(s) of one checkpoint or an ensemble, the frustum configuration they were
trained on and a proposal source; `Detector.detect(frame)` gives a `FrameDetections` (one row per
proposal, in proposal order), from which `to_result_labels` makes the KITTI result lines,
`mc_records` the MC-dropout uncertainty records and `match_objects` the per-object errors against a
frame's labels. `detect_split` runs all of it over the frames of a split and writes the files of
``detect`` (see `detector.cli`).

Frames: proposal boxes are image_2 pixels; distances are from the velodyne origin (metres); the written
locations are KITTI's bottom centres in the rectified camera frame (y pointing down).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core.resources import package_file
from frustum.targets import BoxScale
from kitti.boxes3d import ray_points_at_distance

if TYPE_CHECKING:
    from detector.box_stage import BoxStage
    from detector.model import FrustumNet
    from frustum.config import FrustumConfig
    from kitti import Boxes2D, Calibration, Frame, KittiDataset, Labels
    from proposals.base import ProposalSource

# the shipped networks are package data of `detector` (detector/models/, beside their README)
_MODELS = package_file("detector", "models")
DEFAULT_CHECKPOINT = _MODELS / "default.pt"
"""The first setting's network (ground-truth proposals; the 5 paper classes, no Background)."""
DEFAULT_ENSEMBLE = (DEFAULT_CHECKPOINT, *(_MODELS / f"default_seed{s}.pt" for s in (1, 2, 3, 4)))
"""The first setting's shipped ensemble: `DEFAULT_CHECKPOINT` and four more seeds of the same recipe."""
DEFAULT_PRETRAINED_CHECKPOINT = _MODELS / "default_pretrained.pt"
"""The second setting's network (image-detector proposals; Small Vehicle, Human and Background)."""
DEFAULT_BOX_STAGE = _MODELS / "box.pt"
"""The shipped box stage (`detector.box_stage`): the 3D box from the frustum's points, for every shipped
network (its classes are the paper's; a KITTI type maps through its paper class)."""

# what every member of an ensemble must share (the maps it reads, the classes and units it writes)
_MEMBER_KEYS = ("class_names", "background", "normalisers", "frustum")

MATCH_IOU = 0.5
"""A proposal is matched to the labelled box it overlaps most when their 2D IoU reaches this."""

HEADING_SOURCES: tuple[str, ...] = ("box", "network")
"""Where a box stage's detection takes its yaw from (`Detector.heading_from`)."""

NMS_SPACES: tuple[str, ...] = ("bev", "image")
NMS_IOU = 0.5
NMS_SPACE = "image"
"""`detect`'s merge of duplicates (`suppress_duplicates`): the overlap above which a lower-scored detection is
dropped, and where it is measured (chosen on a synthetic val split: results/README.md)."""


def shipped_checkpoint(spec: str | Path) -> Path:
    """A ``--checkpoint`` argument -> its file: a path as given, or the name (stem) of a network shipped
    in detector/models/ (``default``, ``default_seed1``, ``default_pretrained``, ``kitti``), so that an
    installed frustal's networks can be named without knowing where the package lies. A path that exists
    wins over a shipped name."""
    path = Path(spec)
    if path.is_file() or path.suffix or len(path.parts) > 1:
        return path
    shipped = _MODELS / f"{spec}.pt"
    if shipped.is_file():
        return shipped
    names = sorted(p.stem for p in _MODELS.glob("*.pt"))
    raise FileNotFoundError(f"{spec}: no such checkpoint file, nor a shipped network ({', '.join(names)})")


def default_checkpoint(proposals: str) -> tuple[Path, ...]:
    """The shipped checkpoint(s) that match a proposal source spec (several = an ensemble).

    ``gt`` (jittered or not) gives ground-truth boxes, the paper's first setting: `DEFAULT_ENSEMBLE`, five
    seeds of one recipe (the paper's E=5) whose averaged prediction is `detect`'s (on synthetic test
    objects it has 26-30 % less distance error than each member; on real frames single seeds disagree by as
    much as the sim-to-real target, see detector/models/README.md). Every other source (``pretrained``,
    ``pretrained:CARD``, ``file:``, plug-ins) gives image-detector boxes, some of them on no object at
    all, which only a network trained with a Background class can reject:
    `DEFAULT_PRETRAINED_CHECKPOINT`, the second setting's.
    """
    kind = proposals.split(":", 1)[0]
    return DEFAULT_ENSEMBLE if kind == "gt" else (DEFAULT_PRETRAINED_CHECKPOINT,)


def load_members(paths: Sequence[Path]) -> tuple[list[FrustumNet], dict[str, Any]]:
    """Load one checkpoint or the members of an ensemble -> (models, the first one's meta).

    Members must agree on the classes, the Background index, the box normalisers, the frustum
    configuration and the map size; the error names the first member that does not."""
    from detector.checkpoint import load_checkpoint

    models, metas = zip(*(load_checkpoint(p) for p in paths))
    first = metas[0]
    for p, m, net in zip(paths[1:], metas[1:], models[1:]):
        for key in _MEMBER_KEYS:
            if m.get(key) != first.get(key):
                raise ValueError(
                    f"{p}: {key} {m.get(key)!r} differs from {paths[0]}'s {first.get(key)!r}; "
                    "the members of an ensemble must read the same maps and predict the same classes"
                )
        if net.cfg.size != models[0].cfg.size:
            raise ValueError(f"{p}: map size {net.cfg.size} differs from {paths[0]}'s {models[0].cfg.size}")
    return list(models), first


# ---------------------------------------------------------------------------------------------- geometry


ray_points_velo = ray_points_at_distance
"""`kitti.boxes3d.ray_points_at_distance` (the ray's point at a distance from the velodyne origin), by the
name its callers know."""


NO_ORIENTATION = -10.0
"""KITTI's alpha / rotation_y for "no orientation" (the devkit then skips AOS)."""


def rotation_from_alpha(alpha: np.ndarray, location: np.ndarray) -> np.ndarray:
    """(K,) rotation_y (radians, [-pi, pi)) of boxes at `location` (K,3, rectified camera frame) seen at
    observation angle `alpha` (K,): KITTI's rotation_y = alpha + atan2(x, z), the ray through the box
    centre making the difference."""
    loc = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    ry = np.asarray(alpha, dtype=np.float64) + np.arctan2(loc[:, 0], loc[:, 2])
    return np.remainder(ry + np.pi, 2 * np.pi) - np.pi


def gt_distance(labels: Labels, calib: Calibration) -> np.ndarray:
    """(N,) metres from the velodyne origin to each labelled box centroid."""
    if len(labels) == 0:
        return np.zeros(0)
    return np.linalg.norm(calib.rect_to_velo(labels.centers_rect), axis=1)


def suppress_duplicates(
    score: np.ndarray,
    box2d: np.ndarray,
    hwl: np.ndarray,
    location: np.ndarray,
    rotation_y: np.ndarray,
    iou: float = NMS_IOU,
    space: str = NMS_SPACE,
) -> np.ndarray:
    """Greedy non-maximum suppression over all classes -> (K,) bool, True for the detections kept.

    Highest score first, a detection is dropped when it overlaps one already kept by more than `iou`:
    in ``"image"`` the 2D IoU of the boxes box2d (K,4, image_2 pixels), in ``"bev"`` the bird's-eye-view IoU
    of the 3D boxes (hwl (K,3) metres, location (K,3) bottom centre and rotation_y (K,) radians, rectified
    camera frame). One object gives one detection whatever class each proposal was called. iou <= 0: all
    kept."""
    if space not in NMS_SPACES:
        raise ValueError(f"NMS space {space!r}: expected one of {', '.join(NMS_SPACES)}")
    k = len(score)
    keep = np.ones(k, dtype=bool)
    if k < 2 or iou <= 0:
        return keep
    if space == "image":
        from proposals.matching import pairwise_iou

        overlap = pairwise_iou(box2d, box2d)
    else:
        from kitti.box_iou import iou_matrices

        boxes = (hwl, location, rotation_y)
        overlap = iou_matrices(boxes, boxes)[0]
    order = np.argsort(-np.asarray(score), kind="stable")
    rank = np.empty(k, dtype=np.int64)
    rank[order] = np.arange(k)
    for i in order:
        if keep[i]:
            keep &= ~((overlap[i] > iou) & (rank > rank[i]))
    return keep


# ------------------------------------------------------------------------------------------- detections


@dataclass(frozen=True)
class FrameDetections:
    """The network's reading of every proposal of one frame (K rows, in proposal order).

    proposals: the source's boxes (image_2 pixels, unclipped, with their scores); box (K,4) float64: the
    box clipped to the image (pixels, the written bbox); probs (K,C) float32 softmax (the members' mean for
    an ensemble); label (K,) int64 argmax class index; wlhd (K,4) float64 metres: the predicted width,
    length, height and distance from the velodyne origin (negative predictions clamped to 0); location
    (K,3) float64: the bottom centre in the rectified camera frame; score (K,) float64: class probability
    times proposal score (times the box refinement's expected IoU where it ran);
    n_points (K,) int: LiDAR points in the unpadded frustum; written (K,) bool: the
    rows that become result lines (a non-empty, non-degenerate frustum and not Background); scale (4,)
    float64: the checkpoint's normalisers of t (metres). With MC-dropout, mc_probs (K,C,S) and mc_boxes
    (K,4,S) (normalised t) hold the stochastic passes. alpha, rotation_y (K,) float64 radians: the
    network's observation angle and the yaw it implies at `location` (`rotation_from_alpha`); -10 (KITTI's
    "no orientation") for a network without heading. With a box stage, the rows it gave a box take
    wlhd, location, alpha and rotation_y from that box, and mc_box3d (K,7,S) holds its MC-dropout samples
    (`detector.box_stage.BOX_COLUMNS`).
    """

    frame_id: str
    proposals: Boxes2D
    box: np.ndarray
    probs: np.ndarray
    label: np.ndarray
    wlhd: np.ndarray
    location: np.ndarray
    score: np.ndarray
    n_points: np.ndarray
    written: np.ndarray
    class_names: tuple[str, ...]
    background: int | None
    scale: np.ndarray
    mc_probs: np.ndarray | None = None
    mc_boxes: np.ndarray | None = None
    alpha: np.ndarray | None = None
    rotation_y: np.ndarray | None = None
    mc_box3d: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.written)

    @property
    def written_index(self) -> np.ndarray:
        """(W,) proposal indices of the result lines, in line order."""
        return np.flatnonzero(self.written)


@dataclass
class Detector:
    """Proposals -> frustums -> network(s) -> `FrameDetections`.

    models: one `FrustumNet` or the members of an ensemble (`load_members`: same classes, normalisers and
    frustum); meta: the first member's checkpoint meta; frustum: the `FrustumConfig` the maps are made
    with; source: a `ProposalSource` (None: `detect` must be given the boxes); keep_empty: also write
    proposals whose frustum holds no LiDAR point; mc_samples: T MC-dropout passes per member (0: none);
    mc_seed: the seed of their dropout masks (`detector.infer.predict_members`; the same seed, frame and
    proposals give the same samples); nms_iou, nms_space: the merge of duplicate detections after the
    network (`suppress_duplicates`; 0 off); box_stage: a `detector.box_stage.BoxStage` that gives each
    detection's 3D box from its frustum's points (None: the ConvNet's (w, l, h, d) on the ray through the
    box centre, the paper's reading); fit_to_points: then fit each box to its frustum's points
    (`frustum.boxfit`, the labelling page's "fit to points"); heading_from: with a box stage, whose yaw the
    box takes: ``"box"`` (the stage's own) or ``"network"`` (the ConvNet's heading output, alpha, turned
    into rotation_y at the stage's centroid; the stage's where the network has no heading); refine: with
    a box stage that carries a box refinement (`detector.refine`), correct each finished box (after the
    fit) from the points around it.
    """

    models: list[FrustumNet]
    meta: dict[str, Any]
    frustum: FrustumConfig
    source: ProposalSource | None = None
    keep_empty: bool = False
    mc_samples: int = 0
    nms_iou: float = NMS_IOU
    nms_space: str = NMS_SPACE
    mc_seed: int = 0
    box_stage: BoxStage | None = None
    fit_to_points: bool = False
    heading_from: str = "box"
    refine: bool = True

    @classmethod
    def from_checkpoints(
        cls,
        paths: Sequence[str | Path],
        source: ProposalSource | None = None,
        keep_empty: bool = False,
        mc_samples: int = 0,
        nms_iou: float = NMS_IOU,
        nms_space: str = NMS_SPACE,
        mc_seed: int = 0,
        box_stage: str | Path | None = None,
        fit_to_points: bool | None = False,
        heading_from: str = "box",
        refine: bool = True,
    ) -> Detector:
        """Load the checkpoint(s) `paths` (several = an ensemble) and the box stage file `box_stage` (None:
        none); the frustum configuration is the checkpoint's. fit_to_points None: fit unless the box stage
        carries a refinement that runs (`refine`; `detector.box_stage.finish_boxes`). ValueError when the
        members disagree or the frustum size is not the network's."""
        from core.config import from_dict
        from frustum.config import FrustumConfig

        if mc_samples < 0:
            raise ValueError(f"--mc-samples must be >= 0, got {mc_samples}")
        if not 0 <= nms_iou < 1 or nms_space not in NMS_SPACES:
            raise ValueError(
                f"NMS: IoU must be in [0, 1) and space one of {NMS_SPACES}, got {nms_iou}, {nms_space!r}"
            )
        if heading_from not in HEADING_SOURCES:
            raise ValueError(f"heading from {heading_from!r}: expected one of {', '.join(HEADING_SOURCES)}")
        paths = [Path(p) for p in paths]
        models, meta = load_members(paths)
        fr = meta.get("frustum") or {}
        fr_known = {k: v for k, v in fr.items() if k in FrustumConfig.__dataclass_fields__}
        fcfg = from_dict(FrustumConfig, fr_known, f"{paths[0]}: frustum config")
        if fcfg.size != models[0].cfg.size:
            raise ValueError(
                f"{paths[0]}: frustum size {fcfg.size} differs from the network's {models[0].cfg.size}"
            )
        det = cls(
            models,
            meta,
            fcfg,
            source,
            keep_empty=keep_empty,
            mc_samples=mc_samples,
            mc_seed=mc_seed,
            nms_iou=nms_iou,
            nms_space=nms_space,
            box_stage=None if box_stage is None else _load_stage(box_stage),
            fit_to_points=bool(fit_to_points),
            heading_from=heading_from,
            refine=refine,
        )
        if fit_to_points is None:
            det.fit_to_points = not det.refines
        return det

    @property
    def refines(self) -> bool:
        """Whether `detect` runs the box stage's refinement (asked for, and the stage carries one)."""
        return self.refine and self.box_stage is not None and self.box_stage.refiner is not None

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(self.meta["class_names"])

    @property
    def background(self) -> int | None:
        return self.meta.get("background")

    @property
    def scale(self) -> np.ndarray:
        """(4,) float64 metres: the normalisers of t = (w, l, h, d)."""
        return BoxScale.from_mapping(self.meta["normalisers"], "the detector's normalisers").scale

    def detect(self, frame: Frame, proposals: Boxes2D | None = None) -> FrameDetections:
        """One frame (a `kitti.Frame`) -> its `FrameDetections`. proposals: `Boxes2D` (None: the source's)."""
        from detector.infer import predict_members
        from frustum.extract import extract_frame

        boxes = self.source.propose(frame) if proposals is None else proposals  # type: ignore[union-attr]
        need_points = self.box_stage is not None or self.fit_to_points
        maps, info = extract_frame(frame, boxes, self.frustum, keep_points=need_points)
        k = len(boxes)
        written = ~np.asarray(info["zero_size"], dtype=bool) if k else np.zeros(0, bool)
        if not self.keep_empty and k:
            # no LiDAR point in the (padded) frustum: nothing for the network to see, no detection
            written &= ~np.asarray(info["empty"], dtype=bool)
        scale = self.scale
        if k == 0:
            return _no_detections(frame.id, boxes, written, self.class_names, self.background, scale)
        xyxy = np.stack([info["x1"], info["y1"], info["x2"], info["y2"]], axis=1).astype(np.float64)
        frustums = None
        if self.box_stage is not None:
            from detector.box_stage import Frustums

            frustums = Frustums.from_frame(frame.calib, xyxy, info["points"], info["point_offsets"])
        res = predict_members(
            self.models,
            maps,
            mc_samples=self.mc_samples,
            seed=self.mc_seed,
            box_stage=self.box_stage,
            frustums=frustums,
            class_names=self.class_names,
        )
        probs, t = res["probs"], res["boxes"].astype(np.float64)
        cls = probs.argmax(1)
        wlhd = np.clip(t, 0.0, None) * scale  # metres; a negative size or distance is meaningless
        centre = (xyxy[:, :2] + xyxy[:, 2:]) / 2
        loc = ray_points_velo(frame.calib, centre, wlhd[:, 3])
        loc[:, 1] += wlhd[:, 2] / 2  # centroid -> bottom centre (rect y points down)
        if self.background is not None:
            written &= cls != self.background
        score = probs[np.arange(k), cls].astype(np.float64) * boxes.scores.astype(np.float64)
        alpha = res["alpha"].astype(np.float64) if "alpha" in res else np.full(k, NO_ORIENTATION)
        ry = rotation_from_alpha(alpha, loc) if "alpha" in res else np.full(k, NO_ORIENTATION)
        box3d = res.get("box3d")
        if box3d is not None:
            # the box stage's box where it gave one; the ConvNet's reading elsewhere
            net_alpha = res.get("alpha") if self.heading_from == "network" else None
            wlhd, loc, alpha, ry = _with_box_stage(box3d, frame.calib, wlhd, loc, alpha, ry, net_alpha)
        idx = np.flatnonzero(written)
        if (self.fit_to_points or self.refines) and len(idx):
            wlhd, loc, alpha, ry, quality = _finish_rows(
                frame.calib, info, idx, [self.class_names[c] for c in cls[idx]], self.box_stage,
                self.fit_to_points, self.refines, wlhd, loc, alpha, ry,
            )  # fmt: skip
            # the refinement's expected IoU ranks a box likely to be off below one likely to be right
            score[idx] *= np.where(np.isfinite(quality), quality, 1.0)
        keep = suppress_duplicates(
            score[idx], xyxy[idx], wlhd[idx][:, [2, 0, 1]], loc[idx], ry[idx], self.nms_iou, self.nms_space
        )
        written[idx[~keep]] = False
        return FrameDetections(
            frame_id=frame.id,
            proposals=boxes,
            box=xyxy,
            probs=probs,
            label=cls,
            wlhd=wlhd,
            location=loc,
            score=score,
            n_points=np.asarray(info["n_points"]),
            written=written,
            class_names=self.class_names,
            background=self.background,
            scale=scale,
            mc_probs=res.get("mc_probs"),
            mc_boxes=res.get("mc_boxes"),
            alpha=alpha,
            rotation_y=ry,
            mc_box3d=res.get("mc_box3d"),
        )


def _load_stage(spec: str | Path) -> BoxStage:
    from detector.box_stage import load_box_stage

    return load_box_stage(shipped_checkpoint(spec))


def _with_box_stage(
    box3d: np.ndarray,
    calib: Calibration,
    wlhd: np.ndarray,
    loc: np.ndarray,
    alpha: np.ndarray,
    ry: np.ndarray,
    net_alpha: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(wlhd, bottom-centre location, alpha, rotation_y) with the rows of the box stage's boxes (K,7)
    (`detector.box_stage.BOX_COLUMNS`) put in where they are finite; `net_alpha` (K,): the network's
    observation angles, which then give the yaw at the stage's centroid instead of the stage's own."""
    from kitti.boxes3d import Boxes3D, wrap_angle

    ok = np.isfinite(box3d).all(axis=1)
    if not ok.any():
        return wlhd, loc, alpha, ry
    wlhd, loc, alpha, ry = wlhd.copy(), loc.copy(), alpha.copy(), ry.copy()
    yaw = box3d[ok, 6]
    if net_alpha is not None:
        c = box3d[ok, :3]
        yaw = wrap_angle(np.asarray(net_alpha, dtype=np.float64)[ok] + np.arctan2(c[:, 0], c[:, 2]))
    b = Boxes3D.from_centers(box3d[ok, :3], box3d[ok, 3:6], yaw)
    wlhd[ok] = b.wlhd(calib)
    loc[ok] = b.location
    alpha[ok] = b.alpha()
    ry[ok] = b.rotation_y
    return wlhd, loc, alpha, ry


def _finish_rows(
    calib: Calibration,
    info: dict[str, np.ndarray],
    idx: np.ndarray,
    types: list[str],
    stage: BoxStage | None,
    fit: bool,
    refine: bool,
    wlhd: np.ndarray,
    loc: np.ndarray,
    alpha: np.ndarray,
    ry: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(wlhd, location, alpha, rotation_y, quality (len(idx),)) with the rows `idx` (their classes `types`)
    finished from their frustums' points (`detector.box_stage.finish_boxes`: the vehicles' fit, then the
    refinement, whose expected IoU is `quality`, NaN where it did not run); a row without a heading (-10)
    is fitted from yaw 0 with a search over +-90 degrees."""
    from detector.box_stage import finish_boxes
    from kitti.boxes3d import Boxes3D

    wlhd, loc, alpha, ry = wlhd.copy(), loc.copy(), alpha.copy(), ry.copy()
    pts, off = info["points"], info["point_offsets"]
    clouds = []
    for i in idx:
        p = pts[off[i] : off[i + 1]]
        clouds.append(np.concatenate([calib.velo_to_rect(p[:, :3]), p[:, 3:4]], axis=1))
    known = ry[idx] != NO_ORIENTATION
    start = Boxes3D(loc[idx], wlhd[idx][:, [2, 0, 1]], np.where(known, ry[idx], 0.0))
    boxes, quality = finish_boxes(stage, clouds, start, types, fit=fit, refine=refine, yaw_known=known)
    loc[idx] = boxes.location
    ry[idx] = boxes.rotation_y
    wlhd[idx] = boxes.wlhd(calib)
    alpha[idx] = boxes.alpha()
    return wlhd, loc, alpha, ry, quality


def _no_detections(
    frame_id: str,
    boxes: Boxes2D,
    written: np.ndarray,
    names: tuple[str, ...],
    bg: int | None,
    scale: np.ndarray,
) -> FrameDetections:
    """The `FrameDetections` of a frame without proposals (zero rows)."""
    z4, c = np.zeros((0, 4)), len(names)
    return FrameDetections(
        frame_id, boxes, z4, np.zeros((0, c), np.float32), np.zeros(0, np.int64), z4, np.zeros((0, 3)),
        np.zeros(0), np.zeros(0, np.int64), written, names, bg, scale,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------- writers


def to_result_labels(dets: FrameDetections) -> Labels:
    """The written rows as `kitti.Labels` of a KITTI result file (16 fields, see `detector.cli`):
    truncation/occlusion -1, alpha and rotation_y from the heading (-10 without one), hwl and the
    bottom-centre location in the rectified camera frame (metres), score = class probability x proposal
    score."""
    from kitti import Labels
    from kitti.classes import RESULT_TYPE_OF

    idx = dets.written_index
    n = len(idx)
    names = [dets.class_names[c] for c in dets.label[idx]]
    return Labels(
        type=np.array([RESULT_TYPE_OF.get(nm, nm) for nm in names], dtype=object),
        truncation=np.full(n, -1.0),
        occlusion=np.full(n, -1),
        alpha=np.full(n, NO_ORIENTATION) if dets.alpha is None else dets.alpha[idx].reshape(n),
        box2d=dets.box[idx].reshape(n, 4),
        hwl=dets.wlhd[idx][:, [2, 0, 1]].reshape(n, 3),
        location=dets.location[idx].reshape(n, 3),
        rotation_y=np.full(n, NO_ORIENTATION) if dets.rotation_y is None else dets.rotation_y[idx].reshape(n),
        score=dets.score[idx].reshape(n),
    )


def mc_records(dets: FrameDetections) -> list[dict[str, Any]]:
    """One record per written row (in line order): MC-dropout mean probabilities, predictive entropy and
    mutual information (nats), the distance and the spread of its samples (metres). [] without MC."""
    from core.uncertainty import entropy, mutual_information

    if dets.mc_probs is None or not len(dets):
        return []
    ent = entropy(dets.mc_probs.mean(axis=2), axis=1)  # of the mean prediction
    mi = mutual_information(dets.mc_probs)
    d_std = dets.mc_boxes[:, 3, :].std(axis=1) * dets.scale[3]  # type: ignore[index]  # set with mc_probs
    spread = None
    if dets.mc_box3d is not None:
        from detector.box_stage import box_spread

        with np.errstate(invalid="ignore", divide="ignore"):
            spread = box_spread(dets.mc_box3d)
    rows = []
    for line, k in enumerate(dets.written_index):
        rows.append(
            {
                "line": line,
                "proposal": int(k),
                "class": dets.class_names[dets.label[k]],
                "score": float(dets.score[k]),
                "mc_mean_probs": dets.mc_probs[k].mean(axis=1).round(6).tolist(),
                "entropy": float(ent[k]),
                "mutual_information": float(mi[k]),
                "distance_m": float(dets.wlhd[k, 3]),
                "distance_std_m": float(d_std[k]),
            }
        )
        if spread is not None and np.isfinite(spread["centre_std_m"][k]):
            rows[-1].update({name: float(v[k]) for name, v in spread.items()})
    return rows


def match_objects(dets: FrameDetections, labels: Labels | None, calib: Calibration) -> list[dict[str, Any]]:
    """Every proposal (written or not) matched to the labelled box it overlaps most (2D IoU >=
    `MATCH_IOU`): its classes and distance error, one dict per match. [] without labels."""
    from kitti.classes import KITTI_TYPES, PAPER_CLASSES
    from proposals.matching import pairwise_iou

    if labels is None or not len(labels) or not len(dets):
        return []
    class_names, background = dets.class_names, dets.background
    d_gt = gt_distance(labels, calib)
    iou = pairwise_iou(dets.proposals.xyxy, labels.box2d)
    kitti_types = bool(set(class_names) & (set(KITTI_TYPES) - set(PAPER_CLASSES)))
    objects = []
    for k in range(len(dets)):
        j = int(iou[k].argmax())
        if iou[k, j] < MATCH_IOU:
            continue
        # a network of KITTI's types (extract --taxonomy kitti) is scored against the type itself
        gt_cls = labels.type[j] if kitti_types else labels.paper_classes[j]
        # the second setting learns only some classes: an object of another class is, for this
        # network, Background (as in its training stores' mining)
        expected = gt_cls if gt_cls in class_names or background is None else class_names[background]
        pred = class_names[dets.label[k]]
        d_pred = dets.wlhd[k, 3]
        box_errors = _box_errors(dets, k, labels, j)
        objects.append(
            {
                "frame": dets.frame_id,
                "proposal": k,
                "kitti_type": str(labels.type[j]),
                "gt_class": str(gt_cls),
                "pred_class": pred,
                "prob": float(dets.probs[k, dets.label[k]]),
                "expected_class": str(expected),
                "correct": bool(pred == expected),
                "d_gt": float(d_gt[j]),
                "d_pred": float(d_pred),
                "rel_d_error": float(abs(d_pred - d_gt[j]) / d_gt[j]),
                "n_points": int(dets.n_points[k]),
                "iou": float(iou[k, j]),
                **box_errors,
            }
        )
    return objects


def _box_errors(dets: FrameDetections, k: int, labels: Labels, j: int) -> dict[str, float]:
    """The 3D box of detection k against labelled object j: ``centre_error_m`` (centroid distance, metres),
    ``size_error`` (the largest |h, w, l error| / true size) and ``heading_error_deg`` (|rotation_y error|
    in [0, 180] degrees; NaN without a heading)."""
    from kitti.boxes3d import Boxes3D
    from kitti.labels import angle_error

    hwl = dets.wlhd[k, [2, 0, 1]]
    yaw = 0.0 if dets.rotation_y is None else float(dets.rotation_y[k])
    pred = Boxes3D(dets.location[k], hwl, np.array([yaw]))
    true = Boxes3D(labels.location[j], labels.hwl[j], np.array([labels.rotation_y[j]]))
    has_heading = dets.rotation_y is not None and dets.rotation_y[k] != NO_ORIENTATION
    heading = np.degrees(angle_error(pred.rotation_y, true.rotation_y))[0] if has_heading else math.nan
    return {
        "centre_error_m": float(np.linalg.norm(pred.centers[0] - true.centers[0])),
        "size_error": float(np.max(np.abs(hwl - true.hwl[0]) / true.hwl[0])),
        "heading_error_deg": float(heading),
    }


def write_frame(out_dir: Path, dets: FrameDetections, mc_samples: int = 0) -> None:
    """``<id>.txt`` (KITTI result lines) and, with MC-dropout, ``<id>.json`` (its `mc_records`)."""
    from kitti import write_labels

    write_labels(out_dir / f"{dets.frame_id}.txt", to_result_labels(dets))
    if mc_samples > 0:
        doc = {"frame": dets.frame_id, "mc_samples": mc_samples, "detections": mc_records(dets)}
        (out_dir / f"{dets.frame_id}.json").write_text(json.dumps(doc, indent=1) + "\n")


# ----------------------------------------------------------------------------------------------- a split


@dataclass(frozen=True)
class SplitResult:
    """What `detect_split` saw: frames, proposals, written detections per class (in class order), the
    matched objects (`match_objects`) and the wall time (seconds)."""

    frames: int
    proposals: int
    per_class: dict[str, int]
    objects: list[dict[str, Any]]
    seconds: float


def detect_split(
    detector: Detector, dataset: KittiDataset, ids: Sequence[str], out_dir: str | Path, progress: bool = True
) -> SplitResult:
    """Run `detector` on the frames `ids` of `dataset` (a `kitti.KittiDataset`), writing one result file
    per frame (`write_frame`) into `out_dir`."""
    from tqdm import tqdm

    from frustum.pipeline import load_frame, source_needs_image

    needs_image = detector.source is None or source_needs_image(detector.source)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    n_prop = 0
    per_class = {c: 0 for c in detector.class_names}
    objects: list[dict[str, Any]] = []
    for fid in tqdm(ids, desc="detect", unit="frame", disable=not progress):
        # a source that reads only labels (gt, file:) needs no decoded image, as in extraction
        frame = load_frame(dataset, fid, needs_image)
        dets = detector.detect(frame)
        n_prop += len(dets)
        for c in dets.label[dets.written]:
            per_class[dets.class_names[c]] += 1
        objects.extend(match_objects(dets, frame.labels, frame.calib))
        write_frame(out_dir, dets, detector.mc_samples)
    return SplitResult(len(ids), n_prop, per_class, objects, time.perf_counter() - t0)


def summarise(result: SplitResult, **record: Any) -> dict[str, Any]:
    """``summary.json``: counts, seconds, `record` (what was run: checkpoint, spec, split, MC passes) and,
    with matched objects, their class accuracy and distance errors (within 15 % among objects with >= 20
    points, the paper's sim-to-real target)."""
    objects = result.objects
    s: dict[str, Any] = {
        "frames": result.frames,
        "proposals": result.proposals,
        "detections": int(sum(result.per_class.values())),
        "per_class": result.per_class,
        "seconds": result.seconds,
        **record,
    }
    if objects:
        rel = np.array([o["rel_d_error"] for o in objects])
        pts = np.array([o["n_points"] for o in objects])
        many = pts >= 20
        centre = np.array([o["centre_error_m"] for o in objects])
        heading = np.array([o["heading_error_deg"] for o in objects])
        s["matched_objects"] = {
            "n": len(objects),
            "median_centre_error_m": float(np.median(centre)),
            "centre_within_0.3m": float(np.mean(centre <= 0.3)),
            "median_heading_error_deg": float(np.nanmedian(heading)) if np.isfinite(heading).any() else None,
            "class_accuracy": float(np.mean([o["correct"] for o in objects])),
            "median_rel_d_error": float(np.median(rel)),
            "n_with_20_points": int(many.sum()),
            "within_15pct_with_20_points": float(np.mean(rel[many] <= 0.15)) if many.any() else math.nan,
        }
    return s
