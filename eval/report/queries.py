"""The report's sections on what the strategies query: Fig. 5 (the class distribution of the queried
samples against the Baseline's) and, for the second setting, the proposal-IoU breakdown."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.names import display_name
from eval import classdist, plots, tables
from eval.bands import iou_breakdown
from eval.ledger_io import Run
from eval.report.document import ReportContext, ReportOptions, RowTable, Section, save_text


def _class_section(run: Run, out: Path, opt: ReportOptions) -> Section:
    sec = Section("Fig. 5: class distribution of the queried samples")
    for s in (opt.focus, opt.baseline):
        if not run.has(s):
            sec.text.append(f"Skipped: strategy {display_name(s)} has no ledger.")
            return sec
    try:
        cd = classdist.class_distribution(run, opt.focus, opt.baseline)
    except ValueError as e:
        sec.text.append(f"Skipped: {e}")
        return sec
    if cd.steps.size == 0:
        sec.text.append("Skipped: no query step finished yet.")
        return sec
    sec.images.append(plots.plot_class_distribution(cd, out / "fig5_class_distribution.png", dpi=opt.dpi))
    empty = [n for i, n in enumerate(cd.class_names) if i < cd.pool_share.size and cd.pool_share[i] == 0]
    if empty:
        sec.text.append("Not drawn (no sample of the class left in the unlabelled pool): " + ", ".join(empty))
    sec.text.append(
        f"Cumulative samples queried per class by {display_name(opt.focus)} minus "
        f"{display_name(opt.baseline)} "
        "(means over repeats), divided by the number of samples of the class in the unlabelled pool at the "
        "start (initial set excluded). Above zero: queried more often than random sampling."
    )
    rows = []
    for i, name in enumerate(cd.class_names):
        for j, st in enumerate(cd.steps):
            rows.append(
                {
                    "class": name,
                    "step": int(st),
                    "relative_percent": round(100 * float(cd.relative[i, j]), 4),
                    "strategy_percent": round(100 * float(cd.strategy_fraction[i, j]), 4),
                    "baseline_percent": round(100 * float(cd.baseline_fraction[i, j]), 4),
                }
            )
    sec.files.append(save_text(out / "class_distribution.csv", tables.to_csv(rows)))
    share = [
        {
            "class": n,
            "share of the unlabelled pool (%)": round(100 * float(cd.pool_share[i]), 2),
            "relative at last step (%)": round(100 * float(cd.relative[i, -1]), 2),
        }
        for i, n in enumerate(cd.class_names)
    ]
    sec.tables.append(RowTable("Pool shares and the difference at the last step", share))
    return sec


def iou_section(run: Run, out: Path, opt: ReportOptions) -> Section:
    """Where a second-setting run's strategies spend their labels along the proposal IoU, and its test
    accuracy by IoU group (eval.bands)."""

    sec = Section("Second setting by proposal IoU (not a figure of the paper)")
    try:
        b = iou_breakdown(run)
    except ValueError as e:
        sec.text.append(f"Skipped: {e}")
        return sec
    sec.images.append(plots.plot_iou_breakdown(b, out / "fig_iou_breakdown.png", dpi=opt.dpi))
    sec.text.append(
        "A proposal's class comes from its best IoU with a labelled object (>= 0.5 object, < 0.2 "
        "Background; the test set keeps the 0.2-0.5 band as Background). (a) Where the strategies spend "
        "their labels along that axis (queried samples, initial set excluded, repeats pooled), against "
        f"the pool; (b) test accuracy per IoU group at query step {b.step} ({b.n_labelled} labels), mean "
        "± standard deviation over repeats."
    )
    rows: list[dict[str, object]] = []
    for k, g in enumerate(b.groups):
        row: dict[str, object] = {
            "IoU group": g,
            "pool (%)": round(100 * float(b.pool_share[k]), 1),
            "test (%)": round(100 * float(b.test_share[k]), 1),
        }
        for s in b.queried_share:
            row[f"queried by {display_name(s)} (%)"] = round(100 * float(b.queried_share[s][k]), 1)
        for s in b.test_accuracy:
            a = b.test_accuracy[s][k]
            row[f"accuracy, {display_name(s)}"] = "-" if not np.isfinite(a) else round(float(a), 3)
        rows.append(row)
    sec.files.append(save_text(out / "iou_breakdown.csv", tables.to_csv(rows)))
    sec.tables.append(RowTable("Queried shares and test accuracy by proposal IoU", rows))
    return sec


def class_distribution_sections(ctx: ReportContext) -> list[Section]:
    """Fig. 5 of ``--focus`` against ``--baseline``."""
    return [_class_section(ctx.run, ctx.out, ctx.opt)]
