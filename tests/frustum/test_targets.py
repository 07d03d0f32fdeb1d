"""`frustum.targets.BoxScale`: the one conversion between metres and the box head's targets t."""

from __future__ import annotations

import numpy as np
import pytest

from frustum.targets import BoxScale


def test_round_trip_and_background_rows() -> None:
    sc = BoxScale(3.0, 20.0, 4.0, 80.0)
    sizes = np.array([[1.5, 4.0, 1.6, 40.0], [np.nan] * 4])
    t = sc.normalise(sizes)
    assert t.dtype == np.float32
    np.testing.assert_allclose(t, [[0.5, 0.2, 0.4, 0.5], [0.0, 0.0, 0.0, 0.0]])  # NaN (Background) -> 0
    np.testing.assert_allclose(sc.metres(t[:1]), sizes[:1], rtol=1e-6)
    assert sc.as_dict() == {"w_max": 3.0, "l_max": 20.0, "h_max": 4.0, "d_max": 80.0}
    assert BoxScale.from_mapping({**sc.as_dict(), "depth_max": 70.0}) == sc  # the maps' key is not its own


def test_the_max_rule_rounds_up_to_half_metres() -> None:
    sc = BoxScale.from_maxima(np.array([[1.61, 4.2, 1.49, 35.1], [0.3, 0.2, 0.1, 12.0]]))
    assert sc.as_dict() == {"w_max": 2.0, "l_max": 4.5, "h_max": 1.5, "d_max": 35.5}
    assert BoxScale.from_maxima(np.array([[0.1, 0.1, 0.1, 0.1]])).scale.tolist() == [0.5] * 4
    with pytest.raises(ValueError, match="no labelled object"):
        BoxScale.from_maxima(np.zeros((0, 4)))


@pytest.mark.parametrize(
    ("norm", "message"),
    [
        ({"w_max": 3.0, "l_max": 20.0, "h_max": 4.0}, r"lacks \['d_max'\]"),
        ({"w_max": 3.0, "l_max": 20.0, "h_max": 4.0, "d_max": 0.0}, "positive finite"),
        ({"w_max": 3.0, "l_max": float("inf"), "h_max": 4.0, "d_max": 80.0}, "positive finite"),
        ({"w_max": "3", "l_max": 20.0, "h_max": 4.0, "d_max": 80.0}, "must be numbers"),
        ({"w_max": True, "l_max": 20.0, "h_max": 4.0, "d_max": 80.0}, "must be numbers"),
        ([3.0, 20.0, 4.0, 80.0], "expected a mapping"),
    ],
)
def test_bad_normalisers_are_refused_by_name(norm: object, message: str) -> None:
    with pytest.raises(ValueError, match=message) as err:
        BoxScale.from_mapping(norm, "store X: normalisers")  # type: ignore[arg-type]
    assert str(err.value).startswith("store X: normalisers")
