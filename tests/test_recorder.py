"""The recorder process (``dbc.node.recorder``): what a node's ticks become in its trace and .rrd, read back with
``read_trace`` and rerun's RrdReader; a node killed with SIGKILL still leaves both readable; a recorder that
dies or stalls never stops or slows the node."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from typing import NamedTuple

import numpy as np
from rerun.chunk import RrdReader

from dbc.codec import Codec
from dbc.messages import FaultFlag
from dbc.node.record_layout import PREFIX
from dbc.node.recorder import handle
from dbc.node.recorder.handle import Recorder, _alive, wait_recorded
from dbc.node.recorder.protocol import TAKEN, WRITTEN
from dbc.node.runtime import TxLog, read_trace
from dbc.node.telemetry import RerunOptions
from ecu.app import EcuApp
from ecu.firmwares.observer_smc import ObserverSmc
from ecu.node import NODE, recording
from tests.support.runs import KEYS, exchange, rrd_series, rrd_texts
from tools.run.recording import rerun_cli

MS = 1_000_000


class Row(NamedTuple):
    t: float
    tick: int
    v: float
    x3: float
    mode: int


def rows_of(n: int, before: int = 0) -> list[tuple]:
    """``before`` rows off the timeline (tick -1, the node's own clock), then ticks 0..n-1."""
    out = [(0.0005 * i, -1, 30.0, 0.0, 0) for i in range(before)]
    return out + [(k * 1e-3, k, 30.0 - 0.01 * k, -0.001 * (k % 7), k % 3) for k in range(n)]


def test_a_trace_and_an_rrd_that_read_back(tmp_path):
    events: list = []
    rec = Recorder(
        "sim",
        tmp_path / "trace.csv",
        Row._fields,
        RerunOptions("absim-test", tmp_path / "sim.rrd"),
        realtime=True,
        signals={"v": "v", "vr": "-x3", "r_omega": "v + x3", "mode": "mode"},
        events=events,
    )
    rec.event(0.0, 0, "INFO", "started")
    rows = rows_of(1000, before=5)
    for i, r in enumerate(rows):
        if r[1] == 500:
            events.append((0.5, "WARN", "halfway"))
        # a NamedTuple with numpy numbers (marshal takes neither) as well as plain tuples
        rec.tick(r[0], r[1], Row(*map(np.float64, r)) if i % 2 else r)
    rec.close(1.0, 1000, "stopped")
    # the trace: every row, every column, exactly
    tr = read_trace(tmp_path / "trace.csv")
    assert list(tr) == list(Row._fields)
    np.testing.assert_array_equal(np.column_stack([tr[c] for c in Row._fields]), np.array(rows, dtype=float))
    # the .rrd: the signals computed from the columns, on the tick's place of the timeline (tick >= 0 only)
    on = np.array(rows[5:], dtype=float)
    tick, t, vr = rrd_series(tmp_path / "sim.rrd", "/sim/vr")
    np.testing.assert_array_equal(tick, np.arange(1000))
    np.testing.assert_allclose(t, tick * 1e-3)
    np.testing.assert_array_equal(vr, -on[:, 3])
    np.testing.assert_array_equal(rrd_series(tmp_path / "sim.rrd", "/sim/r_omega")[2], on[:, 2] + on[:, 3])
    np.testing.assert_array_equal(rrd_series(tmp_path / "sim.rrd", "/sim/mode")[2], on[:, 4])
    reader = RrdReader(tmp_path / "sim.rrd")
    rec_ = reader.recordings()[0]
    assert rec_.application_id == "absim" and rec_.recording_id == "absim-test"
    timelines = {tl for c in reader.stream() if c.entity_path == "/sim/v" for tl in c.timeline_names}
    assert {"sim_time", "tick", "wall_time"} <= timelines  # real time: the wall clock too
    texts = rrd_texts(tmp_path / "sim.rrd")
    assert [x for x in texts if x[0] == "/sim/events"] == [
        ("/sim/events", "INFO", "started"),
        ("/sim/events", "WARN", "halfway"),
        ("/sim/events", "INFO", "stopped"),
    ]
    res = subprocess.run([*rerun_cli(), "rrd", "verify", str(tmp_path / "sim.rrd")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    marker = json.loads((tmp_path / ".sim.recorded").read_text())
    assert marker["rows"] == len(rows) and marker["closed"]
    assert not _alive(marker["pid"])  # close() returns once the recorder has exited


def test_a_row_that_is_not_the_columns_numbers_is_dropped_said_once_and_the_rest_kept(tmp_path, capfd):
    rec = Recorder("sim", tmp_path / "trace.csv", Row._fields)
    rows = rows_of(10)
    for r in rows:
        rec.tick(r[0], r[1], r)
        if r[1] == 3:
            rec.tick(r[0], r[1], (*r[:2], "fast", *r[3:]))  # not a number
            rec.tick(r[0], r[1], r[:4])  # a column short
            rec.tick(r[0], r[1], (*r, 1.0))  # one too many
    rec.close(0.01, 9)
    np.testing.assert_array_equal(
        np.column_stack([read_trace(tmp_path / "trace.csv")[c] for c in Row._fields]), np.array(rows, dtype=float)
    )
    assert capfd.readouterr().err.count("sim: warning: dropped a row at tick 3 that is not 5 numbers") == 1


def ecu_recorder(app: EcuApp, tx: TxLog, trace, rrd) -> Recorder:
    """The ECU node's recorder (``ecu.node.recording``) into ``trace`` and ``rrd``."""
    return Recorder(
        "ecu",
        trace,
        rerun=RerunOptions("absim-test", rrd),
        codec=app.codec,
        dbc_node=NODE,
        tx_counts=tx.counts,
        **recording(app),
    )


def test_the_bus_health_and_its_rejections(tmp_path):
    sim, app, tx = Codec.from_file(), EcuApp(ObserverSmc(), Codec.from_file(tick_s=1e-3)), TxLog()
    rec = ecu_recorder(app, tx, None, tmp_path / "ecu.rrd")
    app.record_to(rec.tick_rows)  # the ECU node's way: the records its compiled tick wrote
    for k in range(200):
        frames = [sim.encode("DriverBrakeDemand", {"DriverPressure": 5000.0})] if k % 10 == 0 else []
        frames.append(sim.encode("WheelSpeedFront", {"WheelSpeedFL": 90.0, "WheelSpeedFR": 90.0}, tick=k))
        if k == 120:
            bad = sim.encode("WheelSpeedRear", {"WheelSpeedRL": 90.0, "WheelSpeedRR": 90.0}, tick=k)
            bad.data[2] ^= 0xFF  # the CRC no longer matches
            frames.insert(0, bad)
        for f in frames:
            app.receive(f, k * MS)
        for f in app.step(k * MS):
            tx.add(f)
    app.hand_over()
    rec.close(0.2, 199, "done")
    rrd = tmp_path / "ecu.rrd"
    counts = app.codec.counts
    assert rrd_series(rrd, "/ecu/bus/rx/WheelSpeedFront")[2][-1] == counts("WheelSpeedFront").accepted == 200
    assert rrd_series(rrd, "/ecu/bus/rx/DriverBrakeDemand")[2][-1] == counts("DriverBrakeDemand").accepted
    assert rrd_series(rrd, "/ecu/bus/tx/BrakeCommand")[2][-1] == tx.counts[0x110] == 200
    tick, _, crc = rrd_series(rrd, "/ecu/bus/rejected/crc")
    assert crc[-1] == counts().crc == 1 and crc[tick < 120].max() == 0
    assert ("/ecu/events", "WARN", "rejected 1 frame(s): bad CRC (1 so far)") in rrd_texts(rrd)
    assert any(e == "/ecu/events" and text.startswith("mode ") for e, _, text in rrd_texts(rrd))  # the app's own
    np.testing.assert_array_equal(rrd_series(rrd, "/ecu/vr_hat")[2], -rrd_series(rrd, "/ecu/x3_hat")[2])


def test_a_stalled_recorder_never_makes_the_node_wait(tmp_path):
    """A recorder that takes nothing (stopped) while the node writes far more than the pipe holds: no tick
    waits, and once it runs again the trace gets every row."""
    rec = Recorder("sim", tmp_path / "trace.csv", Row._fields)
    pid = int((tmp_path / ".sim.recorder").read_text())
    os.kill(pid, signal.SIGSTOP)
    watchdog = threading.Timer(20.0, os.kill, (pid, signal.SIGCONT))  # a tick that waits for it fails, not hangs
    watchdog.start()
    try:
        rows, worst = rows_of(40_000), 0.0
        for r in rows:  # ~2.5 MB of rows against a pipe of 1 MiB
            t0 = time.perf_counter()
            rec.tick(r[0], r[1], r)
            worst = max(worst, time.perf_counter() - t0)
    finally:
        watchdog.cancel()
        os.kill(pid, signal.SIGCONT)
    assert worst < 1.0, f"a tick waited {worst:.1f} s for the recorder"  # (a preempted tick takes ms, not s)
    rec.close(40.0, 40_000)
    assert read_trace(tmp_path / "trace.csv")["tick"].size == 40_000


def test_rows_go_round_the_ring_many_times_and_all_reach_the_trace(tmp_path, monkeypatch):
    """A ring of 300 rows (the shared memory's, made small) and 4000 rows: each stage lands in its block, round
    and round, and the trace reads back every row in order."""
    monkeypatch.setattr(handle, "RING_BYTES", 300 * 8 * (PREFIX + len(Row._fields)))
    rec = Recorder("sim", tmp_path / "trace.csv", Row._fields)
    assert rec._cap == 300
    rows = rows_of(4000, before=3)
    for i, r in enumerate(rows):
        rec.tick(r[0], r[1], r)
        deadline = time.monotonic() + 30
        while i % 100 == 99 and time.monotonic() < deadline:  # a full ring would drop ticks: the node waits here
            taken = TAKEN.unpack_from(rec._mm, WRITTEN.size)[0]  # for the recorder to take them
            if rec._n - taken < 150:
                break
            time.sleep(0.01)
    rec.close(4.0, 3999)
    np.testing.assert_array_equal(
        np.column_stack([read_trace(tmp_path / "trace.csv")[c] for c in Row._fields]), np.array(rows, dtype=float)
    )


def test_rows_a_stalled_recorder_has_no_room_for_are_held_and_all_recorded_at_close(tmp_path, monkeypatch):
    """The ring (300 rows) full while the recorder is stopped: the node holds the other 2700 rows, in order, and
    hands them over as the recorder, running again, makes room; close returns once it has them all."""
    monkeypatch.setattr(handle, "RING_BYTES", 300 * 8 * (PREFIX + len(Row._fields)))
    rec = Recorder("sim", tmp_path / "trace.csv", Row._fields)
    pid = int((tmp_path / ".sim.recorder").read_text())
    os.kill(pid, signal.SIGSTOP)
    try:
        rows = rows_of(3000)
        for r in rows:
            rec.tick(r[0], r[1], r)
        assert rec._held_bytes > 0  # beyond the ring
    finally:
        os.kill(pid, signal.SIGCONT)
    rec.close(3.0, 2999)
    np.testing.assert_array_equal(
        np.column_stack([read_trace(tmp_path / "trace.csv")[c] for c in Row._fields]), np.array(rows, dtype=float)
    )


def test_a_node_killed_between_flushes_leaves_its_rows_up_to_its_last_health_sample(tmp_path):
    """No flush at all (their thresholds out of reach), then SIGKILL: the recorder takes from the shared memory
    what the node's counts there say, every row up to the last bus health sample's tick."""
    code = (
        "import os, signal, sys\n"
        "from dbc.node.recorder.handle import Recorder\n"
        f"rec = Recorder('sim', __import__('pathlib').Path({str(tmp_path / 'trace.csv')!r}), {Row._fields!r},"
        " flush_rows=10**9, flush_s=1e9)\n"
        "for k in range(1005):\n"
        "    rec.tick(k * 1e-3, k, (k * 1e-3, k, 30.0 - 0.01 * k, -0.001 * (k % 7), k % 3))\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert wait_recorded(tmp_path) == []
    marker = json.loads((tmp_path / ".sim.recorded").read_text())
    assert (marker["rows"], marker["closed"]) == (1001, False)  # samples at rows 1, 11, ..., 1001
    assert marker["start_unix"] < marker["ready_unix"] <= marker["finished_unix"]  # for absim run's timeline
    np.testing.assert_array_equal(
        np.column_stack([read_trace(tmp_path / "trace.csv")[c] for c in Row._fields]),
        np.array(rows_of(1001), dtype=float),
    )


# --- a real node: the ECU process on the default bus ---------------------------------------------------


def test_a_node_killed_with_sigkill_leaves_a_readable_trace_and_rrd(ecu_on_bus):
    bus, out, ecu = ecu_on_bus
    tx = Codec.from_file(keys=KEYS)
    for k in range(300):
        exchange(bus, tx, k)
    ecu.kill()
    ecu.wait(10)
    assert wait_recorded(out) == []  # the recorder outlived the node and finished the files
    marker = json.loads((out / ".ecu.recorded").read_text())
    assert not marker["closed"]  # the recorder knows the node did not close the recording
    tr = read_trace(out / "ecu_trace.csv")
    ticks = tr["sim_tick"].astype(int)
    assert 250 <= ticks.size <= 300  # all but the rows after the last flush (50 at most)
    np.testing.assert_array_equal(ticks, np.arange(ticks.size))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complete file: no "RRD file has no footer"
        rrd_ticks, _, pb = rrd_series(out / "ecu.rrd", "/ecu/pb_cmd")
    np.testing.assert_array_equal(rrd_ticks, ticks)  # the .rrd holds exactly what the trace holds
    np.testing.assert_array_equal(pb, tr["pb_cmd"])
    texts = rrd_texts(out / "ecu.rrd")
    assert any(e == "/ecu/events" and level == "WARN" and "without closing it" in text for e, level, text in texts)


def test_a_dead_recorder_does_not_stop_the_node(ecu_on_bus):
    bus, out, ecu = ecu_on_bus
    tx = Codec.from_file(keys=KEYS)
    for k in range(50):
        exchange(bus, tx, k)
    os.kill(int((out / ".ecu.recorder").read_text()), signal.SIGKILL)
    for k in range(50, 300):  # every tick still answered
        exchange(bus, tx, k)
    ecu.send_signal(signal.SIGTERM)
    assert ecu.wait(10) == 0  # and a clean stop
    said = ecu.stdout.read()
    assert said.count("the recorder process is gone") == 1, said
    assert json.loads((out / "ecu.json").read_text())["ticks"] == 300


def test_the_records_a_compiled_tick_wrote_read_back_as_its_ticks(tmp_path, capfd):
    """The ECU's way (``EcuApp.record_to``: its compiled tick's records, a block at a time, sooner for an event): the
    trace holds every tick's record, 137 ticks (not whole blocks), and an event of the app lands on the tick it
    came at; rows that are not records of the columns are dropped, said once, and cost nothing recorded."""
    sim, app, tx = Codec.from_file(), EcuApp(ObserverSmc(), Codec.from_file(tick_s=1e-3)), TxLog()
    rec = ecu_recorder(app, tx, tmp_path / "ecu_trace.csv", tmp_path / "ecu.rrd")
    app.record_to(rec.tick_rows)
    records = []
    for k in range(137):
        frames = [sim.encode("DriverBrakeDemand", {"DriverPressure": 5000.0})] if k % 10 == 0 else []
        fl = 70.0 if k >= 60 else 90.0  # implausible from tick 60: an event, mid-block, after the debounce
        frames.append(sim.encode("WheelSpeedFront", {"WheelSpeedFL": fl, "WheelSpeedFR": 90.0}, tick=k))
        for f in frames:
            app.receive(f, k * MS)
        for f in app.step(k * MS):
            tx.add(f)
        records.append(app.last)
        if k == 70:
            rec.tick_rows(app.records[:, :-1])  # a column short
            rec.tick_rows(app.records.astype(np.float32))
            rec.tick_rows(app.records[:, ::2])  # not contiguous, and short
            rec.tick_rows(np.ascontiguousarray(app.records[:, ::2].T))  # not contiguous, and short
            rec.tick_rows(None)
            rec.tick_rows(np.float64(1.0))
            nan_tick = app.records.copy()
            nan_tick[-1, 1] = np.nan  # nothing of it copied: no row twice
            rec.tick_rows(nan_tick)
    app.hand_over()
    rec.close(0.137, 136, "done")
    trace = read_trace(tmp_path / "ecu_trace.csv")
    np.testing.assert_array_equal(np.column_stack([trace[c] for c in app.columns]), np.array(records, dtype=float))
    assert capfd.readouterr().err.count("ecu: warning: dropped rows that are not records of") == 1
    (at,) = [t for t, _, text in app.events if text == "wheel speed FL implausible against FR"]
    tick, _, faults = rrd_series(tmp_path / "ecu.rrd", "/ecu/faults")
    raised = tick[faults.astype(int) & FaultFlag.WHEEL_SPEED_IMPLAUSIBLE != 0][0]
    assert at == raised * 1e-3 and event_ticks(tmp_path / "ecu.rrd", "wheel speed FL implausible against FR") == [
        raised
    ]


def event_ticks(rrd, text: str) -> list[int]:
    """The ticks of a .rrd's text log entries ``text``, read with RrdReader."""
    out = []
    for chunk in RrdReader(rrd).stream():
        rb = chunk.to_record_batch()
        if "TextLog:text" in rb.schema.names and "tick" in rb.schema.names:
            out += [
                k for k, t in zip(rb.column("tick").to_pylist(), rb.column("TextLog:text").to_pylist()) if t[0] == text
            ]
    return out
