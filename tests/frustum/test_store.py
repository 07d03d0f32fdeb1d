"""The sample store: round trip, validation, atomic writes (a killed writer leaves nothing loadable)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from frustum.store import FILES, StoreWriter, empty_table, open_store, write_store

META = {"class_names": ["A", "B"], "background": None, "normalisers": {"w_max": 3.0}, "context": 1}


def _arrays(n: int, S: int = 8):
    rng = np.random.default_rng(n)
    maps = rng.uniform(0, 1, size=(n, 2, S, S)).astype(np.float32)
    targets = rng.uniform(0, 1, size=(n, 4)).astype(np.float32)
    labels = rng.integers(0, 2, size=n)
    table = empty_table(n)
    table["frame_id"] = [f"{i:06d}" for i in range(n)]
    table["n_points"] = np.arange(n)
    return maps, targets, labels, table


def test_round_trip_memmap_and_subset(tmp_path: Path) -> None:
    maps, targets, labels, table = _arrays(5)
    write_store(tmp_path / "s", maps, targets, labels, table, META)
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == sorted(FILES)
    assert [p.name for p in tmp_path.iterdir()] == ["s"]  # no temporary folder left behind
    st = open_store(tmp_path / "s")
    assert len(st) == 5 and st.size == 8 and st.class_names == ("A", "B") and st.background is None
    assert isinstance(st.maps, np.memmap) and st.maps.dtype == np.float16
    np.testing.assert_array_equal(st.maps, maps.astype(np.float16))
    np.testing.assert_array_equal(st.targets, targets)
    assert st.labels.dtype == np.int64 and st.labels.tolist() == labels.tolist()
    assert st.table["frame_id"].tolist() == table["frame_id"].tolist()
    assert np.isnan(st.table["distance"]).all() and (st.table["gt_index"] == -1).all()
    sub = st.subset([3, 1])
    assert len(sub) == 2 and not isinstance(sub.maps, np.memmap)
    assert sub.table["n_points"].tolist() == [3, 1]
    np.testing.assert_array_equal(sub.maps, st.maps[[3, 1]])
    assert len(st.subset(st.labels == 0)) == int((labels == 0).sum())


def test_empty_store(tmp_path: Path) -> None:
    write_store(tmp_path / "e", np.zeros((0, 2, 4, 4)), np.zeros((0, 4)), np.zeros(0), empty_table(0), META)
    st = open_store(tmp_path / "e")
    assert len(st) == 0 and st.maps.shape == (0, 2, 4, 4)


def test_exists_and_overwrite(tmp_path: Path) -> None:
    write_store(tmp_path / "s", *_arrays(2), META)
    with pytest.raises(FileExistsError, match="exists"):
        write_store(tmp_path / "s", *_arrays(3), META)
    write_store(tmp_path / "s", *_arrays(3), META, overwrite=True)
    assert len(open_store(tmp_path / "s")) == 3
    assert [p.name for p in tmp_path.iterdir()] == ["s"]


def test_bad_stores_are_named_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no sample store"):
        open_store(tmp_path / "missing")
    write_store(tmp_path / "s", *_arrays(3), META)
    (tmp_path / "s" / "meta.json").unlink()
    with pytest.raises(FileNotFoundError, match="meta.json is missing"):
        open_store(tmp_path / "s")
    write_store(tmp_path / "t", *_arrays(3), META)
    np.save(tmp_path / "t" / "labels.npy", np.zeros(2, dtype=np.int64))
    with pytest.raises(ValueError, match="maps.npy: shape"):
        open_store(tmp_path / "t")
    write_store(tmp_path / "u", *_arrays(3), META)
    meta = json.loads((tmp_path / "u" / "meta.json").read_text())
    del meta["normalisers"]
    (tmp_path / "u" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="'normalisers' is missing"):
        open_store(tmp_path / "u")
    maps, targets, labels, table = _arrays(3)
    with pytest.raises(ValueError, match="rows"):
        write_store(tmp_path / "v", maps, targets[:2], labels, table, META)
    assert not (tmp_path / "v").exists()
    assert not list(tmp_path.glob(".v.tmp-*"))  # a failed write removes its temporary folder


_KILLED_WRITER = """
import os, signal, sys
import numpy as np
from frustum.store import StoreWriter
w = StoreWriter(sys.argv[1], 8, overwrite=True)
w.append_maps(np.ones((4, 2, 8, 8)))
os.kill(os.getpid(), signal.SIGKILL)  # dies before close(): nothing may be published
"""


def test_killed_writer_leaves_nothing_that_loads(tmp_path: Path) -> None:
    target = tmp_path / "s"
    write_store(target, *_arrays(2), META)  # an older store that the killed run was replacing
    r = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(target)], capture_output=True)
    assert r.returncode == -signal.SIGKILL
    stale = list(tmp_path.glob(".s.tmp-*"))
    assert len(stale) == 1 and not (stale[0] / "meta.json").exists()
    assert len(open_store(target)) == 2  # the old store is intact
    with pytest.raises(FileNotFoundError):
        open_store(stale[0])
    # the next writer removes the dead writer's folder
    write_store(target, *_arrays(3), META, overwrite=True)
    assert len(open_store(target)) == 3 and not list(tmp_path.glob(".s.tmp-*"))


_KILLED_EXTRACT = """
import os, signal, sys
import proposals
from proposals.gt import GroundTruthSource

class Killer:
    name = "killer"
    needs_image = False

    def __init__(self):
        self.n, self.gt = 0, GroundTruthSource()

    def propose(self, frame):
        self.n += 1
        if self.n == 3:
            os.kill(os.getpid(), signal.SIGKILL)  # a killed extract, mid-way through the frames
        return self.gt.propose(frame)

proposals.register_source("killer", lambda arg=None, **kw: Killer())
from frustal.cli import main
sys.exit(main(["extract", sys.argv[1], "--proposals", "killer", "--out", sys.argv[2]] + sys.argv[3:]))
"""


def test_killed_extract_leaves_no_store(tmp_path: Path, kitti_sample: Path) -> None:
    out = tmp_path / "store"
    script = tmp_path / "kill.py"
    script.write_text(textwrap.dedent(_KILLED_EXTRACT))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(
        [sys.executable, str(script), str(kitti_sample), str(out)], env=env, capture_output=True, text=True
    )
    assert r.returncode == -signal.SIGKILL, r.stderr
    assert not out.exists()
    with pytest.raises(FileNotFoundError):
        open_store(out)
    assert len(list(tmp_path.glob(".store.tmp-*"))) == 1  # the half-written folder, never a store


def test_writer_rejects_bad_maps(tmp_path: Path) -> None:
    with StoreWriter(tmp_path / "w", 8) as w:
        with pytest.raises(ValueError, match=r"\(k,2,8,8\)"):
            w.append_maps(np.zeros((1, 2, 8, 7)))
    assert not (tmp_path / "w").exists() and not list(tmp_path.glob(".w.tmp-*"))


def test_preview_choice_spreads_over_point_counts(tmp_path: Path) -> None:
    from frustum.preview import choose_samples

    maps, targets, labels, table = _arrays(20)
    labels[:] = 0
    labels[15:] = 1
    table["empty"][0] = True
    write_store(tmp_path / "s", maps, targets, labels, table, META)
    st = open_store(tmp_path / "s")
    got = choose_samples(st, 4)
    # class A: samples 1..14 (0 is empty); n_points = index: densest first, evenly spaced ranks
    assert got["A"].tolist() == [14, 10, 5, 1]
    assert got["B"].tolist() == [19, 18, 16, 15]  # 5 samples, ranks 0 1 3 4: densest and sparsest kept
    rnd = choose_samples(st, 4, seed=1, pick="random")
    assert len(rnd["A"]) == 4 and 0 not in rnd["A"] and set(rnd["A"]) <= set(range(1, 15))
    with pytest.raises(ValueError, match="pick"):
        choose_samples(st, 4, pick="best")
