"""Are two runs identical? Compares two run folders' ledgers table by table, and their fully trained
references' metrics, and prints a verdict.

Every ``RUN/ledgers/<cell>.sqlite`` of either run is read read-only; a cell in one run only is a
difference. In each ledger every table is compared row for row (rows keyed by the table's primary key, so
their order on disk does not matter); the ``arrays`` table's blobs (``np.save`` bytes) byte for byte, each
(step, name) reported by its shape and dtype when it differs. The clock is not a result: the timing
columns (``train_seconds``, ``score_seconds``, ``finished_at``, and ``label_times.seconds``) are left out
unless ``--timing``. ``RUN/full/metrics.json`` is compared key by key, its ``train_seconds`` aside.

Results are reproducible for the same seed, data and torch thread count (``docs/contracts.md``), so two
runs of one grid with the same ``--threads`` must compare identical.

    python benchmarks/compare_ledgers.py RUN_A RUN_B [--timing] [--show N]

Exit status 0: identical; 1: different; 2: a folder is not a run.
"""

from __future__ import annotations

import argparse
import io
import json
import sqlite3
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

#: columns that record the clock, not the computation: (table, column)
TIMING = {("steps", "train_seconds"), ("steps", "score_seconds"), ("steps", "finished_at")}
TIMING_TABLE_COLUMNS = {("label_times", "seconds")}
FULL_TIMING = {"train_seconds"}

Row = tuple[object, ...]


def read_ledger(path: Path, timing: bool = False) -> dict[str, tuple[list[str], dict[Row, Row]]]:
    """Every table of a ledger: {table: (columns, {primary key: the other values})}; timing columns left
    out unless `timing`. A table without a declared key is keyed by its whole row."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        out: dict[str, tuple[list[str], dict[Row, Row]]] = {}
        names = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name")]
        for t in names:
            info = con.execute(f"PRAGMA table_info({t})").fetchall()  # (cid, name, type, notnull, dflt, pk)
            drop = set() if timing else {c for tt, c in TIMING | TIMING_TABLE_COLUMNS if tt == t}
            cols = [r[1] for r in info if r[1] not in drop]
            key = [r[1] for r in sorted(info, key=lambda r: r[5]) if r[5] > 0] or cols
            rest = [c for c in cols if c not in key]
            rows: dict[Row, Row] = {}
            sql = f"SELECT {', '.join(key + rest) or '*'} FROM {t}"
            for row in con.execute(sql):
                rows[tuple(row[: len(key)])] = tuple(row[len(key) :])
            out[t] = (key + rest, rows)
        return out
    finally:
        con.close()


def _describe_blob(b: object) -> str:
    if not isinstance(b, bytes):
        return repr(b)
    try:
        a = np.load(io.BytesIO(b), allow_pickle=False)
        return f"{a.dtype}{list(a.shape)}, {len(b)} bytes"
    except Exception:  # not an np.save payload: its size only
        return f"{len(b)} bytes"


def _differing_arrays(key: Row, a: Row, b: Row) -> str:
    """An ``arrays`` row (step, name) that differs: where its values part first."""
    da, db = a[0], b[0]
    note = f"{_describe_blob(da)} vs {_describe_blob(db)}"
    try:
        xa, xb = (np.load(io.BytesIO(d), allow_pickle=False) for d in (da, db))  # type: ignore[arg-type]
        if xa.shape == xb.shape and xa.dtype == xb.dtype:
            ne = np.flatnonzero(~((xa == xb) | (np.isnan(xa) & np.isnan(xb))).ravel())
            if ne.size:
                diff = np.abs(xa.astype(np.float64) - xb.astype(np.float64)).ravel()
                note += f"; {ne.size} of {xa.size} values differ, max |diff| {np.nanmax(diff[ne]):.3g}"
            else:
                note += "; same values, other bytes"
    except Exception:  # not arrays of numbers: the description says enough
        pass
    return f"arrays {key}: {note}"


def compare_tables(
    a: dict[str, tuple[list[str], dict[Row, Row]]], b: dict[str, tuple[list[str], dict[Row, Row]]]
) -> tuple[list[str], int]:
    """Differences between two ledgers read by `read_ledger` (one line each), and the rows compared."""
    diffs: list[str] = []
    n = 0
    for t in sorted(set(a) | set(b)):
        if t not in a or t not in b:
            diffs.append(f"table {t}: only in {'the first' if t in a else 'the second'}")
            continue
        (cols_a, rows_a), (cols_b, rows_b) = a[t], b[t]
        if cols_a != cols_b:
            diffs.append(f"table {t}: columns {cols_a} vs {cols_b}")
            continue
        for key in sorted(set(rows_a) | set(rows_b), key=repr):
            n += 1
            if key not in rows_a or key not in rows_b:
                diffs.append(f"{t} {key}: only in {'the first' if key in rows_a else 'the second'}")
            elif rows_a[key] != rows_b[key]:
                if t == "arrays":
                    diffs.append(_differing_arrays(key, rows_a[key], rows_b[key]))
                else:
                    k = len(cols_a) - len(rows_a[key])
                    cells = [
                        f"{c} {x!r} vs {y!r}"
                        for c, x, y in zip(cols_a[k:], rows_a[key], rows_b[key])
                        if x != y
                    ]
                    diffs.append(f"{t} {key}: " + "; ".join(cells))
    return diffs, n


def compare_full(run_a: Path, run_b: Path) -> list[str] | None:
    """The fully trained references' metrics, key by key (None: neither run has one)."""
    pa, pb = (r / "full" / "metrics.json" for r in (run_a, run_b))
    if not pa.is_file() and not pb.is_file():
        return None
    if not pa.is_file() or not pb.is_file():
        return [f"full/metrics.json: only in {run_a if pa.is_file() else run_b}"]
    ma, mb = (json.loads(p.read_text()) for p in (pa, pb))
    keys = sorted((set(ma) | set(mb)) - FULL_TIMING)
    return [f"full/metrics.json {k}: {ma.get(k)!r} vs {mb.get(k)!r}" for k in keys if ma.get(k) != mb.get(k)]


def compare_runs(run_a: Path, run_b: Path, timing: bool = False) -> tuple[dict[str, list[str]], str]:
    """{what: its differences} for every ledger (by cell name) and ``full``, and a one-line summary."""
    found: dict[str, list[str]] = {}
    la, lb = ({p.stem: p for p in (r / "ledgers").glob("*.sqlite")} for r in (run_a, run_b))
    rows = 0
    for cell in sorted(set(la) | set(lb)):
        if cell not in la or cell not in lb:
            found[cell] = [f"ledger only in {run_a if cell in la else run_b}"]
            continue
        found[cell], n = compare_tables(read_ledger(la[cell], timing), read_ledger(lb[cell], timing))
        rows += n
    full = compare_full(run_a, run_b)
    if full is not None:
        found["full"] = full
    what = f"{len(set(la) | set(lb))} ledgers, {rows} rows" + (
        ", the full reference" if full is not None else ""
    )
    return found, what


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_a", type=Path)
    ap.add_argument("run_b", type=Path)
    ap.add_argument("--timing", action="store_true", help="compare the timing columns too")
    ap.add_argument("--show", type=int, default=10, help="differences shown per ledger (default 10)")
    args = ap.parse_args(argv)
    for r in (args.run_a, args.run_b):
        if not (r / "ledgers").is_dir():
            print(f"{r}: not a run folder (no ledgers/)", file=sys.stderr)
            return 2
    found, what = compare_runs(args.run_a, args.run_b, args.timing)
    for name, diffs in found.items():
        print(f"{name}: {'identical' if not diffs else f'{len(diffs)} differences'}")
        for d in diffs[: args.show]:
            print(f"    {d}")
        if len(diffs) > args.show:
            print(f"    ... {len(diffs) - args.show} more")
    n_diff = sum(len(d) for d in found.values())
    clock = "" if args.timing else " (timing columns aside)"
    if n_diff:
        print(f"DIFFERENT: {n_diff} differences in {what}{clock}")
        return 1
    print(f"IDENTICAL: {what}{clock}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
