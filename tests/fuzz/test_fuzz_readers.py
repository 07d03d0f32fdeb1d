"""Property-based fuzzing of every reader that takes a file, and of the labelling API's JSON.

The property, for any bytes: the reader parses them, or raises frustal's own error (a ValueError such as
`kitti.KittiFormatError`, or an OSError) naming the file; no other exception escapes and nothing is
written. The default run is bounded (a few dozen inputs a reader); ``-m slow`` runs `SLOW_EXAMPLES` a
reader (over 10,000 in all).
"""

from __future__ import annotations

import json
import os
import shutil
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

DEFAULT_EXAMPLES = 40
SLOW_EXAMPLES = 1200
GENERATED: Counter[str] = Counter()
"""reader -> inputs generated in this test run (conftest.py prints the count at the end)."""
RUNS = [
    pytest.param(DEFAULT_EXAMPLES, id="bounded"),
    pytest.param(SLOW_EXAMPLES, id="long", marks=pytest.mark.slow),
]

CALIB = (
    "P0: 7.07e+02 0 6.04e+02 0 0 7.07e+02 1.80e+02 0 0 0 1 0\n"
    "P2: 7.07e+02 0 6.04e+02 4.57e+01 0 7.07e+02 1.80e+02 -3.4e-01 0 0 1 4.98e-03\n"
    "R0_rect: 0.9999 0.0098 -0.0074 -0.0098 0.9999 -0.0043 0.0074 0.0042 1\n"
    "Tr_velo_to_cam: 0.0075 -0.9999 -0.0006 -0.0040 0.0148 0.0007 -0.9998 -0.0763 0.9998 0.0075 0.0148 "
    "-0.2718\n"
)
LABEL = (
    "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
    "Pedestrian 0.00 1 0.21 423.17 173.67 433.17 224.03 1.60 0.38 0.30 -5.87 1.63 23.11 -0.03\n"
    "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n"
)
CARD = (
    "model: frustal_det.onnx\ndecoder: frustal\ninput_size: [320, 96]\nresize: letterbox\nscale: 0.0039\n"
    "mean: [0, 0, 0]\nswap_rb: true\nclasses: [car, person]\n"
    "class_map: {car: Small Vehicle, person: Human}\nscore_threshold: 0.3\nnms_threshold: 0.5\n"
)


INSERTS = [b"nan", b"1e400", b"-", b" ", b"\n", b":", b"\xff", b"9" * 30]


def mutated(seed: bytes) -> st.SearchStrategy[bytes]:
    """Bytes near ``seed``: random bytes, ``seed`` cut, with bytes flipped or inserted, or lines shuffled."""

    @st.composite
    def edit(draw: st.DrawFn) -> bytes:
        data = bytearray(seed)
        for _ in range(draw(st.integers(1, 6))):
            kind = draw(st.sampled_from(["flip", "insert", "cut", "dup", "swapline"]))
            if not data:
                break
            i = draw(st.integers(0, len(data) - 1))
            if kind == "flip":
                data[i] = draw(st.integers(0, 255))
            elif kind == "insert":
                data[i:i] = draw(st.sampled_from(INSERTS))
            elif kind == "cut":
                del data[i:]
            elif kind == "dup":
                data[i:i] = data[i : i + draw(st.integers(1, 40))]
            else:
                lines = bytes(data).split(b"\n")
                draw(st.randoms()).shuffle(lines)
                data = bytearray(b"\n".join(lines))
        return bytes(data)

    return st.one_of(st.binary(max_size=300), edit(), st.text(max_size=200).map(str.encode))


def check_reader(n: int, tmp_path: Path, name: str, seed: bytes, read: Callable[[Path], object],
                 errors: tuple[type[BaseException], ...] = (ValueError, OSError)) -> None:  # fmt: skip
    """Feed ``n`` inputs near ``seed`` to ``read`` through the file ``tmp_path/name``."""
    folder = tmp_path / "in"
    folder.mkdir()
    path = folder / name
    key = f"{_current_test()} {name}"

    @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(mutated(seed))
    def prop(data: bytes) -> None:
        GENERATED[key] += 1
        path.write_bytes(data)
        before = sorted(os.listdir(folder))
        try:
            read(path)
        except errors as e:
            assert name in str(e), f"{type(e).__name__} without the file's name: {e}"
        assert sorted(os.listdir(folder)) == before  # nothing written beside it

    ran = GENERATED[key]
    prop()
    assert GENERATED[key] - ran >= n // 2, f"{key}: only {GENERATED[key] - ran} of {n} inputs generated"


def _current_test() -> str:
    """The running test's name without its module (``test_images[long]``)."""
    return os.environ.get("PYTEST_CURRENT_TEST", "").split("::")[-1].split(" ")[0]


@pytest.mark.parametrize("n", RUNS)
def test_calibration_files(n, tmp_path):
    from kitti import KittiFormatError, read_calib

    check_reader(n, tmp_path, "000000.txt", CALIB.encode(), read_calib, (KittiFormatError,))


@pytest.mark.parametrize("n", RUNS)
def test_label_and_result_files(n, tmp_path):
    from kitti import KittiFormatError, read_labels

    check_reader(n, tmp_path, "000000.txt", LABEL.encode(), read_labels, (KittiFormatError,))
    result = "".join(line + " 0.87\n" for line in LABEL.splitlines())
    shutil.rmtree(tmp_path / "in")
    check_reader(n, tmp_path, "000001.txt", result.encode(), read_labels, (KittiFormatError,))


@pytest.mark.parametrize("n", RUNS)
def test_velodyne_scans(n, tmp_path):
    from kitti import KittiFormatError, read_velodyne

    seed = np.array([[1.0, 2.0, -1.5, 0.3], [40.0, -3.0, 0.1, 0.9]], dtype="<f4").tobytes()

    def read(p: Path) -> None:
        pts = read_velodyne(p)
        assert pts.ndim == 2 and pts.shape[1] == 4 and pts.dtype == np.float32

    check_reader(n, tmp_path, "000000.bin", seed, read, (KittiFormatError,))


@pytest.mark.parametrize("n", RUNS)
def test_images(n, tmp_path):
    from kitti import KittiFormatError, read_image
    from kitti.image import encode_png

    seed = encode_png(np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3))

    def read(p: Path) -> None:
        img = read_image(p)
        assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8

    check_reader(n, tmp_path, "000000.png", seed, read, (KittiFormatError,))


@pytest.mark.parametrize("n", RUNS)
def test_model_cards(n, tmp_path):
    from proposals.dnn import load_card

    def read(p: Path) -> None:
        (p.parent / "frustal_det.onnx").write_bytes(b"onnx")  # the card's model file, present
        try:
            load_card(p)
        finally:
            (p.parent / "frustal_det.onnx").unlink()

    check_reader(n, tmp_path, "card.yaml", CARD.encode(), read)


@pytest.mark.parametrize("n", RUNS)
def test_profiles_and_overrides(n, tmp_path):
    from core.config import load_profile

    seed = (Path(__file__).resolve().parents[2] / "configs" / "smoke.yaml").read_bytes()[:1500]
    check_reader(n, tmp_path, "profile.yaml", seed, lambda p: load_profile(p))

    @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(st.one_of(st.text(max_size=40), st.sampled_from(["loop.steps=3", "a.b.c=[1", "x=", "=1",
                                                                      "loop=1", "loop.steps.x=2"])),
                    max_size=4))  # fmt: skip
    def overrides(items: list[str]) -> None:
        from active.config import load_config  # the profile + --set a run's config is built from

        GENERATED["--set"] += 1
        try:
            load_config("smoke", items)
        except ValueError as e:
            assert str(e).strip()

    overrides()


def _tiny_store(path: Path) -> Path:
    from frustum.store import empty_table, write_store

    n = 3
    table = empty_table(n)
    table["frame_id"] = "000000"
    meta = {"class_names": ["Small Vehicle", "Human"], "normalisers": {"w_max": 3.0}, "size": 4}
    pts = np.ones((5, 4), np.float32)
    write_store(path, np.zeros((n, 2, 4, 4), np.float16), np.zeros((n, 4), np.float32), np.array([0, 1, 0]),
                table, meta, points=pts, point_offsets=np.array([0, 2, 4, 5]))  # fmt: skip
    return path


@pytest.mark.parametrize("n", RUNS)
def test_stores_opened_from_damaged_files(n, tmp_path):
    from frustum.store import open_store

    good = _tiny_store(tmp_path / "good")
    names = sorted(p.name for p in good.iterdir())
    for name in names:
        seed = (good / name).read_bytes()
        folder = tmp_path / "in"

        def read(p: Path, name=name, folder=folder) -> None:
            store = folder / "store"
            if store.exists():
                shutil.rmtree(store)
            shutil.copytree(good, store)
            os.replace(p, store / name)
            try:
                s = open_store(store)
                for i in range(len(s)):
                    s.frustum_points(i)
            finally:
                p.write_bytes(b"")  # the fuzzed file's place, for the listing check
                shutil.rmtree(store)

        check_reader(max(4, n // len(names)), tmp_path, name, seed, read)
        shutil.rmtree(folder)


@pytest.mark.parametrize("n", RUNS)
def test_ledgers_opened_from_damaged_files(n, tmp_path):
    from active.ledger import Ledger

    with Ledger(tmp_path / "good.sqlite") as led:
        led.set_pending(0, np.array([1, 2]), None)
    seed = (tmp_path / "good.sqlite").read_bytes()[:4096]

    def read(p: Path) -> None:
        with Ledger(p) as led:
            led.finished_steps()
            led.pending()

    def read_then_clean(p: Path) -> None:
        try:
            read(p)
        finally:
            for extra in p.parent.glob("ledger.sqlite-*"):  # SQLite's own journal, not frustal's write
                extra.unlink()

    check_reader(n, tmp_path, "ledger.sqlite", seed, read_then_clean)


@pytest.mark.parametrize("n", RUNS)
def test_answer_files(n, tmp_path):
    from active.annotators import read_answers
    from frustum.build import PRETRAINED_CLASSES
    from frustum.store import SampleStore, empty_table

    table = empty_table(4)
    table["frame_id"] = "000000"
    norm = {"w_max": 3.0, "l_max": 20.0, "h_max": 4.0, "d_max": 80.0}
    meta = {"class_names": list(PRETRAINED_CLASSES), "normalisers": norm, "size": 4}
    pool = SampleStore(np.zeros((4, 2, 4, 4)), np.zeros((4, 4)), np.full(4, -1), table, meta)
    csv_seed = b"sample,class,w,l,h,d,kitti_label\n1,Car,1.6,3.9,1.5,20,\n2,Background,,,,,\n"
    json_seed = json.dumps([{"sample": 1, "class": "Human", "w": 0.6, "l": 0.8, "h": 1.7, "d": 9.0}]).encode()

    def read(p: Path) -> None:
        read_answers(p, np.array([1, 2]), pool, PRETRAINED_CLASSES, 2)

    check_reader(n, tmp_path, "answers.csv", csv_seed, read, (ValueError,))
    shutil.rmtree(tmp_path / "in")
    check_reader(n, tmp_path, "answers.json", json_seed, read, (ValueError,))


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


@pytest.mark.parametrize("n", RUNS)
def test_the_labelling_api_json(n):
    """`parse_json` and the box of an answer: parsed, or `Refused` / a ValueError; nothing else."""
    from active.labelling.desk import BOX_KEYS, VeloBox
    from active.labelling.server import Refused, parse_json

    answer_like = st.fixed_dictionaries(
        {"step": JSON_VALUES, "sample": JSON_VALUES, "type": JSON_VALUES,
         "box": st.fixed_dictionaries({k: JSON_VALUES | st.floats() | st.integers() for k in BOX_KEYS})},
    )  # fmt: skip
    texts = st.one_of(
        answer_like.map(lambda d: json.dumps(d).encode()),
        JSON_VALUES.map(lambda d: json.dumps(d).encode()),
        st.binary(max_size=200),
        st.integers(1, 6000).map(lambda k: b"[" * k),
        st.integers(300, 5000).map(lambda k: b'{"step": ' + b"7" * k + b"}"),
    )

    @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(texts)
    def prop(body: bytes) -> None:
        GENERATED["api json"] += 1
        try:
            obj = parse_json(body)
        except Refused as e:
            assert 400 <= e.status < 500 and "\n" not in str(e)
            return
        if isinstance(obj, dict):
            try:
                VeloBox.from_dict(obj.get("box"))
            except ValueError:
                pass

    prop()
