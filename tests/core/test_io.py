"""core.io: the atomic write publishes whole files only, and the JSON encoder takes numpy values."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from core.io import (
    LinkRefused,
    atomic_path,
    json_types,
    refuse_links_below,
    remove_stale_temporaries,
    write_atomic,
    write_json,
    write_text,
)


def test_write_json_encodes_numpy_and_paths(tmp_path: Path) -> None:
    obj = {"a": np.int64(3), "b": np.float32(0.5), "c": np.arange(3), "p": Path("x/y"), "t": (1, 2)}
    write_json(tmp_path / "o.json", obj, newline=True)
    text = (tmp_path / "o.json").read_text()
    assert text.endswith("}\n")
    assert json.loads(text) == {"a": 3, "b": 0.5, "c": [0, 1, 2], "p": "x/y", "t": [1, 2]}
    assert json_types(obj) == json.loads(text)
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        write_json(tmp_path / "bad.json", {"x": object()})
    assert not (tmp_path / "bad.json").exists()


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "f.txt"
    write_text(target, "old")

    def broken(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        write_atomic(target, broken)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]


def test_temporary_keeps_the_suffix_and_may_live_elsewhere(tmp_path: Path) -> None:
    (tmp_path / "partial").mkdir()
    with atomic_path(tmp_path / "out" / "a.png", tmp_dir=tmp_path / "partial", fsync=False) as tmp:
        assert tmp.parent == tmp_path / "partial" and tmp.suffix == ".png"
        tmp.write_bytes(b"png")
    assert (tmp_path / "out" / "a.png").read_bytes() == b"png"
    assert list((tmp_path / "partial").iterdir()) == []


def test_writes_are_not_redirected_by_links(tmp_path: Path) -> None:
    # the probe: a link planted at an answer's target was written through to what it names
    elsewhere = tmp_path / "elsewhere.txt"
    elsewhere.write_text("theirs")
    run = tmp_path / "run"
    (run / "step_001").mkdir(parents=True)
    (run / "step_001" / "950.json").symlink_to(elsewhere)
    with pytest.raises(LinkRefused, match="950.json: is a symbolic link"):
        write_text(run / "step_001" / "950.json", "mine", within=run)
    assert elsewhere.read_text() == "theirs" and (run / "step_001" / "950.json").is_symlink()
    # a linked folder below the run folder is refused too ...
    (tmp_path / "other").mkdir()
    (run / "step_002").symlink_to(tmp_path / "other", target_is_directory=True)
    with pytest.raises(LinkRefused, match="step_002: a symbolic link inside"):
        write_text(run / "step_002" / "1.json", "mine", within=run)
    assert list((tmp_path / "other").iterdir()) == []
    # ... but the run folder itself may be a link (a run kept on another disk)
    (tmp_path / "linked").symlink_to(run, target_is_directory=True)
    write_text(tmp_path / "linked" / "step_001" / "951.json", "mine", within=tmp_path / "linked")
    assert (run / "step_001" / "951.json").read_text() == "mine"
    with pytest.raises(LinkRefused, match="linked: a symbolic link inside"):
        refuse_links_below(tmp_path)


def test_temporaries_are_unpredictable_and_created_exclusively(tmp_path: Path) -> None:
    names = set()
    for _ in range(3):
        with atomic_path(tmp_path / "a.json", fsync=False) as tmp:
            assert tmp.name.startswith(f".a.tmp-{os.getpid()}-") and tmp.suffix == ".json"
            names.add(tmp.name)
            tmp.write_text("{}")
    assert len(names) == 3  # 64 random bits a name: a planted link cannot wait under the next one


def test_a_killed_writers_temporaries_are_removed_not_a_running_ones(tmp_path: Path) -> None:
    import subprocess
    import sys

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    pid = int(dead.stdout)
    (tmp_path / "crops").mkdir()
    stale = tmp_path / "crops" / f".5.tmp-{pid}-0123456789abcdef.png"
    mine = tmp_path / f".answers.tmp-{os.getpid()}-0123456789abcdef.csv"
    kept = [tmp_path / "5.png", tmp_path / ".hidden.tmp-x.png", mine]
    for p in [stale, *kept]:
        p.write_bytes(b"x")
    assert remove_stale_temporaries(tmp_path) == [stale]
    assert all(p.exists() for p in kept) and not stale.exists()
