"""The report's sections on the predictive uncertainty of the three estimators (single softmax,
MC-dropout, ensemble): Fig. 4 calibration (its error and ECE) and Fig. 6 sparsification (error sums)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.names import display_name
from eval import calibration as cal
from eval import plots, sparsification, tables
from eval.ledger_io import Run
from eval.report.document import ReportContext, ReportOptions, RowTable, Section, save_text

ESTIMATOR_RUNS = ("softmax-entropy", "mc-entropy", "ensemble-entropy")
"""The runs whose uncertainty Fig. 4 and Fig. 6 compare (single softmax, MC-dropout, ensemble)."""


def _series_rows(run: Run, series: dict, columns: dict[str, str]) -> list[dict]:
    """CSV rows, one per (strategy, repeat, finished step), of per-step series whose ``columns``
    (CSV name -> attribute holding a (R, T) array) are written rounded; NaN in the first column = skipped."""
    rows = []
    for s, v in series.items():
        arrays = {col: getattr(v, attr) for col, attr in columns.items()}
        first = next(iter(arrays.values()))
        for i, led in enumerate(run.ledgers[s]):
            for j, st in enumerate(v.steps):
                if np.isfinite(first[i, j]):
                    values = {col: round(float(a[i, j]), 5) for col, a in arrays.items()}
                    key = {"strategy": s, "name": display_name(s), "repeat": led.repeat, "step": int(st)}
                    rows.append({**key, **values})
    return rows


def _estimator_runs(run: Run, sec: Section) -> list[str]:
    """The `ESTIMATOR_RUNS` the run has; those it lacks are named in the section's text."""
    missing = [s for s in ESTIMATOR_RUNS if not run.has(s)]
    if missing:
        sec.text.append("Missing strategies: " + ", ".join(display_name(s) for s in missing) + ".")
    return [s for s in ESTIMATOR_RUNS if run.has(s)]


def _calibration_section(run: Run, out: Path, opt: ReportOptions) -> Section:
    sec = Section("Fig. 4: calibration of the predictive uncertainty")
    present = _estimator_runs(run, sec)
    series = {
        s: cal.calibration_series(run, s, opt.n_bins, opt.calibration_mode, opt.min_bin_count)
        for s in present
    }
    series = {s: v for s, v in series.items() if np.isfinite(v.error).any()}
    if not series:
        sec.text.append(
            "Skipped: no stored test predictions (test_probs_unc / test_labels) for "
            + ", ".join(display_name(s) for s in ESTIMATOR_RUNS)
            + "."
        )
        return sec
    common = sorted(set.intersection(*[set(int(x) for x in v.steps) for v in series.values()]))
    if opt.calibration_steps:
        steps = [s for s in opt.calibration_steps if s in common]
        bad = [s for s in opt.calibration_steps if s not in common]
        if bad:
            sec.text.append(
                f"Requested calibration steps {bad} are not finished by every estimator; skipped."
            )
    else:
        steps = cal.pick_steps(common)
    diagrams: dict[int, dict[str, cal.Reliability]] = {}
    for st in steps:
        d = {
            s: cal.pooled_reliability(run, s, st, opt.n_bins, opt.calibration_mode, opt.min_bin_count)
            for s in series
        }
        diagrams[st] = {s: r for s, r in d.items() if r is not None}
    nrep = sorted({len(run.ledgers[s]) for s in series})
    note = f"mean ± std over {'/'.join(map(str, nrep))} repeat{'s' if nrep != [1] else ''}"
    sec.images.append(
        plots.plot_calibration(diagrams, series, out / "fig4_calibration.png", note, dpi=opt.dpi)
    )
    sec.images.append(plots.plot_ece(series, out / "fig4_ece.png", dpi=opt.dpi))
    what = (
        "every class probability p(y=c|x) of every test sample, correct iff c is the true class"
        if opt.calibration_mode == "all"
        else "the top-label confidence, correct iff the top class is true"
    )
    sec.text.append(
        f"Binned ({opt.n_bins} equal-width bins): {what}; probabilities are the estimator's mean prediction "
        "(softmax / MC-dropout mean / ensemble mean). Diagrams pool the repeats at each step. "
        "Calibration error = mean |frequency - mean probability| over the bins with at least "
        f"{opt.min_bin_count} points (the paper's measure; sparser bins are drawn hollow and left out); "
        "ECE = top-label, count-weighted. Steps chosen as the paper's 5, 15, 30, 55 of 60, scaled to this "
        "run's length."
    )
    rows = _series_rows(run, series, {"calibration_error": "error", "ece": "ece"})
    sec.files.append(save_text(out / "calibration.csv", tables.to_csv(rows)))
    summary = []
    for s, v in series.items():
        summary.append(
            {
                "estimator": plots.ESTIMATOR_LABELS.get(s, display_name(s)),
                "mean calibration error over steps": round(float(np.nanmean(v.error)), 4),
                "mean ECE over steps": round(float(np.nanmean(v.ece)), 4),
                "calibration error at last step": round(float(np.nanmean(v.error[:, -1])), 4),
            }
        )
    sec.tables.append(RowTable("Calibration summary", summary))
    sec.files.append(save_text(out / "calibration_summary.csv", tables.to_csv(summary)))
    return sec


def _sparsification_section(run: Run, out: Path, opt: ReportOptions) -> Section:
    sec = Section("Fig. 6: sparsification (error curves) of the predictive uncertainty")
    present = _estimator_runs(run, sec)
    series = {s: sparsification.sparsification_series(run, s) for s in present}
    series = {s: v for s, v in series.items() if np.isfinite(v.error_sum).any()}
    if not series:
        sec.text.append("Skipped: no stored test predictions for the estimator runs.")
        return sec
    ex_s = opt.focus if opt.focus in series else next(iter(series))
    ex_steps = [int(x) for x in series[ex_s].steps]
    if opt.sparsification_step is not None and opt.sparsification_step in ex_steps:
        ex_step = opt.sparsification_step
    else:
        if opt.sparsification_step is not None:
            sec.text.append(f"Step {opt.sparsification_step} is not finished; using the middle step.")
        ex_step = ex_steps[len(ex_steps) // 2]
    mc = sparsification.mean_curve_at(run, ex_s, ex_step)
    example = (ex_s, ex_step, mc[0], mc[1]) if mc is not None else None
    sec.images.append(
        plots.plot_sparsification(example, series, out / "fig6_sparsification.png", dpi=opt.dpi)
    )
    sec.text.append(
        "Uncertainty = predictive entropy of the estimator's mean prediction; error = its cross-entropy loss "
        "(nats). The most uncertain fraction is removed and the mean error of the rest plotted; the oracle "
        "removes by the true error. Error sum = mean |curve - oracle| over the fractions 0..98% "
        "(unnormalised, "
        "nats; the version normalised by the error at 0% is in the CSV)."
    )
    rows = _series_rows(
        run, series, {"error_sum": "error_sum", "error_sum_normalised": "error_sum_normalised"}
    )
    sec.files.append(save_text(out / "sparsification.csv", tables.to_csv(rows)))
    summary = [
        {
            "estimator": plots.ESTIMATOR_LABELS.get(s, display_name(s)),
            "mean error sum over steps": round(float(np.nanmean(v.error_sum)), 4),
            "mean normalised error sum": round(float(np.nanmean(v.error_sum_normalised)), 4),
        }
        for s, v in series.items()
    ]
    sec.tables.append(RowTable("Sparsification summary", summary))
    return sec


def calibration_sections(ctx: ReportContext) -> list[Section]:
    """Fig. 4: reliability diagrams at a few steps, calibration error and ECE per step."""
    return [_calibration_section(ctx.run, ctx.out, ctx.opt)]


def sparsification_sections(ctx: ReportContext) -> list[Section]:
    """Fig. 6: sparsification curves at one step, error sums per step."""
    return [_sparsification_section(ctx.run, ctx.out, ctx.opt)]
