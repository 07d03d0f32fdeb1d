"""One ledger of a prepared run folder, opened for the commands that work on it one batch at a time
(``frustal active query`` / ``label``, ``frustal label``): which ledger a command names, and its
`ActiveRun` with the run's own config, stores and annotator (run.json's ``annotator``)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from active.grid import load_run
from active.loop import ActiveRun


def ledger_strategy(info: Mapping[str, Any], run_dir: str | Path, strategy: str | None, repeat: int) -> str:
    """The strategy of the ledger (``strategy``, ``repeat``) a command names in the run folder ``run_dir``
    whose run.json is ``info``: ``strategy`` (None: the run's only one), checked with ``repeat``
    against the run's strategies and repeats; ValueError naming the run otherwise."""
    strategies = list(info["strategies"])
    if strategy is None:
        if len(strategies) != 1:
            raise ValueError(f"{run_dir} has strategies {strategies}: name one with --strategy")
        strategy = strategies[0]
    if strategy not in strategies:
        raise ValueError(f"strategy {strategy!r} is not in {run_dir}: {strategies}")
    if not 0 <= repeat < int(info["repeats"]):
        raise ValueError(f"--repeat {repeat}: {run_dir} has repeats 0..{int(info['repeats']) - 1}")
    return strategy


def open_run(
    run_dir: str | Path,
    strategy: str | None = None,
    repeat: int = 0,
    log: Callable[[str], None] | None = None,
) -> tuple[dict[str, Any], ActiveRun]:
    """(run.json, the `ActiveRun` of ledger ``strategy`` x ``repeat`` (`ledger_strategy`)) of the prepared
    run folder ``run_dir``, on its stores with its config (`active.grid.load_run`) and its annotator
    (`active.annotators.annotator_for`). The caller closes the run."""
    from frustum.store import open_store

    info, cfg = load_run(run_dir)
    strategy = ledger_strategy(info, run_dir, strategy, repeat)
    stores = {k: open_store(v) for k, v in info["stores"].items()}
    run = ActiveRun(
        run_dir,
        strategy,
        repeat,
        cfg,
        stores["pool"],
        stores["val"],
        stores["test"],
        annotator=info.get("annotator", "simulated"),
        log=log,
    )
    return info, run
