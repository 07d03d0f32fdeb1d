"""Active learning for the frustum ConvNet (Feng et al., IV 2019, Alg. 1, Sec. III-C, IV-A).

- `active.estimators`: uncertainty estimators, one contract: ``predict_samples(maps) -> probs (N, C, S)``
  with S the stochastic samples (1 for a single softmax, T MC-dropout passes, E ensemble members).
- `active.queries`: query functions scoring from ``probs`` (entropy, mutual information, random, margin,
  variation ratio); higher score = queried first.
- `active.ledger`: the SQLite ledger of one run (schema in ``docs/contracts.md``).
- `active.loop`: the loop of Alg. 1 on sample stores; `active.annotators`: simulated and file-based people.
- `active.stores`: the two settings (registered, `SETTINGS`) and their sample stores (built once per run);
  `active.reference`: the fully trained reference; `active.grid`: the run folder and running the grid;
  `active.cells`: a cell (strategy x repeat, or the reference), its lock and its job; `active.executors`:
  what runs the cells (registry: `pool`, `ray`, another package's).
- `active.cli`: ``frustal active``.

Torch is imported only by the modules that train or predict (estimators, loop, reference, cells).
"""

from active.queries import QUERIES, get_query, score

__all__ = ["QUERIES", "get_query", "score"]
