"""Evaluation of active-learning runs: the paper's measures, Table I / II, Fig. 3-7, and the report.

eval/ reads what the other stages write (the run folder and its SQLite ledgers, see docs/contracts.md)
and never imports the active loop. Modules: `ledger_io` (reading), `curves` (learning curves over
repeats), `tables` (Table I, Table II), `calibration` (Fig. 4), `sparsification` (Fig. 6), `classdist`
(Fig. 5), `plots` (PNG figures), `report` (``frustal report``), `cli`.
"""
