"""Every reference kind as plain data: to_dict / from_dict round trips, errors name the type."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from sim.references import REFERENCE_TYPES


def _same(a, b) -> None:
    k = np.arange(0, 300)
    np.testing.assert_array_equal(a(k), b(k))
    assert a.to_dict() == b.to_dict()


def test_every_kind_is_registered_by_its_type():
    assert REFERENCE_TYPES == {
        "circle": sim.Circle,
        "lemniscate": sim.Lemniscate,
        "lissajous": sim.Lissajous,
        "waypoints": sim.Waypoints,
    }
    for kind, cls in REFERENCE_TYPES.items():
        assert cls.KIND == kind


@settings(max_examples=40, deadline=None)
@given(
    radius=st.floats(0.1, 5.0),
    period=st.integers(3, 500),
    cx=st.floats(-10, 10),
    clockwise=st.booleans(),
)
def test_property_periodic_references_round_trip(radius, period, cx, clockwise):
    for ref in (
        sim.Circle(radius=radius, period=period, center=(cx, 0.5), clockwise=clockwise),
        sim.Lemniscate(A=radius, period=period, center=(cx, -1.0)),
        sim.Lissajous(A=radius, B=2 * radius, period=period, ratio=2, center=(0.0, cx)),
    ):
        data = ref.to_dict()
        assert data["type"] == ref.KIND
        _same(type(ref).from_dict(data), ref)


@pytest.mark.parametrize("closed", [True, False])
def test_waypoints_round_trip(closed):
    path = sim.Waypoints([[0, 0], [2, 0], [2, 1.5], [0.5, 2]], speed=0.4, dt=0.5, closed=closed)
    data = path.to_dict()
    assert data["type"] == "waypoints" and data["closed"] is closed
    _same(sim.Waypoints.from_dict(data), path)


def test_wrong_data_is_refused_naming_it():
    with pytest.raises(ValueError, match="data\\['type'\\] must be 'circle'"):
        sim.Circle.from_dict({"type": "lemniscate"})
    with pytest.raises(TypeError, match="data must be a dict"):
        sim.Waypoints.from_dict([1, 2])
    with pytest.raises(TypeError):
        sim.Circle.from_dict({"type": "circle", "bogus": 1})
