"""Table I (labelled samples needed to reach an error relative to the fully trained network, and the labels
saved against the Baseline) and Table II (recall of the proposal stage).

Relative errors (paper, Sec. IV-B): classification ``acc_full - acc_m`` in accuracy points (5% = 0.05),
localisation ``(mse_m - mse_full) / mse_full``. The paper writes both with ``|.|``; by default a network
that is *better* than the fully trained one counts as within the error (one-sided), which equals the
paper's definition whenever the curve approaches the reference from below / above, as all of the paper's
curves do, and avoids calling a level "not reached" because noise carried a small-data network past the
reference. ``two_sided=True`` gives the literal ``|.|``.

When is a level reached? Curves are noisy, so the default rule ``"stay"`` takes the first step from which
the curve stays within the error for every later finished step; ``"first"`` takes the first step within
it. Both are evaluated on the mean curve over repeats (only steps every repeat has finished) and on every
repeat's own curve. The saving is ``(n_baseline - n_strategy) / n_baseline`` (the paper's "+36%"). If the
Baseline never reaches a level that a strategy reaches, the saving is a lower bound computed with the
Baseline's largest labelled count (shown as ">+x%").
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from core.names import display_name
from eval.curves import Curve, learning_curves
from eval.ledger_io import Run

CLS_LEVELS: tuple[float, ...] = (0.05, 0.04, 0.03, 0.02)
LOC_LEVELS: tuple[float, ...] = (0.75, 0.30, 0.15, 0.05)
RULES = ("stay", "first")
READS = ("step", "interpolate")


def samples_to_reach(
    n_labelled: np.ndarray, error: np.ndarray, level: float, rule: str = "stay", read: str = "step"
) -> float | None:
    """Labelled count at which ``error`` (T,) first gets (``"first"``) or stays (``"stay"``) <= ``level``.

    ``n_labelled`` (T,) increasing. NaN errors count as not within. Returns None if never reached.
    ``read``: ``"step"`` gives the count of the step found (Table I's reading); ``"interpolate"`` reads it
    on the straight line between the step before (outside the level) and the step found (within), which
    removes the rounding to a query step.
    """
    if rule not in RULES:
        raise ValueError(f"unknown crossing rule {rule!r}; known: {', '.join(RULES)}")
    if read not in READS:
        raise ValueError(f"unknown crossing reading {read!r}; known: {', '.join(READS)}")
    error = np.asarray(error, float)
    within = np.isfinite(error) & (error <= level + 1e-12)
    if not within.any():
        return None
    if rule == "first":
        i = int(np.argmax(within))
    else:
        # first index from which all later entries are within: one past the last outside entry
        outside = np.flatnonzero(~within)
        i = 0 if outside.size == 0 else int(outside[-1]) + 1
        if i >= within.size:
            return None
    if read == "step" or i == 0 or not np.isfinite(error[i - 1]):
        return float(n_labelled[i])
    # error[i-1] > level >= error[i]: the line between the two steps meets the level in between
    frac = (error[i - 1] - level) / (error[i - 1] - error[i])
    return float(n_labelled[i - 1] + frac * (n_labelled[i] - n_labelled[i - 1]))


def relative_error(curve_values: np.ndarray, task: str, full: float, two_sided: bool = False) -> np.ndarray:
    """Relative error of a curve (any shape) to the fully trained network's ``full`` value.

    task ``"cls"``: accuracy points ``full - acc``; ``"loc"``: ``(mse - full) / full``.
    """
    v = np.asarray(curve_values, float)
    if task == "cls":
        e = full - v
    elif task == "loc":
        if not full > 0:
            raise ValueError(f"mse_full must be > 0 for the localisation error, got {full}")
        e = (v - full) / full
    else:
        raise ValueError(f"unknown task {task!r} (cls or loc)")
    return np.abs(e) if two_sided else e


@dataclass(frozen=True)
class Crossing:
    """Table I cell: samples one strategy needs for one error level.

    n_mean: by the mean curve (None = not reached); n_repeats: by each repeat's curve;
    n_max: the largest labelled count the strategy has finished (for "not reached (> n_max)");
    saving: percent saved vs the Baseline by the mean curve (None if not computable);
    saving_is_bound: True if the Baseline did not reach the level (saving is a lower bound);
    at_last_step: reached (by the mean curve) only at the last common finished step, so not yet confirmed
    by a later step under the "stay" rule.
    """

    strategy: str
    task: str
    level: float
    n_mean: float | None
    n_repeats: tuple[float | None, ...]
    n_max: float
    saving: float | None = None
    saving_is_bound: bool = False
    at_last_step: bool = False

    @property
    def n_repeat_mean(self) -> float | None:
        """Mean of the per-repeat crossings if every repeat reached the level."""
        if not self.n_repeats or any(v is None for v in self.n_repeats):
            return None
        return float(np.mean(self.n_repeats))

    @property
    def n_repeat_std(self) -> float | None:
        if self.n_repeat_mean is None:
            return None
        return float(np.std(self.n_repeats))


def _saving(n_base: float | None, base_max: float, n: float | None) -> tuple[float | None, bool]:
    if n is None:
        return None, False
    if n_base is None:
        if base_max <= 0:
            return None, False
        return 100.0 * (base_max - n) / base_max, True
    return 100.0 * (n_base - n) / n_base, False


def crossings_for(
    curve: Curve,
    task: str,
    full: float,
    levels: Sequence[float],
    rule: str = "stay",
    two_sided: bool = False,
    read: str = "step",
) -> list[Crossing]:
    """Crossings of one strategy's curve (accuracy for ``cls``, mse for ``loc``) at ``levels``."""
    c = curve.restrict(curve.complete)
    n = c.n_labelled
    err_mean = relative_error(c.mean, task, full, two_sided)
    n_max = float(np.nanmax(curve.n_labelled)) if curve.n_labelled.size else 0.0
    out = []
    for lv in levels:
        n_mean = samples_to_reach(n, err_mean, lv, rule, read) if n.size else None
        per = []
        for i in range(curve.values.shape[0]):
            # each repeat on its own finished steps (not only the common ones)
            ok = np.isfinite(curve.values[i])
            e = relative_error(curve.values[i, ok], task, full, two_sided)
            per.append(samples_to_reach(curve.n_labelled[ok], e, lv, rule, read) if ok.any() else None)
        # found at the last step (with read='interpolate': anywhere past the step before it)
        last = n.size > 0 and n_mean is not None and (n.size == 1 or n_mean > float(n[-2]))
        out.append(
            Crossing(curve.strategy, task, float(lv), n_mean, tuple(per), n_max, at_last_step=bool(last))
        )
    return out


@dataclass(frozen=True)
class TableOne:
    """Table I: rows = strategies (paper order), columns = (task, level)."""

    cells: dict[str, list[Crossing]]  # strategy -> cls levels then loc levels
    cls_levels: tuple[float, ...]
    loc_levels: tuple[float, ...]
    rule: str
    two_sided: bool
    acc_full: float
    mse_full: float
    baseline: str | None
    repeats: dict[str, tuple[int, ...]] = field(default_factory=dict)  # strategy -> the repeats used
    in_progress: dict[str, tuple[int, ...]] = field(default_factory=dict)  # -> unfinished, left out

    def row_name(self, strategy: str) -> str:
        """The row's label: the display name, and with repeats left out, how many were used."""
        name = display_name(strategy)
        left = self.in_progress.get(strategy)
        if not left:
            return name
        used = self.repeats.get(strategy, ())
        return f"{name} ({len(used)} finished repeats; unfinished: {', '.join(f'r{r}' for r in left)})"


def table_one(
    run: Run,
    cls_levels: Sequence[float] = CLS_LEVELS,
    loc_levels: Sequence[float] = LOC_LEVELS,
    rule: str = "stay",
    two_sided: bool = False,
    baseline: str = "random",
    read: str = "step",
) -> TableOne:
    """Compute Table I of ``run`` (needs ``RUN/full/metrics.json`` with ``accuracy`` and ``mse``)."""
    if run.full_metrics is None:
        raise ValueError(f"{run.path}/full/metrics.json is missing: Table I needs the fully trained network")
    try:
        acc_full = float(run.full_metrics["accuracy"])
        mse_full = float(run.full_metrics["mse"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{run.path}/full/metrics.json: needs numeric 'accuracy' and 'mse' ({e})") from None
    acc = learning_curves(run, "accuracy")
    mse = learning_curves(run, "mse")
    cells: dict[str, list[Crossing]] = {}
    for s in acc:
        cells[s] = crossings_for(acc[s], "cls", acc_full, cls_levels, rule, two_sided, read)
        if s in mse:
            cells[s] += crossings_for(mse[s], "loc", mse_full, loc_levels, rule, two_sided, read)
    base = baseline if baseline in cells else None
    if base is not None:
        for s, row in cells.items():
            if s == base:
                continue
            new = []
            for cell, bcell in zip(row, cells[base]):
                sv, bound = _saving(bcell.n_mean, bcell.n_max, cell.n_mean)
                new.append(
                    Crossing(
                        cell.strategy,
                        cell.task,
                        cell.level,
                        cell.n_mean,
                        cell.n_repeats,
                        cell.n_max,
                        sv,
                        bound,
                        cell.at_last_step,
                    )
                )
            cells[s] = new
    used = {s: tuple(led.repeat for led in run.ledgers.get(s, [])) for s in cells}
    aside = {s: tuple(led.repeat for led in g) for s, g in run.in_progress.items() if s in cells and g}
    return TableOne(
        cells, tuple(cls_levels), tuple(loc_levels), rule, two_sided, acc_full, mse_full, base, used, aside
    )


def _fmt_n(v: float | None, n_max: float | None = None) -> str:
    if v is None:
        return "n.r." if n_max is None else f"n.r. (>{n_max:.0f})"
    return f"{v:.0f}"


def _fmt_saving(c: Crossing) -> str:
    if c.saving is None:
        return ""
    sign = "+" if c.saving >= 0 else "−"
    return f" ({'>' if c.saving_is_bound else ''}{sign}{abs(c.saving):.0f}%)"


def _pct(lv: float) -> str:
    return f"{100 * lv:g}%"


def table_one_markdown(t: TableOne, per_repeat: bool = False) -> str:
    """Table I as Markdown in the paper's layout; ``per_repeat`` adds each repeat's crossing."""
    head = (
        ["Relative error to the full-trained network"]
        + [f"Accuracy {_pct(v)}" for v in t.cls_levels]
        + [f"MSE {_pct(v)}" for v in t.loc_levels]
    )
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + [":---:"] * (len(head) - 1)) + "|",
    ]
    for s, row in t.cells.items():
        cells = []
        for c in row:
            txt = _fmt_n(c.n_mean, c.n_max) + ("*" if c.at_last_step else "") + _fmt_saving(c)
            if per_repeat:
                txt += "<br>" + " / ".join(_fmt_n(v) for v in c.n_repeats)
            cells.append(txt)
        # a strategy without an MSE curve gets empty loc cells
        cells += [""] * (len(head) - 1 - len(cells))
        lines.append(f"| {t.row_name(s)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table_one_html(t: TableOne, per_repeat: bool = False) -> str:
    """Table I as an HTML table with the paper's two header rows (task groups, then error levels)."""
    import html as _html

    nc, nl = len(t.cls_levels), len(t.loc_levels)
    out = [
        "<table><thead><tr><th></th>"
        f"<th colspan='{nc}'>Recognition accuracy (Classification)</th>"
        f"<th colspan='{nl}'>Mean Squared Error (Localization)</th></tr>",
        "<tr><th>Relative error to the full-trained network</th>"
        + "".join(f"<th>{_pct(v)}</th>" for v in t.cls_levels + t.loc_levels)
        + "</tr></thead><tbody>",
    ]
    # the paper sets the largest saving of each column in bold
    best = [
        max(
            (row[j].saving for row in t.cells.values() if j < len(row) and row[j].saving is not None),
            default=None,
        )
        for j in range(nc + nl)
    ]
    for s, row in t.cells.items():
        tds = []
        for j, c in enumerate(row):
            txt = _html.escape(_fmt_n(c.n_mean, c.n_max) + ("*" if c.at_last_step else ""))
            sv = _html.escape(_fmt_saving(c).strip())
            if sv:
                top = c.saving is not None and best[j] is not None and c.saving == best[j] and c.saving > 0
                txt += f" <b>{sv}</b>" if top else f" {sv}"
            if per_repeat:
                txt += "<br><small>" + _html.escape(" / ".join(_fmt_n(v) for v in c.n_repeats)) + "</small>"
            tds.append(f"<td>{txt}</td>")
        tds += ["<td></td>"] * (nc + nl - len(tds))
        out.append(f"<tr><td>{_html.escape(t.row_name(s))}</td>{''.join(tds)}</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def table_one_rows(t: TableOne) -> list[dict[str, object]]:
    """Table I in long form (one row per strategy x task x level), for CSV."""
    rows = []
    nrep = max((len(c.n_repeats) for row in t.cells.values() for c in row), default=0)
    for s, row in t.cells.items():
        for c in row:
            r: dict[str, object] = {
                "strategy": s,
                "name": display_name(s),
                "task": "classification" if c.task == "cls" else "localisation",
                "relative_error": c.level,
                "n_mean_curve": "" if c.n_mean is None else int(round(c.n_mean)),
                "reached": c.n_mean is not None,
                "reached_at_last_step": c.at_last_step,
                "n_max_finished": int(round(c.n_max)),
                "saving_percent": "" if c.saving is None else round(c.saving, 2),
                "saving_is_lower_bound": c.saving_is_bound,
                "repeats_used": len(t.repeats.get(s, c.n_repeats)),
                "n_repeat_mean": "" if c.n_repeat_mean is None else round(c.n_repeat_mean, 1),
                "n_repeat_std": "" if c.n_repeat_std is None else round(c.n_repeat_std, 1),
            }
            for i in range(nrep):
                v = c.n_repeats[i] if i < len(c.n_repeats) else None
                r[f"n_repeat_{i}"] = "" if v is None else int(round(v))
            r["rule"] = t.rule
            r["two_sided"] = t.two_sided
            rows.append(r)
    return rows


def to_csv(rows: list[dict[str, object]]) -> str:
    """Rows of dicts (same keys, first row's order) as CSV text."""
    if not rows:
        return ""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def rows_markdown(rows: list[dict[str, object]], floatfmt: str = ".4g") -> str:
    """Rows of dicts as a Markdown table."""
    if not rows:
        return "(empty)\n"
    keys = list(rows[0])

    def f(v: object) -> str:
        if isinstance(v, float):
            return "" if math.isnan(v) else format(v, floatfmt)
        return str(v)

    out = ["| " + " | ".join(keys) + " |", "|" + "|".join(["---"] * len(keys)) + "|"]
    out += ["| " + " | ".join(f(r.get(k, "")) for k in keys) + " |" for r in rows]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- strategies against the Baseline


def versus_baseline(
    acc: dict[str, Curve], mse: dict[str, Curve], baseline: str = "random"
) -> list[dict[str, object]]:
    """How often each strategy's mean curve is at least as good as the Baseline's, step by step.

    Compared: the query steps >= 1 that every repeat of both the strategy and the Baseline finished
    (step 0 is the shared initial labelled set, before any query). Per strategy: the number of steps,
    the share with mean accuracy >= the Baseline's and the mean difference in accuracy points, and the
    share with mean MSE of t <= the Baseline's and the mean relative MSE difference. Returns [] when
    the Baseline has no curve."""
    if baseline not in acc:
        return []
    rows: list[dict[str, object]] = []

    def common(a: Curve, b: Curve) -> tuple[np.ndarray, np.ndarray]:
        ja = {int(s): j for j, s in enumerate(a.steps) if a.complete[j] and s >= 1}
        jb = {int(s): j for j, s in enumerate(b.steps) if b.complete[j] and s >= 1}
        both = sorted(set(ja) & set(jb))
        return a.mean[[ja[s] for s in both]], b.mean[[jb[s] for s in both]]

    for name, c in acc.items():
        if name == baseline:
            continue
        a, b = common(c, acc[baseline])
        row: dict[str, object] = {
            "strategy": display_name(name),
            "steps compared": int(a.size),
            "accuracy >= Baseline (share of steps)": float(np.mean(a >= b)) if a.size else float("nan"),
            "mean accuracy difference (points)": float(np.mean(a - b)) if a.size else float("nan"),
        }
        if name in mse and baseline in mse:
            m, mb = common(mse[name], mse[baseline])
            ok = m.size > 0
            row["MSE <= Baseline (share of steps)"] = float(np.mean(m <= mb)) if ok else float("nan")
            row["mean relative MSE difference"] = float(np.mean((m - mb) / mb)) if ok else float("nan")
        rows.append(row)
    return rows


# ---------------------------------------------------------------- Table II: proposal recall


def table_two_rows(recall: dict) -> list[dict[str, object]]:
    """Table II from ``frustal recall --json`` output: one row per measure, one column per class."""
    classes = recall.get("classes")
    if not isinstance(classes, dict) or not classes:
        raise ValueError("recall JSON has no 'classes' object")
    measures = [
        ("recall", "Recall"),
        ("precision", "Precision"),
        ("mean_best_iou", "Mean best IoU"),
        ("n_gt", "Ground-truth objects"),
        ("n_proposals", "Proposals"),
    ]
    rows = []
    for key, label in measures:
        if not any(key in v for v in classes.values() if isinstance(v, dict)):
            continue
        r: dict[str, object] = {"": label}
        for name, v in classes.items():
            x = v.get(key) if isinstance(v, dict) else None
            r[name] = (
                "" if x is None else (round(float(x), 3) if key not in ("n_gt", "n_proposals") else int(x))
            )
        rows.append(r)
    return rows
