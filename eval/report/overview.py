"""The report's sections about the run itself: its summary and progress (finished steps per ledger), the
labelling cost of a person's run, Table II (the proposal stage's recall, from ``recall.json``) and the
compute its cells spent."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from core.names import display_name
from eval import labelling, tables
from eval.ledger_io import Run
from eval.report.document import ReportContext, RowTable, Section, Table, save_text


def _status_rows(run: Run) -> list[dict[str, object]]:
    """One row per ledger, the repeats in use and those set aside as unfinished (`Run.in_progress`)."""
    rows = []
    names = list(run.strategies) + [s for s in run.in_progress if s not in run.strategies]
    for s in names:
        group = [(led, "used") for led in run.ledgers.get(s, [])]
        group += [(led, "unfinished, left out") for led in run.in_progress.get(s, [])]
        for led, state in sorted(group, key=lambda x: x[0].repeat):
            st = led.steps()
            steps = [int(x) for x in st.step]
            missing = sorted(set(range(max(steps) + 1)) - set(steps)) if steps else []
            rows.append(
                {
                    "strategy": display_name(s),
                    "repeat": led.repeat,
                    "state": state,
                    "finished steps": len(steps),
                    "last step": steps[-1] if steps else "",
                    "labelled at last step": int(st.columns["n_labelled"][-1]) if steps else "",
                    "missing steps": ", ".join(map(str, missing)) if missing else "",
                }
            )
    return rows


def _compute_rows(runs: list[Run]) -> list[dict[str, object]]:
    """Training and scoring wall-seconds summed over every finished step of every cell, per run."""
    rows = []
    for r in runs:
        train = score = 0.0
        cells = steps = 0
        for group in r.ledgers.values():
            for led in group:
                st = led.steps()
                cells += 1
                steps += len(st)
                train += float(np.nansum(st.columns["train_seconds"]))
                score += float(np.nansum(st.columns["score_seconds"]))
        rows.append(
            {
                "run": r.path.name,
                "cells": cells,
                "finished steps": steps,
                "training (worker-s)": round(train, 1),
                "scoring (worker-s)": round(score, 1),
            }
        )
    return rows


def _labelling_section(run: Run, out: Path) -> Section:
    sec = Section("Labelling cost (a person's answers)")
    rows = labelling.labelling_cost_rows(run)
    md = tables.rows_markdown(rows)
    sec.files += [save_text(out / "labelling.md", md), save_text(out / "labelling.csv", tables.to_csv(rows))]
    sec.tables.append(Table("Answers of the finished steps, per ledger", md))
    sec.text.append(
        "samples: answers given; boxes: those that are objects (not Background); frames touched: distinct "
        "frames the answered proposals come from; minutes and seconds per sample: the time from shown to "
        "submitted of the timed answers (the labelling page times each answer; the file flow does not)."
    )
    return sec


def _recall_section(recall: dict[str, Any] | None, out: Path, where: str) -> Section:
    sec = Section("Table II: recall of the proposal stage")
    if recall is None:
        sec.text.append(
            f"Skipped: no recall.json in {where} (a pretrained-setting run writes it; "
            "or `frustal recall --json`)."
        )
        return sec
    try:
        rows = tables.table_two_rows(recall)
    except ValueError as e:
        sec.text.append(f"Skipped: {where}/recall.json: {e}")
        return sec
    md = tables.rows_markdown(rows)
    sec.files += [
        save_text(out / "table2_recall.md", md),
        save_text(out / "table2_recall.csv", tables.to_csv(rows)),
    ]
    at = f", score >= {recall['min_score']:g}" if recall.get("min_score") else ""
    title = f"Table II (IoU >= {recall.get('iou', '?')}, source {recall.get('source', '?')}{at})"
    sec.tables.append(Table(title, md))
    return sec


# --- builders ------------------------------------------------------------------------------------


_NET_KEYS = ("size", "n_conv", "channels", "pool", "pool_out", "pool_after", "n_fc", "fc", "dropout")


def network_text(info: dict[str, Any]) -> str:
    """The network the run's loop trained, from its recorded ``config.net`` (run.json)."""
    net = (info.get("config") or {}).get("net")
    if not isinstance(net, dict):
        return "Network: not recorded in run.json."
    extra = ", with a heading output" if net.get("heading", "none") != "none" else ""
    return (
        "Network: the paper's frustum ConvNet (maps of {size}x{size}, {n_conv} conv layers of {channels} "
        "kernels, {pool} pooling to {pool_out}x{pool_out} after layer {pool_after}, {n_fc} FC layers of "
        "{fc}, dropout {dropout}), predicting the class and the box (w, l, h, d){extra}, as recorded in "
        "run.json. The loop does not use the box stage (`detector/models/box.pt`, the 3D box of "
        "`frustal detect`)."
    ).format_map({**dict.fromkeys(_NET_KEYS, "?"), **net, "extra": extra})


def summary_sections(ctx: ReportContext) -> list[Section]:
    """One paragraph: the ledgers, their strategies and how far they got; the network it trained."""
    run = ctx.run
    status_rows = _status_rows(run)
    used = [r for r in status_rows if r["state"] == "used"]
    done = [int(r["finished steps"]) for r in used]
    gaps = sum(1 for r in used if r["missing steps"])
    aside = len(status_rows) - len(used)
    text = (
        f"{len(status_rows)} ledgers ({len(run.strategies)} strategies: "
        + ", ".join(display_name(s) for s in run.strategies)
        + f"); finished steps per ledger used: {min(done, default=0)} to {max(done, default=0)}"
        + (f"; {gaps} ledger(s) with missing steps" if gaps else "")
        + (f"; {aside} unfinished repeat(s) left out (marked in the progress table)" if aside else "")
        + ". Only finished steps are used; the per-ledger progress is at the end of this page."
    )
    return [Section("Run summary", [text, network_text(run.info)])]


def labelling_sections(ctx: ReportContext) -> list[Section]:
    """The labelling cost, for a run a person labels (none otherwise)."""
    return [_labelling_section(ctx.run, ctx.out)] if labelling.is_person_run(ctx.run) else []


def recall_sections(ctx: ReportContext) -> list[Section]:
    """Table II from this run's ``recall.json``, else from ``--pretrained-run``'s."""
    run, pretrained = ctx.run, ctx.pretrained
    recall = run.recall if run.recall is not None else (pretrained.recall if pretrained is not None else None)
    where = str(run.path) + (f" or {pretrained.path}" if pretrained is not None else "")
    return [_recall_section(recall, ctx.out, where)]


def compute_sections(ctx: ReportContext) -> list[Section]:
    """Training and scoring seconds of this run and of its replicates."""
    compute = Section(
        "Compute",
        [
            "Wall-seconds of training and of scoring the pool, summed over the finished steps of every cell; "
            "CPU-seconds are at most the torch threads of a cell's worker (the first line of its log, "
            "RUN/logs/) times these."
        ],
    )
    compute.tables.append(RowTable("Compute per run", _compute_rows([ctx.run, *ctx.replicates])))
    return [compute]


def status_sections(ctx: ReportContext) -> list[Section]:
    """The finished steps of every ledger (``status.csv``)."""
    rows = _status_rows(ctx.run)
    status = Section("Progress of the run")
    status.tables.append(RowTable("Finished steps per ledger", rows))
    status.files.append(save_text(ctx.out / "status.csv", tables.to_csv(rows)))
    return [status]
