"""The display names of strategies (``"mc-entropy"`` -> ``"MC-dropout + Entropy"``), once: the active loop
names its strategies with them and the report, which reads ledgers without importing ``active``, too."""

from __future__ import annotations

ESTIMATOR_NAMES: dict[str, str] = {"softmax": "Softmax", "mc": "MC-dropout", "ensemble": "Ensemble"}
QUERY_NAMES: dict[str, str] = {
    "entropy": "Entropy",
    "mi": "MI",
    "margin": "Margin",
    "varratio": "Variation ratio",
    "badge": "BADGE",
    "location": "Location",
    "entropy-location": "Entropy + Location",
}


def display_name(strategy: str) -> str:
    """The paper's name of a strategy: ``"random"`` -> ``"Baseline"``, ``"<estimator>-<query>"`` ->
    ``"<Estimator> + <Query>"``. Names of unknown estimators or queries (user plug-ins) come back
    unchanged."""
    if strategy == "random":
        return "Baseline"
    est, _, query = strategy.partition("-")
    if est in ESTIMATOR_NAMES and query in QUERY_NAMES:
        return f"{ESTIMATOR_NAMES[est]} + {QUERY_NAMES[query]}"
    return strategy
