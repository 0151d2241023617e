"""Is the table's slip optimal for the simulated plant? (docs/paper.md: "The optimal slip").

Slow: tens of ideal-slip stops integrated with Radau."""

import pytest

from ecu.calibration import Calibration, ControllerCalibration
from ecu.slip_table import SlipTable
from tools.loop.closed_loop import LoopConfig, run_loop
from tools.loop.metrics import distance_at_speed
from tools.paper.slip_study import best_constant_slip, stopping_distance
from vehicle_sim.params import PlantParams
from vehicle_sim.road import ThetaProfile

TABLE = SlipTable.load()


def test_ideal_slip_stop_agrees_with_the_closed_loop():
    """Two computations of one stop: ideal slip control (reduced dynamics, Radau) and the full-state
    closed loop (plant + controller at 1 ms), which differ only by the controller's reaching phase."""
    ideal = stopping_distance(lambda v: TABLE(v, 2.5).s, 2.5, PlantParams())
    cfg = LoopConfig(
        mode="full_state",
        t_end=8.0,
        theta=ThetaProfile.constant(2.5),
        calibration=Calibration(controller=ControllerCalibration(m1=5.0, m2=5.0)),
    )
    r = run_loop(cfg)
    loop = distance_at_speed(r.t, r.x[:, 1], r.x[:, 3], 2.0)
    assert loop == pytest.approx(ideal, rel=0.03)


def test_lumped_plant_prefers_tiny_slip_and_average_lumped_an_interior_one():
    lumped, average = PlantParams(variant="lumped"), PlantParams(variant="average")
    s_l, d_l = best_constant_slip(1.0, lumped)
    s_a, d_a = best_constant_slip(1.0, average)
    assert s_l < 0.02  # monotone steady state: less slip is always better
    assert d_l < 0.9 * stopping_distance(lambda v: TABLE(v, 1.0).s, 1.0, lumped)
    assert 0.1 < s_a < 0.8
    assert d_a <= stopping_distance(lambda v: TABLE(v, 1.0).s, 1.0, average)
