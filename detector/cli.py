"""Commands of the detector stage: ``frustal train`` and ``frustal detect`` (also the ``detect`` script).

``frustal train STORE --val STORE --test STORE --out CKPT`` trains the fully trained reference network
and writes CKPT plus ``CKPT-stem.metrics.json`` beside it (test metrics, training history, the command).

``detect DATA --proposals SPEC --split SPLIT --out PRED_DIR`` runs proposals -> frustum maps -> ConvNet on
every frame of a split and writes one KITTI result file per frame (16 fields, ``PRED_DIR/<id>.txt``):

- type: the predicted paper class as a KITTI type (Small Vehicle -> Car, Human -> Pedestrian, Truck,
  Tram, Misc); Background predictions are not written;
- truncation and occlusion -1 (unknown); alpha the network's heading output and rotation_y = alpha +
  atan2(x, z) of the location (``frustal train-heading`` adds a heading to a trained network); without
  one, -10 and -10: the paper's network has no orientation output, and alpha = -10 is the KITTI devkit's
  marker for "no orientation" (it then skips AOS);
- bbox: the proposal box clipped to the image (pixels);
- h w l: the predicted t times the checkpoint's normalisers (metres);
- location: the centroid placed at the predicted distance d (from the velodyne origin) along the camera
  ray through the box centre, in the rectified camera frame, then moved to KITTI's bottom centre
  (y += h/2, y pointing down);
- score: the class probability times the proposal's score (1 for ground-truth boxes, the image
  detector's confidence for its boxes);
- one detection per object: highest score first, a detection whose image box overlaps a kept one by
  IoU > ``--nms-iou`` (0.5) is dropped, whatever class each was called (``--nms-space bev``: the
  bird's-eye-view IoU of the 3D boxes instead; ``--nms-iou 0``: every proposal's reading is written).

Proposals whose frustum holds no LiDAR point are not written (``--keep-empty`` writes them): the network
has nothing to see there, and a checkpoint without a Background class would otherwise call every
empty detector box (sky, far away) an object.

``--checkpoint`` repeated runs an ensemble: the members' softmax outputs and boxes are averaged (the
first setting's default is the shipped 5-seed ensemble, `DEFAULT_ENSEMBLE`).

With ``--mc-samples T`` a ``PRED_DIR/<id>.json`` beside each file lists per written detection (in line
order) the MC-dropout mean probabilities, predictive entropy and mutual information (nats) and the
spread of d (with an ensemble, over every member's T passes); the masks are seeded (``--mc-seed``), so a
rerun writes the same numbers. When a frame has labels, each proposal is
matched to the labelled boxes (IoU >= 0.5) and the per-object class and distance errors go into
``PRED_DIR/objects.json`` and the summary table (the
sim-to-real check with ``--proposals gt``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from detector.device import add_device_argument, apply_device_argument
from detector.pipeline import (
    DEFAULT_ENSEMBLE,
    DEFAULT_PRETRAINED_CHECKPOINT,
    HEADING_SOURCES,
    NMS_IOU,
    NMS_SPACE,
    NMS_SPACES,
    default_checkpoint,
    shipped_checkpoint,
)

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


def run_train(args: argparse.Namespace) -> int:
    from core.config import from_dict
    from core.io import write_json
    from core.version import __version__
    from detector.fit import check_compatible, fit_and_evaluate, profile_sections, save_fitted
    from detector.metrics import format_metrics
    from detector.model import NetConfig
    from detector.train import NetTrainConfig
    from detector.train_state import discard_resume_state
    from frustum.store import concat_stores, open_store

    dev = apply_device_argument(args.device)
    train_paths = list(args.store)  # nargs='+': always a list
    train = concat_stores([open_store(p) for p in train_paths])
    train_record = train_paths[0] if len(train_paths) == 1 else train_paths  # a path, or the list of them
    stores = {"train": train, "val": open_store(args.val), "test": open_store(args.test)}
    check_compatible(stores)
    tr, va, te = stores["train"], stores["val"], stores["test"]
    prof = profile_sections(args.profile, args.overrides)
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
    train_cfg = from_dict(NetTrainConfig, prof["train"], "train")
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
    fit = fit_and_evaluate(
        tr,
        va,
        te,
        net_cfg,
        train_cfg,
        seed=args.seed,
        progress=not args.quiet,
        resume_path=resume,
        resume_every_s=args.save_every,
    )
    hist, metrics = fit.history, fit.metrics
    went_on = f", going on from epoch {hist['resumed_from_epoch']}" if hist["resumed_from_epoch"] else ""
    print(
        f"trained {hist['epochs_run']} epochs (best {hist['best_epoch']}) in {hist['seconds']:.1f} s{went_on}"
    )
    print(format_metrics(metrics))
    save_fitted(ckpt, fit, net_cfg, tr, train_record, args.seed)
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
    write_json(mpath, report, indent=1, newline=True)
    discard_resume_state(resume)
    print(f"wrote {ckpt} ({ckpt.stat().st_size / 1e6:.1f} MB) and {mpath}")
    return 0


# ----------------------------------------------------------------------------------------------- detect


def configure_train_heading(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="a trained detector checkpoint (frustal train, or a shipped one)")
    parser.add_argument("store", nargs="+", help="sample store(s) cut from labelled frames (frustal extract)")
    parser.add_argument("--out", required=True, help="checkpoint to write: the network plus its heading")
    parser.add_argument("--val", help="validation store: the epoch with the lowest median error is kept")
    parser.add_argument("--data", help="dataset root of the stores (default: the one each store records)")
    parser.add_argument(
        "--kind", choices=("bins", "sincos"), default="bins", help="heading output (default bins)"
    )
    parser.add_argument("--bins", type=int, default=12, help="angle bins of --kind bins (default 12)")
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's choice)")


def run_train_heading(args: argparse.Namespace) -> int:
    """Fit the heading output on the checkpoint's frozen trunk (`detector.heading`) and save it."""
    import dataclasses

    import numpy as np
    import torch

    from detector.checkpoint import load_checkpoint, save_checkpoint
    from detector.heading import fit_heading, heading_targets, with_heading
    from frustum.store import concat_stores, open_store

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    base, meta = load_checkpoint(args.checkpoint)
    stores = [open_store(p) for p in args.store]
    val = open_store(args.val) if args.val else None
    for path, st in zip([*args.store, args.val], [*stores, val]):
        if st is not None and st.size != base.cfg.size:
            raise ValueError(f"{path}: maps of size {st.size}, the network reads {base.cfg.size}")
    alpha = np.concatenate([heading_targets(st, args.data) for st in stores])
    train = stores[0] if len(stores) == 1 else concat_stores(stores)
    val_alpha = heading_targets(val, args.data) if val is not None else None
    net = with_heading(base, args.kind, args.bins, seed=args.seed)
    fit = fit_heading(
        net,
        train.maps,
        alpha,
        val.maps if val is not None else None,
        val_alpha,
        args.epochs,
        args.lr,
        seed=args.seed,
    )
    out_meta = {k: v for k, v in meta.items() if k != "net_config"}
    out_meta["heading_fit"] = {
        **dataclasses.asdict(fit),
        "from_checkpoint": str(args.checkpoint),
        "stores": [str(p) for p in args.store],
        "val_store": args.val,
        "command": "frustal train-heading " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
    }
    save_checkpoint(args.out, net, net.cfg, out_meta)
    msg = f"heading ({args.kind}) fitted on {fit.n_train} objects in {args.epochs} epochs"
    if fit.val_median_deg:
        msg += f"; median error on {fit.n_val} validation objects {min(fit.val_median_deg):.1f} deg"
    print(f"{msg}; wrote {args.out}")
    return 0


def configure_train_box(parser: argparse.ArgumentParser) -> None:
    from detector.box_train import BoxNetConfig, BoxTrainConfig

    parser.add_argument(
        "store", nargs="+", help="sample store(s) with frustum points (frustal extract --points)"
    )
    parser.add_argument("--val", help="validation store: the epoch with the lowest validation loss is kept")
    parser.add_argument("--out", required=True, help="box stage file to write (e.g. detector/models/box.pt)")
    parser.add_argument("--epochs", type=int, default=BoxTrainConfig.epochs)
    parser.add_argument("--batch-size", type=int, default=BoxTrainConfig.batch_size)
    parser.add_argument("--lr", type=float, default=BoxTrainConfig.lr)
    parser.add_argument("--points", type=int, default=BoxNetConfig.points, help="points drawn per frustum")
    parser.add_argument("--width", type=int, default=BoxNetConfig.width, help="layer width multiplier")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit", type=int, help="only the first N training objects")
    parser.add_argument(
        "--init", metavar="BOX.pt", help="start from this box stage's weights (fine-tuning; same layout)"
    )
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's choice)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run_train_box(args: argparse.Namespace) -> int:
    """Train the box stage (`detector.box_train`) on the objects of the stores and save it; the training
    state is kept in OUT.resume after each epoch, so the same command after a kill goes on."""
    from detector.box_stage import BoxStage, load_box_stage, save_box_stage
    from detector.box_train import BoxNetConfig, BoxTrainConfig, train_box_stage

    train, val, classes = _stage_objects(args.store, args.val, None, args.limit)
    net_cfg = BoxNetConfig(num_classes=len(classes), points=args.points, width=args.width)
    init = None
    if args.init:
        start = load_box_stage(args.init)
        if start.class_names != classes or start.net.cfg != net_cfg:
            raise ValueError(
                f"--init {args.init}: classes {list(start.class_names)} and layout {start.net.cfg} differ "
                f"from this training's {list(classes)}, {net_cfg}"
            )
        init = start.net
    cfg = BoxTrainConfig(
        epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed, threads=args.threads
    )
    print(f"box stage: {len(train)} training objects, {0 if val is None else len(val)} validation objects")
    out = Path(args.out)
    net, history = train_box_stage(
        train,
        val,
        net_cfg,
        cfg,
        resume_path=out.with_name(out.name + ".resume"),
        init=init,
        progress=not args.quiet,
    )
    meta = {
        "history": history,
        "stores": [str(p) for p in args.store],
        "val_store": args.val,
        "command": "frustal train-box " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
    }
    save_box_stage(out, BoxStage(net, classes, meta))
    out.with_name(out.name + ".resume").unlink(missing_ok=True)
    best = history["epochs"][history["best_epoch"] - 1]
    msg = f"box stage trained on {len(train)} objects, best epoch {history['best_epoch']}"
    if "val_centre_median_m" in best:
        msg += (
            f": validation centre median {best['val_centre_median_m']:.3f} m, heading median "
            f"{best['val_heading_median_deg']:.1f} deg"
        )
    print(f"{msg}; wrote {out}")
    return 0


def configure_train_refine(parser: argparse.ArgumentParser) -> None:
    from detector.refine import RefineConfig
    from detector.refine_train import RefineTrainConfig

    parser.add_argument("box_stage", help="the box stage to add the refinement to: a file or a shipped name")
    parser.add_argument(
        "store", nargs="+", help="sample store(s) with frustum points (frustal extract --points)"
    )
    parser.add_argument("--val", help="validation store: the epoch with the lowest validation loss is kept")
    parser.add_argument("--out", required=True, help="box stage file to write: the stage plus its refinement")
    parser.add_argument("--epochs", type=int, default=RefineTrainConfig.epochs)
    parser.add_argument("--batch-size", type=int, default=RefineTrainConfig.batch_size)
    parser.add_argument("--lr", type=float, default=RefineTrainConfig.lr)
    parser.add_argument("--points", type=int, default=RefineConfig.points, help="points read per box")
    parser.add_argument("--width", type=int, default=RefineConfig.width, help="layer width multiplier")
    parser.add_argument(
        "--scene",
        action=argparse.BooleanOptionalAction,
        default=RefineConfig.scene,
        help="also read where the box stands in the camera frame (a prior on its front and back; the "
        "training then does not mirror objects left-right)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit", type=int, help="only the first N training objects")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's choice)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run_train_refine(args: argparse.Namespace) -> int:
    """Train the box refinement (`detector.refine_train`) on the stores' objects and write the box stage
    with it; the training state is kept in OUT.resume after each epoch, so the same command after a kill
    goes on."""
    import dataclasses

    from detector.box_stage import load_box_stage, save_box_stage
    from detector.refine import RefineConfig
    from detector.refine_train import RefineTrainConfig, train_refiner

    stage = load_box_stage(shipped_checkpoint(args.box_stage))
    train, val, _ = _stage_objects(args.store, args.val, stage.class_names, args.limit)
    net_cfg = RefineConfig(
        num_classes=len(stage.class_names), points=args.points, width=args.width, scene=args.scene
    )
    cfg = RefineTrainConfig(
        epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed, threads=args.threads
    )
    print(
        f"box refinement: {len(train)} training objects, {0 if val is None else len(val)} validation objects"
    )
    out = Path(args.out)
    net, history = train_refiner(
        train, val, net_cfg, cfg, resume_path=out.with_name(out.name + ".resume"), progress=not args.quiet
    )
    meta = dict(stage.meta)
    meta["refine"] = {
        "history": history,
        "stores": [str(p) for p in args.store],
        "val_store": args.val,
        "command": "frustal train-refine " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
    }
    save_box_stage(out, dataclasses.replace(stage, refiner=net, meta=meta))
    out.with_name(out.name + ".resume").unlink(missing_ok=True)
    best = history["epochs"][history["best_epoch"] - 1]
    msg = f"box refinement trained on {len(train)} objects, best epoch {history['best_epoch']}"
    if "val_after_centre_median_m" in best:
        msg += (
            f": validation centre median {best['val_before_centre_median_m']:.3f} -> "
            f"{best['val_after_centre_median_m']:.3f} m, 3D IoU >= 0.7 "
            f"{100 * best['val_before_iou3d_0.7']:.1f} -> {100 * best['val_after_iou3d_0.7']:.1f} %"
        )
    print(f"{msg}; wrote {out}")
    return 0


def _stage_objects(
    store_paths: Sequence[str], val_path: str | None, classes: tuple[str, ...] | None, limit: int | None
) -> tuple[Any, Any, tuple[str, ...]]:
    """The box stage's training and validation objects (`detector.box_train.BoxData`) of the stores, their
    labels remapped to the stores' classes less Background, which must be `classes` where given -> (train,
    val, those classes)."""
    import numpy as np

    from detector.box_train import BoxData
    from frustum.store import open_store

    stores = [open_store(p) for p in store_paths]
    names = stores[0].class_names
    for path, st in zip(store_paths[1:], stores[1:]):
        if st.class_names != names:
            raise ValueError(f"{path}: classes {list(st.class_names)} differ from {store_paths[0]}'s")
    train = BoxData.from_stores(stores, limit=limit)
    val = BoxData.from_stores([open_store(val_path)]) if val_path else None
    bg = stores[0].background
    own = tuple(n for i, n in enumerate(names) if i != bg)
    if classes is not None and tuple(classes) != own:
        raise ValueError(f"{store_paths[0]}: classes {list(own)} differ from the box stage's {list(classes)}")
    if bg is not None:  # the stage's one-hot: the object classes only
        keep = [i for i, n in enumerate(names) if n in own]
        remap = np.full(len(names), -1)
        remap[keep] = np.arange(len(keep))
        train.labels = remap[train.labels]
        if val is not None:
            val.labels = remap[val.labels]
    return train, val, own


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
            "detector checkpoint, or the name of a shipped one (kitti: KITTI's eight types, for gt "
            "proposals); repeat it for an ensemble: the members' softmax outputs and boxes are "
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
    parser.add_argument(
        "--mc-seed", type=int, default=0, metavar="N", help="seed of the MC-dropout masks (default 0)"
    )
    parser.add_argument("--max-frames", type=int, default=0, help="only the first N frames (0 = all)")
    parser.add_argument(
        "--keep-empty",
        action="store_true",
        help="also write proposals whose frustum holds no LiDAR point (default: dropped)",
    )
    parser.add_argument(
        "--nms-iou",
        type=float,
        default=NMS_IOU,
        metavar="T",
        help=f"drop a detection overlapping a higher-scored one by more than T, over all classes "
        f"(default {NMS_IOU}; 0 keeps all)",
    )
    parser.add_argument(
        "--nms-space",
        choices=NMS_SPACES,
        default=NMS_SPACE,
        help=f"where --nms-iou is measured: image boxes or 3D boxes' bird's-eye view (default {NMS_SPACE})",
    )
    parser.add_argument(
        "--box-stage",
        default="box",
        metavar="STAGE",
        help="the box stage that fits each detection's 3D box to its frustum's points: a file "
        "(frustal train-box), the name of a shipped one (default: box), or 'none' for the ConvNet's "
        "(w, l, h, d) on the ray through the box centre (the paper's reading)",
    )
    parser.add_argument(
        "--heading",
        choices=HEADING_SOURCES,
        default="network",
        help="with a box stage, the yaw of each box: the ConvNet's heading output turned at the stage's "
        "centre (network, default: the more accurate on a synthetic val split) or the stage's own (box)",
    )
    parser.add_argument(
        "--fit-to-points",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="then fit each vehicle's box to its frustum's points (the labelling page's fit: yaw by L-shape "
        "closeness, the visible edges on the points; frustum.boxfit; default: on unless the box stage "
        "carries a refinement that runs, which reads the points itself and does better on unfitted boxes)",
    )
    parser.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="then correct each box from the points around it in its own frame, where the box stage carries "
        "a box refinement (frustal train-refine; detector.refine; default on, --no-refine off)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default 1: a frame's batch is a few dozen frustums, too small to share; on a "
        "2-core machine torch's choice of 2 ran detect at less than half the frames/s, benchmarks/README.md;"
        " 0 = torch's choice)",
    )
    add_device_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no per-object table")


def run_detect(args: argparse.Namespace) -> int:
    import torch

    from detector.pipeline import Detector, detect_split, summarise
    from kitti import KittiDataset
    from proposals import get_source

    if args.mc_samples < 0:
        raise ValueError(f"--mc-samples must be >= 0, got {args.mc_samples}")
    apply_device_argument(args.device)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    is_gt = args.proposals.split(":", 1)[0] == "gt"
    given = args.checkpoint
    ckpts = [shipped_checkpoint(c) for c in given] if given else list(default_checkpoint(args.proposals))
    for ckpt in ckpts:
        if not ckpt.is_file():
            hint = (
                " (the default checkpoint is not installed; train one with `frustal train`)"
                if args.checkpoint is None
                else ""
            )
            raise FileNotFoundError(f"{ckpt}: checkpoint not found{hint}")
    detector = Detector.from_checkpoints(
        ckpts,
        keep_empty=args.keep_empty,
        mc_samples=args.mc_samples,
        nms_iou=args.nms_iou,
        nms_space=args.nms_space,
        mc_seed=args.mc_seed,
        box_stage=None if args.box_stage == "none" else args.box_stage,
        fit_to_points=args.fit_to_points,
        heading_from=args.heading,
        refine=args.refine,
    )
    if detector.background is None and not is_gt and not args.quiet:
        print(
            f"note: {ckpts[0].name} has no Background class, so every {args.proposals} proposal with LiDAR "
            "points in its frustum becomes a detection (a second-setting checkpoint rejects false boxes)",
            file=sys.stderr,
        )

    ds = KittiDataset(args.data, part=args.part)
    ids = ds.ids(args.split)
    if args.max_frames > 0:
        ids = ids[: args.max_frames]
    detector.source = get_source(args.proposals)
    if is_gt:
        missing = [i for i in ids if not ds.has_labels(i)]
        if missing:
            raise ValueError(
                f"--proposals gt needs labels (label_2), and {len(missing)} of {len(ids)} frames have none "
                f"(first: {ds.path('label_2', missing[0])}); use --proposals pretrained for unlabelled data"
            )
    out_dir = Path(args.out)
    result = detect_split(detector, ds, ids, out_dir, progress=not args.quiet and sys.stderr.isatty())
    summary = summarise(
        result,
        checkpoint=str(ckpts[0]) if len(ckpts) == 1 else [str(c) for c in ckpts],
        proposals_spec=args.proposals,
        split=args.split,
        mc_samples=args.mc_samples,
        box_stage=None if detector.box_stage is None else str(shipped_checkpoint(args.box_stage)),
        fit_to_points=detector.fit_to_points,
        refine=detector.refines,
        heading=args.heading,
    )
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    if result.objects:
        (out_dir / "objects.json").write_text(json.dumps(result.objects, indent=1) + "\n")
    _print_summary(summary, result.objects, quiet=args.quiet)
    return 0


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
            f"{'d_pred':>8}{'err %':>7}{'points':>8}{'centre m':>9}{'size %':>7}{'yaw deg':>8}"
        )
        for o in objects:
            print(
                f"{o['frame']:<8}{o['kitti_type']:<15}{o['gt_class']:<14}{o['pred_class']:<14}"
                f"{o['prob']:>6.2f}{o['d_gt']:>8.2f}{o['d_pred']:>8.2f}{100 * o['rel_d_error']:>7.1f}"
                f"{o['n_points']:>8d}{o['centre_error_m']:>9.2f}{100 * o['size_error']:>7.1f}"
                f"{o['heading_error_deg']:>8.1f}"
            )
    m = s["matched_objects"]
    print(
        f"\nmatched objects {m['n']}: class accuracy {m['class_accuracy']:.3f}, median |d err|/d "
        f"{m['median_rel_d_error']:.3f}; with >= 20 points: {m['n_with_20_points']}, within 15 %: "
        f"{m['within_15pct_with_20_points']:.3f}; median centre error {m['median_centre_error_m']:.2f} m "
        f"({100 * m['centre_within_0.3m']:.0f} % within 0.3 m)"
    )


def build_detect_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="detect", description="proposals -> frustums -> ConvNet -> KITTI result files"
    )
    configure_detect(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The standalone ``detect`` console script (same as ``frustal detect``)."""
    from core.allocator import keep_freed_memory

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
