"""The firmware's model (eqs 32-34) is the plant's eqs 8, 10 and 12 when calibrated to the same values."""

import numpy as np
import pytest

from ecu.calibration import ModelCalibration
from ecu.model import fbar, implicit_sigmoid_root, state_derivative, stribeck
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import derivative
from vehicle_sim.tyre import stribeck as plant_stribeck


def test_firmware_model_equals_the_plant():
    rng = np.random.default_rng(7)
    mc, p = ModelCalibration(), PlantParams()
    for _ in range(50):
        v = rng.uniform(1, 40)
        x = (rng.uniform(-0.01, 0.0), v, -rng.uniform(0, 0.95) * v)  # a turning wheel (no lock)
        u, th = rng.uniform(0, 5000), rng.uniform(1, 4)
        np.testing.assert_allclose(
            state_derivative(x, u, th, mc), derivative((*x, 0.0), u, th, p)[:3], rtol=1e-10, atol=1e-9
        )
        assert stribeck(x[2], mc) == pytest.approx(float(plant_stribeck(x[2])))
    assert fbar(0.0, mc) == 0.0


@pytest.mark.parametrize("a", [-3.0, -1e-4, 0.0, 2e-4, 0.5, 40.0])
@pytest.mark.parametrize("gain", [0.0, 1e-3, 0.9, 1e3])
def test_implicit_sigmoid_root_solves_its_equation(a, gain):
    delta = 1e-3
    e = implicit_sigmoid_root(a, gain, delta)
    assert e + gain * e / (abs(e) + delta) == pytest.approx(a, abs=1e-12)
    assert np.sign(e) == np.sign(a)
