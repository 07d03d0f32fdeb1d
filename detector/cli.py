"""Commands of the detector stage: ``frustal train`` and ``frustal detect`` (also the ``detect`` script).

``frustal train STORE --val STORE --test STORE --out CKPT`` trains the fully trained reference network
and writes CKPT plus ``CKPT-stem.metrics.json`` beside it (test metrics, training history, the command).

``detect DATA --proposals SPEC --split SPLIT --out PRED_DIR`` runs proposals -> frustum maps -> ConvNet on
every frame of a split and writes one KITTI result file per frame (16 fields, ``PRED_DIR/<id>.txt``):

- type: the predicted paper class as a KITTI type (Small Vehicle -> Car, Human -> Pedestrian, Truck,
  Tram, Misc); Background predictions are not written;
- truncation and occlusion -1 (unknown); alpha -10 and rotation_y -10: the paper's network has no
  orientation output, and alpha = -10 is the KITTI devkit's marker for "no orientation" (it then skips AOS);
- bbox: the proposal box clipped to the image (pixels);
- h w l: the predicted t times the checkpoint's normalisers (metres);
- location: the centroid placed at the predicted distance d (from the velodyne origin) along the camera
  ray through the box centre, in the rectified camera frame, then moved to KITTI's bottom centre
  (y += h/2, y pointing down);
- score: the class probability times the proposal's score.

Proposals whose frustum holds no LiDAR point are not written (``--keep-empty`` writes them): the network
has nothing to see there, and a checkpoint without a Background class would otherwise call every
empty detector box (sky, far away) an object.

``--checkpoint`` repeated runs an ensemble: the members' softmax outputs and boxes are averaged (the
first setting's default is the shipped 5-seed ensemble, `DEFAULT_ENSEMBLE`).

With ``--mc-samples T`` a ``PRED_DIR/<id>.json`` beside each file lists per written detection (in line
order) the MC-dropout mean probabilities, predictive entropy and mutual information (nats) and the
spread of d (with an ensemble, over every member's T passes). When a frame has labels, each proposal is
matched to the labelled boxes (IoU >= 0.5) and the per-object class and distance errors go into
``PRED_DIR/objects.json`` and the summary table (the
sim-to-real check with ``--proposals gt``).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from detector.device import add_device_argument, apply_device_argument

_MODELS = Path(__file__).resolve().parent / "models"
DEFAULT_CHECKPOINT = _MODELS / "default.pt"
"""The first setting's network (ground-truth proposals; the 5 paper classes, no Background)."""
DEFAULT_ENSEMBLE = (DEFAULT_CHECKPOINT, *(_MODELS / f"default_seed{s}.pt" for s in (1, 2, 3, 4)))
"""The first setting's shipped ensemble: `DEFAULT_CHECKPOINT` and four more seeds of the same recipe."""
DEFAULT_PRETRAINED_CHECKPOINT = _MODELS / "default_pretrained.pt"
"""The second setting's network (image-detector proposals; Small Vehicle, Human and Background)."""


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


CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"

# Paper class -> KITTI type of the result files (the most common KITTI type of each class).
KITTI_TYPE_OF = {
    "Small Vehicle": "Car",
    "Human": "Pedestrian",
    "Truck": "Truck",
    "Tram": "Tram",
    "Misc": "Misc",
}


# --------------------------------------------------------------------------------------------- profiles


def load_profile(profile: str | None, overrides: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The ``net`` and ``train`` sections of a profile (``configs/NAME.yaml`` or a path) as
    {"net": {...}, "train": {...}}, with ``--set net.KEY=V`` / ``--set train.KEY=V`` overrides applied.
    Missing sections contribute nothing (the dataclass defaults apply)."""
    from kitti.config import apply_overrides, load_yaml

    data: dict[str, Any] = {"net": {}, "train": {}}
    if profile:
        p = Path(profile)
        if not p.is_file():
            p = CONFIG_DIR / f"{profile}.yaml"
        if not p.is_file():
            known = sorted(x.stem for x in CONFIG_DIR.glob("*.yaml")) if CONFIG_DIR.is_dir() else []
            raise FileNotFoundError(f"profile {profile!r}: no file {p} (known profiles: {known or 'none'})")
        y = load_yaml(p)
        # The profiles hold top-level `net:` and `train:` sections (a `detector:` section wrapping
        # them is accepted too).
        sec = y.get("detector", y) or {}
        if not isinstance(sec, dict):
            raise ValueError(f"{p}: 'detector' must be a mapping")
        for key in ("net", "train"):
            if not isinstance(sec.get(key) or {}, dict):
                raise ValueError(f"{p}: '{key}' must be a mapping")
        data = {"net": dict(sec.get("net") or {}), "train": dict(sec.get("train") or {})}
    data = apply_overrides(data, list(overrides))
    unknown = sorted(set(data) - {"net", "train"})
    if unknown:
        raise ValueError(f"--set: unknown section(s) {unknown}; use net.KEY=V or train.KEY=V")
    return data


# ------------------------------------------------------------------------------------------------ train


def configure_train(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "store", nargs="+", help="training sample store(s) (frustal extract); several are trained on together"
    )
    parser.add_argument("--val", required=True, help="validation store (early stopping)")
    parser.add_argument("--test", required=True, help="test store (reported metrics)")
    parser.add_argument("--out", required=True, help="checkpoint path to write (e.g. run/full.pt)")
    parser.add_argument("--profile", help="profile name in configs/ or a YAML path (its detector: section)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override, e.g. --set train.epochs=10 --set net.pool_after=2 (repeatable)",
    )
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--lr", type=float)
    parser.add_argument("--patience", type=int)
    parser.add_argument("--box-weight", type=float)
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    add_device_argument(parser)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--save-every",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="keep the training state in OUT.resume at most this often (default 60; 0: every epoch): "
        "the same command after a kill goes on from there",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _check_compatible(stores: dict[str, Any]) -> None:
    ref_name, ref = next(iter(stores.items()))
    for name, s in stores.items():
        if s.class_names != ref.class_names:
            raise ValueError(
                f"{name} store {s.path}: classes {list(s.class_names)} differ from the {ref_name} store's "
                f"{list(ref.class_names)}"
            )
        if s.size != ref.size:
            raise ValueError(f"{name} store {s.path}: map size {s.size}, the {ref_name} store has {ref.size}")


def run_train(args: argparse.Namespace) -> int:
    import torch

    from detector.checkpoint import save_checkpoint
    from detector.infer import predict
    from detector.metrics import evaluate, format_metrics
    from detector.model import NetConfig
    from detector.train import TrainConfig, discard_resume_state, train_network
    from frustal import __version__
    from frustum.store import concat_stores, open_store
    from kitti.config import from_dict

    dev = apply_device_argument(args.device)
    train_paths = list(args.store)  # nargs='+': always a list
    train = concat_stores([open_store(p) for p in train_paths])
    train_record = train_paths[0] if len(train_paths) == 1 else train_paths  # a path, or the list of them
    stores = {"train": train, "val": open_store(args.val), "test": open_store(args.test)}
    _check_compatible(stores)
    tr, va, te = stores["train"], stores["val"], stores["test"]
    prof = load_profile(args.profile, args.overrides)
    flags = {
        "epochs": args.epochs,
        "batch_size": args.batch_size,
        "lr": args.lr,
        "patience": args.patience,
        "box_weight": args.box_weight,
        "num_threads": args.threads,
    }
    prof["train"].update({k: v for k, v in flags.items() if v is not None})
    net_kw = {**prof["net"], "size": tr.size, "num_classes": len(tr.class_names)}
    net_cfg = from_dict(NetConfig, net_kw, "net")
    train_cfg = from_dict(TrainConfig, prof["train"], "train")
    print(
        f"train {len(tr)} samples ({', '.join(train_paths)}), val {len(va)}, test {len(te)}; S={tr.size}, "
        f"classes {list(tr.class_names)}"
    )
    print(f"net {net_cfg}\ntrain {train_cfg}\ndevice {dev}", flush=True)
    if args.save_every < 0:
        raise ValueError(f"--save-every must be >= 0 seconds, got {args.save_every}")
    ckpt = Path(args.out)
    resume = ckpt.with_name(ckpt.name + ".resume")  # the training state, until the checkpoint is written
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    model, hist = train_network(
        tr,
        va,
        net_cfg,
        train_cfg,
        seed=args.seed,
        progress=not args.quiet,
        resume_path=resume,
        resume_every_s=args.save_every,
    )
    went_on = f", going on from epoch {hist['resumed_from_epoch']}" if hist["resumed_from_epoch"] else ""
    print(
        f"trained {hist['epochs_run']} epochs (best {hist['best_epoch']}) in {hist['seconds']:.1f} s{went_on}"
    )
    if train_cfg.num_threads > 0:
        torch.set_num_threads(train_cfg.num_threads)
    out = predict(model, te.maps)
    metrics = evaluate(
        out["probs"],
        out["boxes"],
        te.labels,
        te.targets,
        te.background,
        te.class_names,
        d_max=te.normalisers.get("d_max"),
    )
    print(format_metrics(metrics))
    meta = {
        "class_names": list(tr.class_names),
        "background": tr.background,
        "normalisers": tr.normalisers,
        "setting": tr.meta.get("setting"),
        "frustum": (tr.meta.get("config") or {}).get("frustum")
        or {
            "size": tr.size,
            "context": tr.meta.get("context", 5),
            "depth_max": tr.normalisers.get("depth_max", 80.0),
        },
        "train_store": train_record,
        "n_train": len(tr),
        "seed": args.seed,
        "train_config": hist["config"],
        "test_metrics": {k: metrics[k] for k in ("accuracy", "mse", "median_rel_d")},
    }
    save_checkpoint(ckpt, model, net_cfg, meta)
    report = {
        "metrics": metrics,
        "history": {k: v for k, v in hist.items() if k != "config"},
        "net_config": net_kw,
        "train_config": hist["config"],
        "stores": {**{k: str(s.path) for k, s in stores.items()}, "train": train_record},
        "command": "frustal train " + " ".join(shlex.quote(a) for a in sys.argv[2:])
        if sys.argv and Path(sys.argv[0]).name == "frustal"
        else None,
        "frustal_version": __version__,
    }
    mpath = ckpt.with_name(ckpt.stem + ".metrics.json")
    mpath.write_text(json.dumps(report, indent=1, default=_json_default) + "\n")
    discard_resume_state(resume)
    print(f"wrote {ckpt} ({ckpt.stat().st_size / 1e6:.1f} MB) and {mpath}")
    return 0


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# ----------------------------------------------------------------------------------------------- detect


def configure_detect(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", help="KITTI-layout dataset root (or its training/testing folder)")
    parser.add_argument(
        "--proposals",
        required=True,
        help="proposal source spec: gt, gt:jitter=0.1, pretrained, pretrained:CARD.yaml, file:PATH",
    )
    parser.add_argument("--split", default="all", help="ImageSets name, split file, or 'all' (default)")
    parser.add_argument("--part", default="training", choices=("training", "testing"))
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=None,
        help=(
            "detector checkpoint; repeat it for an ensemble: the members' softmax outputs and boxes are "
            "averaged (default: shipped with frustal, the ensemble "
            f"{', '.join(p.name for p in DEFAULT_ENSEMBLE)} for gt proposals, "
            f"{DEFAULT_PRETRAINED_CHECKPOINT.name} with a Background class for any other source)"
        ),
    )
    parser.add_argument("--out", required=True, help="output folder of the KITTI result files")
    parser.add_argument(
        "--mc-samples",
        type=int,
        default=0,
        metavar="T",
        help="MC-dropout passes; adds <id>.json with entropy and mutual information",
    )
    parser.add_argument("--max-frames", type=int, default=0, help="only the first N frames (0 = all)")
    parser.add_argument(
        "--keep-empty",
        action="store_true",
        help="also write proposals whose frustum holds no LiDAR point (default: dropped)",
    )
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's choice)")
    add_device_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no per-object table")


def ray_points_velo(calib: Any, uv: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Points at Euclidean `distance` (K,) metres from the velodyne origin on the camera rays through the
    pixels `uv` (K,2) of image_2, in front of the camera -> (K,3) rectified-camera coordinates.

    The back-projection X(z) = image_to_rect(uv, z) is affine in the rectified depth z, hence so is its
    velodyne image V(z) = a + b z; |a + b z| = d is solved for the larger root (clamped to z >= 0.1 m when
    d is shorter than the ray's closest approach to the LiDAR).
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    if len(uv) == 0:
        return np.zeros((0, 3))
    v1 = calib.image_to_velo(uv, np.ones(len(uv)))
    v2 = calib.image_to_velo(uv, np.full(len(uv), 2.0))
    b = v2 - v1
    a = v1 - b
    bb = (b * b).sum(1)
    ab = (a * b).sum(1)
    aa = (a * a).sum(1)
    disc = np.clip(ab * ab - bb * (aa - d * d), 0.0, None)
    z = np.clip((-ab + np.sqrt(disc)) / bb, 0.1, None)
    return calib.image_to_rect(uv, z)


def _gt_distance(labels: Any, calib: Any) -> np.ndarray:
    """(N,) metres from the velodyne origin to each labelled box centroid."""
    if len(labels) == 0:
        return np.zeros(0)
    return np.linalg.norm(calib.rect_to_velo(labels.centers_rect), axis=1)


# what every member of an ensemble must share (the maps it reads, the classes and units it writes)
_MEMBER_KEYS = ("class_names", "background", "normalisers", "frustum")


def load_members(paths: Sequence[Path]) -> tuple[list[Any], dict[str, Any]]:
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


def run_detect(args: argparse.Namespace) -> int:
    import torch

    from detector.infer import entropy, mutual_information, predict_members
    from frustum.config import FrustumConfig
    from frustum.extract import extract_frame
    from kitti import KittiDataset, Labels, write_labels
    from kitti.config import from_dict
    from proposals import get_source
    from proposals.matching import pairwise_iou

    if args.mc_samples < 0:
        raise ValueError(f"--mc-samples must be >= 0, got {args.mc_samples}")
    apply_device_argument(args.device)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    is_gt = args.proposals.split(":", 1)[0] == "gt"
    given = args.checkpoint
    ckpts = [Path(c) for c in given] if given else list(default_checkpoint(args.proposals))
    for ckpt in ckpts:
        if not ckpt.is_file():
            hint = (
                " (the default checkpoint is not installed; train one with `frustal train`)"
                if args.checkpoint is None
                else ""
            )
            raise FileNotFoundError(f"{ckpt}: checkpoint not found{hint}")
    models, meta = load_members(ckpts)
    model, ckpt = models[0], ckpts[0]
    class_names = list(meta["class_names"])
    background = meta.get("background")
    if background is None and not is_gt and not args.quiet:
        print(
            f"note: {ckpt.name} has no Background class, so every {args.proposals} proposal with LiDAR "
            "points in its frustum becomes a detection (a second-setting checkpoint rejects false boxes)",
            file=sys.stderr,
        )
    nz = meta["normalisers"]
    scale = np.array([nz["w_max"], nz["l_max"], nz["h_max"], nz["d_max"]], dtype=np.float64)
    fr = meta.get("frustum") or {}
    fr_known = {k: v for k, v in fr.items() if k in FrustumConfig.__dataclass_fields__}
    fcfg = from_dict(FrustumConfig, fr_known, f"{ckpt}: frustum config")
    if fcfg.size != model.cfg.size:
        raise ValueError(f"{ckpt}: frustum size {fcfg.size} differs from the network's {model.cfg.size}")

    ds = KittiDataset(args.data, part=args.part)
    ids = ds.ids(args.split)
    if args.max_frames > 0:
        ids = ids[: args.max_frames]
    source = get_source(args.proposals)
    if is_gt:
        missing = [i for i in ids if not ds.has_labels(i)]
        if missing:
            raise ValueError(
                f"--proposals gt needs labels (label_2), and {len(missing)} of {len(ids)} frames have none "
                f"(first: {ds.path('label_2', missing[0])}); use --proposals pretrained for unlabelled data"
            )
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)

    from tqdm import tqdm

    t0 = time.perf_counter()
    n_prop = 0
    per_class = {c: 0 for c in class_names}
    objects: list[dict[str, Any]] = []
    n_frames_labelled = 0
    for fid in tqdm(ids, desc="detect", unit="frame", disable=args.quiet or not sys.stderr.isatty()):
        frame = ds.frame(fid)
        boxes = source.propose(frame)
        n_prop += len(boxes)
        maps, info = extract_frame(frame, boxes, fcfg)
        keep = ~np.asarray(info["zero_size"], dtype=bool) if len(boxes) else np.zeros(0, bool)
        if not args.keep_empty and len(boxes):
            # no LiDAR point in the (padded) frustum: nothing for the network to see, no detection
            keep &= ~np.asarray(info["empty"], dtype=bool)
        res = predict_members(models, maps, mc_samples=args.mc_samples) if len(boxes) else None
        lines: dict[str, list] = {k: [] for k in ("type", "box", "hwl", "loc", "score")}
        mc_rows = []
        if res is not None:
            probs, t = res["probs"], res["boxes"].astype(np.float64)
            cls = probs.argmax(1)
            wlhd = np.clip(t, 0.0, None) * scale  # metres; a negative size or distance is meaningless
            xyxy = np.stack([info["x1"], info["y1"], info["x2"], info["y2"]], axis=1).astype(np.float64)
            centre = (xyxy[:, :2] + xyxy[:, 2:]) / 2
            loc = ray_points_velo(frame.calib, centre, wlhd[:, 3])
            loc[:, 1] += wlhd[:, 2] / 2  # centroid -> bottom centre (rect y points down)
            if args.mc_samples > 0:
                ent = entropy(res["mc_probs"])
                mi = mutual_information(res["mc_probs"])
                d_std = res["mc_boxes"][:, 3, :].std(axis=1) * scale[3]
            for k in range(len(boxes)):
                if not keep[k] or (background is not None and cls[k] == background):
                    continue
                name = class_names[cls[k]]
                per_class[name] += 1
                lines["type"].append(KITTI_TYPE_OF.get(name, name))
                lines["box"].append(xyxy[k])
                lines["hwl"].append([wlhd[k, 2], wlhd[k, 0], wlhd[k, 1]])
                lines["loc"].append(loc[k])
                lines["score"].append(float(probs[k, cls[k]]) * float(boxes.scores[k]))
                if args.mc_samples > 0:
                    mc_rows.append(
                        {
                            "line": len(lines["type"]) - 1,
                            "proposal": k,
                            "class": name,
                            "score": lines["score"][-1],
                            "mc_mean_probs": res["mc_probs"][k].mean(axis=1).round(6).tolist(),
                            "entropy": float(ent[k]),
                            "mutual_information": float(mi[k]),
                            "distance_m": float(wlhd[k, 3]),
                            "distance_std_m": float(d_std[k]),
                        }
                    )
            if frame.labels is not None and len(frame.labels):
                n_frames_labelled += 1
                d_gt = _gt_distance(frame.labels, frame.calib)
                iou = pairwise_iou(boxes.xyxy, frame.labels.box2d)
                for k in range(len(boxes)):
                    j = int(iou[k].argmax())
                    if iou[k, j] < 0.5:
                        continue
                    gt_cls = frame.labels.paper_classes[j]
                    # the second setting learns only some classes: an object of another class is, for
                    # this network, Background (as in its training stores' mining)
                    expected = (
                        gt_cls if gt_cls in class_names or background is None else class_names[background]
                    )
                    objects.append(
                        {
                            "frame": fid,
                            "proposal": k,
                            "kitti_type": str(frame.labels.type[j]),
                            "gt_class": str(gt_cls),
                            "pred_class": class_names[cls[k]],
                            "prob": float(probs[k, cls[k]]),
                            "expected_class": str(expected),
                            "correct": bool(class_names[cls[k]] == expected),
                            "d_gt": float(d_gt[j]),
                            "d_pred": float(wlhd[k, 3]),
                            "rel_d_error": float(abs(wlhd[k, 3] - d_gt[j]) / d_gt[j]),
                            "n_points": int(info["n_points"][k]),
                            "iou": float(iou[k, j]),
                        }
                    )
        n = len(lines["type"])
        labels = Labels(
            type=np.array(lines["type"], dtype=object),
            truncation=np.full(n, -1.0),
            occlusion=np.full(n, -1),
            alpha=np.full(n, -10.0),
            box2d=np.array(lines["box"]).reshape(n, 4),
            hwl=np.array(lines["hwl"]).reshape(n, 3),
            location=np.array(lines["loc"]).reshape(n, 3),
            rotation_y=np.full(n, -10.0),
            score=np.array(lines["score"]).reshape(n),
        )
        write_labels(out_dir / f"{fid}.txt", labels)
        if args.mc_samples > 0:
            (out_dir / f"{fid}.json").write_text(
                json.dumps({"frame": fid, "mc_samples": args.mc_samples, "detections": mc_rows}, indent=1)
                + "\n"
            )
    seconds = time.perf_counter() - t0
    summary = _summary(ids, n_prop, per_class, objects, seconds, ckpts, args)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    if objects:
        (out_dir / "objects.json").write_text(json.dumps(objects, indent=1) + "\n")
    _print_summary(summary, objects, quiet=args.quiet)
    return 0


def _summary(ids, n_prop, per_class, objects, seconds, ckpts, args) -> dict[str, Any]:
    s: dict[str, Any] = {
        "frames": len(ids),
        "proposals": n_prop,
        "detections": int(sum(per_class.values())),
        "per_class": per_class,
        "seconds": seconds,
        "checkpoint": str(ckpts[0]) if len(ckpts) == 1 else [str(c) for c in ckpts],
        "proposals_spec": args.proposals,
        "split": args.split,
        "mc_samples": args.mc_samples,
    }
    if objects:
        rel = np.array([o["rel_d_error"] for o in objects])
        pts = np.array([o["n_points"] for o in objects])
        many = pts >= 20
        s["matched_objects"] = {
            "n": len(objects),
            "class_accuracy": float(np.mean([o["correct"] for o in objects])),
            "median_rel_d_error": float(np.median(rel)),
            "n_with_20_points": int(many.sum()),
            "within_15pct_with_20_points": float(np.mean(rel[many] <= 0.15)) if many.any() else math.nan,
        }
    return s


def _print_summary(s: dict[str, Any], objects: list[dict[str, Any]], quiet: bool = False) -> None:
    print(
        f"\n{s['frames']} frames, {s['proposals']} proposals, {s['detections']} detections written "
        f"in {s['seconds']:.1f} s"
    )
    print(f"{'class':<14}{'detections':>11}")
    for c, n in s["per_class"].items():
        print(f"{c:<14}{n:>11d}")
    if not objects:
        return
    if not quiet:
        print(
            f"\n{'frame':<8}{'type':<15}{'gt class':<14}{'predicted':<14}{'prob':>6}{'d_gt':>8}"
            f"{'d_pred':>8}{'err %':>7}{'points':>8}"
        )
        for o in objects:
            print(
                f"{o['frame']:<8}{o['kitti_type']:<15}{o['gt_class']:<14}{o['pred_class']:<14}"
                f"{o['prob']:>6.2f}{o['d_gt']:>8.2f}{o['d_pred']:>8.2f}{100 * o['rel_d_error']:>7.1f}"
                f"{o['n_points']:>8d}"
            )
    m = s["matched_objects"]
    print(
        f"\nmatched objects {m['n']}: class accuracy {m['class_accuracy']:.3f}, median |d err|/d "
        f"{m['median_rel_d_error']:.3f}; with >= 20 points: {m['n_with_20_points']}, within 15 %: "
        f"{m['within_15pct_with_20_points']:.3f}"
    )


def build_detect_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="detect", description="proposals -> frustums -> ConvNet -> KITTI result files"
    )
    configure_detect(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The standalone ``detect`` console script (same as ``frustal detect``)."""
    from kitti.allocator import keep_freed_memory

    args = build_detect_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    keep_freed_memory()
    try:
        return int(run_detect(args) or 0)
    except KeyboardInterrupt:
        print("detect: interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, FileExistsError, RuntimeError) as e:
        print(f"detect: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
