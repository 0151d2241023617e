"""The lane-holding driver: the errors against the lane's centre line by hand, his delay, and his lane keeping on a
straight lane and on a constant-radius path with the two-track car."""

import math

import numpy as np
import pytest

from tests.support.car_loop import run_car
from vehicle_sim.lane_driver import DriverParams, Path, driver_state, driver_step, driver_vector, path_errors


@pytest.mark.parametrize(
    "path,point,expected",
    [
        (Path(), (10.0, 0.5, 0.1), (0.5, 0.1)),  # straight along X: the offset is Y
        (Path(psi0=math.pi / 2), (0.3, 7.0, math.pi / 2), (-0.3, 0.0)),  # straight along Y: X > 0 is its right
        (Path(kappa=0.01), (0.0, 1.0, 0.0), (1.0, 0.0)),  # a left turn of 100 m, 1 m inside it
        (Path(kappa=-0.01), (0.0, 1.0, 0.0), (1.0, 0.0)),  # a right turn, 1 m outside: still left of it
        (Path(kappa=0.01), (100.0, 100.0, math.pi / 2 + 0.2), (0.0, 0.2)),  # a quarter round, heading 0.2 to the left
        (Path(), (0.0, 0.0, 2 * math.pi + 0.1), (0.0, 0.1)),  # the heading error wrapped
    ],
)
def test_the_errors_against_the_centre_line_by_hand(path, point, expected):
    e_y, e_psi, k = path_errors(*point, path.vector())
    assert (e_y, e_psi) == pytest.approx(expected, abs=1e-9)
    assert k == path.kappa


def test_he_acts_a_reaction_time_late_and_steers_back_towards_the_line():
    p = DriverParams(reaction_time=0.15, arm_lag=0.0)
    dt = 1e-3
    st, dp = driver_state(p, dt), driver_vector(p, 16.0, 2.68, dt)
    sw = [driver_step(st, 0.0, 0.5, 0.0, 20.0, Path().vector(), dp) for _ in range(400)]  # 0.5 m left of the line
    n = round(0.15 / dt)
    assert sw[:n] == [0.0] * n  # nothing yet: he has not seen it
    assert sw[n] < 0.0  # then he steers right
    d = 0.6 * 20.0
    assert sw[-1] == pytest.approx(16.0 * math.atan(2.68 * -2.0 * 0.5 / d**2), rel=1e-12)  # the preview law, at rest


def test_his_arms_turn_the_steering_wheel_no_faster_than_his_fastest_rate():
    """2 m off the line at walking pace (his preview at D_min): he asks for far more than his arms can do in a tick,
    so the wheel turns at sw_rate_max until it nears the command, then by the arm's lag."""
    p = DriverParams(reaction_time=0.0, arm_lag=0.1)
    dt = 1e-3
    st, dp = driver_state(p, dt), driver_vector(p, 16.0, 2.68, dt)
    sw = np.array([driver_step(st, 0.0, 2.0, 0.0, 2.0, Path().vector(), dp) for _ in range(1000)])
    rate = np.abs(np.diff(sw)) / dt
    assert rate.max() == pytest.approx(p.sw_rate_max, rel=1e-9) and (rate <= p.sw_rate_max * (1 + 1e-12)).all()
    assert abs(sw[0]) == pytest.approx(p.sw_rate_max * dt)  # the first tick at the bound
    assert sw[-1] == pytest.approx(16.0 * math.atan(2.68 * -2.0 * 2.0 / 8.0**2), rel=1e-3)  # then at the command


def test_on_a_straight_lane_he_brings_the_car_back_to_the_line():
    r = run_car(v0=25.0, driver=DriverParams(), path=Path(y0=1.0), t_end=8.0)  # the car starts 1 m right of it
    assert abs(r["y"][-1] - 1.0) < 0.02
    assert np.abs(r["y"] - 1.0).max() <= 1.0 + 1e-9  # never further off than at the start


def test_on_a_constant_radius_path_he_holds_the_car_on_it():
    """100 m radius from 20 m/s (0.4 g), rolling: the car starts without yaw, within 0.5 m of the path from the first
    second on, within 0.1 m from the second on, at the yaw rate v / R."""
    radius = 100.0
    r = run_car(v0=20.0, driver=DriverParams(), path=Path(kappa=1 / radius), t_end=10.0)
    e = radius - np.hypot(r["x"], r["y"] - radius)
    assert np.abs(e[1000:]).max() < 0.5
    assert np.abs(e[2000:]).max() < 0.1
    assert r["yaw_rate"][-1] == pytest.approx(r["vx"][-1] / radius, rel=0.02)
    assert r["sw"][-1] == pytest.approx(16.0 * math.atan(2.68 / radius), rel=0.1)  # about the kinematic angle
