"""The Rerun recording of a run: both processes on one timeline, equal to the CAN log and the ground
truth sample for sample, the blueprint in the file, ``rerun rrd verify``, and a killed ECU's recording."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from dbc.node.runtime import read_trace
from tests.support.runs import CODEC, read_log, rrd_series, rrd_texts
from tools.run.recording import rerun_cli

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def run_dir(default_run):
    """The session's default ``absim run`` (conftest): processes on the default bus, as a short run of this
    module's own was; these tests only read its folder, and hold for any stop (the tick count is the summary's)."""
    return default_run[0]


def decoded(log, frame_id: int) -> list[dict]:
    return [
        CODEC.db.decode_message(m.arbitration_id, m.data, decode_choices=False)
        for m in log
        if m.arbitration_id == frame_id
    ]


def test_one_recording_with_both_processes_and_the_blueprint(run_dir):
    r = RrdReader(run_dir / "run.rrd")
    recs = r.recordings()
    assert len(recs) == 1 and recs[0].application_id == "absim" and recs[0].recording_id.startswith("absim-")
    assert r.blueprints(), "the default blueprint is in the file"
    entities = {c.entity_path for c in r.stream()}
    assert {
        "/sim/v",
        "/sim/omega",
        "/sim/slip",
        "/sim/pb_applied",
        "/sim/pb_source",
        "/sim/distance",
        "/sim/accel",
    } <= entities
    assert {
        "/ecu/v_hat",
        "/ecu/theta_hat",
        "/ecu/e_y",
        "/ecu/nu_eq",
        "/ecu/sigma",
        "/ecu/pb_cmd",
        "/ecu/mode",
    } <= entities
    assert {"/sim/bus/tx/WheelSpeedFront", "/ecu/bus/rx/WheelSpeedFront", "/ecu/bus/rejected/crc"} <= entities
    assert {"/analysis/error/v", "/analysis/error/theta_rel"} <= entities


def test_values_equal_the_can_log_and_the_truth_sample_for_sample(run_dir):
    rrd, log = run_dir / "run.rrd", read_log(run_dir / "can.log")
    n = json.loads((run_dir / "summary.json").read_text())["ticks"]
    # brake command: the ECU's pb_cmd is what BrakeCommand carried, to the DBC's resolution
    tick, t, pb = rrd_series(rrd, "/ecu/pb_cmd")
    np.testing.assert_array_equal(tick, np.arange(n))  # no tick missing
    np.testing.assert_allclose(t, tick * 1e-3)  # simulated time lines up with the tick
    cmds = decoded(log, 0x110)
    np.testing.assert_array_equal([c["Tick"] for c in cmds], tick)
    np.testing.assert_allclose(pb, [c["BrakePressureCmd"] for c in cmds], atol=0.01)
    # wheel speed: the simulator's omega is what WheelSpeedFront carried
    tick, _, omega = rrd_series(rrd, "/sim/omega")
    np.testing.assert_array_equal(tick, np.arange(n))
    np.testing.assert_allclose(omega, [w["WheelSpeedFL"] for w in decoded(log, 0x100)], atol=0.0025)
    # theta_hat: every EcuStatus frame (every 10th tick) carries the recorded value
    tick, _, th = rrd_series(rrd, "/ecu/theta_hat")
    status = decoded(log, 0x200)
    np.testing.assert_allclose(th[::10][: len(status)], [s["RoadConditionEst"] for s in status], atol=0.0025)
    # ground truth: the recorded plant is the simulator's own trace
    truth = read_trace(run_dir / "sim_trace.csv")
    for name in ("v", "z", "theta", "pb_applied"):
        np.testing.assert_array_equal(rrd_series(rrd, f"/sim/{name}")[2], truth[name])


def test_events_with_levels(run_dir):
    texts = rrd_texts(run_dir / "run.rrd")
    assert ("/ecu/events", "INFO", "mode ABS_ACTIVE") in texts
    assert any(e == "/sim/events" and text.startswith("simulator started (lockstep") for e, _, text in texts)
    assert any(e == "/run/events" and text.startswith("stopped after") for e, _, text in texts)


def test_rrd_verify(run_dir):
    res = subprocess.run([*rerun_cli(), "rrd", "verify", str(run_dir / "run.rrd")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_absim_view_prints_the_command_without_a_display(run_dir, absim, monkeypatch):
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = subprocess.run([absim, "view", str(run_dir)], capture_output=True, text=True, env=env)
    assert res.returncode == 0 and f"rerun {run_dir / 'run.rrd'}" in res.stdout
    res = subprocess.run([absim, "view", str(run_dir / "nothing")], capture_output=True, text=True, env=env)
    assert res.returncode == 1 and "no run.rrd or replay.rrd here" in res.stderr


def test_a_missing_viewer_degrades_to_the_file(short_run):
    out, res, _ = short_run  # with --rerun-connect to a port where no viewer listens
    assert "no Rerun viewer at rerun+http://127.0.0.1:9/proxy" in res.stderr
    assert rrd_series(out / "run.rrd", "/ecu/pb_cmd")[0].size == 1000
