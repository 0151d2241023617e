"""The sliding-mode controller: eq 30 makes sigma follow the reaching law eq 31 on the true plant."""

import math

import numpy as np
import pytest

from ecu.calibration import Calibration, ControllerCalibration, ModelCalibration
from ecu.controller import control, sliding_surface
from ecu.model import state_derivative
from ecu.slip_table import SlipTable
from tools.loop.closed_loop import LoopConfig, run_loop
from tools.loop.metrics import time_to_sliding
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import Plant, derivative, initial_state
from vehicle_sim.road import ThetaProfile

MC = ModelCalibration()
CC = ControllerCalibration(m1=5.0, m2=5.0, pb_max=1e9, tick=0.0)  # tick 0: eq 30 in continuous time


def test_surface_is_eq_13():
    assert sliding_surface(20.0, -4.0, 0.2) == pytest.approx(0.0)
    assert sliding_surface(20.0, -3.0, 0.2) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "x,theta,s_hat,ds",
    [
        ((-0.006, 25.0, -5.0), 1.0, 0.3, 0.0),
        ((-0.0015, 12.0, -1.0), 4.0, 0.12, -0.02),
        ((-0.003, 18.0, -3.5), 2.5, 0.17, 0.03),
    ],
)
def test_eq_30_gives_the_reaching_law_on_the_plant(x, theta, s_hat, ds):
    """sigma' = x3' + s_hat x2' + s_hat' x2 (eq 27), evaluated with the *plant's* derivative under the
    commanded Pb, equals -m1 sigma - m2 sigma/(|sigma| + delta) (eq 31). A sign error anywhere fails."""
    out = control(x, theta, s_hat, ds, MC, CC)
    assert out.pb == out.pb_unlimited > 0
    dz, dv, dx3, _ = derivative((*x, 0.0), out.pb, theta, PlantParams())
    sigma_dot = dx3 + s_hat * dv + ds * x[1]
    sig = out.sigma
    assert sigma_dot == pytest.approx(-CC.m1 * sig - CC.m2 * sig / (abs(sig) + CC.delta), rel=1e-9, abs=1e-9)


def test_pressure_limits():
    hard = control((-0.006, 25.0, -1.0), 1.0, 0.3, 0.0, MC, ControllerCalibration(pb_max=1000.0))
    assert hard.pb_unlimited > 1000.0 and hard.pb == 1000.0
    release = control((-0.004, 25.0, -20.0), 4.0, 0.1, 0.0, MC, ControllerCalibration())  # deep slip on ice
    assert release.pb_unlimited < 0.0 and release.pb == 0.0


def test_full_state_loop_reaches_the_surface_as_eq_31_predicts():
    """Reaching time from eq 31 with the sigmoid's linear tail: (1/m1) ln(1 + m1 |sigma0| / m2)."""
    cc = ControllerCalibration(m1=5.0, m2=5.0)  # the 1 ms tick
    cfg = LoopConfig(
        mode="full_state", t_end=1.5, theta=ThetaProfile.constant(2.5), calibration=Calibration(controller=cc)
    )
    r = run_loop(cfg)
    sigma0 = abs(r.sigma[0])
    predicted = math.log(1 + cc.m1 * sigma0 / cc.m2) / cc.m1
    assert time_to_sliding(r.t, r.sigma) == pytest.approx(predicted, abs=0.01)
    after = r.t > predicted + 0.05
    assert np.abs(r.slip[after] - r.s_hat[after]).max() < 1e-3


def hold_for_1ms(cc: ControllerCalibration, n: int = 1000) -> np.ndarray:
    """Full-state loop on a wet road, each command held for 1 ms; returns Pb per tick."""
    plant, table, x, pbs = Plant(PlantParams()), SlipTable.load(), initial_state(30.0), []
    for k in range(n):
        tgt = table(x[1], 2.5)
        out = control((x[0], x[1], x[2]), 2.5, tgt.s, tgt.ds_dv * state_derivative(x[:3], 0.0, 2.5, MC)[1], MC, cc)
        pbs.append(out.pb)
        x, _ = plant.advance(x, k * 1e-3, 1e-3, out.pb, ThetaProfile.constant(2.5))
    return np.array(pbs)


def test_reaching_law_met_over_the_tick_does_not_chatter():
    """Eq 30 held for 1 ms chatters (docs/decisions.md); meeting eq 31 at the end of the tick does not."""
    explicit = hold_for_1ms(ControllerCalibration(m1=5.0, m2=5.0, tick=0.0))
    implicit = hold_for_1ms(ControllerCalibration(m1=5.0, m2=5.0, tick=1e-3))
    tick_to_tick = lambda pb: np.abs(np.diff(pb[-300:])).max()  # noqa: E731  (sliding by then)
    assert tick_to_tick(explicit) > 30.0
    assert tick_to_tick(implicit) < 1.0
