"""The one slip formula (eq 2): its scalar form, which the compiled kernels call, and its array form agree."""

import numpy as np
import pytest

from dbc.base.jit import compiled
from dbc.base.slip import longitudinal_slip, longitudinal_slip_array
from vehicle_sim.plant import slip

V = np.array([30.0, 30.0, 12.5, 3.0, 0.0, -1.0, 0.05])
X3 = np.array([0.0, -30.0, -2.5, -0.6, -0.0, 0.5, -0.01])


def test_rolling_locked_and_standing():
    assert longitudinal_slip(30.0, 0.0, 0.0) == 0.0  # rolling
    assert longitudinal_slip(30.0, -30.0, 0.0) == 1.0  # locked: r omega = 0
    assert longitudinal_slip(12.5, -2.5, 0.0) == pytest.approx(0.2)
    assert longitudinal_slip(0.0, -0.0, 0.0) == 0.0  # standing: no division
    assert longitudinal_slip(0.05, -0.01, 0.1) == 0.0  # below a speed reference's floor


def test_the_array_form_and_the_compiled_scalar_are_the_scalar():
    scalar = np.array([longitudinal_slip(v, x3, 0.0) for v, x3 in zip(V, X3)])
    np.testing.assert_array_equal(longitudinal_slip_array(V, X3), scalar)
    np.testing.assert_array_equal(slip(np.column_stack([np.zeros_like(V), V, X3, np.zeros_like(V)])), scalar)
    fast = compiled(longitudinal_slip)
    np.testing.assert_array_equal([fast(v, x3, 0.0) for v, x3 in zip(V, X3)], scalar)
