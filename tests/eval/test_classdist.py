"""eval.classdist: a ledger without a pool table is left out of the class distribution; a damaged one is
an error naming it, not a repeat silently missing from the figure."""

from __future__ import annotations

import pytest
from eval_fakerun import create_ledger, write_step

from eval.classdist import _mean_fraction
from eval.ledger_io import Ledger


def _ledger(path, pool: str = "good") -> Ledger:
    con = create_ledger(path, "random", int(path.stem[-1]))
    with con:
        con.executemany("INSERT INTO pool VALUES (?, ?, ?)", [(0, 0, 0), (1, 1, 0), (2, 0, 1), (3, 1, None)])
    write_step(con, 0, 2, 0.5, 0.1)
    write_step(con, 1, 3, 0.6, 0.1)
    if pool == "none":
        con.execute("DROP TABLE pool")
    elif pool == "damaged":
        con.execute("ALTER TABLE pool RENAME COLUMN labelled_step TO step_of_label")
    con.commit()
    con.close()
    return Ledger(path)


def test_a_damaged_ledger_is_named_one_without_a_pool_left_out(tmp_path):
    good = _ledger(tmp_path / "random__r0.sqlite")
    steps, frac, counts = _mean_fraction([good, _ledger(tmp_path / "random__r1.sqlite", "none")], 2)
    assert steps.tolist() == [1] and counts.tolist() == [1.0, 1.0]  # the good ledger's alone
    assert frac[:, 0].tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match="random__r2.sqlite: no such column"):
        _mean_fraction([good, _ledger(tmp_path / "random__r2.sqlite", "damaged")], 2)
