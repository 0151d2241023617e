"""The quarter-car plant (eqs 8, 10, 12) and its integrator."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ecu.calibration import Calibration
from tools.loop.closed_loop import LoopConfig, paper_controller, run_loop
from tools.loop.metrics import distance_at_speed
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import Plant, derivative, initial_state, slip
from vehicle_sim.road import ThetaProfile
from vehicle_sim.tyre import stribeck

P = PlantParams()
T, V = P.tyre, P.vehicle


def eq12_x3_dot(x, pb, theta):
    """x3' written as the paper's eq 12, from its aggregate q = g + Fn r^2 / J."""
    x1, x2, x3 = x
    f = theta * T.sigma0 * abs(x3) / float(stribeck(x3))
    q = V.g + (V.m * V.g / 4) * V.r**2 / V.J
    return (
        -q * (T.sigma0 * x1 + T.sigma1 * (x3 - f * x1) + T.sigma2 * x3)
        - V.sigma_w / V.J * (x2 + x3)
        - V.r / V.J * V.kb * pb
        + V.sigma_v * V.g * x2
    )


@pytest.mark.parametrize(
    "x,pb,theta",
    [((-0.005, 25.0, -4.0), 1500.0, 1.0), ((-0.001, 10.0, -1.0), 300.0, 4.0), ((0.0, 30.0, 0.0), 0.0, 2.5)],
)
def test_derivative_is_eq_8_10_12(x, pb, theta):
    dz, dv, dx3, dd = derivative((*x, 0.0), pb, theta, P)
    x1, x2, x3 = x
    f = theta * T.sigma0 * abs(x3) / float(stribeck(x3))
    assert dz == pytest.approx(x3 - f * x1)  # eq 8
    assert dv == pytest.approx(
        V.g * (T.sigma0 * x1 + T.sigma1 * (x3 - f * x1) + T.sigma2 * x3 - V.sigma_v * x2)
    )  # eq 10
    assert dx3 == pytest.approx(eq12_x3_dot(x, pb, theta), rel=1e-12)  # eq 12
    assert dd == x2


def test_braking_physics_signs():
    # sliding forward with the wheel slower than the car: friction force backwards (v' < 0) ...
    x = (-0.005, 25.0, -3.0, 0.0)
    dz, dv, dx3, _ = derivative(x, 0.0, 1.0, P)
    assert dv < 0
    # ... and, with no brake, the ground spins the wheel back up: r omega' = x3' + v' > 0 (eq 4 corrected)
    assert dx3 + dv > 0
    # the brake decelerates the wheel
    assert derivative(x, 5000.0, 1.0, P)[2] + dv < 0


def test_locked_wheel_is_held_not_reversed():
    plant = Plant(P)
    x = initial_state(20.0)
    for k in range(300):
        x, _ = plant.advance(x, k * 1e-3, 1e-3, 1e5, ThetaProfile.constant(1.0))
        assert x[1] + x[2] >= 0.0  # omega never negative
    assert slip(x) == pytest.approx(1.0)
    # locked: mu = h(v)/theta + sigma2 v (the lumped steady state at s = 1)
    dv = derivative(x, 1e5, 1.0, P)[1]
    assert dv == pytest.approx(-V.g * (float(stribeck(x[1])) + T.sigma2 * x[1]) - V.sigma_v * V.g * x[1], rel=1e-3)


def test_plant_is_stiff():
    """The z dynamics have a time constant under 1 ms at large slip: the eigenvalues say so."""
    x = np.array([-0.002, 20.0, -10.0, 0.0])
    f0 = np.array(derivative(x, 0.0, 4.0, P))
    J = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(4)
        e[j] = 1e-8
        J[:, j] = (np.array(derivative(x + e, 0.0, 4.0, P)) - f0)[:3] / 1e-8
    assert np.abs(np.linalg.eigvals(J)).max() > 1e3


def test_integrator_agrees_with_an_independent_solver():
    """SDIRK against scipy's Radau at tight tolerance, open loop with a pressure ramp to 57 % slip:
    close at the default step, and second-order (the error falls about fourfold per halving)."""
    theta = ThetaProfile.parse("0:1,0.3:1,0.4:1.2")
    pb = lambda t: 2200.0 * min(t / 0.2, 1.0)  # noqa: E731
    dt = 1e-3
    ref = solve_ivp(
        lambda t, y: derivative(y, pb(np.floor(t / dt + 1e-9) * dt), theta(t), P),
        (0, 0.6),
        initial_state(30.0),
        method="Radau",
        rtol=1e-11,
        atol=[1e-14, 1e-11, 1e-11, 1e-11],
        max_step=dt / 8,
    ).y[:, -1]
    errs = []
    for step in (2.5e-4, 1.25e-4):
        plant = Plant(P, max_step=step)
        x = initial_state(30.0)
        for k in range(600):
            x, _ = plant.advance(x, k * dt, dt, pb(k * dt), theta)
        errs.append(np.abs(x - ref))
    assert 0.3 < slip(x) < 0.9  # braking hard, wheel not locked
    assert np.all(errs[0] <= [2e-7, 3e-4, 4e-3, 4e-5]), errs[0]  # x3 is about -15 m/s here
    assert np.all(errs[0][:3] / errs[1][:3] > 3.0), errs


def test_halving_the_step_changes_stopping_distance_by_less_than_0_1_percent():
    base = dict(
        mode="full_state",
        t_end=4.0,
        v0=20.0,
        theta=ThetaProfile.parse("0:1,0.5:1,0.75:4"),
        calibration=Calibration(controller=paper_controller("full_state")),
    )
    d = []
    for step in (2.5e-4, 1.25e-4):
        r = run_loop(LoopConfig(**base, plant_max_step=step))
        d.append(distance_at_speed(r.t, r.x[:, 1], r.x[:, 3], 2.0))
    assert d[0] is not None and abs(d[0] - d[1]) / d[1] < 1e-3
