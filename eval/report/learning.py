"""The report's learning-curve sections: Fig. 3 (accuracy and MSE of t against labelled samples, the fully
trained network dashed), Table I and its savings with bootstrap intervals, the strategies against the
Baseline step by step, per-class accuracy, and Fig. 7 with the second setting's tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.names import display_name
from eval import plots, savings, tables
from eval.curves import Curve, learning_curves, per_class_curves
from eval.ledger_io import Run
from eval.report.document import ReportContext, ReportOptions, RowTable, Section, Table, save_text
from eval.report.queries import iou_section


def _curve_rows(curves: dict[str, Curve]) -> list[dict[str, object]]:
    rows = []
    for s, c in curves.items():
        for j, step in enumerate(c.steps):
            r: dict[str, object] = {
                "strategy": s,
                "metric": c.metric,
                "step": int(step),
                "n_labelled": float(c.n_labelled[j]),
                "mean": float(c.mean[j]),
                "std": float(c.std[j]),
                "repeats": int(c.count[j]),
            }
            for i, rep in enumerate(c.repeats):
                v = c.values[i, j]
                r[f"r{rep}"] = "" if not np.isfinite(v) else float(v)
            rows.append(r)
    return rows


def _full(run: Run, key: str) -> float | None:
    if run.full_metrics is None:
        return None
    try:
        return float(run.full_metrics[key])
    except (KeyError, TypeError, ValueError):
        return None


def _learning_section(
    run: Run,
    out: Path,
    title: str,
    strategies: list[str] | None,
    fig_name: str,
    caption: str,
    dpi: int = plots.DPI,
) -> Section:
    sec = Section(title)
    acc = learning_curves(run, "accuracy")
    mse = learning_curves(run, "mse")
    if strategies is not None:
        missing = [s for s in strategies if s not in acc]
        if missing:
            sec.text.append(
                "Missing strategies (no finished step): " + ", ".join(display_name(s) for s in missing)
            )
        acc = {s: c for s, c in acc.items() if s in strategies}
        mse = {s: c for s, c in mse.items() if s in strategies}
    if not acc:
        sec.text.append("No finished step yet: nothing to plot.")
        return sec
    panels = [("accuracy", acc, _full(run, "accuracy"))]
    if any(np.isfinite(c.mean).any() for c in mse.values()):
        panels.append(("mse", mse, _full(run, "mse")))
    sec.images.append(plots.plot_learning_curves(panels, out / fig_name, dpi=dpi))
    sec.text.append(caption)
    rows = _curve_rows(acc) + _curve_rows(mse)
    # the MSE of each component of t and the ensemble / MC-mean metrics, for the record (CSV only)
    for extra in ("mse_w", "mse_l", "mse_h", "mse_d", "ensemble_accuracy", "ensemble_mse"):
        cur = {s: c for s, c in learning_curves(run, extra).items() if s in acc and np.isfinite(c.mean).any()}
        rows += _curve_rows(cur)
    sec.files.append(save_text(out / fig_name.replace(".png", ".csv"), tables.to_csv(rows)))
    return sec


def _table_one_section(run: Run, out: Path, opt: ReportOptions) -> Section:
    sec = Section("Table I: labelled samples needed to reach an error relative to the fully trained network")
    if run.full_metrics is None:
        sec.text.append("Skipped: RUN/full/metrics.json (the fully trained network) is missing.")
        return sec
    try:
        t1 = tables.table_one(
            run, rule=opt.rule, two_sided=opt.two_sided, baseline=opt.baseline, read=opt.read
        )
    except ValueError as e:
        sec.text.append(f"Skipped: {e}")
        return sec
    md = tables.table_one_markdown(t1)
    md_rep = tables.table_one_markdown(t1, per_repeat=True)
    rows = tables.table_one_rows(t1)
    sec.files += [
        save_text(out / "table1.md", md),
        save_text(out / "table1_per_repeat.md", md_rep),
        save_text(out / "table1.csv", tables.to_csv(rows)),
    ]
    cap1 = "Table I (by the mean curve over repeats; saving vs Baseline in parentheses)"
    cap2 = "Table I per repeat (mean-curve value, then each repeat's own crossing)"
    sec.tables += [
        Table(cap1, md, tables.table_one_html(t1)),
        Table(cap2, md_rep, tables.table_one_html(t1, per_repeat=True)),
    ]
    rule = (
        "the first step from which the curve stays within the error for all later finished steps"
        if opt.rule == "stay"
        else "the first step within the error"
    )
    if opt.read == "interpolate":
        rule += ", read on the straight line between that step and the one before it"
    sided = (
        " (both as absolute values)"
        if opt.two_sided
        else " (a network better than the reference counts as within)"
    )
    sec.text.append(
        f"Reference: accuracy {t1.acc_full:.4f}, MSE {t1.mse_full:.5g} (fully trained network). "
        "Classification "
        f"error = acc_full - acc_m in accuracy points, localisation error = (mse_m - mse_full) / mse_full"
        f"{sided}."
        f" A level is reached at {rule}. n.r. = not reached by the last finished step (shown in brackets);"
        " * = reached only at the last finished step (not yet confirmed); >+x% = the Baseline did "
        "not reach the"
        " level, so the saving is a lower bound computed with the Baseline's last labelled count."
    )
    if t1.baseline is None:
        sec.text.append(f"No {display_name(opt.baseline)} ledger: savings are not computed.")
    return sec


def _savings_section(runs: list[Run], out: Path, opt: ReportOptions, title: str) -> Section:
    """Table I's savings with bootstrap intervals: per data set and, with several, pooled."""
    sec = Section(title)
    if any(r.full_metrics is None for r in runs):
        sec.text.append("Skipped: a run has no full/metrics.json (the fully trained network).")
        return sec
    levels = {"cls": tables.CLS_LEVELS, "loc": tables.LOC_LEVELS}
    head = [f"Accuracy {100 * v:g}%" for v in tables.CLS_LEVELS] + [
        f"MSE {100 * v:g}%" for v in tables.LOC_LEVELS
    ]
    many = len(runs) > 1
    groups = [(f"data set {i + 1} ({r.path.name})", [r], "repeats") for i, r in enumerate(runs) if many]
    groups.append(("pooled over the data sets" if many else "this run", runs, "repeats"))
    if many:  # the interval a user meets on the next data set: sets drawn, then repeats within them
        groups.append((f"over the {len(runs)} data sets (sets, then repeats, drawn)", runs, "sets"))
    csv_rows: list[dict[str, object]] = []
    try:
        for label, rs, resample in groups:
            table = savings.savings_table(
                rs, levels, opt.baseline, opt.rule, opt.read, opt.two_sided, opt.n_boot, resample=resample
            )
            if not table:
                sec.text.append(f"{label}: no {display_name(opt.baseline)} ledger, savings are not computed.")
                continue
            rows = []
            for s, cells in table.items():
                row: dict[str, object] = {"strategy": display_name(s)}
                for h, iv in zip(head, cells):
                    row[h] = iv.text()
                    csv_rows.append(
                        {
                            "data sets": label,
                            "strategy": s,
                            "task": iv.task,
                            "relative_error": iv.level,
                            "saving_percent": "" if iv.point is None else round(iv.point, 2),
                            "lo": "" if iv.lo is None else round(iv.lo, 2),
                            "hi": "" if iv.hi is None else round(iv.hi, 2),
                            "n_strategy": "" if iv.n_strategy is None else round(iv.n_strategy, 1),
                            "n_baseline": "" if iv.n_baseline is None else round(iv.n_baseline, 1),
                            "share_unreached": round(iv.unreached, 4),
                            "repeats": sum(len(r.ledgers.get(s, [])) for r in rs),
                            "resample": resample,
                        }
                    )
                rows.append(row)
            sec.tables.append(RowTable(f"Savings vs {display_name(opt.baseline)}, {label}", rows))
    except ValueError as e:
        sec.text.append(f"Skipped: {e}")
        return sec
    sec.files.append(save_text(out / "savings.csv", tables.to_csv(csv_rows)))
    how = "at the step" if opt.read == "step" else "interpolated between the two steps that bracket it"
    sec.text.append(
        "Each cell: the saving in labels against the Baseline from the mean curves (as Table I, crossing"
        f" read {how}), then its 95% percentile bootstrap interval over {opt.n_boot} resamples of the "
        "repeats (the strategy's and the Baseline's repeats drawn with replacement within each data set;"
        " errors relative to each set's own fully trained network, so sets pool as more repeats). With"
        " several data sets, the last table's interval is two-stage: the sets are drawn with replacement,"
        " then the repeats within each drawn set, so it holds the spread between data sets as well. '(x% "
        "n.r.)': the share of resamples in which a curve does not reach the level (left out of the "
        "interval); 'Baseline n.r.': the Baseline's mean curve does not reach it (extend the Baseline "
        "with --extend)."
    )
    return sec


def _versus_baseline_section(run: Run, out: Path, opt: ReportOptions) -> Section:
    sec = Section("Strategies against the Baseline, step by step (not a table of the paper)")
    rows = tables.versus_baseline(
        learning_curves(run, "accuracy"), learning_curves(run, "mse"), baseline=opt.baseline
    )
    if not rows:
        sec.text.append(f"Skipped: no {display_name(opt.baseline)} ledger with a finished step.")
        return sec
    md = tables.rows_markdown(rows, floatfmt=".3f")
    sec.files += [
        save_text(out / "versus_baseline.md", md),
        save_text(out / "versus_baseline.csv", tables.to_csv(rows)),
    ]
    sec.tables.append(Table("Mean curves compared with the Baseline's at the same query step", md))
    sec.text.append(
        "Query steps 1.. that every repeat of both strategies finished (step 0 is the shared initial set). "
        "Accuracy: share of steps where the strategy's mean is >= the Baseline's, and the mean difference; "
        "MSE of t: share of steps where it is <=, and the mean relative difference (negative = lower)."
    )
    return sec


def _per_class_section(run: Run, out: Path, dpi: int = plots.DPI) -> Section:
    sec = Section("Per-class accuracy (not a figure of the paper)")
    per = {s: per_class_curves(run, s) for s in run.strategies}
    per = {s: v for s, v in per.items() if v}
    names = [n for n in run.class_names if any(n in v for v in per.values())]
    for v in per.values():
        names += [n for n in v if n not in names]
    if not names:
        sec.text.append("Skipped: no per-class accuracy stored.")
        return sec
    sec.images.append(plots.plot_per_class(per, names, out / "fig_per_class_accuracy.png", dpi=dpi))
    rows = []
    for s, v in per.items():
        for n, c in v.items():
            ok = np.flatnonzero(c.complete)
            if ok.size:
                j = ok[-1]
                rows.append(
                    {
                        "strategy": display_name(s),
                        "class": n,
                        "step": int(c.steps[j]),
                        "n_labelled": int(c.n_labelled[j]),
                        "accuracy": round(float(c.mean[j]), 4),
                        "std": round(float(c.std[j]), 4),
                    }
                )
    sec.files.append(save_text(out / "per_class_accuracy.csv", tables.to_csv(rows)))
    # compact view: one row per strategy, one column per class
    wide: dict[str, dict[str, object]] = {}
    for r in rows:
        w = wide.setdefault(str(r["strategy"]), {"strategy": r["strategy"], "labelled": r["n_labelled"]})
        w[str(r["class"])] = f"{r['accuracy']:.3f} ± {r['std']:.3f}"
    caption = "Per-class accuracy at the last step all repeats finished"
    sec.tables.append(RowTable(caption, list(wide.values())))
    return sec


# --- builders ------------------------------------------------------------------------------------

FIG3_CAPTION = (
    "Detection performance of the Baseline and the active learning strategies: (a) "
    "classification "
    "accuracy and (b) MSE of the normalised box t on the test set against the number of labelled "
    "samples; the line is the mean over repeats, the band ± one standard deviation; "
    "dashed: the fully "
    "trained network."
)


def fig3_sections(ctx: ReportContext) -> list[Section]:
    """Fig. 3, for a run of the first setting (or a second-setting run of more than two strategies)."""
    run = ctx.run
    if run.setting == "pretrained" and len(run.strategies) <= 2:
        return []  # its curves are Fig. 7's
    title = "Fig. 3: active learning performance"
    fig = "fig3_learning_curves.png"
    return [_learning_section(run, ctx.out, title, None, fig, FIG3_CAPTION, ctx.opt.dpi)]


def table_one_sections(ctx: ReportContext) -> list[Section]:
    """Table I of the run."""
    return [_table_one_section(ctx.run, ctx.out, ctx.opt)]


def savings_sections(ctx: ReportContext) -> list[Section]:
    """Table I's savings with intervals: this run, and pooled with the replicates of its setting."""
    same_setting = [r for r in ctx.replicates if r.setting == ctx.run.setting]
    title = "Table I's savings with 95% intervals"
    return [_savings_section([ctx.run, *same_setting], ctx.out, ctx.opt, title)]


def versus_baseline_sections(ctx: ReportContext) -> list[Section]:
    """The strategies' mean curves against the Baseline's at each query step."""
    return [_versus_baseline_section(ctx.run, ctx.out, ctx.opt)]


def per_class_sections(ctx: ReportContext) -> list[Section]:
    """Per-class accuracy curves and their last complete step."""
    return [_per_class_section(ctx.run, ctx.out, ctx.opt.dpi)]


def second_setting_sections(ctx: ReportContext) -> list[Section]:
    """Fig. 7 of this run when its setting is ``pretrained`` (with the proposal-IoU breakdown), else of
    ``--pretrained-run`` (with its Table I, savings and comparison with the Baseline under
    ``pretrained/``), else a note saying how to get it."""
    run, out, opt = ctx.run, ctx.out, ctx.opt
    second = run if run.setting == "pretrained" else ctx.pretrained
    if second is None:
        return [
            Section(
                "Fig. 7: second setting",
                [
                    "Not in this report: the run's setting is 'perfect'; pass --pretrained-run RUN2 "
                    "(a run of the "
                    "pretrained setting) or report that run."
                ],
            )
        ]
    sec = _learning_section(
        second,
        out,
        "Fig. 7: second setting (pretrained image detector proposals)",
        [opt.baseline, opt.focus],
        "fig7_pretrained.png",
        f"Learning curves of {display_name(opt.focus)} vs {display_name(opt.baseline)} with "
        "proposals from "
        "the pretrained image detector (Background included): (a) classification, (b) localisation.",
        opt.dpi,
    )
    if second is run:
        return [sec, iou_section(run, out, opt)]
    t1 = _table_one_section(second, out / "pretrained", opt)
    t1.title = "Table I of the second setting"
    vb = _versus_baseline_section(second, out / "pretrained", opt)
    vb.title = "Second setting: strategies against the Baseline, step by step"
    sv = _savings_section(
        [second, *[r for r in ctx.replicates if r.setting == "pretrained"]],
        out / "pretrained",
        opt,
        "Second setting: Table I's savings with 95% intervals",
    )
    return [sec, t1, sv, vb]
