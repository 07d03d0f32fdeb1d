"""``frustal report RUN [--out DIR]``: the paper's tables and figures of an active-learning run."""

from __future__ import annotations

import argparse
from pathlib import Path

from eval.calibration import MIN_COUNT, MODES
from eval.report import ReportOptions, build_report
from eval.tables import READS, RULES


def configure_report(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="run folder (holds run.json, full/, ledgers/)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default RUN/report)")
    parser.add_argument(
        "--pretrained-run",
        type=Path,
        default=None,
        help="a run of the pretrained-proposal setting, for Fig. 7 (and its Table II)",
    )
    parser.add_argument(
        "--rule",
        choices=RULES,
        default="stay",
        help="Table I: 'stay' = first step from which the curve stays within the error "
        "(default), 'first' = first step within it",
    )
    parser.add_argument(
        "--two-sided",
        action="store_true",
        help="Table I: use |acc_full - acc_m| literally (a better network can be 'outside')",
    )
    parser.add_argument("--bins", type=int, default=10, help="calibration bins (default 10)")
    parser.add_argument(
        "--min-bin-count",
        type=int,
        default=MIN_COUNT,
        help=f"calibration error: leave out bins with fewer points (default {MIN_COUNT})",
    )
    parser.add_argument(
        "--calibration-mode",
        choices=MODES,
        default="all",
        help="'all' = every class probability p(y=c|x) (default), 'top' = top-label only",
    )
    parser.add_argument(
        "--calibration-steps",
        type=int,
        nargs="+",
        default=None,
        help="query steps of the calibration panels (default: the paper's 5/15/30/55 of 60, "
        "scaled to the run)",
    )
    parser.add_argument(
        "--sparsification-step",
        type=int,
        default=None,
        help="query step of the Fig. 6a error curve (default: the middle finished step)",
    )
    parser.add_argument(
        "--focus", default="ensemble-entropy", help="strategy of Fig. 5 / 6a / 7 (default ensemble-entropy)"
    )
    parser.add_argument("--dpi", type=int, default=120, help="resolution of the PNG figures (default 120)")
    parser.add_argument("--baseline", default="random", help="baseline strategy (default random)")
    parser.add_argument(
        "--extend",
        action="append",
        type=Path,
        default=[],
        metavar="RUN2",
        help="a run of the same stores and config but more steps (loop.steps): its longer ledgers "
        "replace this run's, e.g. the Baseline run on until it reaches Table I's levels (repeatable)",
    )

    parser.add_argument(
        "--crossing",
        choices=READS,
        default="step",
        help="Table I: read a crossing at the step that reaches the level (default) or 'interpolate' "
        "between that step and the one before it",
    )
    parser.add_argument(
        "--replicate",
        action="append",
        default=[],
        metavar="RUN2[,EXT...]",
        help="a run of the same strategies and profile on an independent data set (its own stores and "
        "fully trained network), optionally with runs extending it after commas; the savings are given per "
        "set and pooled (repeatable)",
    )
    parser.add_argument(
        "--bootstrap", type=int, default=2000, help="resamples of the savings' intervals (default 2000)"
    )


def run_report(args: argparse.Namespace) -> int:
    if args.dpi < 20:
        raise ValueError(f"--dpi must be >= 20, got {args.dpi}")
    if args.bootstrap < 1:
        raise ValueError(f"--bootstrap must be >= 1, got {args.bootstrap}")
    if args.bins < 1:
        raise ValueError(f"--bins must be >= 1, got {args.bins}")
    opt = ReportOptions(
        rule=args.rule,
        two_sided=args.two_sided,
        n_bins=args.bins,
        calibration_mode=args.calibration_mode,
        min_bin_count=args.min_bin_count,
        calibration_steps=tuple(args.calibration_steps) if args.calibration_steps else None,
        sparsification_step=args.sparsification_step,
        focus=args.focus,
        baseline=args.baseline,
        pretrained_run=args.pretrained_run,
        dpi=args.dpi,
        extend=tuple(args.extend),
        read=args.crossing,
        replicates=tuple(tuple(Path(p) for p in spec.split(",") if p) for spec in args.replicate),
        n_boot=args.bootstrap,
    )
    page = build_report(args.run, args.out, opt)
    print(page)
    return 0


def configure_evaluate(parser: argparse.ArgumentParser) -> None:
    from eval.kitti_metric import METRICS

    parser.add_argument(
        "pred_dir", type=Path, help="folder of KITTI result files <id>.txt (16 fields a line)"
    )
    parser.add_argument(
        "--data", required=True, help="KITTI-layout dataset root with label_2 (or its training folder)"
    )
    parser.add_argument("--split", default="all", help="ImageSets name or split file (default all frames)")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers as JSON here")
    parser.add_argument(
        "--metric",
        choices=METRICS,
        default="R40",
        help="AP over 40 recall points (default) or KITTI's older 11",
    )
    parser.add_argument(
        "--iou",
        default=None,
        metavar="CLASS=T,...",
        help="overlap thresholds of 2D, BEV and 3D (default: official Car=0.7,Pedestrian=0.5,Cyclist=0.5)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run_evaluate(args: argparse.Namespace) -> int:
    import sys

    from tqdm import tqdm

    from eval.kitti_metric import MetricConfig, evaluate, format_table, parse_iou, read_results
    from kitti.dataset import KittiDataset

    cfg = MetricConfig(metric=args.metric, iou=parse_iou(args.iou))
    data = KittiDataset(args.data)
    ids = data.ids(args.split)
    if not ids:
        raise ValueError(f"split {args.split!r} of {args.data} has no frames")
    if not args.pred_dir.is_dir():
        raise FileNotFoundError(f"{args.pred_dir}: no such result folder")
    gts, dets = [], []
    for fid in tqdm(
        ids, desc="read", unit="frame", disable=args.quiet or not sys.stderr.isatty(), leave=False
    ):
        gt = data.labels(fid)
        if gt is None:
            raise FileNotFoundError(
                f"{data.path('label_2', fid)}: frame {fid} of split {args.split} has no labels"
            )
        p = args.pred_dir / f"{fid}.txt"
        if not p.is_file():
            raise FileNotFoundError(
                f"{p}: no result file for frame {fid} of split {args.split} "
                "(an empty file means no detections)"
            )
        gts.append(gt)
        dets.append(read_results(p))
    doc = {**evaluate(gts, dets, cfg), "split": args.split, "pred_dir": str(args.pred_dir)}
    print(format_table(doc))
    if args.json is not None:
        from core.io import write_json

        write_json(args.json, doc, indent=1, newline=True)
    return 0


def configure_savings(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "folders",
        nargs="+",
        type=Path,
        metavar="RUN",
        help="run folders (with ledgers/) or committed result folders (full_metrics.json + report/"
        "fig3_learning_curves.csv), one per independent data set",
    )
    parser.add_argument("--baseline", default="random", help="baseline strategy (default random)")
    parser.add_argument("--rule", choices=RULES, default="stay", help="Table I's crossing rule")
    parser.add_argument("--crossing", choices=READS, default="step", help="read at the step or 'interpolate'")
    parser.add_argument("--bootstrap", type=int, default=2000, help="resamples (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="the bootstrap's seed (default 0)")
    parser.add_argument(
        "--pair",
        action="append",
        default=[],
        metavar="A,B",
        help="the paired bootstrap of saving(A) - saving(B), two strategies of the same sets and repeats "
        "(repeatable)",
    )
    parser.add_argument(
        "--against",
        default=None,
        metavar="REF",
        help="the paired difference of every other strategy against REF",
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the intervals as JSON here")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="also write DIR/savings.md (what is printed), DIR/savings.json and DIR/savings.csv",
    )


def run_savings(args: argparse.Namespace) -> int:
    """Table I's savings with 95% bootstrap intervals: each folder on its own, then pooled, within sets
    and over sets (with the leave-one-set-out coverage), and the paired differences asked for."""
    from core.io import write_json
    from eval.savings import savings_document

    if args.bootstrap < 1:
        raise ValueError(f"--bootstrap must be >= 1, got {args.bootstrap}")
    pairs = []
    for spec in args.pair:
        names = [x.strip() for x in spec.split(",") if x.strip()]
        if len(names) != 2 or names[0] == names[1]:
            raise ValueError(f"--pair {spec!r}: expected two different strategies, A,B")
        pairs.append((names[0], names[1]))
    doc = savings_document(
        args.folders,
        baseline=args.baseline,
        rule=args.rule,
        read=args.crossing,
        n_boot=args.bootstrap,
        seed=args.seed,
        pairs=pairs,
        against=args.against,
    )
    print(doc.markdown, end="")
    if args.json is not None:
        write_json(args.json, doc.record)
        print(f"\nwrote {args.json}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "savings.md").write_text(doc.markdown)
        write_json(args.out / "savings.json", doc.record)
        (args.out / "savings.csv").write_text(doc.csv)
        print(f"\nwrote {args.out}/savings.md, savings.json, savings.csv")
    return 0
