"""Friction circle: workload, utilisation, saturation."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from assist.constants import G_MPS2
from assist.friction import saturate, utilisation, workload

accel = st.floats(-50.0, 50.0, allow_nan=False)
mus = st.floats(0.05, 1.2)


@settings(max_examples=300, deadline=None)
@given(accel, accel, mus, st.booleans())
def test_utilisation_never_exceeds_one_after_saturation(ax, ay, mu, lateral_priority):
    sx, sy = saturate(ax, ay, mu, lateral_priority=lateral_priority)
    assert utilisation(sx, sy, mu) <= 1.0


@settings(max_examples=200, deadline=None)
@given(accel, accel, mus)
def test_radial_saturation_keeps_direction_and_inside_commands(ax, ay, mu):
    sx, sy = saturate(ax, ay, mu)
    if np.hypot(ax, ay) <= mu * G_MPS2:
        assert (sx, sy) == (ax, ay)
    else:
        # Same direction: the cross product vanishes and the dot product is positive.
        assert abs(sx * ay - sy * ax) <= 1e-9 * (ax * ax + ay * ay)
        assert sx * ax + sy * ay > 0.0
        np.testing.assert_allclose(np.hypot(sx, sy), mu * G_MPS2, rtol=1e-12)


def test_lateral_priority_keeps_the_steering_command():
    mu = 0.8
    sx, sy = saturate(-7.0, 5.0, mu, lateral_priority=True)
    assert sy == 5.0
    np.testing.assert_allclose(np.hypot(sx, sy), mu * G_MPS2)
    assert sx < 0.0


def test_workload_and_utilisation_definitions():
    # The report's 0.5 G braking at mu = 0.8: workload 0.5, utilisation 0.625.
    np.testing.assert_allclose(workload(-4.9, 0.0), 0.5)
    np.testing.assert_allclose(utilisation(-4.9, 0.0, 0.8), 0.625)
    np.testing.assert_allclose(utilisation([3.0, 0.0], [4.0, 0.0], 0.5), [5.0 / 4.9, 0.0])
