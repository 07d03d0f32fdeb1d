"""`frustal active --help` names every strategy it accepts, from the registries."""

from __future__ import annotations

import argparse
import re

import numpy as np

from active.cli import configure_active, strategy_names
from active.queries import QUERIES, QuerySpec, parse_strategy


def _help() -> str:
    parser = argparse.ArgumentParser(prog="frustal active")
    configure_active(parser)
    # argparse wraps the text, at hyphens too: join the lines back
    return re.sub(r"-\s+", "-", " ".join(parser.format_help().split()))


def test_help_lists_every_strategy_it_accepts() -> None:
    names = strategy_names()
    assert {"random", "ensemble-entropy", "ensemble-mi", "ensemble-badge", "mc-mi"} <= set(names)
    assert "softmax-mi" not in names  # a single softmax has no samples for mutual information
    text = _help()
    for name in names:
        assert parse_strategy(name).name == name
        assert re.search(rf"[ ,:]{re.escape(name)}[,( ]", text), name


def test_a_query_registered_later_is_listed() -> None:
    QUERIES.register("helptest", QuerySpec("helptest", lambda probs, rng: np.zeros(len(probs))))
    try:
        assert "ensemble-helptest" in strategy_names()
        assert "ensemble-helptest" in _help()
    finally:
        QUERIES.unregister("helptest")
    assert "ensemble-helptest" not in _help()
