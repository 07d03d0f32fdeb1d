"""The box stage as a part a detector carries: its network, its classes, its file, and its inference.

A `BoxStage` is a trained `detector.boxnet.BoxNet` with the class names of its one-hot input. It is its
own file (``frustal-box-stage``, `save_box_stage` / `load_box_stage`), so one box stage serves every
ConvNet whose classes it can name: a predicted class is mapped to the stage's classes by name, a KITTI
type (a network of ``--taxonomy kitti``) through its paper class (`kitti.paper_class`); Background, and a
class it cannot map, get no box (NaN).

`Frustums` is what the stage reads for K proposals: each one's velodyne points, the frame's velodyne ->
rectified transform and the frustum's yaw. `predict_box3d` gives the boxes (rectified camera frame) and,
with T > 0, T MC-dropout samples of them, whose spread is the box's uncertainty (centre in metres, heading
in radians).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from core.io import write_atomic
from core.version import __version__
from detector.boxnet import BoxNet, BoxNetConfig, frustum_inputs, to_rect
from detector.model import decode_bins
from detector.refine import RefineConfig, RefineNet
from kitti.boxes3d import Boxes3D

if TYPE_CHECKING:
    from frustum.store import SampleStore
    from kitti.calib import Calibration

FORMAT = "frustal-box-stage"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
"""Version 2 adds the optional box refinement (`detector.refine`); a version-1 file is a stage without one."""
BOX_COLUMNS = ("x", "y", "z", "h", "w", "l", "rotation_y")
"""The 7 columns of a predicted box: centroid x, y, z (rectified camera frame, metres), h, w, l (metres),
rotation_y (radians)."""


@dataclass(frozen=True)
class Frustums:
    """K proposals' frustums. points: K arrays (n_k, 4) velodyne x y z (metres) + reflectance;
    rect_from_velo (K, 3, 4); angle (K,) the yaw (radians) of the ray through each box centre."""

    points: Sequence[np.ndarray]
    rect_from_velo: np.ndarray
    angle: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    @staticmethod
    def from_frame(
        calib: Calibration, clipped: np.ndarray, points: np.ndarray, offsets: np.ndarray
    ) -> Frustums:
        """The frustums of K clipped proposal boxes (K,4) of one frame, from `frustum.extract`'s points
        (M,4) and offsets (K+1,) (``extract_frame(..., keep_points=True)``)."""
        from kitti.boxes3d import box_centres_uv, frustum_angle

        k = len(clipped)
        pts = [points[offsets[i] : offsets[i + 1]] for i in range(k)]
        T = np.broadcast_to(calib.T_rect_from_velo[:3], (k, 3, 4))
        angle = frustum_angle(calib, box_centres_uv(clipped)) if k else np.zeros(0)
        return Frustums(pts, T, angle)

    @staticmethod
    def from_store(store: SampleStore, indices: np.ndarray | None = None) -> Frustums:
        """The frustums of a store's samples (all, or `indices`); ValueError for a store without points
        or geometry."""
        if store.geometry is None or not store.has_points:
            raise ValueError(
                f"store {store.path}: has no frustum points or geometry (frustal extract --points)"
            )
        idx = np.arange(len(store)) if indices is None else np.asarray(indices, dtype=np.int64)
        g = store.geometry[idx]
        return Frustums([store.frustum_points(int(i)) for i in idx], g["rect_from_velo"], g["frustum_angle"])


@dataclass
class BoxStage:
    """A trained box network and the class names of its one-hot input; refiner: the box refinement
    (`detector.refine.RefineNet`, the same classes) that corrects the finished box from the points around
    it, or None."""

    net: BoxNet
    class_names: tuple[str, ...]
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    refiner: RefineNet | None = None

    def class_index(self, names: Sequence[str]) -> np.ndarray:
        """(len(names),) int64: each name's index in this stage's classes, through its paper class for a
        KITTI type; -1 where it has none (Background, or a class the stage was not trained on)."""
        from kitti.classes import KITTI_TYPES, paper_class

        own = {n: i for i, n in enumerate(self.class_names)}
        out = []
        for n in names:
            if n in own:
                out.append(own[n])
            elif n in KITTI_TYPES and paper_class(n) in own:
                out.append(own[paper_class(n)])
            else:
                out.append(-1)
        return np.asarray(out, dtype=np.int64)


def save_box_stage(path: str | Path, stage: BoxStage) -> None:
    """Write `stage` atomically (weights, config, class names, meta, version)."""
    blob = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "frustal_version": __version__,
        "config": dataclasses.asdict(stage.net.cfg),
        "state_dict": {k: v.detach().cpu().contiguous() for k, v in stage.net.state_dict().items()},
        "class_names": list(stage.class_names),
        "meta": dict(stage.meta),
    }
    if stage.refiner is not None:
        blob["refiner"] = {
            "config": dataclasses.asdict(stage.refiner.cfg),
            "state_dict": {k: v.detach().cpu().contiguous() for k, v in stage.refiner.state_dict().items()},
        }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            torch.save(blob, f)

    write_atomic(path, write)


def load_box_stage(path: str | Path) -> BoxStage:
    """A box stage file -> `BoxStage` (eval mode). FileNotFoundError / ValueError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: box stage not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for truncated or foreign files
        raise ValueError(f"{path}: not a readable box stage ({type(e).__name__}: {e})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a frustal box stage (no format tag {FORMAT!r})")
    if blob.get("format_version") not in READABLE_VERSIONS:
        raise ValueError(
            f"{path}: box stage format {blob.get('format_version')}, expected one of {READABLE_VERSIONS}"
        )
    refiner = None
    try:
        cfg = BoxNetConfig(**blob["config"])
        net = BoxNet(cfg)
        net.load_state_dict(blob["state_dict"], strict=True)
        if blob.get("refiner") is not None:
            refiner = RefineNet(RefineConfig(**blob["refiner"]["config"]))
            refiner.load_state_dict(blob["refiner"]["state_dict"], strict=True)
            refiner.eval()
    except (TypeError, ValueError, KeyError, RuntimeError) as e:
        first = (str(e).strip().splitlines() or [""])[0]
        raise ValueError(f"{path}: the box stage's weights do not fit its config ({first})") from None
    names = tuple(blob.get("class_names") or ())
    if len(names) != cfg.num_classes or (refiner is not None and refiner.cfg.num_classes != len(names)):
        raise ValueError(f"{path}: {len(names)} class names for {cfg.num_classes} class inputs")
    net.eval()
    return BoxStage(net, names, dict(blob.get("meta") or {}), refiner)


@torch.inference_mode()
def predict_box3d(
    stage: BoxStage,
    frustums: Frustums,
    class_names: Sequence[str],
    labels: np.ndarray,
    mc_samples: int = 0,
    seed: int = 0,
    batch_size: int = 256,
    device: torch.device | None = None,
) -> dict[str, np.ndarray]:
    """Boxes of K frustums whose predicted classes are `labels` (K,) ids into `class_names`.

    Returns ``box3d`` (K, 7) float64 (`BOX_COLUMNS`: centroid in the rectified frame, h w l, rotation_y)
    from the deterministic pass, NaN rows where the class has no box (Background, an unknown class, an
    empty frustum); with `mc_samples` = T also ``mc_box3d`` (K, 7, T), T dropout passes of the box head,
    pass t of batch b seeded by (seed, b, t) (torch's RNG is restored)."""
    from detector.infer import mask_seed  # the ConvNet's seeding of MC passes (infer imports this module)

    k = len(frustums)
    out = np.full((k, 7), np.nan)
    mc = np.full((k, 7, mc_samples), np.nan) if mc_samples > 0 else None
    own = stage.class_index(class_names)[np.asarray(labels, dtype=np.int64)] if k else np.zeros(0, np.int64)
    live = np.flatnonzero((own >= 0) & np.array([len(p) > 0 for p in frustums.points], dtype=bool))
    net = stage.net
    dev = device or torch.device("cpu")
    was = net.training
    if was:
        net.eval()
    on_cpu = dev.type == "cpu"
    if not on_cpu:  # the stage is held on the CPU; moving it costs a walk over its modules
        net.to(dev)
    try:
        with torch.random.fork_rng(enabled=mc_samples > 0):
            for b, a in enumerate(range(0, len(live), batch_size)):
                idx = live[a : a + batch_size]
                pts, _ = frustum_inputs(
                    [frustums.points[i] for i in idx],
                    np.asarray(frustums.rect_from_velo)[idx],
                    np.asarray(frustums.angle)[idx],
                    net.cfg.points,
                )
                onehot = torch.zeros(len(idx), net.cfg.num_classes)
                onehot[torch.arange(len(idx)), torch.from_numpy(own[idx])] = 1
                x, oh = torch.from_numpy(pts).to(dev), onehot.to(dev)
                angle = np.asarray(frustums.angle)[idx]
                res = net(x, oh)
                out[idx] = _rect_rows(net, res, oh, angle)
                for t in range(mc_samples):
                    torch.manual_seed(mask_seed(seed, b, t, mc_samples))
                    mc[idx, :, t] = _rect_rows(net, net(x, oh, mc=True), oh, angle)
    finally:
        if was:
            net.train(True)
        if not on_cpu:
            net.to("cpu")
    result = {"box3d": out}
    if mc is not None:
        result["mc_box3d"] = mc
    return result


def _rect_rows(
    net: BoxNet, res: dict[str, torch.Tensor], onehot: torch.Tensor, angle: np.ndarray
) -> np.ndarray:
    heading = decode_bins(res["bins"], res["res"]).cpu().numpy()
    hwl = net.hwl(res["size"], onehot).cpu().numpy()
    boxes = to_rect(res["centre"].cpu().numpy(), hwl, heading, angle)
    return np.concatenate([boxes.centers, boxes.hwl, boxes.rotation_y[:, None]], axis=1)


def finish_boxes(
    stage: BoxStage | None,
    clouds_rect: Sequence[np.ndarray],
    boxes: Boxes3D,
    types: Sequence[str],
    fit: bool | None = None,
    refine: bool = True,
    yaw_known: np.ndarray | None = None,
) -> tuple[Boxes3D, np.ndarray]:
    """The last steps of a box, the same for `detect` and the labelling page's prefill: K boxes (rectified
    frame) and their frustums' points (K arrays (n_k, 4): rectified x, y, z metres + reflectance) ->

    1. with `fit` (None: unless the refinement below runs, which reads the points itself and measured
       better on boxes not fitted first), the boxes of vehicles (`types`, class names or KITTI types, in
       `frustum.boxfit.FIT_TYPES` through `kitti.classes.RESULT_TYPE_OF`) fitted to their points
       (`frustum.boxfit.fit_boxes`); a box whose yaw is not known (`yaw_known` False) is searched over
       +-90 degrees from its yaw;
    2. with `refine` and a stage that carries a box refinement, every box whose class the stage can name
       corrected from the points around it (`detector.refine.refine_boxes`).

    Returns (the boxes, quality (K,): the refinement's expected 3D IoU of each box, NaN where it did not
    run)."""
    import dataclasses as dc

    from detector.refine import refine_boxes
    from frustum.boxfit import FIT_TYPES, FitConfig, fit_boxes
    from kitti.classes import RESULT_TYPE_OF

    k = len(boxes)
    refiner = stage.refiner if refine and stage is not None else None
    if fit is None:
        fit = refiner is None
    loc, hwl, ry = boxes.location.copy(), boxes.hwl.copy(), boxes.rotation_y.copy()
    known = np.ones(k, bool) if yaw_known is None else np.asarray(yaw_known, dtype=bool)
    if fit and k:
        vehicle = np.array([RESULT_TYPE_OF.get(t, t) in FIT_TYPES for t in types], dtype=bool)
        cfg = FitConfig()
        for rows, c in (
            (np.flatnonzero(vehicle & known), cfg),
            (np.flatnonzero(vehicle & ~known), dc.replace(cfg, yaw_range=np.pi / 2)),
        ):
            if len(rows):
                fitted = fit_boxes([clouds_rect[i] for i in rows], boxes[rows], c)
                loc[rows], ry[rows] = fitted.location, fitted.rotation_y
    out, quality = Boxes3D(loc, hwl, ry), np.full(k, np.nan)
    if refiner is not None and stage is not None and k:
        own = stage.class_index(list(types))
        own[~known & (own >= 0)] = -1  # no yaw to start from: the refinement reads the box's own frame
        out, quality = refine_boxes(refiner, list(clouds_rect), out, own, rounds=refiner.cfg.rounds)
    return out, quality


def box_spread(mc_box3d: np.ndarray) -> dict[str, np.ndarray]:
    """The spread of MC (or ensemble) box samples (K, 7, S): ``centre_std_m`` (K,) the root of the summed
    variances of x, y, z (metres), ``size_std_m`` (K,) the same for h, w, l, ``heading_std_rad`` (K,) the
    circular standard deviation of rotation_y taken modulo pi (a flipped box is the same box to the
    overlap), radians."""
    c = np.nanvar(mc_box3d[:, :3, :], axis=2).sum(1) ** 0.5
    s = np.nanvar(mc_box3d[:, 3:6, :], axis=2).sum(1) ** 0.5
    a = 2 * mc_box3d[:, 6, :]
    r = np.hypot(np.nanmean(np.cos(a), axis=1), np.nanmean(np.sin(a), axis=1))
    h = np.sqrt(-2 * np.log(np.clip(r, 1e-12, 1.0))) / 2
    return {"centre_std_m": c, "size_std_m": s, "heading_std_rad": h}


__all__ = [
    "BOX_COLUMNS",
    "BoxStage",
    "Frustums",
    "box_spread",
    "finish_boxes",
    "load_box_stage",
    "predict_box3d",
    "save_box_stage",
]
