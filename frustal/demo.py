"""``make demo``: the main job end to end on an embedded default, resumable.

1. a synthetic KITTI-format dataset of 800 frames (``frustal synth``), and a picture of one frame
   (``frustal viz``);
2. the recall of the proposal stage for frustal's own image detector (``frustal recall``, Table II);
3. an active-learning grid of the paper's first setting (``frustal active``, profile ``demo``): the Baseline,
   Softmax + Entropy and MC-dropout + Entropy, 2 repeats;
4. the report with the paper's tables and figures (``frustal report``); the last lines name the file and
   the figure to look at and say what this run's curves show.

Every stage skips what is already on disk, so a killed demo picks up where it stopped.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from frustal.cli import main as frustal

# the Baseline and the two single-network estimators: an ensemble trains E networks a step, which would
# double the demo (add it with --strategies ...,ensemble-entropy for the report's Fig. 5 and 6)
STRATEGIES = "random,softmax-entropy,mc-entropy"


def _step(title: str, argv: list[str]) -> None:
    print(f"\n=== {title}\n$ frustal {' '.join(argv)}", flush=True)
    t0 = time.perf_counter()
    rc = frustal(argv)
    if rc != 0:
        raise SystemExit(f"demo: '{argv[0]}' failed with exit code {rc}")
    print(f"--- {title}: {time.perf_counter() - t0:.0f} s", flush=True)


def _config_changed(run: Path, profile: str, overrides: Sequence[str] = ()) -> bool:
    """Whether ``run`` was made with another configuration than `profile` resolves to now (e.g. by an
    older frustal): the grid refuses to resume such a run, and a demo should just start it again."""
    from active.config import load_config
    from active.grid import config_changes

    return bool(config_changes(run, load_config(profile, list(overrides))))


def _same_synth_seed(data: Path, seed: int) -> bool:
    """Whether DATA/synth.json records this seed (so ``frustal synth --resume`` can finish it)."""
    import json

    try:
        return json.loads((data / "synth.json").read_text()).get("seed") == seed
    except (OSError, ValueError, AttributeError):  # unreadable or not ours: generated again, not resumed
        return False


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m frustal.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="demo folder (default out/demo)")
    p.add_argument("--frames", type=int, default=800, help="synthetic frames (default 800)")
    p.add_argument("--seed", type=int, default=7, help="dataset seed (default 7)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--profile", default="demo", help="profile (default demo: configs/demo.yaml)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--strategies", default=STRATEGIES, help=f"default {STRATEGIES}")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile value, e.g. --set loop.seed=7 (repeatable)",
    )
    args = p.parse_args(argv)

    out: Path = args.out
    data, run = out / "data", out / "run"
    velodyne = data / "training" / "velodyne"
    if not (velodyne.is_dir() and len(list(velodyne.glob("*.bin"))) >= args.frames):
        synth = ["synth", str(data), "--frames", str(args.frames), "--seed", str(args.seed)]
        # a killed demo keeps its finished frames; another seed (or a set from before synth.json) is remade
        mode = "--resume" if _same_synth_seed(data, args.seed) else "--overwrite"
        _step("1/4 synthetic dataset", [*synth, "--workers", str(args.workers), mode])
    if not (out / "frame.png").exists():
        _step(
            "1/4 one frame, as the sensors see it",
            ["viz", str(data), "000000", "--out", str(out / "frame.png")],
        )
    recall_json = out / "recall.json"
    if not recall_json.exists():
        recall = [
            "recall",
            str(data),
            "--proposals",
            "pretrained",
            "--split",
            "val",
            "--json",
            str(recall_json),
        ]
        _step("2/4 recall of the proposal stage (Table II)", recall)
    if _config_changed(run, args.profile, args.overrides):
        aside = out / "run.previous"
        if aside.exists():
            shutil.rmtree(aside)
        run.rename(aside)
        print(f"demo: {run} was made with another configuration; moved to {aside}, starting again")
    _step(
        "3/4 active learning, first setting ('perfect' proposals)",
        [
            "active",
            str(run),
            "--data",
            str(data),
            "--setting",
            "perfect",
            "--strategies",
            args.strategies,
            "--repeats",
            str(args.repeats),
            "--profile",
            args.profile,
            "--workers",
            str(args.workers),
            *(f"--set={o}" for o in args.overrides),
        ],
    )
    (run / "recall.json").write_bytes(recall_json.read_bytes())
    report = run / "report"
    _step("4/4 report", ["report", str(run), "--out", str(report)])
    print("\n" + "\n".join(what_to_look_at(report)))
    return 0


def _read_csv(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def what_to_look_at(report: Path) -> list[str]:
    """The demo's last lines: which file and figure to open, what they should show, and what this run's own
    curves say (from the report's ``fig3_learning_curves.csv`` and ``versus_baseline.csv``)."""
    lines = [
        f"frustal demo: done. Open {(report / 'report.html').resolve()}",
        "Look at Fig. 3 (fig3_learning_curves.png, left panel): test accuracy against labelled samples.",
        "Every strategy starts from the same labels. The uncertainty strategies' curves lie at or above the",
        "Baseline's (random sampling) from the first query steps on: the same accuracy with fewer labels.",
        "The gap is about a point at this scale; a run of two repeats can lose a step to noise.",
    ]
    try:
        curves = [r for r in _read_csv(report / "fig3_learning_curves.csv") if r["metric"] == "accuracy"]
        versus = {r["strategy"]: r for r in _read_csv(report / "versus_baseline.csv")}
    except (OSError, KeyError):  # a report without those tables: the general reading only
        return lines
    from core.names import display_name

    mean = {(r["strategy"], int(r["step"])): (float(r["n_labelled"]), float(r["mean"])) for r in curves}
    last: dict[str, int] = {}
    for strategy, step in mean:
        last[strategy] = max(step, last.get(strategy, step))
    if "random" not in last:
        return lines
    step = min(last.values())  # the last step every strategy has finished
    labels, base = mean[("random", step)]
    lines.append(f"This run, mean test accuracy at {labels:.0f} labels (the Baseline {base:.3f}):")
    for strategy in last:
        name = display_name(strategy)
        if strategy == "random" or name not in versus:
            continue
        acc = mean[(strategy, step)][1]
        v = versus[name]
        n = int(v["steps compared"])
        k = round(float(v["accuracy >= Baseline (share of steps)"]) * n)
        lines.append(
            f"  {name:<22} {acc:.3f} ({100 * (acc - base):+.1f} points); at or above the Baseline at {k} of "
            f"{n} query steps"
        )
    lines.append("Table I (labels to come within x % of the fully trained network) is in the same page.")
    return lines


if __name__ == "__main__":
    sys.exit(main())
