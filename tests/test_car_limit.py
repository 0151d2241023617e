"""The four-wheel car's physical limit (``tools.loop.car_limit``) against hand results."""

from __future__ import annotations

import dataclasses

import pytest

from tools.loop.car_limit import brake_start, car_deceleration, car_limit_distance, lane_pose
from tools.loop.closed_loop import LoopConfig
from tools.loop.limits import limit_distance, peak_mu, peak_table
from vehicle_sim.car_scenario import CarWorld
from vehicle_sim.lane_driver import Path
from vehicle_sim.road import PressureProfile, ThetaProfile
from vehicle_sim.road_map import PlaceProfile, RoadMap

WORLD = CarWorld()
TABLE = peak_table(WORLD.car.plant)


def test_on_a_uniform_straight_road_it_is_the_quarter_cars_limit_with_the_cars_tyre():
    cfg = LoopConfig(v0=20.0, t_end=10.0, car=dataclasses.replace(WORLD, road=RoadMap.uniform(2.5)))
    quarter = limit_distance(
        dataclasses.replace(cfg, car=None, plant=WORLD.car.plant, theta=ThetaProfile.constant(2.5))
    )
    assert car_limit_distance(cfg) == pytest.approx(quarter, rel=1e-5)


def test_on_split_mu_the_car_brakes_with_the_mean_of_both_sides_peaks():
    """Left dry, right icy, equal loads either side: the loads' front-rear shift cancels and the car decelerates with
    g (mu*_dry + mu*_ice) / 2 plus the resistance, whatever the load transfer."""
    split = RoadMap.split(right=PlaceProfile.constant(4.0), left=PlaceProfile.constant(1.0))
    w, v, car = dataclasses.replace(WORLD, road=split), 15.0, WORLD.car
    mean = 0.5 * (peak_mu(v, 1.0, TABLE) + peak_mu(v, 4.0, TABLE))
    assert car_deceleration(w, TABLE, v, 3.0) == pytest.approx(car.g * mean + car.sigma_v * car.g * v, rel=1e-12)


def test_the_front_axle_meets_ice_first():
    """Ice from X = 10 m: with the centre of gravity 9 m along, the front wheels are on it and the rear not, and the
    deceleration lies between the two roads'."""
    jump = dataclasses.replace(WORLD, road=RoadMap.parse([{"theta": "0:1,10:1,10:4"}]))
    ice = dataclasses.replace(WORLD, road=RoadMap.uniform(4.0))
    v = 15.0
    assert car_deceleration(ice, TABLE, v, 0.0) < car_deceleration(jump, TABLE, v, 9.0)
    assert car_deceleration(jump, TABLE, v, 9.0) < car_deceleration(WORLD, TABLE, v, 0.0)
    assert car_deceleration(jump, TABLE, v, 12.0) == car_deceleration(ice, TABLE, v, 0.0)


def test_the_limit_starts_where_the_brake_is_applied():
    """From a speed and a place along the lane: from the ice patch's start at 10 m/s it is the icy road's limit from
    10 m/s; the brake is applied where the demand leaves 0."""
    jump = dataclasses.replace(WORLD, road=RoadMap.parse([{"theta": "0:1,50:1,50:4"}]))
    cfg = LoopConfig(v0=20.0, t_end=10.0, car=jump)
    icy = LoopConfig(v0=10.0, t_end=10.0, car=dataclasses.replace(WORLD, road=RoadMap.uniform(4.0)))
    assert car_limit_distance(cfg, 10.0, 60.0) == pytest.approx(car_limit_distance(icy), rel=1e-6)
    assert brake_start(PressureProfile.parse("0:0,2:0,2.1:5000")) == 2.0
    assert brake_start(PressureProfile.parse("0:5000")) == brake_start(None) == 0.0


def test_the_lanes_point_at_a_distance_lies_on_its_circle():
    lane = Path(x0=0.0, y0=0.0, psi0=0.0, kappa=0.01)
    x, y, psi = lane_pose(lane, 50.0)
    assert x**2 + (y - 100.0) ** 2 == pytest.approx(100.0**2, rel=1e-12)
    assert psi == pytest.approx(0.5)
