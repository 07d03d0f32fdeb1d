"""IoU against hand-computed values and the labelling rules at their exact edges."""

from __future__ import annotations

import numpy as np
import pytest

from proposals.matching import (
    KIND_BACKGROUND,
    KIND_DONTCARE,
    KIND_IGNORED,
    KIND_POSITIVE,
    KIND_UNMATCHED,
    assign_labels,
    dontcare_fraction,
    match_boxes,
    pairwise_iou,
)

CLASSES = ("Small Vehicle", "Human", "Background")
GT = np.array([[0.0, 0.0, 10.0, 10.0]])  # area 100


def test_pairwise_iou_hand_values() -> None:
    a = np.array([[0, 0, 10, 10], [5, 5, 15, 15], [20, 20, 30, 30], [0, 0, 0, 10]], dtype=float)
    b = np.array([[0, 0, 10, 10], [0, 0, 5, 10], [2, 2, 4, 4]], dtype=float)
    iou = pairwise_iou(a, b)
    assert iou.shape == (4, 3)
    expected = np.array(
        [
            [1.0, 0.5, 4 / 100],
            [25 / 175, 0.0, 0.0],  # overlap 5x5 = 25, union 100 + 100 - 25
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],  # a zero-width box has IoU 0 with everything
        ]
    )
    np.testing.assert_allclose(iou, expected, rtol=0, atol=1e-15)
    # overlap 5 x 5 = 25 of [0,0,10,10] and [5,5,20,12]: union 100 + 105 - 25 = 180
    assert pairwise_iou([[0, 0, 10, 10]], [[5, 5, 20, 12]])[0, 0] == pytest.approx(25 / 180)
    assert pairwise_iou(np.zeros((0, 4)), b).shape == (0, 3)
    assert pairwise_iou(a, np.zeros((0, 4))).shape == (4, 0)
    np.testing.assert_allclose(pairwise_iou(b, a), iou.T)
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        pairwise_iou(np.zeros((2, 3)), b)


def test_match_boxes_best_and_none() -> None:
    gt = np.array([[0, 0, 10, 10], [0, 0, 10, 5]], dtype=float)
    iou, idx = match_boxes(np.array([[0, 0, 10, 6], [50, 50, 60, 60]], dtype=float), gt)
    # [0,0,10,6] vs gt0: 60/100; vs gt1: 50/60
    assert idx.tolist() == [1, -1]
    assert iou[0] == pytest.approx(50 / 60) and iou[1] == 0.0
    iou, idx = match_boxes(np.array([[0, 0, 1, 1]], dtype=float), np.zeros((0, 4)))
    assert idx.tolist() == [-1] and iou.tolist() == [0.0]


def _kind(prop, role, classes=("Small Vehicle",), background="Background", dontcare=None, names=CLASSES):
    a = assign_labels(
        np.array([prop], dtype=float),
        GT,
        np.array(classes, dtype=object),
        names,
        background=background,
        role=role,
        dontcare=dontcare,
    )
    return int(a.kind[0]), int(a.labels[0]), float(a.iou[0])


def test_mining_thresholds_at_their_exact_edges() -> None:
    # IoU exactly 0.5: [0,0,10,5] inside the gt, 50 / 100.
    assert _kind([0, 0, 10, 5], "pool") == (KIND_POSITIVE, 0, 0.5)
    assert _kind([0, 0, 10, 5], "test") == (KIND_POSITIVE, 0, 0.5)
    # just below 0.5: the pool leaves it out, the test set calls it Background
    assert _kind([0, 0, 10, 4.999], "pool")[:2] == (KIND_IGNORED, -1)
    assert _kind([0, 0, 10, 4.999], "test")[:2] == (KIND_BACKGROUND, 2)
    # IoU exactly 0.2 is still left out of the pool; just below it is Background
    assert _kind([0, 0, 10, 2], "pool") == (KIND_IGNORED, -1, 0.2)
    assert _kind([0, 0, 10, 2], "test")[:2] == (KIND_BACKGROUND, 2)
    assert _kind([0, 0, 10, 1.999], "pool")[:2] == (KIND_BACKGROUND, 2)
    # no overlap at all
    assert _kind([50, 50, 60, 60], "pool") == (KIND_BACKGROUND, 2, 0.0)


def test_other_classes_are_background_and_perfect_has_no_background() -> None:
    assert _kind([0, 0, 10, 10], "pool", classes=("Truck",))[:2] == (KIND_BACKGROUND, 2)
    assert _kind([0, 0, 10, 10], "pool", classes=("Human",))[:2] == (KIND_POSITIVE, 1)
    paper = ("Small Vehicle", "Human", "Truck", "Tram", "Misc")
    assert _kind([0, 0, 10, 10], "pool", classes=("Truck",), background=None, names=paper)[:2] == (
        KIND_POSITIVE,
        2,
    )
    got = _kind([0, 0, 10, 4.9], "pool", classes=("Truck",), background=None, names=paper)
    assert got[:2] == (KIND_UNMATCHED, -1)


def test_dontcare_regions() -> None:
    dc = np.array([[100.0, 100.0, 200.0, 200.0]])
    frac = dontcare_fraction(np.array([[100, 100, 150, 150], [190, 100, 210, 110], [0, 0, 0, 5]]), dc)
    np.testing.assert_allclose(frac, [1.0, 0.5, 0.0])
    # mostly (>= 0.5) inside a DontCare region: neither positive nor Background
    assert _kind([190, 100, 210, 110], "pool", dontcare=dc)[:2] == (KIND_DONTCARE, -1)
    assert _kind([190, 100, 210, 110], "test", dontcare=dc)[:2] == (KIND_DONTCARE, -1)
    # 0.45 inside: Background
    assert _kind([191, 100, 211, 110], "pool", dontcare=dc)[:2] == (KIND_BACKGROUND, 2)
    # a positive by IoU stays positive even inside a DontCare region
    assert _kind([0, 0, 10, 10], "pool", dontcare=np.array([[0.0, 0, 20, 20]]))[:2] == (KIND_POSITIVE, 0)


def test_counts_of_each_kind() -> None:
    gt = np.array([[0, 0, 10, 10], [100, 0, 110, 10]], dtype=float)
    props = np.array(
        [
            [0, 0, 10, 10],  # positive Small Vehicle
            [0, 0, 10, 6],  # positive Small Vehicle (0.6)
            [100, 0, 110, 10],  # Truck matched: Background (other class)
            [0, 0, 10, 3],  # 0.3: ignored
            [300, 300, 310, 310],  # Background (low IoU)
            [500, 500, 510, 510],  # DontCare
        ],
        dtype=float,
    )
    a = assign_labels(
        props,
        gt,
        np.array(["Small Vehicle", "Truck"], dtype=object),
        CLASSES,
        background="Background",
        dontcare=np.array([[490.0, 490, 520, 520]]),
        role="pool",
    )
    assert a.labels.tolist() == [0, 0, 2, -1, 2, -1]
    assert a.kind.tolist() == [KIND_POSITIVE] * 2 + [
        KIND_BACKGROUND,
        KIND_IGNORED,
        KIND_BACKGROUND,
        KIND_DONTCARE,
    ]
    assert a.gt_index.tolist() == [0, 0, 1, 0, -1, -1]
    c = a.counts
    assert (c["positive"], c["background"], c["ignored"], c["dontcare"]) == (2, 2, 1, 1)
    assert c["background_other_class"] == 1 and c["background_low_iou"] == 1
    assert c["per_class"] == {"Small Vehicle": 2, "Human": 0, "Background": 2}
    assert a.keep.tolist() == [True, True, True, False, True, False]
    with pytest.raises(ValueError, match="role"):
        assign_labels(props, gt, np.array(["Car", "Truck"]), CLASSES, background="Background", role="x")
