"""The proposal registry (names, entry points) and the oracle `gt` source."""

from __future__ import annotations

import sys
import textwrap

import numpy as np
import pytest

import kitti
import proposals
from kitti import Boxes2D, Frame, Labels
from proposals.base import parse_options


def _frame(labels: Labels | None, fid: str = "000007", w: int = 200, h: int = 100) -> Frame:
    return Frame(fid, np.zeros((h, w, 3), np.uint8), np.zeros((0, 4), np.float32), None, labels)


def _labels(boxes, types) -> Labels:
    n = len(types)
    return Labels(
        type=np.array(types, dtype=object),
        truncation=np.zeros(n),
        occlusion=np.zeros(n),
        alpha=np.zeros(n),
        box2d=np.array(boxes, dtype=float),
        hwl=np.ones((n, 3)),
        location=np.ones((n, 3)),
        rotation_y=np.zeros(n),
        dontcare=np.array([[0, 0, 5, 5.0]]),
    )


LABELS = _labels([[10, 10, 50, 60], [100, 20, 120, 40], [0, 0, 30, 90]], ["Car", "Pedestrian", "Tram"])


def test_gt_returns_labelled_boxes_without_dontcare() -> None:
    b = proposals.get_source("gt").propose(_frame(LABELS))
    assert isinstance(b, Boxes2D)
    np.testing.assert_array_equal(b.xyxy, LABELS.box2d)
    np.testing.assert_array_equal(b.scores, [1, 1, 1])
    assert [kitti.PAPER_CLASSES[c] for c in b.classes] == ["Small Vehicle", "Human", "Tram"]


def test_gt_min_height_and_jitter_are_seeded_and_bounded() -> None:
    b = proposals.get_source("gt:min_height=25").propose(_frame(LABELS))
    assert len(b) == 2 and set(b.classes) == {0, 3}
    src = proposals.get_source("gt:jitter=1,seed=3")
    a1, a2 = src.propose(_frame(LABELS)), src.propose(_frame(LABELS))
    np.testing.assert_array_equal(a1.xyxy, a2.xyxy)  # same seed + frame id -> same draw
    other = proposals.get_source("gt:jitter=1,seed=4").propose(_frame(LABELS))
    assert not np.allclose(other.xyxy, a1.xyxy)
    assert not np.allclose(a1.xyxy, LABELS.box2d)
    # frustum-pointnets bounds: centre within +-10% of w/h, size x0.9-1.1 (first box is not clipped)
    g, j = LABELS.box2d[0], a1.xyxy[0]
    gw, gh = g[2] - g[0], g[3] - g[1]
    jw, jh = j[2] - j[0], j[3] - j[1]
    assert 0.9 * gw <= jw <= 1.1 * gw and 0.9 * gh <= jh <= 1.1 * gh
    assert abs((j[0] + j[2]) / 2 - (g[0] + g[2]) / 2) <= 0.1 * gw
    assert abs((j[1] + j[3]) / 2 - (g[1] + g[3]) / 2) <= 0.1 * gh
    # clipped to the 200x100 image
    assert a1.xyxy.min() >= 0 and a1.xyxy[:, 2].max() <= 200 and a1.xyxy[:, 3].max() <= 100
    assert proposals.get_source("gt:jitter=0.05").jitter == 0.05


def test_gt_jitter_statistics_match_the_amount() -> None:
    from proposals.gt import jitter_boxes

    box = np.tile([[0.0, 0.0, 100.0, 50.0]], (4000, 1))
    j = jitter_boxes(box, 0.1, np.random.default_rng(0))
    cx = (j[:, 0] + j[:, 2]) / 2 - 50
    sw = (j[:, 2] - j[:, 0]) / 100
    assert -10 <= cx.min() < -9 and 9 < cx.max() <= 10
    assert 0.9 <= sw.min() < 0.91 and 1.09 < sw.max() <= 1.1


def test_gt_without_labels_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="needs labels"):
        proposals.get_source("gt").propose(_frame(None))


@pytest.mark.parametrize("spec", ["gt:jitter=2", "gt:bogus=1", "gt:seed", "gt:seed=x", "gt:seed=1,seed=2"])
def test_gt_bad_specs(spec: str) -> None:
    with pytest.raises(ValueError, match="gt"):
        proposals.get_source(spec)


def test_gt_on_real_frames(kitti_sample) -> None:
    ds = kitti.KittiDataset(kitti_sample)
    for fid in ds.ids("all"):
        frame = ds.frame(fid)
        b = proposals.get_source("gt").propose(frame)
        assert len(b) == len(frame.labels)
        np.testing.assert_array_equal(b.classes, frame.labels.paper_class_ids)


def test_unknown_name_lists_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown proposal source 'nope'.*file, gt, pretrained"):
        proposals.get_source("nope:1")


def test_duplicate_names_are_rejected() -> None:
    with pytest.raises(ValueError, match="already registered"):
        proposals.register_source("gt", proposals.make_gt_source)
    with pytest.raises(ValueError, match="contain no ':'"):
        proposals.register_source("a:b", proposals.make_gt_source)


def test_register_as_decorator_and_kwargs() -> None:
    @proposals.register_source("const-test")
    def make(arg, **kw):
        return proposals.GroundTruthSource(min_height=float(arg or 0), **kw)

    try:
        src = proposals.get_source("const-test:30", seed=5)
        assert src.min_height == 30 and src.seed == 5
        assert "const-test" in proposals.list_sources()
    finally:
        proposals.unregister_source("const-test")
    assert "const-test" not in proposals.list_sources()


def _install_fake_plugin(tmp_path, monkeypatch, name: str, target: str) -> None:
    """A distribution 'fakeplug' on sys.path offering `name` in group frustal.proposals."""
    (tmp_path / "fakeplug_mod.py").write_text(
        textwrap.dedent("""
        import numpy as np
        from kitti import Boxes2D

        class Det:
            name = "fakedet"
            def __init__(self, arg):
                self.arg = arg
            def propose(self, frame):
                return Boxes2D(np.array([[1.0, 2.0, 3.0, 4.0]]), np.array([0.5]), np.array([1]))

        def make(arg=None, **kw):
            return Det(arg)
    """)
    )
    dist = tmp_path / "fakeplug-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeplug\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[frustal.proposals]\n{name} = {target}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "fakeplug_mod", raising=False)


def test_entry_point_plugin_is_found_by_name(tmp_path, monkeypatch) -> None:
    _install_fake_plugin(tmp_path, monkeypatch, "fakedet", "fakeplug_mod:make")
    assert "fakedet" in proposals.list_sources()
    src = proposals.get_source("fakedet:xyz")
    assert src.arg == "xyz" and isinstance(src, proposals.ProposalSource)
    b = src.propose(_frame(None))
    np.testing.assert_array_equal(b.xyxy, [[1, 2, 3, 4]])


def test_entry_point_clashing_with_builtin_is_rejected(tmp_path, monkeypatch) -> None:
    _install_fake_plugin(tmp_path, monkeypatch, "gt", "fakeplug_mod:make")
    with pytest.raises(ValueError, match="registered twice"):
        proposals.get_source("gt")


def test_broken_entry_point_names_the_plugin(tmp_path, monkeypatch) -> None:
    _install_fake_plugin(tmp_path, monkeypatch, "brokendet", "fakeplug_mod_missing:make")
    with pytest.raises(ValueError, match="brokendet.*fakeplug_mod_missing"):
        proposals.get_source("brokendet")
    assert proposals.get_source("gt").name == "gt"  # the built-ins are unaffected


def test_parse_options() -> None:
    assert parse_options("a=1, b = x,", "s") == {"a": "1", "b": "x"}
    assert parse_options(None, "s") == {}
    assert proposals.parse_spec("file:/a:b") == ("file", "/a:b")
