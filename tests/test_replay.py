"""``absim replay``: a recorded log through the observer, end to end on real files, real runs and real buses."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader

from dbc.base.errors import ConfigError
from dbc.codec import Codec, load_file
from dbc.node.runtime import read_trace
from ecu.calibration import Calibration
from ecu.firmwares.observer_smc import ObserverSmc
from tests.support.replay_reference import replay_reference
from tests.support.runs import DATA, blueprint_rows, bus_client, rrd_series, rrd_texts, write_test_keys
from tests.support.synthetic import drive_frames, write_log
from tools.loop.closed_loop import LoopConfig, paper_controller, run_loop
from tools.replay.engine import Replay, ReplayOptions
from tools.replay.logfile import LogFile, Problems
from tools.replay.signalmap import absim_map, load_signal_map
from tools.run.blueprint import OPEN_SPEED
from tools.run.recording import rerun_cli
from vehicle_sim.road import ThetaProfile

CAR_DBC, CAR_MAP = DATA / "car.dbc", DATA / "car_signals.toml"
T0 = 1.7e9


def replay(absim: str, log: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [absim, "replay", str(log), "--out", str(out), *args], capture_output=True, text=True, timeout=300
    )


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def estimates(out: Path) -> dict[str, np.ndarray]:
    t = pq.read_table(out / "estimates.parquet")
    return {name: t[name].to_numpy() for name in t.column_names}


# -- an absim run, replayed -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def replayed_run(tmp_path_factory, absim, default_run):
    """The shared default ``absim run`` (conftest) and ``absim replay --shadow`` of its CAN log."""
    run, _ = default_run
    out = tmp_path_factory.mktemp("replay")
    res = replay(absim, run / "can.log", out, "--shadow")
    assert res.returncode == 0, res.stderr
    return run, out, res


def test_replaying_a_run_reproduces_the_ecus_estimates(replayed_run):
    run, out, _ = replayed_run
    s = summary(out)
    st = s["ecu_status"]
    # every EcuStatus frame of the run against the replayed estimate at the same tick, within the DBC's step
    assert st["frames"] == s["frames_by_message"]["EcuStatus"] > 400
    for name in ("v_hat", "theta_hat", "s_hat", "slip_hat", "sigma"):
        assert st["max_abs_diff"][name] <= st["resolution"][name] / 2 + 1e-9, name
    assert st["within_resolution"] is True
    # and against the ECU's own unquantized trace, tick by tick: replay's input is the logged command, rounded
    # to the DBC's 0.01 Pa, where the ECU used its exact value: that leaves differences far under the DBC's step
    ecu = read_trace(run / "ecu_trace.csv")
    est = estimates(out)
    ticks = est["tick"].astype(int)
    assert ticks.size == s["samples"] == s["frames_by_message"]["WheelSpeedFront"]
    row = {int(k): i for i, k in enumerate(ecu["sim_tick"].astype(int))}
    idx = np.array([row[k] for k in ticks])
    for name in ("v_hat", "theta_hat", "z_hat", "x3_hat"):
        assert np.max(np.abs(est[name] - ecu[name][idx])) < 1e-4, name
    assert s["problems"]["total"] == 0 and s["time_base"] == "tick"


def test_the_shadow_controller_commands_what_the_ecu_did(replayed_run):
    run, out, _ = replayed_run
    est = estimates(out)
    log = [m for m in can.LogReader(str(run / "can.log")) if m.arbitration_id == 0x110]
    cmd = load_file().get_message_by_name("BrakeCommand")
    sent = np.array([cmd.decode(bytes(m.data))["BrakePressureCmd"] for m in log])
    assert sent.size == est["pb_shadow"].size
    # the command the ECU sent answering each sample, within its 0.01 Pa step and the inputs' rounding
    assert np.max(np.abs(est["pb_shadow"] - sent)) < 1.0
    assert set(np.unique(est["mode_shadow"])) <= {0, 1}


def test_the_replay_recording_holds_the_estimates(replayed_run):
    _, out, _ = replayed_run
    est = estimates(out)
    for entity, column in (
        ("/ecu/v_hat", "v_hat"),
        ("/ecu/theta_hat", "theta_hat"),
        ("/ecu/omega_meas", "omega_meas"),
        ("/ecu/pb_cmd", "pb"),
        ("/shadow/pb_cmd", "pb_shadow"),
    ):
        ticks, times, values = rrd_series(out / "replay.rrd", entity)
        np.testing.assert_array_equal(ticks, est["tick"])
        np.testing.assert_allclose(times, est["t"], atol=1e-9)
        np.testing.assert_array_equal(values, est[column])
    subprocess.run([*rerun_cli(), "rrd", "verify", str(out / "replay.rrd")], check=True, capture_output=True)


def test_the_replay_recording_opens_like_a_runs(replayed_run):
    """replay.rrd's layout on sim_time, run to its end by the viewer (tests/test_view.py has run.rrd's), and its
    columns already in few chunks: one per entity for the default run's log."""
    _, out, _ = replayed_run
    panel = blueprint_rows(out / "replay.rrd")["/time_panel"]
    assert panel["TimePanelBlueprint:timeline"].to_pylist() == [["sim_time"]]
    assert panel["TimePanelBlueprint:playback_speed"].to_pylist() == [[OPEN_SPEED]]
    chunks = list(RrdReader(out / "replay.rrd").stream())
    assert len(chunks) == len({c.entity_path for c in chunks})


def test_replay_prints_one_line_and_quiet_prints_nothing(replayed_run, absim, tmp_path):
    run, _, res = replayed_run
    assert "status frames: max |diff| v_hat" in res.stdout and res.stderr == ""
    quiet = replay(absim, run / "can.log", tmp_path, "--quiet", "--no-rerun", "--table", "csv")
    assert quiet.returncode == 0 and quiet.stdout == quiet.stderr == ""
    table = pacsv.read_csv(tmp_path / "estimates.csv")
    assert table.num_rows == summary(tmp_path)["samples"] and not (tmp_path / "replay.rrd").exists()
    np.testing.assert_array_equal(table["v_hat"].to_numpy(), estimates(replayed_run[1])["v_hat"])


# -- the fast path against the naive one -----------------------------------------------------------------


def _fast(
    log: Path, smap, db, absim: bool, opts: ReplayOptions = ReplayOptions(), chunk: int = 997
) -> dict[str, np.ndarray]:
    rp = Replay(ObserverSmc(), smap, LogFile(log), Problems(), opts, db, absim)
    cols = [rp.feed(c)[0] for c in LogFile(log).chunks(chunk)]  # small chunks: state carried across many
    return {k: np.concatenate([c[k] for c in cols]) for k in cols[0]}


def test_fast_and_naive_paths_agree_on_an_absim_log(tmp_path):
    log = tmp_path / "drive.log"
    write_log(str(log), drive_frames(3000))
    db = load_file()
    fast = _fast(log, absim_map(db), db, True)
    naive = replay_reference(str(log), ObserverSmc(), absim_map(db), use_tick=True)
    assert fast["v_hat"].size == naive["v_hat"].size == 3000
    for name in ("z_hat", "v_hat", "x3_hat", "theta_hat", "pb", "omega_meas"):
        np.testing.assert_allclose(fast[name], naive[name], rtol=0, atol=1e-9, err_msg=name)  # FMA rounding


# -- a production car's log: its own DBC, a mapping file, wheel speed every 20 ms ------------------------


@pytest.fixture(scope="module")
def car_drive():
    """The observer loop on the plant at 1 ms (the truth), and what a car's bus would carry of it: wheel speed
    in km/h every 20 ms (+-1 ms jitter), brake pressure in bar every 10 ms on an extended id."""
    r = run_loop(
        LoopConfig(
            mode="observer",
            t_end=2.0,
            theta=ThetaProfile.constant(1.0),
            calibration=Calibration(controller=paper_controller("observer")),
        )
    )
    db = cantools.database.load_file(CAR_DBC)
    ws, bp = db.get_message_by_name("WHEEL_SPEEDS"), db.get_message_by_name("BRAKE_PRESSURE")
    rng = np.random.default_rng(3)
    samples, k = [], 0
    while k < r.t.size:
        samples.append(k)
        k += 20 + int(rng.integers(-1, 2))
    msgs = []
    for j in range(r.t.size):
        if j % 10 == 0 and j > 0:  # the pressure applied over the millisecond before, 1 bar = 50 Pa of the model
            bar = r.pb[j - 1] / 50.0
            msgs.append(
                can.Message(
                    timestamp=T0 + r.t[j],
                    arbitration_id=bp.frame_id,
                    is_extended_id=True,
                    data=bp.encode({"BRAKE_PRESSURE_FL": bar, "BRAKE_PRESSURE_FR": bar}),
                )
            )
        if samples and j == samples[0]:
            samples.pop(0)
            kmh = r.omega[j] * 0.323 * 3.6
            msgs.append(
                can.Message(
                    timestamp=T0 + r.t[j] + 1e-5,
                    arbitration_id=ws.frame_id,
                    is_extended_id=False,
                    data=ws.encode(
                        {"WHEEL_SPEED_FL": kmh, "WHEEL_SPEED_FR": kmh, "WHEEL_SPEED_RL": kmh, "COUNTER": j % 16}
                    ),
                )
            )
    return r, msgs


def test_a_car_log_at_20_ms_gives_a_stable_accurate_observer(car_drive, absim, tmp_path):
    r, msgs = car_drive
    log = tmp_path / "car.blf"
    write_log(str(log), msgs)
    res = replay(absim, log, tmp_path / "out", "--dbc", str(CAR_DBC), "--signals", str(CAR_MAP))
    assert res.returncode == 0, res.stderr
    s = summary(tmp_path / "out")
    assert s["dbc"] == "user" and s["time_base"] == "stamps" and s["problems"]["total"] == 0
    assert s["frames_by_message"] == {"WHEEL_SPEEDS": s["samples"], "BRAKE_PRESSURE": 200}
    est = estimates(tmp_path / "out")
    at = np.round((est["log_time"] - 1e-5 - T0) / 1e-3).astype(int)
    np.testing.assert_allclose(est["omega_meas"], r.omega[at], atol=0.01 / 3.6 / 0.323)
    v_err = est["v_hat"] - r.x[at, 1]
    assert np.all(np.isfinite(v_err)) and np.max(np.abs(v_err)) < 0.2  # 1 ms: 0.006 m/s; the 20 ms hold costs the rest
    assert abs(est["theta_hat"][-1] - 1.0) < 0.02


def test_fast_and_naive_paths_agree_on_a_car_log(car_drive, tmp_path):
    _, msgs = car_drive
    log = tmp_path / "car.asc"
    write_log(str(log), msgs)
    db = cantools.database.load_file(CAR_DBC)
    smap = load_signal_map(CAR_MAP, db)
    fast = _fast(log, smap, db, False)
    naive = replay_reference(str(log), ObserverSmc(), smap, use_tick=False)
    assert fast["v_hat"].size == naive["v_hat"].size > 90
    for name in ("z_hat", "v_hat", "x3_hat", "theta_hat", "pb", "omega_meas"):
        np.testing.assert_allclose(fast[name], naive[name], rtol=0, atol=1e-9, err_msg=name)  # FMA rounding


def test_a_foreign_dbc_needs_a_mapping(absim, tmp_path):
    log = tmp_path / "x.log"
    write_log(str(log), drive_frames(10))
    res = replay(absim, log, tmp_path / "out", "--dbc", str(CAR_DBC))
    assert res.returncode == 1 and f"{CAR_DBC} is not absim's DBC: give --signals MAP" in res.stderr


@pytest.mark.parametrize(
    "change, message",
    [
        (("gain = 0.0005", ""), "[brake_pressure]: missing gain"),
        (('unit = "km/h"', 'unit = "mph"'), "[wheel_speed] unit: 'mph' is not one of rad/s, rpm, km/h, m/s"),
        (("radius = 0.323", ""), "[wheel_speed] radius: expected a positive number (needed to read km/h)"),
        (("gain = 0.0005", "gain = -1"), "[brake_pressure] gain: expected a positive number"),
        (
            ('signal = "WHEEL_SPEED_FL"', 'signal = "WHEEL_SPEED_XX"'),
            "message WHEEL_SPEEDS has no signal 'WHEEL_SPEED_XX'",
        ),
        (('message = "BRAKE_PRESSURE"', 'message = "BRAKES"'), "the DBC has no message 'BRAKES'"),
        (("[wheel_speed]", "[wheel]"), "unknown table [wheel]"),
    ],
)
def test_a_bad_mapping_is_named(tmp_path, change, message):
    text = CAR_MAP.read_text()
    old, new = change
    assert old in text
    bad = tmp_path / "map.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        load_signal_map(bad, cantools.database.load_file(CAR_DBC))
    assert str(bad) in str(e.value) and message in str(e.value)


def test_mapping_units_convert_to_the_models(tmp_path):
    db = cantools.database.load_file(CAR_DBC)
    for unit, radius, factor in (
        ("rad/s", None, 1.0),
        ("rpm", None, 2 * np.pi / 60),
        ("km/h", 0.3, 1 / 3.6 / 0.3),
        ("m/s", 0.3, 1 / 0.3),
    ):
        text = CAR_MAP.read_text().replace('unit = "km/h"', f'unit = "{unit}"')
        text = text.replace("radius = 0.323", f"radius = {radius}" if radius else "")
        (tmp_path / "m.toml").write_text(text)
        assert load_signal_map(tmp_path / "m.toml", db).wheel.scale == pytest.approx(factor, rel=1e-15)
    for unit, factor in (("Pa", 1.0), ("kPa", 1e3), ("MPa", 1e6), ("bar", 1e5), ("psi", 6894.757293168361)):
        (tmp_path / "m.toml").write_text(CAR_MAP.read_text().replace('unit = "bar"', f'unit = "{unit}"'))
        assert load_signal_map(tmp_path / "m.toml", db).brake.scale == pytest.approx(factor * 0.0005, rel=1e-15)


# -- bad frames in an absim log ---------------------------------------------------------------------------


def _drive(n: int) -> list[can.Message]:
    return list(drive_frames(n))


def _replay_frames(
    tmp_path: Path, frames: list[can.Message], *args: str, absim: str
) -> tuple[subprocess.CompletedProcess, Path]:
    log = tmp_path / "bad.log"
    write_log(str(log), frames)
    out = tmp_path / "out"
    return replay(absim, log, out, "--no-rerun", *args), out


def _line_of(frames: list[can.Message], i: int) -> int:
    return i + 1  # candump .log: one frame per line


def _wheel_indexes(frames: list[can.Message]) -> list[int]:
    return [i for i, f in enumerate(frames) if f.arbitration_id == 0x100]


def test_frames_of_the_wrong_length_are_skipped_and_named(tmp_path, absim):
    frames = _drive(300)
    i = _wheel_indexes(frames)[100]
    frames[i].data = frames[i].data[:5]
    frames[i].dlc = 5
    res, out = _replay_frames(tmp_path, frames, absim=absim)
    assert res.returncode == 0, res.stderr
    assert (
        f"bad.log line {_line_of(frames, i)}: WheelSpeedFront (0x100) has 5 bytes, the DBC says 16; skipped"
        in res.stderr
    )
    s = summary(out)
    assert s["problems"]["counts"] == {"length": 1} and s["samples"] == 299


def test_a_bad_crc_and_a_repeated_counter_are_skipped(tmp_path, absim):
    frames = _drive(300)
    w = _wheel_indexes(frames)
    frames[w[50]].data[4] ^= 0x01  # the payload changed under its CRC
    frames.insert(w[80] + 1, frames[w[80]])  # the same frame twice: a stale alive counter
    res, out = _replay_frames(tmp_path, frames, absim=absim)
    assert res.returncode == 0, res.stderr
    assert f"line {w[50] + 1}: WheelSpeedFront: bad CRC; skipped" in res.stderr
    assert f"line {w[80] + 2}: WheelSpeedFront: alive counter repeats (a stale frame); skipped" in res.stderr
    assert summary(out)["problems"]["counts"] == {"e2e": 2}


def test_timestamps_that_go_backwards_and_gaps(tmp_path, absim):
    frames = _drive(600)
    w = _wheel_indexes(frames)
    codec = Codec.from_file()
    # a wheel-speed frame stamped 50 ms in the past (with a fresh alive counter), then a 300 ms silence
    old = codec.encode("WheelSpeedFront", {"WheelSpeedFL": 90.0, "WheelSpeedFR": 90.0}, tick=10)
    old.timestamp, old.channel = frames[w[200]].timestamp - 0.05, 0
    kept = frames[: w[200] + 1] + [old] + [f for f in frames[w[200] + 1 :] if not (w[200] < frames.index(f) < w[500])]
    res, out = _replay_frames(tmp_path, kept, "--time-base", "stamps", absim=absim)
    assert res.returncode == 0, res.stderr
    s = summary(out)
    assert s["problems"]["counts"] == {"backwards": 1, "gap": 2}, res.stderr  # wheel speed and brake pressure
    assert f"bad.log line {w[200] + 2}: WheelSpeedFront at timestamp" in res.stderr and "is not after" in res.stderr
    assert "0.3 s since the sample before (cycle 0.001 s); the observer starts again" in res.stderr
    assert "BrakeCommand: 0.301 s since the frame before (cycle 0.001 s); the pressure before it was held" in res.stderr
    assert s["observer_restarts"] == 2


def test_strict_stops_at_the_first_problem_and_keeps_what_it_has(tmp_path, absim):
    frames = _drive(300)
    i = _wheel_indexes(frames)[100]
    frames[i].data = frames[i].data[:5]
    res, out = _replay_frames(tmp_path, frames, "--strict", absim=absim)
    assert res.returncode == 1
    assert f"error: {tmp_path / 'bad.log'} line {i + 1}: WheelSpeedFront (0x100) has 5 bytes" in res.stderr
    assert "(--strict stops at the first problem)" in res.stderr
    s = summary(out)
    assert s["stopped"] and "--strict" in s["stopped"] and s["outcome"] == "failed"
    # the problem is in the first chunk, so nothing was replayed: a failed replay leaves no empty table
    assert s["samples"] == 0 and s["outputs"] == {"table": None, "recording": None}
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_an_unknown_format_is_named(tmp_path, absim):
    bad = tmp_path / "drive.xyz"
    bad.write_text("(1.0) can0 100#00\n")
    res = replay(absim, bad, tmp_path / "out")
    assert res.returncode == 1 and f"{bad}: unknown log format '.xyz'; python-can reads .log .asc" in res.stderr


def test_problems_reach_the_recording(tmp_path, absim):
    frames = _drive(200)
    i = _wheel_indexes(frames)[40]
    frames[i].data = frames[i].data[:5]
    log = tmp_path / "bad.log"
    write_log(str(log), frames)
    res = replay(absim, log, tmp_path / "out")
    assert res.returncode == 0, res.stderr
    texts = [t for e, _, t in rrd_texts(tmp_path / "out" / "replay.rrd") if e == "/replay/events"]
    assert any(f"line {i + 1}: WheelSpeedFront (0x100) has 5 bytes" in t for t in texts)


# -- onto a live bus ----------------------------------------------------------------------------------------


def test_a_recorded_drive_drives_a_live_ecu(tmp_path, absim):
    """``absim replay --to-bus`` plays the simulator's frames of a drive onto the default bus's server; a live
    ``absim ecu`` answers each wheel-speed frame with a brake command for the same tick."""
    from tools.run.processes import start_bus_server

    frames = [f for f in drive_frames(200, t0=0.0) if f.arbitration_id in (0x100, 0x101, 0x120)]
    log = tmp_path / "sim_only.blf"
    write_log(str(log), frames)
    server, bus_args, _ = start_bus_server(tmp_path)
    keys = write_test_keys(tmp_path)
    ecu = subprocess.Popen(
        [absim, "ecu", *bus_args, "--key-file", str(keys), "--out", str(tmp_path / "ecu")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        with bus_client(bus_args) as listener:
            deadline = time.monotonic() + 120
            while not (tmp_path / "ecu" / ".ecu.ready").exists():  # the ECU is on the bus
                assert ecu.poll() is None and time.monotonic() < deadline, "the ECU did not start"
                time.sleep(0.05)
            res = subprocess.run(
                [absim, "replay", str(log), "--to-bus", *bus_args, "--key-file", str(keys), "--speed", "1"],
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert res.returncode == 0, res.stderr
            assert f"played {len(frames)} frames" in res.stdout
            answers = []
            deadline = time.monotonic() + 30
            while len(answers) < 200 and time.monotonic() < deadline:
                m = listener.recv(0.5)
                if m is not None and m.arbitration_id == 0x110:
                    answers.append(m)
    finally:
        ecu.terminate()
        ecu.wait(timeout=30)
        server.stop()
    cmd = load_file().get_message_by_name("BrakeCommand")
    ticks = [cmd.decode(bytes(m.data))["Tick"] for m in answers]
    assert ticks == list(range(200))


def test_view_opens_a_replay_folder(replayed_run, absim):
    _, out, _ = replayed_run
    res = subprocess.run([absim, "view", str(out)], capture_output=True, text=True, env={**os.environ, "DISPLAY": ""})
    assert res.returncode == 0 and f"rerun {out / 'replay.rrd'}" in res.stdout


@pytest.fixture(scope="module")
def long_log(tmp_path_factory) -> Path:
    """A drive of 60000 wheel-speed samples: with --shadow it replays for seconds, so a signal lands in it."""
    log = tmp_path_factory.mktemp("long") / "long.log"
    write_log(str(log), drive_frames(60000))
    return log


def test_sigterm_stops_at_a_chunk_and_leaves_every_output_whole(tmp_path, absim, long_log):
    log = long_log
    out = tmp_path / "out"
    # --shadow makes the replay take seconds (about 0.1 ms a sample), so the signal lands in the middle of it
    proc = subprocess.Popen(
        [absim, "replay", str(log), "--out", str(out), "--shadow"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not any(out.glob(".estimates.parquet.*.partial")):  # written under a partial name until it ends
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(1.0)  # into the replay; where exactly it stops does not matter
    proc.terminate()
    _, err = proc.communicate(timeout=120)
    s = summary(out)
    assert proc.returncode == 130 and s["stopped"] == "interrupted", err
    assert "the outputs hold what was replayed until then" in err
    assert 0 < s["samples"] < 60000
    assert pq.read_table(out / "estimates.parquet").num_rows == s["samples"]
    subprocess.run([*rerun_cli(), "rrd", "verify", str(out / "replay.rrd")], check=True, capture_output=True)


def test_a_log_without_brake_frames_or_with_a_first_chunk_without_wheel_speed(tmp_path):
    """No brake frame at all holds 0 Pa; a first chunk of other messages still powers the observer up at the
    first wheel-speed sample (small chunks put each case at a chunk boundary)."""
    db = load_file()
    frames = [f for f in drive_frames(400) if f.arbitration_id != 0x110]
    codec = Codec.from_file()
    lead = [
        codec.encode(
            "EcuDiagnostic",
            {
                "FaultFlags": 0,
                "RejectedCrc": 0,
                "RejectedCounter": 0,
                "RejectedLength": 0,
                "RejectedUnknownId": 0,
                "Timeouts": 0,
            },
        )
        for _ in range(30)
    ]
    for f in lead:
        f.timestamp = frames[0].timestamp - 0.1
    log = tmp_path / "nobrake.log"
    write_log(str(log), lead + frames)
    fast = _fast(log, absim_map(db), db, True, chunk=25)
    assert fast["v_hat"].size == 400 and np.all(fast["pb"] == 0.0)
    assert fast["v_hat"][0] == pytest.approx(fast["omega_meas"][0] * 0.323)  # powered up from the wheel


def test_a_log_without_wheel_speed_is_an_error(tmp_path, absim):
    log = tmp_path / "brakes_only.log"
    write_log(str(log), [f for f in drive_frames(100) if f.arbitration_id == 0x110])
    res = replay(absim, log, tmp_path / "out", "--no-rerun")
    assert res.returncode == 1
    assert (
        f"{log} has no usable WheelSpeedFront frame (0x100) to run the observer on; messages in it: BrakeCommand"
        in res.stderr
    )
    assert summary(tmp_path / "out")["span_s"] is None


def test_two_channels_need_a_choice(tmp_path, absim):
    two = [
        can.Message(
            timestamp=f.timestamp, arbitration_id=f.arbitration_id, is_extended_id=False, data=f.data, channel=ch
        )
        for f in drive_frames(300)
        for ch in (0, 1)
    ]  # candump writes them as can0, can1
    log = tmp_path / "two.log"
    write_log(str(log), two)
    res = replay(absim, log, tmp_path / "out", "--no-rerun")
    assert (
        res.returncode == 1
        and f"{log}: 0x100 comes on channels can0, can1; choose one with --log-channel" in res.stderr
    )
    res = replay(absim, log, tmp_path / "out", "--no-rerun", "--log-channel", "can1")
    assert res.returncode == 0, res.stderr
    s = summary(tmp_path / "out")
    assert s["samples"] == 300 and s["problems"]["total"] == 0


def test_on_the_tick_time_base_a_timestamp_that_goes_back_is_reported(tmp_path, absim):
    frames = _drive(300)
    i = _wheel_indexes(frames)[120]
    frames[i].timestamp -= 0.5  # the Tick still places the sample: it is used
    res, out = _replay_frames(tmp_path, frames, absim=absim)
    assert res.returncode == 0, res.stderr
    assert f"bad.log line {i + 1}: timestamp" in res.stderr and "(the samples are timed by their Tick)" in res.stderr
    s = summary(out)
    assert s["problems"]["counts"] == {"backwards": 1} and s["samples"] == 300


def test_a_silence_of_the_brake_pressure_is_reported(tmp_path, absim):
    frames = _drive(300)
    brakes = [i for i, f in enumerate(frames) if f.arbitration_id == 0x110]
    silent = set(brakes[100:150])  # 50 ticks without a brake command
    kept = [f for i, f in enumerate(frames) if i not in silent]
    res, out = _replay_frames(tmp_path, kept, absim=absim)
    assert res.returncode == 0, res.stderr
    line = kept.index(frames[brakes[150]]) + 1
    assert (
        f"bad.log line {line}: BrakeCommand: 0.051 s since the frame before (cycle 0.001 s); the pressure before "
        f"it was held meanwhile"
    ) in res.stderr
    assert summary(out)["problems"]["counts"] == {"gap": 1}


def test_the_shadow_runs_any_firmware(tmp_path, absim, default_run):
    """``--shadow --firmware rule-based`` on the default run's log: the rule-based ABS's own signals beside the
    observer's, its command under the driver's demand, and the shadow's firmware named in the summary."""
    run, _ = default_run
    res = replay(absim, run / "can.log", tmp_path, "--shadow", "--firmware", "rule-based")
    assert res.returncode == 0, res.stderr
    est = estimates(tmp_path)
    assert {"phase", "a_w", "pb_shadow", "mode_shadow"} <= set(est)
    assert set(np.unique(est["phase"])) >= {1, 2, 3}  # it builds, holds and dumps on the logged wheel speed
    assert np.all(est["pb_shadow"] <= 5000.0 + 1e-9) and est["pb_shadow"].max() > 500.0
    assert summary(tmp_path)["shadow_firmware"] == "RuleBasedAbs"


# -- outputs: atomic, never stale, always saying how the replay ended ---------------------------------------


def test_a_killed_replay_leaves_no_earlier_output_beside_its_own(tmp_path, absim, long_log):
    """SIGKILL in the middle of a replay into a folder that holds an earlier replay: neither the earlier summary
    nor the killed one's table (a Parquet file without its footer) is left to be read; the next replay into the
    folder clears what the killed one left and completes."""
    out = tmp_path / "out"
    short = tmp_path / "short.log"
    write_log(str(short), drive_frames(200))
    assert replay(absim, short, out, "--no-rerun").returncode == 0
    assert summary(out)["outcome"] == "completed"
    proc = subprocess.Popen(
        [absim, "replay", str(long_log), "--out", str(out), "--shadow"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not any(out.glob(".estimates.parquet.*.partial")):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(0.5)
    proc.kill()
    proc.communicate(timeout=60)
    assert [p.name for p in out.iterdir() if not p.name.startswith(".")] == []
    res = replay(absim, short, out)
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["estimates.parquet", "replay.rrd", "summary.json"]
    assert pq.read_table(out / "estimates.parquet").num_rows == summary(out)["samples"] == 200


def test_strict_in_a_later_chunk_keeps_what_was_replayed_and_says_it_failed(tmp_path):
    from dbc.base.errors import LogError
    from tools.replay.driver import replay_log

    frames = _drive(300)
    i = _wheel_indexes(frames)[200]
    frames[i].data = frames[i].data[:5]
    log = tmp_path / "bad.log"
    write_log(str(log), frames)
    db, out = load_file(), tmp_path / "out"
    out.mkdir()
    with pytest.raises(LogError, match=f"{log} line {i + 1}: WheelSpeedFront"):
        replay_log(
            LogFile(log, Problems(strict=True)),
            ObserverSmc(Calibration()),
            absim_map(db),
            db,
            True,
            ReplayOptions(),
            out,
            rerun=False,
            chunk=100,
        )
    s = summary(out)
    assert s["outcome"] == "failed" and "--strict" in s["stopped"] and 0 < s["samples"] < 300
    assert pq.read_table(out / "estimates.parquet").num_rows == s["samples"]
    assert not list(out.glob(".*partial"))


def test_logs_with_one_stem_get_folders_of_their_own(tmp_path, absim):
    from tools.replay.command import default_out

    logs = [tmp_path / "a" / "can.log", tmp_path / "b" / "can.log"]
    for log in logs:
        log.parent.mkdir()
        write_log(str(log), drive_frames(50))
        res = subprocess.run(
            [absim, "replay", str(log), "--no-rerun", "--quiet"], cwd=tmp_path, capture_output=True, text=True
        )
        assert res.returncode == 0, res.stderr
    folders = sorted((tmp_path / "runs" / "replay").iterdir())
    assert len(folders) == 2 and all(f.name.startswith("can.log-") for f in folders)
    assert sorted(json.loads((f / "summary.json").read_text())["log"] for f in folders) == sorted(map(str, logs))
    assert default_out(tmp_path / "a" / "can.blf") != default_out(logs[0]) == default_out(logs[0])


def test_a_read_only_output_folder_is_one_error_before_anything_is_read(tmp_path, absim):
    """A folder that cannot be written (read-only: a bind mount in a private mount namespace, since root writes
    through permission bits; a chmod otherwise) is one error line, with nothing in it touched."""
    log = tmp_path / "drive.log"
    write_log(str(log), drive_frames(50))
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{}\n")  # what was there stays
    argv = [absim, "replay", str(log), "--out", str(out)]
    if os.geteuid() == 0:
        script = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"'
        res = subprocess.run(["unshare", "-m", "sh", "-c", script, str(out), *argv], capture_output=True, text=True)
    else:
        out.chmod(0o555)
        res = subprocess.run(argv, capture_output=True, text=True)
        out.chmod(0o755)
    assert res.returncode == 1
    assert res.stderr.startswith(f"absim replay: error: cannot write the replay's outputs into {out}: ")
    assert len(res.stderr.splitlines()) == 1, res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"] and (out / "summary.json").read_text() == "{}\n"


def test_a_shadow_firmware_that_crashes_is_one_line_and_the_replay_never_starts(tmp_path, absim, default_run):
    """``--shadow --firmware`` of a user's file goes through the firmware probe first (as ``absim run``'s does): a
    firmware that segfaults at import is one line naming it, and no output folder is made."""
    run, _ = default_run
    (tmp_path / "bad.py").write_text("import ctypes\nctypes.string_at(0)\n\nclass X:\n    pass\n")
    out = tmp_path / "r"
    res = replay(absim, run / "can.log", out, "--shadow", "--firmware", f"{tmp_path / 'bad.py'}:X")
    assert res.returncode == 1, res.stderr
    assert res.stderr.strip().splitlines() == [
        f"absim replay: error: --firmware: firmware {tmp_path / 'bad.py'}:X: its process was killed by signal 11 "
        "(SIGSEGV) during import"
    ]
    assert not out.exists()
