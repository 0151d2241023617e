"""absim's own firmware, ``peak-seeking``, doing what its docstring says: it re-anchors its speed estimate by
releasing the wheel, learns the brake's true gain from it, dates a tone wheel's samples, and does not lock where
the ECU is miscalibrated or its wheel speed comes edge to edge; and the physical limit on a plant with an
actuator bounds what any firmware does."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dbc.base.errors import ConfigError
from ecu.firmwares.edge_timing import E_SIZE, edge_sample_time, edge_start
from ecu.firmwares.full_state_smc import FullStateSmc, FullStateTuning
from ecu.firmwares.peak_seeking import HOLD, MODEL, RELEASE, SEARCH, SETTLE, PeakSeekingTuning
from ecu.interface import load_firmware
from ecu.scenario import ecu_config
from tools.loop.brake_budget import max_pressure, speed_floor
from tools.loop.closed_loop import run_loop
from tools.loop.limits import limit_distance, oracle
from tools.scoreboard.board import ORACLE_GAIN, case, row_figures, run_row, score_case
from vehicle_sim.actuator import ActuatorParams
from vehicle_sim.sensor import sensor_measure, sensor_state


def anchors(r) -> np.ndarray:
    """The ticks at which a release ends: the wheel rolls with the car again and the observer restarts there."""
    mode = r.signals["release_mode"]
    return np.flatnonzero((mode[1:] == SETTLE) & (mode[:-1] == RELEASE)) + 1


@pytest.mark.parametrize(
    "scenario", ["kb-plus-20", "kb-minus-20", "mass-plus-20", "mass-minus-20", "tooth-quantization"]
)
def test_no_lock_where_the_ecu_is_miscalibrated_or_its_wheel_speed_comes_edge_to_edge(scenario):
    """Where the paper's observer drifts (kb or mass 20 % off) or takes the tone wheel's delay for friction, the
    wheel never slips past 0.5 while faster than 3 m/s, and the stop stays within 3 % of the physical limit."""
    c = case(scenario, "average")
    r = run_row(c, "peak-seeking")
    fig = row_figures(r, c.cfg.calibration.controller.tick, c.cfg.v_stop)
    assert fig["lock_time_s"] == 0.0
    assert fig["stop_distance_m"] < 1.03 * limit_distance(c.cfg)


def test_a_release_re_anchors_the_speed_estimate_and_learns_the_brakes_gain():
    """The ECU thinks the car 20 % heavier: its observer under-reads the deceleration and v_hat drifts above v. A
    release lets the wheel spin up to the car's speed (the slip near 0), v_hat restarts there, and the speed lost
    between anchors against the observer's prediction sets the pressure scale toward the truth, Fn_ecu / Fn =
    1.2, closer at each anchor."""
    r = run_row(case("mass-plus-20", "average"), "peak-seeking")
    at = anchors(r)
    assert at.size >= 2
    v, v_hat, scale = r.x[:, 1], r.signals["v_hat"], r.signals["scale"]
    first = at[0]
    assert abs(r.slip[first - 1]) < 0.02  # the released wheel rolls with the car
    assert v_hat[first - 1] - v[first - 1] > 1.0  # the drift the release finds ...
    assert abs(v_hat[first] - v[first]) < 0.15  # ... and removes
    assert np.all(r.pb[at[0] - 5 : at[0]] == 0.0)  # released: no pressure
    errors = [abs(scale[i] - 1.2) for i in at]
    assert errors[0] < 0.06 and errors[-1] < errors[0]
    assert scale[0] == 1.0


def test_on_a_well_calibrated_ecu_one_release_a_stop_confirms_the_model():
    """With the calibration right the first anchor finds the observer's prediction right (the scale stays within
    1 % of 1), and the next release would come three times later: one release in the whole stop."""
    r = run_row(case("default", "average"), "peak-seeking")
    mode = r.signals["release_mode"]
    releases = np.flatnonzero((mode[1:] == RELEASE) & (mode[:-1] == HOLD)) + 1
    assert releases.size == 1 and anchors(r).size == 1
    assert abs(r.signals["scale"][-1] - 1.0) < 0.01


def test_a_tone_wheels_sample_is_dated_where_it_was_the_wheels_speed():
    """The plant's 48-tooth sensor on a wheel slowing at 600 rad/s^2: each new sample is the mean over its last
    tooth, so it lags the wheel's speed at the tick it is seen; at the time ``edge_sample_time`` gives it (once
    the first edges have placed the chain within its ticks), it is the wheel's speed to within a quarter of
    that lag."""
    dt, teeth, w0, decel = 1e-3, 48, 60.0, 600.0
    sn, st = sensor_state(), np.zeros(E_SIZE)
    edge_start(st, 0)
    seen_err, dated_err, last = [], [], None
    for k in range(1, 60):
        t = k * dt
        mean_speed = w0 - decel * (t - 0.5 * dt)  # over the tick, as the closed loop gives the sensor
        y = sensor_measure(sn, mean_speed, dt, teeth)
        if y != last and k > 3:  # a new edge, past the sensor's start-up
            ts = edge_sample_time(st, 0, y, t, dt, teeth)
            seen_err.append(abs(y - (w0 - decel * t)))
            dated_err.append(abs(y - (w0 - decel * ts)))
        last = y
    assert len(dated_err) > 20
    assert np.median(dated_err[3:]) < 0.25 * np.median(seen_err[3:])


def test_the_ecu_is_told_its_tone_wheel_in_its_own_section():
    doc = {"ecu": {"sensor": {"teeth": 48}}}
    assert ecu_config(doc, "s.toml")[0].sensor.teeth == 48
    with pytest.raises(ConfigError, match=r"s.toml \[ecu.sensor\].*teeth"):
        ecu_config({"ecu": {"sensor": {"teeth": 4.5}}}, "s.toml")


def test_the_limit_with_an_actuator_bounds_every_firmware_and_the_oracle():
    """On the modulator (5 ms dead time, 30 kPa/s build) the brake's budget floors the car's speed: every
    firmware's stop, the wheel-locking no-abs included, keeps v(t) above the floor at every tick and stops
    longer than the limit; the limit is longer than the friction peak's alone and shorter than the oracle's."""
    c = case("actuator-lag", "average")
    rows = {r["firmware"]: r for r in score_case(c, ("no-abs", "rule-based", "peak-seeking"))}
    limit = rows["no-abs"]["limit_distance_m"]
    peak_only = limit_distance(dataclasses.replace(c.cfg, actuator=ActuatorParams()))
    assert peak_only < limit < rows["no-abs"]["oracle_distance_m"]
    dt = c.cfg.calibration.controller.tick
    floor = speed_floor(c.cfg.plant.vehicle, c.cfg.v0, max_pressure(c.cfg.actuator, c.cfg.driver, 2e7, dt, 15.0), dt)
    for fw, row in rows.items():
        assert row["stop_distance_m"] > limit, fw
        v = run_row(c, fw).x[:, 1]
        assert np.all(v >= floor[: v.size] - 1e-9), fw
    assert not math.isclose(limit, peak_only, rel_tol=1e-3)  # the budget binds: the first 0.06 s


def _probe_result(r) -> float:
    """The model test's verdict: the phase it left the firmware in (``SEARCH`` or ``MODEL``)."""
    return float(r.signals["probe"][-1])


def test_on_the_papers_lumped_tyre_the_model_test_confirms_the_model_and_the_stop_reaches_the_oracle():
    """On the paper's own plant the ECU's model is the tyre: the friction's measured slope d mu / d ln s agrees
    with the model's in every period of the test, the target goes to the model's optimum (s* v_hat =
    ``model_vr``, far below the table's slip) and the stop is within 3 % of the best constant slip's (the
    oracle), where the search alone held s_max for the whole stop (28 % past it)."""
    c = case("dry", "lumped")
    cal, limits = c.cfg.calibration, c.cfg.limits
    held = dataclasses.replace(cal, controller=dataclasses.replace(cal.controller, m1=ORACLE_GAIN, m2=ORACLE_GAIN))
    _, best = oracle(c.cfg, lambda s: FullStateSmc(held, limits, FullStateTuning(constant_slip=s)))
    r = run_row(c, "peak-seeking")
    assert _probe_result(r) == MODEL
    assert 0.6 <= r.signals["agreement"][-1] <= 1.7
    after = (r.t > 0.3) & (r.x[:, 1] > 5.0)
    assert np.allclose(r.s_hat[after] * r.signals["v_hat"][after], PeakSeekingTuning().model_vr, rtol=1e-6)
    assert r.x[-1, 3] <= 1.03 * best
    assert row_figures(r, cal.controller.tick, c.cfg.v_stop)["lock_time_s"] == 0.0


def test_on_the_average_lumped_tyre_the_model_test_rejects_the_model_and_costs_the_search_nothing():
    """On the average-lumped plant (an interior friction peak the ECU's model does not have) the measured slope
    is of the other sign or far smaller than the model's: the test ends in its first period, the search goes on
    as without it, and the stop is the one without the test to within 0.1 %."""
    c = case("dry", "average")
    r = run_row(c, "peak-seeking")
    assert _probe_result(r) == SEARCH
    assert not 0.6 <= r.signals["agreement"][-1] <= 1.7
    assert r.t[np.flatnonzero(r.signals["probe"] == SEARCH)[0]] < 0.15
    cal, limits = c.cfg.calibration, c.cfg.limits
    untested = load_firmware("peak-seeking", cal, limits, {"probe_periods": 0.0})
    d0 = run_loop(dataclasses.replace(c.cfg, firmware=untested)).x[-1, 3]
    assert abs(r.x[-1, 3] - d0) < 1e-3 * d0
    assert row_figures(r, cal.controller.tick, c.cfg.v_stop)["lock_time_s"] == 0.0
