"""Is the table's slip optimal for the simulated plant? (docs/paper.md: "The optimal slip").

The study itself (the best constant slip per plant and road: tens of ideal-slip stops integrated with Radau) is
read from ``absim paper``'s paper.json, which computes it anyway: tests/test_paper.py."""

import pytest

from ecu.calibration import Calibration, ControllerCalibration
from ecu.slip_table import SlipTable
from tools.loop.closed_loop import LoopConfig, run_loop
from tools.loop.metrics import distance_at_speed
from tools.paper.slip_study import stopping_distance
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
