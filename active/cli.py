"""``frustal active``: run the grid, or let a person label.

    frustal active RUN --data DATA --setting perfect|pretrained --strategies random,ensemble-entropy \
        --repeats 3 --profile smoke|quick|paper [--workers W] [--threads T] [--set loop.steps=10] \
        [--warm-start] [--prepare-only] [--cells random/0,mc-mi/2,full] [--executor pool|ray]
    frustal active RUN --data DATA --setting pretrained --annotator person [--pool-split SPLIT] \
        --strategies ensemble-entropy --repeats 1 --profile quick
    frustal active query RUN --export DIR [--strategy S --repeat R]
    frustal active label RUN --import FILE|FOLDER [--strategy S --repeat R] [--export DIR]

A person's run (``--annotator person``; ``file`` is its older name) only prepares the stores and the
ledger; ``frustal label RUN`` (the labelling page) or ``query`` / ``label`` (the file flow, for other
tools) then answer one batch at a time. ``--pool-split SPLIT`` draws its pool from frames without
label_2 (every image-detector proposal a sample); val and test come from the labelled splits.

The first positional picks the action: ``query`` and ``label`` are sub-actions (the RUN follows), anything
else is the RUN folder. Re-running the same command resumes from the ledgers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from active.annotators import PERSON_ANNOTATORS
from active.queries import PAPER_STRATEGIES
from detector.device import add_device_argument, apply_device_argument

if TYPE_CHECKING:
    from active.executors import Executor

ACTIONS = ("query", "label")


def strategy_names() -> list[str]:
    """Every strategy name `active.queries.parse_strategy` accepts: ``random``, then each estimator prefix
    with each registered query function (plug-ins included) that it allows, so the help lists what the
    registries hold."""
    from active.queries import ESTIMATOR_PREFIXES, QUERIES, parse_strategy

    names = ["random"]
    for est in ESTIMATOR_PREFIXES:
        for query in QUERIES.names():
            try:
                names.append(parse_strategy(f"{est}-{query}").name)
            except ValueError:  # e.g. a query that needs samples on a single softmax
                continue
    return names


def configure_active(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", metavar="RUN|query|label", help="the run folder, or a sub-action")
    parser.add_argument("run", nargs="?", metavar="RUN", help="the run folder (after query/label)")
    g = parser.add_argument_group("grid")
    g.add_argument("--data", help="KITTI-layout dataset root (a new run)")
    g.add_argument("--setting", choices=["perfect", "pretrained"], help="the paper's experiment 1 or 2")
    g.add_argument(
        "--strategies",
        default=None,
        help="comma-separated, of: " + ", ".join(strategy_names()) + " (default: the paper's six; a "
        "resumed run: its own)",
    )
    g.add_argument(
        "--repeats", type=int, default=None, help="repeats, other seeds (default 3; a resumed run: its own)"
    )
    g.add_argument(
        "--profile",
        default=None,
        help="smoke, quick, paper, or a YAML path (default quick; a resumed run: its own)",
    )
    g.add_argument("--workers", type=int, default=None, help="parallel runs (default: the profile's)")
    g.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch threads per worker (default 0: cores // workers; two grids at once: split the cores)",
    )
    g.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile value, e.g. --set loop.steps=10 (repeatable)",
    )
    g.add_argument("--warm-start", action="store_true", help="fine-tune the previous networks each step")
    g.add_argument(
        "--annotator",
        choices=["simulated", "person", "file"],
        default="simulated",
        help="simulated (ground truth) or person (frustal label RUN, or query/label; file: the same)",
    )
    g.add_argument(
        "--pool-split",
        metavar="SPLIT",
        help="a person's run: the pool from this split's frames, which need no label_2 (setting pretrained)",
    )
    g.add_argument("--stores", metavar="DIR", help="use the pool/, val/, test/ stores in DIR (no building)")
    g.add_argument(
        "--no-full", action="store_true", help="skip the fully trained reference (kept by the run's resumes)"
    )
    add_device_argument(g)
    g.add_argument("--quiet", action="store_true", help="no progress output")
    c = parser.add_argument_group("cells and executors (a cluster: docs/cluster.md)")
    c.add_argument(
        "--prepare-only",
        action="store_true",
        help="make the run folder (stores, run.json, recall) and stop; then run cells with --cells",
    )
    c.add_argument(
        "--cells",
        metavar="LIST",
        help="run only these cells of the run: <strategy>/<repeat>,... and full (the reference)",
    )
    c.add_argument(
        "--executor",
        default="pool",
        help="pool: --workers processes on this host (default); ray: each cell a Ray task (frustal[ray]); "
        "or another package's (entry point frustal.executors)",
    )
    c.add_argument("--ray-address", help="the Ray cluster (default $RAY_ADDRESS, else a local Ray)")
    c.add_argument(
        "--max-retries", type=int, default=3, help="Ray: reruns of a cell whose worker died (default 3)"
    )
    p = parser.add_argument_group("people in the loop (query / label)")
    p.add_argument("--export", metavar="DIR", help="write the next batch here (query; label: the one after)")
    p.add_argument(
        "--import",
        dest="import_file",
        metavar="FILE",
        help="the answers: a CSV / JSON file, or a folder of <sample>.txt KITTI label lines (label)",
    )
    p.add_argument("--strategy", help="which ledger (default: the run's only strategy)")
    p.add_argument("--repeat", type=int, default=0, help="which repeat (default 0)")


def run_active(args: argparse.Namespace) -> int:
    apply_device_argument(args.device)  # checked before any work; the grid's workers inherit it
    if args.target in ACTIONS:
        if not args.run:
            raise ValueError(f"frustal active {args.target} RUN: the run folder is missing")
        from active.cells import cell_lock
        from active.grid import load_run
        from active.runs import ledger_strategy

        if not Path(args.run).is_dir():
            raise ValueError(f"frustal active {args.target}: {args.run} is not a run folder")
        args.strategy = ledger_strategy(load_run(args.run)[0], args.run, args.strategy, args.repeat)
        with cell_lock(args.run, (args.strategy, args.repeat)):  # the ledger's only writer meanwhile
            return _query(args) if args.target == "query" else _label(args)
    if args.run:
        raise ValueError(f"unexpected argument {args.run!r} (sub-actions: {', '.join(ACTIONS)})")
    return _grid(args)


def _changes_run(args: argparse.Namespace) -> bool:
    """Whether the command names anything that makes or changes a run (else --cells just reads it)."""
    named = (
        args.data,
        args.setting,
        args.profile,
        args.strategies,
        args.repeats,
        args.stores,
        args.pool_split,
    )
    changed = bool(args.overrides) or args.warm_start or args.annotator != "simulated"
    return changed or any(x is not None for x in named)


def _grid(args: argparse.Namespace) -> int:
    from active.cells import parse_cells
    from active.grid import GridRequest, load_run, run_grid, run_lock

    run_dir = Path(args.target)
    _executor(args, args.workers or 1).check()  # e.g. Ray not installed: say so before any store is built

    def waiting(holder: str) -> None:
        if not args.quiet:
            print(f"{run_dir}: waiting for {holder} to finish preparing it", flush=True)

    # preparing (stores, run.json, recall): one process at a time, briefly once the stores exist
    with run_lock(run_dir, wait=float("inf"), waiting=waiting):
        if args.cells and (run_dir / "run.json").is_file() and not _changes_run(args):
            info, cfg = load_run(run_dir)  # a cell of an existing run: its own config, nothing rewritten
            stores = {k: Path(v) for k, v in info["stores"].items()}
        else:
            cfg, stores, info = _prepare(args, run_dir)
    if args.prepare_only:
        if not args.quiet:
            print(f"{run_dir}: prepared; next: frustal active {run_dir} --cells CELL (e.g. random/0, full)")
        return 0
    if info["annotator"] in PERSON_ANNOTATORS:
        print(
            f"{run_dir}: prepared for a person ({info['pool_size']} pool samples); next: frustal label "
            f"{run_dir} (the labelling page), or frustal active query {run_dir} --export DIR (other tools)"
        )
        return 0
    workers = args.workers if args.workers is not None else cfg.workers
    full = cfg.loop.full_reference and not args.no_full
    cells = parse_cells(args.cells, info["strategies"], info["repeats"]) if args.cells else None
    request = GridRequest(
        run_dir,
        cfg,
        tuple(info["strategies"]),
        info["repeats"],
        stores,
        executor=_executor(args, workers),
        full_reference=full,
        progress=not args.quiet,
        threads=args.threads,
        cells=None if cells is None else tuple(cells),
    )
    results = run_grid(request)
    if not args.quiet:
        print(_summary(run_dir, info))
        print(f"{len(results)} jobs done in {run_dir}")
    return 0


def _executor(args: argparse.Namespace, workers: int) -> Executor:
    """``--executor`` with the command's options (each executor takes those it declares)."""
    from active.executors import make_executor

    options = {"workers": max(1, workers), "ray_address": args.ray_address, "max_retries": args.max_retries}
    return make_executor(args.executor, **options)


def _prepare(args: argparse.Namespace, run_dir: Path) -> tuple:
    """`active.grid.prepare_run` with the command's profile and overrides, and Table II's recall."""
    from active.config import load_config
    from active.grid import RunRequest, prepare_run
    from active.pool_executor import worker_threads

    overrides = list(args.overrides)
    if args.warm_start:
        overrides.append("loop.warm_start=true")
    if args.no_full:  # recorded in the run's config, so that its resumes keep it (`prepare_run`)
        overrides.append("loop.full_reference=false")
    rj = run_dir / "run.json"
    old = json.loads(rj.read_text()) if rj.is_file() else {}
    # resuming: the run's own profile, strategies and repeats unless named; a new run: quick, the paper's
    profile = args.profile or old.get("profile", "quick")
    cfg = load_config(profile, overrides)
    workers = args.workers if args.workers is not None else cfg.workers
    worker_threads(max(1, workers), args.threads)  # a bad --threads fails here, before any store is built
    spec = args.strategies or ",".join(old.get("strategies", PAPER_STRATEGIES))
    strategies = [s.strip() for s in spec.split(",") if s.strip()]
    repeats = int(old.get("repeats", 3)) if args.repeats is None else args.repeats
    if repeats < 1:
        raise ValueError("--repeats must be >= 1")
    request = RunRequest(
        run_dir,
        cfg,
        profile,
        tuple(strategies),
        repeats,
        data=None if args.data is None else Path(args.data),
        setting=args.setting,
        annotator="person" if args.annotator == "file" else args.annotator,
        workers=max(1, workers),
        progress=not args.quiet,
        stores_from=None if args.stores is None else Path(args.stores),
        pool_split=args.pool_split,
    )
    cfg, stores, info = prepare_run(request)
    recall = info["setting"] == "pretrained" and info.get("data") and not (run_dir / "recall.json").is_file()
    if recall and info["annotator"] not in PERSON_ANNOTATORS:
        # Table II of the report: the detector's recall on the test split (one more detector pass)
        from active.stores import write_proposal_recall

        p = write_proposal_recall(
            run_dir,
            info["data"],
            cfg.data.pretrained_source,
            cfg.data.test_split,
            progress=not args.quiet,
            min_score=cfg.data.pretrained_min_score,
        )
        if not args.quiet:
            print(f"proposal recall (Table II) -> {p}")
    return cfg, stores, info


def _summary(run_dir: Path, info: dict) -> str:
    from active.ledger import Ledger
    from active.loop import ledger_path

    lines = [f"{'run':<24} {'steps':>5} {'labels':>7} {'accuracy':>9} {'mse':>9}"]
    for s in info["strategies"]:
        for r in range(info["repeats"]):
            p = ledger_path(run_dir, s, r)
            if not p.is_file():
                continue
            with Ledger(p) as led:
                rows = led.steps()
            if rows:
                last = rows[-1]
                lines.append(
                    f"{s + '__r' + str(r):<24} {last['step']:>5} {last['n_labelled']:>7} "
                    f"{last['accuracy']:>9.4f} {last['mse']:>9.5f}"
                )
    full = run_dir / "full" / "metrics.json"
    if full.is_file():
        m = json.loads(full.read_text())
        lines.append(
            f"{'full reference':<24} {'':>5} {m.get('n_train', ''):>7} {m['accuracy']:>9.4f} {m['mse']:>9.5f}"
        )
    return "\n".join(lines)


def _export(info: dict, run, out: str) -> None:
    from active.annotators import export_batch

    pend = run.pending_batch()
    if pend is None:
        print(f"{run.name}: nothing left to query (the run has all its steps, or the pool is fully labelled)")
        return
    step, batch, scores = pend.step, pend.samples, pend.pool_scores
    sel = None if scores is None else scores[batch]
    manifest = export_batch(out, step, batch, sel, run.pool, info.get("data"), run.class_names)
    print(
        f"{run.name}: step {step}: {len(batch)} samples to label -> {manifest.parent}/answers.csv "
        f"(then: frustal active label {run.run_dir} --import FILE)"
    )


def _query(args: argparse.Namespace) -> int:
    if not args.export:
        raise ValueError("frustal active query RUN --export DIR: --export is missing")
    from active.runs import open_run

    info, run = open_run(args.run, args.strategy, args.repeat)
    try:
        if run.done() and run.ledger.last_step() is not None:
            print(f"{run.name}: finished ({run.ledger.last_step()} steps); raise loop.steps to go on")
            return 0
        _export(info, run, args.export)
    finally:
        run.close()
    return 0


def _after_commit(run, step: int) -> None:
    """What `ActiveRun.complete` does after committing ``step``, for a command killed between the two: its
    training states go, and with ``loop.keep_checkpoints`` last the previous step's networks."""
    import shutil

    from active.loop import checkpoint_dir, training_dir

    cell = (run.run_dir, run.strategy.name, run.repeat)
    shutil.rmtree(training_dir(*cell, step), ignore_errors=True)
    if run.cfg.loop.keep_checkpoints == "last" and step > 0:
        shutil.rmtree(checkpoint_dir(*cell, step - 1), ignore_errors=True)


def _label(args: argparse.Namespace) -> int:
    """Import a person's answers to the pending batch and commit its step (then export the next batch,
    with ``--export``).

    The same import again after its step committed succeeds, saying so, and changes nothing (then does
    its ``--export``): a ``kill -9`` after the commit but before the command reported it leaves the
    person unsure whether the answers went in, and running the same command again is then always the
    right answer, never an error to puzzle over. Other answers to that committed batch are refused."""
    from active.annotators import committed_answers, read_answers
    from active.runs import open_run

    if not args.import_file:
        raise ValueError("frustal active label RUN --import FILE: --import is missing")
    info, run = open_run(args.run, args.strategy, args.repeat)
    try:
        pend = run.waiting_batch()
        # the answers of the last committed batch (the next one may be pending already: a kill in the
        # middle of this command's --export)
        done = committed_answers(
            run.ledger, args.import_file, run.pool, run.class_names, run.background, info.get("data")
        )
        if done is not None:
            print(f"{run.name}: step {done} is already in the ledger with these answers; nothing to change")
            _after_commit(run, done)
            if args.export:
                _export(info, run, args.export)
            return 0
        if pend is None:
            raise ValueError(
                f"{run.name}: no batch waiting for answers; first: frustal active query "
                f"{args.run} --export DIR"
            )
        step, batch = pend.step, pend.samples
        # every line is checked before anything is applied; the step then commits in one transaction
        answers = read_answers(
            args.import_file, batch, run.pool, run.class_names, run.background, data_root=info.get("data")
        )
        row = run.answer_batch(pend, answers)
        print(
            f"{run.name}: step {step} labelled ({len(batch)} answers): {row['n_labelled']} labels, "
            f"test accuracy {row['accuracy']:.4f}, mse {row['mse']:.5f}"
        )
        if args.export:
            _export(info, run, args.export)
    finally:
        run.close()
    return 0
