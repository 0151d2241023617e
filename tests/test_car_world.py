"""The four-wheel car wired in (issue 24): its scenario keys, the simulator's tick on the bus and in the closed loop,
and the quarter car unchanged to the bit."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from dbc.base.errors import ConfigError
from dbc.base.scenario_file import load_scenario
from dbc.codec import Codec
from ecu.supervisor import ABS_ACTIVE
from tools.loop.car_loop import run_car_loop, scenario_car_loop
from tools.loop.closed_loop import run_loop
from tools.loop.scenario import scenario_loop
from vehicle_sim.app import SimApp
from vehicle_sim.scenario import sim_scenario

SCENARIOS = Path(__file__).parents[1] / "tools" / "scenarios"
CAR_SCENARIOS = ("split-mu", "split-mu-50", "mu-jump-high-low", "mu-jump-low-high", "ice-patch-left")
CAR_SCENARIOS += ("brake-in-turn", "straight-100")


def _scenario(tmp_path: Path, text: str):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return sim_scenario(*load_scenario(p))


def test_quarter_car_comes_out_bit_for_bit_as_before():
    """The paper's closed loop (both modes) and the simulator on the bus give the very bits they gave before the car
    went into the tick: the hashes were taken on main at 07b315d with the same code as here."""
    h = hashlib.sha256()
    cfg = scenario_loop(*load_scenario(SCENARIOS / "paper.toml"))
    for mode in ("observer", "full_state"):
        r = run_loop(dataclasses.replace(cfg, mode=mode))
        for f in ("x", "omega", "pb_applied", "x_hat", "theta_hat"):
            h.update(np.ascontiguousarray(getattr(r, f)).tobytes())
    assert h.hexdigest() == "03088244bc7d8047fe1ac48840ac8a704f408c12728e3f20902ee465e3eebc15"
    h = hashlib.sha256()
    sc = sim_scenario(*load_scenario(SCENARIOS / "wheel-noise.toml"))
    app = SimApp(sc, Codec.from_file(tick_s=sc.tick))
    for _ in range(1500):
        app.frames()
        h.update(np.array(app.advance()[2:], dtype=float).tobytes())
    assert h.hexdigest() == "270ea50234cc67b2110add1c255f9fc5f382ee03ecdd1423438884cb21f99815"


@pytest.mark.parametrize("name", CAR_SCENARIOS)
def test_car_scenarios_load_as_the_two_track_car(name):
    sc = sim_scenario(*load_scenario(SCENARIOS / f"{name}.toml"))
    assert sc.car is not None and sc.car.steer


@pytest.mark.parametrize(
    "text,match",
    [
        ('[vehicle]\nmodel = "two-track"\nkb = 0.9', r"s.toml \[vehicle\] kb: the quarter car's"),
        ("[vehicle]\nwheelbase = 2.7", r"s.toml \[vehicle\] wheelbase: the two-track car's"),
        ('[vehicle]\nmodel = "bicycle"', r"s.toml \[vehicle\] model: 'bicycle' is not one of"),
        ('[vehicle]\nmodel = "two-track"\n[road]\ntheta = "0:1,1:4"', r"s.toml \[road\] theta: the time form"),
        ('[vehicle]\nmodel = "two-track"\nsteering_ratio = 0', r"s.toml \[vehicle\]: steering_ratio must be a pos"),
        ('[vehicle]\nmodel = "two-track"\nkb_rear = -1', r"s.toml \[vehicle\]: kb_rear must be a non-negative"),
        ('[vehicle]\nmodel = "two-track"\nyaw_inertia = -5', r"s.toml \[vehicle\]: yaw_inertia must be a positive"),
        ('[vehicle]\nmodel = "two-track"\nwheelbase = 0', r"s.toml \[vehicle\]: wheelbase must be a positive"),
        ('[vehicle]\nmodel = "two-track"\ncog_height = 0.9', r"s.toml \[vehicle\]: cog_height \(0.9 m\) lifts"),
        (
            '[vehicle]\nmodel = "two-track"\n[[road.strip]]\ny_to = 0.0\ntheta = 4\n[[road.strip]]\ny_from = 0.5\n'
            "theta = 1",
            r"s.toml \[road\] strip\[1\].y_from \(0.5 m\) leaves a hole",
        ),
        (
            '[vehicle]\nmodel = "two-track"\n[[road.strip]]\ny_to = 0.5\ntheta = 4\n[[road.strip]]\ny_from = 0.0\n'
            "theta = 1",
            r"s.toml \[road\] strip\[1\].y_from \(0.0 m\) overlaps",
        ),
        ("[lane]\nradius = 100", r"s.toml \[lane\]: the two-track car's"),
        ("[[road.strip]]\ntheta = 1", r"s.toml \[road\] strip: the road by place is the two-track car's"),
        ('[vehicle]\nmodel = "two-track"\n[lane]\nradius = 1', r"s.toml \[lane\] radius: must be at least"),
        ('[vehicle]\nmodel = "two-track"\n[steering]\ndriver = 1', r"s.toml \[steering\] driver: true"),
        ('[vehicle]\nmodel = "two-track"\n[steering]\nreaction = 1', r"s.toml \[steering\]: unknown key reaction"),
    ],
)
def test_a_key_that_makes_no_sense_is_one_line_naming_it(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match) as e:
        _scenario(tmp_path, text)
    assert "\n" not in str(e.value)


def test_bad_car_data_stops_absim_run_with_one_line_and_nothing_written(tmp_path, absim):
    import subprocess

    p = tmp_path / "bad.toml"
    p.write_text('[vehicle]\nmodel = "two-track"\nsteering_ratio = 0\n')
    out = tmp_path / "run"
    res = subprocess.run([absim, "run", str(p), "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.toml [vehicle]: steering_ratio" in lines[0], res.stderr
    assert not out.exists()


def test_four_different_wheel_speeds_go_onto_the_bus(tmp_path):
    """On split-mu the icy right wheels slow first: WheelSpeedFront and WheelSpeedRear carry four speeds, decoded by
    the DBC as the ECU decodes them."""
    sc = _scenario(
        tmp_path,
        '[vehicle]\nmodel = "two-track"\nv0 = 20\n[[road.strip]]\ny_to = 0\ntheta = 4\n[[road.strip]]\ny_from = 0\n'
        'theta = 1\n[driver]\npressure = "0:1000"\n[end]\nt_max = 1',
    )
    codec = Codec.from_file(tick_s=sc.tick)
    app = SimApp(sc, codec)
    seen = []
    for _ in range(150):
        frames = app.frames()
        app.advance()
        decoded = [codec.decode(m, app.t_ns()) for m in frames]
        speeds = {k: v for d in decoded if d is not None for k, v in d.signals.items() if k.startswith("WheelSpeed")}
        seen.append(speeds)
    four = [s for s in seen if len(s) == 4 and len(set(s.values())) == 4]
    assert len(four) > 50, seen[-1]
    assert all(s["WheelSpeedFR"] < s["WheelSpeedFL"] and s["WheelSpeedRR"] < s["WheelSpeedRL"] for s in four)


def _car_loop(tmp_path: Path, text: str, firmware: str | None = None):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return run_car_loop(*scenario_car_loop(*load_scenario(p), firmware))


def test_a_symmetric_car_on_a_uniform_road_brakes_straight(tmp_path):
    """The compiled four-wheel closed loop, the paper's observer SMC on each wheel: lateral deviation < 1 cm, yaw
    rate < 0.01 rad/s, and the ECU's speed reference follows the car."""
    r = _car_loop(tmp_path, '[vehicle]\nmodel = "two-track"\nv0 = 20\n[road]\ntheta = 1.0\n[end]\nt_max = 2')
    w = r.world
    assert w["vx"][-1] < 15.0 and np.all(r["mode"] == ABS_ACTIVE)  # it braked, under ABS throughout
    assert np.max(np.abs(w["y"])) < 0.01 and np.max(np.abs(w["yaw_rate"])) < 0.01
    assert np.max(np.abs(w["sw"])) < 1e-3  # the driver had nothing to correct
    assert np.nanmax(np.abs(r["v_ref_error"])) < 2.0


def test_the_papers_observer_smc_on_the_car_keeps_each_wheels_speed_estimate_with_the_load_estimate(tmp_path):
    """A 100 km/h stop on dry, the compiled closed loop: with the vehicle layer's load estimate each wheel's observer
    follows the car's speed (front v_hat within 1.5 m/s of it at 2 s) and the rear ones find the dry road; flashed
    with the static loads alone (``load_estimate = false``) the front observers read the load moved onto them as
    friction and their v_hat falls far below the car's, and the rear ones read ice."""
    text = '[vehicle]\nmodel = "two-track"\nv0 = 27.78\n[road]\ntheta = 1.0\n[end]\nt_max = 2\n'
    for estimate, front_error, rear_theta in ((True, (0.0, 1.5), (0.5, 2.0)), (False, (5.0, 30.0), (4.0, 6.0))):
        r = _car_loop(tmp_path, text + f"[ecu.vehicle]\nload_estimate = {str(estimate).lower()}\n")
        error = r.world["vx"][-1] - r.signals["v_hat"][-1, :2]
        assert np.all((front_error[0] < error) & (error < front_error[1])), (estimate, error)
        theta = r.signals["theta_hat"][r["t"] == 1.5][0, 2:]
        assert np.all((rear_theta[0] <= theta) & (theta <= rear_theta[1])), (estimate, theta)


def test_split_mu_without_the_driver_yaws_to_the_high_side(tmp_path):
    """Dry left, icy right, the steering wheel held straight: the car yaws left, towards the dry side."""
    r = _car_loop(
        tmp_path,
        '[vehicle]\nmodel = "two-track"\nv0 = 20\n[[road.strip]]\ny_to = 0\ntheta = 4\n[[road.strip]]\ny_from = 0\n'
        "theta = 1\n[steering]\ndriver = false\n[end]\nt_max = 1",
    )
    w = r.world
    assert np.all(w["sw"] == 0.0)
    assert w["psi"][-1] > 0.02 and np.mean(w["yaw_rate"][-200:]) > 0.0


def test_a_users_single_wheel_firmware_runs_on_the_car_through_the_adapter(tmp_path):
    """docs/examples/bang_bang.py, unchanged, on each of the four wheels: it releases each wheel on its own, so the
    icy right wheels get less pressure than the dry left ones on split-mu."""
    example = Path(__file__).parents[1] / "docs" / "examples" / "bang_bang.py"
    r = _car_loop(
        tmp_path,
        '[vehicle]\nmodel = "two-track"\nv0 = 20\n[[road.strip]]\ny_to = 0\ntheta = 4\n[[road.strip]]\ny_from = 0\n'
        "theta = 1\n[end]\nt_max = 1.5\n[ecu.vehicle]\nyaw_limiter = false\nselect_low_rear = false",
        f"{example}:BangBang",
    )
    w = r.world
    front_left, front_right = w["pb_applied_fl"], w["pb_applied_fr"]
    assert np.mean(front_right) < 0.8 * np.mean(front_left)
    assert np.count_nonzero(r["pb_cmd_fl"] != r["pb_cmd_fr"]) > 100  # each wheel its own command


def test_absim_run_of_a_car_scenario_puts_four_wheels_on_the_bus_and_the_car_in_its_outputs(tmp_path, absim):
    """split-mu at 50 km/h through ``absim run`` (in-process, lockstep): can.log read back with python-can carries
    four different wheel speeds, summary.json the car's figures, run.rrd each wheel's series and the top view."""
    import can
    from rerun.chunk import RrdReader

    from dbc.node.runtime import read_trace
    from tests.support.runs import CODEC, absim_run, rrd_series

    res = absim_run(absim, tmp_path, str(SCENARIOS / "split-mu-50.toml"), "--in-process")
    assert res.returncode == 0, res.stderr
    speeds = {}
    with can.LogReader(str(tmp_path / "can.log")) as reader:
        for msg in reader:
            if msg.arbitration_id in (0x100, 0x101):
                d = CODEC.decode(msg, 0)
                if d is not None:
                    speeds.setdefault(d.tick, {}).update({k: v for k, v in d.signals.items() if "WheelSpeed" in k})
    assert sum(len(set(s.values())) == 4 for s in speeds.values() if len(s) == 4) > 100
    summary = json.loads((tmp_path / "summary.json").read_text())
    car = summary["car"]
    assert set(car["wheels"]) == {"fl", "fr", "rl", "rr"} and car["peak_yaw_rate_rad_s"] > 0.0
    assert car["lateral_deviation_m"] >= 0.0 and car["steering_wheel_max_rad"] >= car["steering_wheel_max_first_2s_rad"]
    st = read_trace(tmp_path / "sim_trace.csv")
    loads = st["fn_fl"] + st["fn_fr"] + st["fn_rl"] + st["fn_rr"]
    np.testing.assert_allclose(loads, 1701.0 * 9.81, rtol=1e-9)  # the sum of the normal loads is m g
    ticks, _, fn = rrd_series(tmp_path / "run.rrd", "/sim/fn_fr")
    assert ticks.size == st["t"].size and np.allclose(fn, st["fn_fr"])
    entities = {chunk.entity_path for chunk in RrdReader(tmp_path / "run.rrd").stream()}
    assert {"/car/road", "/car/lane", "/car/path", "/car/body"} <= entities
