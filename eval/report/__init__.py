"""``frustal report RUN``: the paper's tables and figures from a run folder, as PNG, CSV, Markdown and one
HTML page that shows the PNG figures beside it (relative links: the folder can move as a whole).

What is made, and when it is skipped (with a note in the report instead of an error):

- Fig. 3 learning curves (accuracy, MSE of t vs labelled samples) of every strategy, with the fully trained
  network as a dashed line; plus per-class accuracy curves (not in the paper, same data).
- Table I (needs ``full/metrics.json``), by the mean curve and per repeat, CSV + Markdown.
- Strategies against the Baseline step by step (not in the paper): the share of query steps at which a
  strategy's mean accuracy is >= the Baseline's (MSE <=), the measure of the project's quality targets.
- Fig. 4 calibration (Softmax / MC-dropout / Ensemble + Entropy runs), the calibration error and ECE.
- Fig. 5 class distribution of the queries of Ensemble + Entropy vs Baseline.
- Fig. 6 sparsification error curve (Ensemble + Entropy) and error sums.
- Fig. 7 Ensemble + Entropy vs Baseline for the pretrained-proposal setting (this run if its setting is
  ``pretrained``, or a second run given with ``--pretrained-run``).
- Table II proposal recall from ``RUN/recall.json`` (or the pretrained run's).
- Labelling cost (a run a person labels): samples, boxes, frames touched and minutes (`eval.labelling`).

Works on a run in progress: only finished steps (a ``steps`` row exists) are read.

Where each part lives: `eval.report.build` (`SECTIONS`, the builders in page order, and `build_report`);
the builders in `overview` (summary, progress, labelling cost, Table II, compute), `learning` (Fig. 3,
Table I and its savings, against the Baseline, per class, Fig. 7), `uncertainty` (Fig. 4, Fig. 6) and
`queries` (Fig. 5, the IoU breakdown); what they return (`Section`, `Table`, `RowTable`) and read
(`ReportOptions`, `ReportContext`) in `document`; both renderings in `render`.
"""

from eval.report.build import SECTIONS, SectionBuilder, build_report
from eval.report.document import ReportContext, ReportOptions, RowTable, Section, Table

__all__ = [
    "SECTIONS",
    "ReportContext",
    "ReportOptions",
    "RowTable",
    "Section",
    "SectionBuilder",
    "Table",
    "build_report",
]
