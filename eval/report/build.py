"""The report's table of contents, `SECTIONS` (section builders in page order), and `build_report`, which
runs them over a run folder and renders the result (`eval.report.render`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from eval.ledger_io import Run, extend_run, load_run
from eval.report.document import ReportContext, ReportOptions, Section
from eval.report.learning import (
    fig3_sections,
    per_class_sections,
    savings_sections,
    second_setting_sections,
    table_one_sections,
    versus_baseline_sections,
)
from eval.report.overview import (
    compute_sections,
    labelling_sections,
    recall_sections,
    status_sections,
    summary_sections,
)
from eval.report.queries import class_distribution_sections
from eval.report.render import write_report
from eval.report.uncertainty import calibration_sections, sparsification_sections

#: A section builder: the report's inputs -> its sections (none where it does not apply). Each writes its
#: own figures and files under ``ctx.out`` and says in its text what it skipped and why.
SectionBuilder = Callable[[ReportContext], list[Section]]

#: The report's sections in page order; a new section is one more builder here.
SECTIONS: tuple[SectionBuilder, ...] = (
    summary_sections,
    labelling_sections,
    fig3_sections,
    table_one_sections,
    savings_sections,
    versus_baseline_sections,
    per_class_sections,
    calibration_sections,
    class_distribution_sections,
    sparsification_sections,
    second_setting_sections,
    recall_sections,
    compute_sections,
    status_sections,
)


def _load_extended(group: tuple[Path, ...]) -> Run:
    """The first run of ``group`` with the longer ledgers of the others (`extend_run`)."""
    run = load_run(group[0])
    for other in group[1:]:
        run = extend_run(run, load_run(other))
    return run


def build_report(
    run_dir: Path | str,
    out: Path | str | None = None,
    options: ReportOptions | None = None,
    sections: Sequence[SectionBuilder] = SECTIONS,
) -> Path:
    """Write the report of ``run_dir`` into ``out`` (default ``RUN/report``): every builder of
    ``sections``, in order, then ``report.md`` and ``report.html``; return the HTML page's path."""
    opt = options or ReportOptions()
    run = _load_extended((Path(run_dir), *opt.extend))
    out = Path(out) if out is not None else run.path / "report"
    out.mkdir(parents=True, exist_ok=True)
    ctx = ReportContext(
        run=run,
        out=out,
        opt=opt,
        pretrained=load_run(opt.pretrained_run) if opt.pretrained_run is not None else None,
        replicates=tuple(_load_extended(group) for group in opt.replicates),
    )
    built = [sec for builder in sections for sec in builder(ctx)]
    return write_report(ctx, built)
