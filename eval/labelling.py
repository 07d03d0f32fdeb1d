"""The labelling cost of a person's run: samples answered, boxes, frames touched and minutes.

Read from the files alone (eval never imports active): each ledger's ``pool`` table (the answered
samples and their labels, finished steps only), its ``label_times`` table (seconds from shown to
submitted per answer, where the labelling page measured them) and the pool store's ``table.npy`` (the
frame each sample's proposal comes from; ``run.json`` names the store).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from core.names import display_name
from eval.ledger_io import Run

PERSON_ANNOTATORS = ("person", "file")
"""``run.json`` annotator values of a run a person labels (``file``: the older name)."""

BACKGROUND = "Background"


def is_person_run(run: Run) -> bool:
    return str(run.info.get("annotator", "simulated")) in PERSON_ANNOTATORS


def _pool_frames(run: Run) -> np.ndarray | None:
    """(N_pool,) frame ids of the pool store's samples, or None where the store cannot be read."""
    path = (run.info.get("stores") or {}).get("pool")
    if not path or not (Path(path) / "table.npy").is_file():
        return None
    try:
        return np.load(Path(path) / "table.npy", allow_pickle=False)["frame_id"]
    except (ValueError, OSError, KeyError):  # the report goes on, its "frames touched" left empty
        return None


def labelling_cost_rows(run: Run) -> list[dict[str, Any]]:
    """One row a ledger: finished steps, samples answered, boxes (answers that are objects, not
    Background), Background answers, frames touched (distinct frames of the answered proposals),
    timed answers, minutes (their total) and seconds per timed answer (mean)."""
    frames = _pool_frames(run)
    bg = run.class_names.index(BACKGROUND) if BACKGROUND in run.class_names else None
    rows = []
    for s in run.strategies:
        for led in run.ledgers[s]:
            sample, label, lstep = led.pool()
            done = np.isin(lstep, led.finished_steps())
            answered, labels = sample[done], label[done]
            n_bg = int((labels == bg).sum()) if bg is not None else 0
            times = led.label_times()
            secs = np.array([times.get(int(i), np.nan) for i in answered], dtype=float)
            timed = secs[np.isfinite(secs)]
            touched = len(np.unique(frames[answered])) if frames is not None and len(frames) else None
            rows.append(
                {
                    "strategy": display_name(s),
                    "repeat": led.repeat,
                    "steps": len(led.finished_steps()),
                    "samples": int(len(answered)),
                    "boxes": int(len(answered)) - n_bg,
                    "background": n_bg,
                    "frames touched": "" if touched is None else int(touched),
                    "timed": int(len(timed)),
                    "minutes": round(float(timed.sum()) / 60.0, 2) if len(timed) else "",
                    "seconds per sample": round(float(timed.mean()), 1) if len(timed) else "",
                }
            )
    return rows
