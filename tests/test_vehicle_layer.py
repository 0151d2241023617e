"""The four-wheel ECU's vehicle layer (ecu.vehicle_layer): the speed reference from four wheels, select-low on the
rear axle and the yaw-moment build-up limiter, each against hand results, and each off by calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbc.base.errors import ConfigError
from ecu.calibration import VehicleCalibration
from ecu.vehicle_layer import (
    REFERENCE_SIZE,
    W_FL,
    W_FR,
    W_RR,
    reference_error,
    reference_start,
    reference_step,
    vehicle_layer,
    vehicle_params,
)

R = 0.3  #: every wheel's radius [m]
DT = 1e-3


def params(**kw) -> np.ndarray:
    return vehicle_params(VehicleCalibration(**kw), [R] * 4)


def run_reference(omegas: np.ndarray, p: np.ndarray) -> np.ndarray:
    """v_ref over the rows of omegas (ticks x 4 wheel speeds [rad/s])."""
    st = np.zeros(REFERENCE_SIZE)
    out = np.empty(len(omegas))
    out[0] = reference_start(st, 0, omegas[0], p)
    for k in range(1, len(omegas)):
        out[k] = reference_step(st, 0, omegas[k], DT, p)
    return out


def test_the_reference_follows_the_fastest_wheel_while_the_others_slip_or_lock():
    t = np.arange(0, 2.0, DT)
    v = 30.0 - 7.0 * t  # the car decelerates at 7 m/s^2
    slip = np.stack([np.full_like(t, 1.0), 0.1 + 0.05 * np.sin(9 * t), np.full_like(t, 0.2), 0.05 + 0 * t], axis=1)
    omegas = v[:, None] * (1 - slip) / R  # FL locked, the rest slipping; RR the least, at 5 %
    v_ref = run_reference(omegas, params())
    np.testing.assert_allclose(v_ref, 0.95 * v, rtol=1e-12)  # the fastest wheel confirms it every tick


def test_the_reference_bridges_the_moments_no_wheel_runs_at_the_cars_speed_and_its_error_is_recorded():
    """Every wheel slips 15 % but for 20 ms in every 400 (the ABS's release), the wheels a quarter of that apart:
    between the moments one of them spins back up to the car's speed the reference falls at the slope it measured
    between two such moments, where the fastest wheel alone would be 15 % low."""
    t = np.arange(0, 3.0, DT)
    v = 30.0 - 8.0 * t
    released = ((t[:, None] - np.array([0.0, 0.1, 0.2, 0.3])) % 0.4) < 0.02
    omegas = v[:, None] * np.where(released, 1.0, 0.85) / R
    v_ref = run_reference(omegas, params())
    error = np.array([reference_error(a, b) for a, b in zip(v_ref, v, strict=True)])
    assert np.abs(error[500:]).max() < 0.1  # once the slope has been measured
    assert (v - (omegas * R).max(axis=1)).max() > 3.0  # the fastest wheel alone: up to 15 % of 25 m/s off
    assert math.isnan(reference_error(10.0, math.nan))  # a bus: no true speed, no error


def test_a_spike_on_one_sensor_lifts_the_reference_by_no_more_than_its_rise_bound():
    omegas = np.full((10, 4), 20.0 / R)
    omegas[5, W_RR] = 23.0 / R  # one tick 3 m/s high
    v_ref = run_reference(omegas, params())
    assert v_ref[5] - v_ref[4] == pytest.approx(5.0 * DT)  # a_rise = 5 m/s^2


def test_in_a_turn_the_reference_reads_high_by_the_yaw_rate_times_half_the_track():
    v, yaw_rate, track = 20.0, 0.5, 1.6
    speeds = np.array([v - yaw_rate * track / 2, v + yaw_rate * track / 2] * 2)  # a left turn: the right side outer
    v_ref = run_reference(np.tile(speeds / R, (20, 1)), params())
    assert reference_error(v_ref[-1], v) == pytest.approx(yaw_rate * track / 2, rel=1e-12)


def limit(cmd, control, driver, p, st=None) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle layer on one tick's commands: (the commands, flags per wheel: select-low, yaw limiter); st: the
    limiter's allowance carried in (a (1,) array; none yet if not given)."""
    cmd = np.array(cmd, dtype=float)
    low, yaw = np.zeros(4), np.zeros(4)
    st = np.array([math.nan]) if st is None else st
    vehicle_layer(cmd, np.array(control, float), driver, DT, p, st, 0, low, yaw)
    return cmd, np.stack([low, yaw], 1)


def test_select_low_gives_both_rear_wheels_the_lower_command_and_is_off_by_calibration():
    cmd, flags = limit([9e6, 9e6, 3e6, 7e6], [9e6, 9e6, 3e6, 7e6], 9e6, params(yaw_limiter=False))
    assert cmd.tolist() == [9e6, 9e6, 3e6, 3e6]
    assert flags[:, 0].tolist() == [0, 0, 0, 1] and not flags[:, 1].any()
    cmd, flags = limit([9e6, 9e6, 3e6, 7e6], [9e6] * 4, 9e6, params(select_low_rear=False, yaw_limiter=False))
    assert cmd.tolist() == [9e6, 9e6, 3e6, 7e6] and not flags.any()


def test_the_yaw_limiter_bounds_the_front_wheels_difference_by_an_allowance_that_grows_at_its_rate():
    """Split-mu: FL (icy) in control at 1 MPa, FR (dry) asks for the driver's 10 MPa: FR gets FL's command plus
    yaw_free on the first tick a front wheel is in control, and yaw_rate more each tick after. FL is left alone."""
    p = params(select_low_rear=False, yaw_free=0.2e6, yaw_rate=2e6)
    driver, st = 10e6, np.array([math.nan])
    cmd, flags = limit([1e6, driver, driver, driver], [1e6, driver, driver, driver], driver, p, st)
    assert cmd[W_FR] == 1e6 + 0.2e6 and st[0] == 0.2e6
    assert cmd[W_FL] == 1e6 and flags[:, 1].tolist() == [0, 1, 0, 0]
    for k in range(1, 11):
        cmd, _ = limit([1e6, driver, 0, 0], [1e6, driver, 0, 0], driver, p, st)
        assert cmd[W_FR] == pytest.approx(1e6 + 0.2e6 + 2e6 * DT * k)
    # the icy wheel dumps: the dry one follows it down, by the allowance above it
    cmd, _ = limit([0.0, driver, 0, 0], [0.0, driver, 0, 0], driver, p, st)
    assert cmd[W_FR] == pytest.approx(0.2e6 + 2e6 * DT * 11)
    # a command under the bound is left alone, and the limiter never raises one
    cmd, flags = limit([1e6, 1.1e6, 0, 0], [1e6, 1.1e6, 0, 0], driver, p, st)
    assert cmd[W_FR] == 1.1e6 and not flags[:, 1].any()
    # neither front wheel in control: both build freely, and the next split starts from yaw_free again
    cmd, _ = limit([driver, driver, 0, 0], [driver, driver, 0, 0], driver, p, st)
    assert cmd[W_FR] == driver and math.isnan(st[0])
    # off by calibration
    off = params(select_low_rear=False, yaw_limiter=False)
    cmd, flags = limit([1e6, driver, 0, 0], [1e6, driver, 0, 0], driver, off)
    assert cmd[W_FR] == driver and not flags.any()


def test_two_front_wheels_in_control_on_one_road_build_together_without_the_limiter_holding_either():
    """Both front wheels in control, their firmwares building both to the same pressure, tick after tick: the bound
    is on their difference, so neither is held back (no leapfrogging by the allowance either)."""
    p = params(select_low_rear=False)
    st = np.array([math.nan])
    for target in np.linspace(0.1e6, 5e6, 50):
        cmd, flags = limit([target, target, 0, 0], [target, target, 0, 0], 8e6, p, st)
        assert cmd[W_FL] == cmd[W_FR] == target and not flags[:, 1].any()


def test_the_vehicle_calibration_refuses_what_cannot_stand():
    with pytest.raises(ConfigError, match="yaw_rate"):
        VehicleCalibration(yaw_rate=0.0)
    with pytest.raises(ConfigError, match="yaw_free"):
        VehicleCalibration(yaw_free=-1.0)
    with pytest.raises(ConfigError, match="a_min"):
        VehicleCalibration(a_min=5.0, a_max=2.0)


def test_each_wheels_load_estimate_is_its_static_load_plus_the_transfer_of_the_lagged_deceleration():
    """The default car flashed into the ECU (ecu.four_wheel.WheelModels): at a steady deceleration d the front axle
    carries m g b / L + m d h / L (the car's own load transfer, docs/car.md), the four loads sum to m g, the estimate
    follows the reference's fall through the pitch lag, and off by calibration it gives every wheel's firmware 0
    (its flashed load)."""
    from ecu.calibration import CarCalibration
    from ecu.four_wheel import WheelModels
    from ecu.vehicle_layer import load_decel_step, wheel_load

    car = CarCalibration()
    wheels = WheelModels.of(car)
    p = vehicle_params(VehicleCalibration(), [R] * 4, wheels.load, wheels.transfer)
    m, g, h, L, a = car.mass, car.g, car.cog_height, car.wheelbase, car.cog_to_front
    d = 8.0
    loads = [wheel_load(w, d, p) for w in range(4)]
    assert loads[0] + loads[1] == pytest.approx(m * g * (L - a) / L + m * d * h / L, rel=1e-12)
    assert sum(loads) == pytest.approx(m * g, rel=1e-12)
    assert wheel_load(2, 100.0, p) == pytest.approx(0.1 * wheels.load[2])  # the floor: never a lifted wheel
    decel, v = 0.0, 30.0
    for _ in range(100):  # the reference falling at d for 0.1 s, one pitch lag: 1 - 1/e of d (implicit Euler: less)
        decel = load_decel_step(decel, v, v - d * DT, DT, p)
        v -= d * DT
    assert 0.62 * d < decel < 0.64 * d
    assert load_decel_step(decel, v, v + 1.0, DT, p) < decel  # a reference that rises is no deceleration
    assert load_decel_step(decel, v, v, 0.0, p) == decel  # no time, no change
    off = vehicle_params(VehicleCalibration(load_estimate=False), [R] * 4, wheels.load, wheels.transfer)
    assert [wheel_load(w, d, off) for w in range(4)] == [0.0] * 4


def test_the_observer_and_controller_at_a_load_are_the_ones_flashed_for_that_load():
    """ecu.observer.at_load and ecu.controller.control_at_load move what the load enters (q of eq 12, the gain of
    eqs 40/41) to the load given: the same vectors as an observer and a controller designed for it, within
    rounding."""
    import dataclasses

    from ecu.calibration import ControllerCalibration, ModelCalibration, ObserverCalibration
    from ecu.controller import control_at_load, control_params
    from ecu.observer import ObserverDesign, at_load

    flashed = ModelCalibration(m=4.0 * 4919.0 / 9.81)
    loaded = dataclasses.replace(flashed, m=4.0 * 6500.0 / 9.81)
    obs, cc = ObserverCalibration(), ControllerCalibration()
    got = at_load(ObserverDesign(flashed, obs).p, loaded.Fn)
    np.testing.assert_allclose(got, ObserverDesign(loaded, obs).p, rtol=1e-12, atol=1e-9)
    got = control_at_load(control_params(flashed, cc), loaded.Fn)
    np.testing.assert_allclose(got, control_params(loaded, cc), rtol=1e-14)
