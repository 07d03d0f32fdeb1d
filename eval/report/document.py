"""What a report section is made of: its text, figures, tables and the files it wrote, as small typed
structures that `eval.report.render` turns into HTML and Markdown; and the inputs every section builder
reads (`ReportOptions`, `ReportContext`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from core.io import write_text
from eval import calibration as cal
from eval import plots
from eval.ledger_io import Run


@dataclass(frozen=True)
class ReportOptions:
    """Knobs of the report (defaults follow the paper; see the modules' docstrings)."""

    rule: str = "stay"
    two_sided: bool = False
    n_bins: int = 10
    calibration_mode: str = "all"
    min_bin_count: int = cal.MIN_COUNT
    calibration_steps: tuple[int, ...] | None = None
    sparsification_step: int | None = None
    focus: str = "ensemble-entropy"
    baseline: str = "random"
    pretrained_run: Path | None = None
    dpi: int = plots.DPI
    extend: tuple[Path, ...] = ()  # runs whose longer ledgers replace this run's (`extend_run`)
    read: str = "step"  # Table I's crossing between steps: at the step, or "interpolate"
    # runs of the same profile on independent data sets: each (RUN, its extensions...)
    replicates: tuple[tuple[Path, ...], ...] = ()
    n_boot: int = 2000  # bootstrap resamples of the savings' intervals


@dataclass(frozen=True)
class ReportContext:
    """What a section builder reads: the run (its extensions applied), the output folder, the options,
    the second setting's run (``--pretrained-run``) and the replicate runs on other data sets."""

    run: Run
    out: Path
    opt: ReportOptions
    pretrained: Run | None = None
    replicates: tuple[Run, ...] = ()


@dataclass(frozen=True)
class Table:
    """A captioned table as Markdown; `html`, where given, is what the HTML page shows instead of the
    Markdown's plain conversion (Table I's marked cells)."""

    caption: str
    markdown: str
    html: str | None = None


@dataclass(frozen=True)
class RowTable:
    """A captioned table of rows (one dict a row; the first row's keys are the columns)."""

    caption: str
    rows: list[dict[str, object]]


@dataclass
class Section:
    """One heading of the report: paragraphs (plain text, escaped on output), figures (PNG paths), tables
    in order, and the other files it wrote (CSV, Markdown), all under the report folder."""

    title: str
    text: list[str] = field(default_factory=list)
    images: list[Path] = field(default_factory=list)
    tables: list[Table | RowTable] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)


def save_text(path: Path, text: str) -> Path:
    """Write a report file atomically (`core.io.write_text`); return its path (for `Section.files`)."""
    write_text(path, text)
    return path
