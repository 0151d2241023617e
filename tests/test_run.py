"""``absim run`` end to end on the default bus: the same commands as the numerical core, tick for tick,
every frame in the CAN log, determinism, and clean teardown."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from dbc.base.scenario_file import load_scenario
from dbc.messages import BrakeMode, BrakeSource
from dbc.node.clock import AWAKE, CPU_LATENCY
from dbc.node.runtime import read_trace
from tests.support.runs import (
    CODEC,
    absim_run,
    alive,
    assert_authentic,
    node_json,
    pids,
    read_log,
    rrd_series,
    start_run,
    tx_of_log,
)
from tools.loop.closed_loop import run_loop
from tools.loop.scenario import scenario_loop

DATA = Path(__file__).parent / "data"
#: the whole default stop (5.2 s simulated) for the tests that stop a run in its middle: the compiled run is
#: through a 3 s scenario in about 1.5 s, sooner than a busy machine's start-up settles
MID_STOP = Path(__file__).parents[1] / "tools" / "scenarios" / "paper.toml"
#: the nodes' tick for the runs stopped at a moment of the test's choosing: interpreted (the same source as the
#: compiled tick, tests/test_compiled.py), so that the nodes start without numba's half a second each; how a run
#: ends does not depend on it (tests/test_teardown.py does the same)
KERNEL = "--interpreted"


def reference(scenario: Path | None):
    """The in-process closed loop of the numerical core, with the DBC's quantization and the supervisor."""
    return run_loop(scenario_loop(*load_scenario(scenario)))


def brake_commands(log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = [
        CODEC.db.decode_message(m.arbitration_id, m.data, decode_choices=False)
        for m in log
        if m.arbitration_id == 0x110
    ]
    return (
        np.array([r["Tick"] for r in rows]),
        np.array([r["BrakePressureCmd"] for r in rows]),
        np.array([r["BrakeMode"] for r in rows]),
    )


def test_same_brake_command_as_the_numerical_core_tick_for_tick(default_run):
    out, _ = default_run
    ticks, pb, mode = brake_commands(read_log(out / "can.log"))
    np.testing.assert_array_equal(ticks, np.arange(len(ticks)))  # every tick answered once, in order
    ref = reference(None)
    expected = np.array([CODEC.quantize("BrakeCommand", {"BrakePressureCmd": p})["BrakePressureCmd"] for p in ref.pb])
    n = len(ticks)
    assert n > 4000 and len(expected) >= n
    np.testing.assert_allclose(pb, expected[:n], atol=0.01)  # one LSB of the DBC
    assert np.all(mode[:-10] == BrakeMode.ABS_ACTIVE)


def test_every_frame_the_nodes_sent_is_in_the_log(default_run):
    out, _ = default_run
    log = read_log(out / "can.log")
    sim, ecu = node_json(out, "sim"), node_json(out, "ecu")
    assert tx_of_log(log, "VEHICLE_SIM") == sim["tx"]
    assert tx_of_log(log, "ECU") == ecu["tx"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_logged"] == len(log) == sim["tx"]["frames"] + ecu["tx"]["frames"]
    # candump with absolute timestamps: this run's wall-clock time, in order
    t = np.array([m.timestamp for m in log])
    assert abs(t[0] - time.time()) < 3600 and np.all(np.diff(t) >= 0)


def test_summary_and_plot(default_run):
    out, res = default_run
    s = json.loads((out / "summary.json").read_text())
    for key in (
        "stop_distance_m",
        "stop_time_s",
        "v_final",
        "time_to_sliding_s",
        "theta_hat_final",
        "theta_final",
        "ticks",
        "frames_logged",
        "frames_rejected",
        "deadline_misses",
        "mode",
        "bus",
    ):
        assert key in s and s[key] is not None, key
    assert s["mode"] == "lockstep" and s["bus"].startswith("absim ws://127.0.0.1:")
    assert s["v_final"] < 0.5 and 60 < s["stop_distance_m"] < 80
    assert s["frames_rejected"] == 0 and s["deadline_misses"] == 0 and not s["driver_fallback"]
    assert s["driver_fallback_ticks"] == 0
    assert s["dtcs"] == {}  # a stop without a fault stores no DTC (tests/test_diag_run.py: one with faults)
    assert abs(s["theta_hat_final"] - s["theta_final"]) < 0.1
    import matplotlib.image as mpimg

    assert mpimg.imread(out / "run.png").std() > 0.01
    assert "summary.json" in res.stdout


def test_the_summary_says_where_the_start_up_and_the_end_go(default_run):
    """summary.json's startup_stages_s (tools.run.timeline): the command's milestones in the order a run must
    pass them, each node's stages from its process's start to its first tick, and the end's stages from the last
    tick, which add up to its total."""
    out, _ = default_run
    s = json.loads((out / "summary.json").read_text())
    at = s["startup_stages_s"]["at"]
    order = ["imported", "planned", "bus_server_up", "ecu_ready", "sim_ready", "first_tick"]
    assert [k for k in at if k in order] == order, at
    assert 0 < at["imported"] < at["first_tick"]
    assert at["logger_ready"] <= at["sim_ready"] and at["ecu_recorder_ready"] > at["planned"]
    # startup_s counts from the command's own start (its imports done) to the first tick
    assert at["first_tick"] - at["imported"] == pytest.approx(s["startup_s"], abs=0.05)
    sim = json.loads((out / "sim.json").read_text())
    for node, stages in (("ecu", s["startup_stages_s"]["ecu"]), ("sim", s["startup_stages_s"]["sim"])):
        assert list(stages)[:4] == ["imports", "setup", "codec", "kernels"] and list(stages)[-1] == "ready", node
        assert all(v >= 0 for v in stages.values()) and stages["imports"] > 0.05, (node, stages)
    # the simulator's stages end where its first tick begins
    assert sim["startup"]["start_unix"] + sum(s["startup_stages_s"]["sim"].values()) == pytest.approx(
        sim["start_unix"], abs=0.01
    )
    end = s["end_stages_s"]
    stages = ["sim_ended", "ecu_sim_stopped", "logger_stopped", "bus_server_stopped", "recorders_closed", "summary"]
    assert list(end)[:9] == [*stages, "rrd_merge", "plot", "total"], end
    assert all(v >= 0 for v in end.values() if isinstance(v, float))
    assert end["total"] == pytest.approx(sum(end[k] for k in list(end)[:8]), abs=1e-3)
    assert set(end["recorders_finished_at"]) == {"sim", "ecu"}


def test_no_process_is_left_behind(default_run):
    out, _ = default_run
    assert len(pids(out)) == 3  # logger, ECU, simulator
    assert not any(alive(p) for p in pids(out))


def test_the_lockstep_chain_shares_a_core(default_run):
    """dbc.node.placement: the simulator and the ECU ran on the run's reserved core (or, where none was free,
    both unpinned), and their reports say so."""
    out, _ = default_run
    sim, ecu = (json.loads((out / f"{n}.json").read_text()) for n in ("sim", "ecu"))
    everywhere = sorted(os.sched_getaffinity(0))
    assert sim["cores"] == ecu["cores"]
    assert len(sim["cores"]) == 1 or sim["cores"] == everywhere


def test_lockstep_is_deterministic_across_buses_and_runs(tmp_path, absim, default_run):
    """Two runs put the same frames, with the same payloads, in the same order on the bus: here a
    second run in-process on python-can's virtual bus against the default-bus run. Each run has keys of its own:
    the PDUs and freshness values are the same, and each run's MACs verify under its own keys."""
    out, _ = default_run
    res = absim_run(absim, tmp_path, "--in-process")
    assert res.returncode == 0, res.stderr
    a, b = read_log(out / "can.log"), read_log(tmp_path / "can.log")
    assert [(m.arbitration_id, bytes(m.data[:10])) for m in a] == [(m.arbitration_id, bytes(m.data[:10])) for m in b]
    assert_authentic(a, out / "secoc.key")
    assert_authentic(b, tmp_path / "secoc.key")


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the killed ECU's .rrd has no end: that is the point
def test_ecu_killed_mid_stop_the_simulator_falls_back_to_the_driver(tmp_path, absim):
    # SIGKILL at 1 s of simulated time, by the run's injector, which hears the ticks on the bus as the ECU does: not
    # when the simulator's trace shows 1 s, which its recorder (niced, never waited for) writes as late as a loaded
    # machine lets it, so that the kill could come after the stop was over
    res = absim_run(absim, tmp_path, "--fault", "kill:node=ecu,at=1.0")
    err = res.stderr
    (killed_at, action), *_ = node_json(tmp_path, "injector")["actions"]
    assert action == "SIGKILL ecu" and killed_at >= 1000
    assert res.returncode == 1
    assert "the ECU died (killed by signal 9)" in err and "fell back to the driver's pressure" in err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["driver_fallback"] and s["ecu_exit"] == "killed by signal 9" and s["stop_time_s"] > 1.0
    assert 0 < s["driver_fallback_ticks"] < s["ticks"]
    sim = node_json(tmp_path, "sim")
    fell = [t for t, level, text in sim["events"] if level == "WARN" and "falling back to the driver" in text]
    assert fell and 1.0 <= fell[0] < s["stop_time_s"]  # mid-stop
    log = read_log(tmp_path / "can.log")
    status = [
        CODEC.db.decode_message(m.arbitration_id, m.data, decode_choices=False)
        for m in log
        if m.arbitration_id == 0x210
    ]
    sources = [r["BrakeSource"] for r in status]
    assert sources[0] == BrakeSource.ECU and sources[-1] == BrakeSource.DRIVER_FALLBACK
    applied = [r["AppliedPressure"] for r in status]
    assert applied[-1] == pytest.approx(5000.0)  # the driver's demand
    assert not any(alive(p) for p in pids(tmp_path))
    # the killed ECU's own recording is readable and holds its ticks up to the kill (less the last flush)
    last_traced = int(read_trace(tmp_path / "ecu_trace.csv")["sim_tick"][-1])
    ticks = rrd_series(tmp_path / "ecu.rrd", "/ecu/pb_cmd")[0]
    assert ticks.size and ticks[-1] >= last_traced - 150 and ticks[-1] * 1e-3 >= 0.9
    np.testing.assert_array_equal(ticks, np.arange(ticks.size))
    merged = rrd_series(tmp_path / "run.rrd", "/ecu/pb_cmd")[0]  # and the merged recording keeps it
    np.testing.assert_array_equal(merged, ticks)
    assert rrd_series(tmp_path / "run.rrd", "/sim/v")[0].size == s["ticks"]


@pytest.mark.parametrize("victim", ["logger", "sim"])
def test_a_dead_node_stops_the_run_and_leaves_no_process(tmp_path, absim, victim):
    proc = start_run(absim, tmp_path, MID_STOP, KERNEL)
    deadline = time.monotonic() + 60  # frames logged before the kill (a loaded host may not have flushed any yet)
    while (tmp_path / "can.log").stat().st_size == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(int((tmp_path / f".{victim}.ready").read_text()), signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert f"error: {victim}" in err or "simulator failed" in err
    # one line, that says how the node ended and where its output is, and ends in neither ": " nor a server's log
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and "killed by signal 9" in errors[0] and f"{victim}.out" in errors[0]
    assert not errors[0].rstrip().endswith(":") and "bus_server:" not in errors[0]
    assert not any(alive(p) for p in pids(tmp_path))
    # what was logged before the kill is readable, and the run still says what happened, and on which bus
    assert len(read_log(tmp_path / "can.log")) > 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert victim in s["failed"] and s["bus"].startswith("absim ws://127.0.0.1:")


def test_ctrl_c_tears_down_cleanly(tmp_path, absim):
    proc = start_run(absim, tmp_path, MID_STOP, KERNEL)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert not any(alive(p) for p in pids(tmp_path))
    log = read_log(tmp_path / "can.log")
    ecu = node_json(tmp_path, "ecu")
    assert tx_of_log(log, "ECU") == ecu["tx"]  # the ECU stopped cleanly: all it sent was logged
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["interrupted"] and s["frames_logged"] == len(log)


def test_realtime_run_reports_tick_lateness(tmp_path, absim):
    res = absim_run(absim, tmp_path, str(DATA / "short.toml"), "--mode", "realtime")
    assert res.returncode == 0, res.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["mode"] == "realtime" and s["stop_time_s"] == pytest.approx(1.0)
    lat = s["tick_lateness_ms"]
    assert 0 <= lat["p50_ms"] <= lat["p99_ms"] <= lat["max_ms"]
    assert isinstance(s["deadline_misses"], int) and s["deadline_misses"] >= 0
    log = read_log(tmp_path / "can.log")
    assert tx_of_log(log, "VEHICLE_SIM") == node_json(tmp_path, "sim")["tx"]
    assert tx_of_log(log, "ECU") == node_json(tmp_path, "ecu")["tx"]
    assert s["ecu_ticks"] >= s["ticks"]  # the ECU ticks on its own clock, from before the simulator starts
    sim, ecu = node_json(tmp_path, "sim"), node_json(tmp_path, "ecu")
    assert sim["cores"] == ecu["cores"]  # the chain on the run's core, as in lockstep (or both everywhere)
    awake = AWAKE if os.access(CPU_LATENCY, os.W_OK) else "CPUs may halt when idle ("  # root here; elsewhere why not
    assert all(awake in n["priority"] for n in (sim, ecu))
    rt = s["round_trip_ms"]
    assert rt["count"] > rt["stall_answers"] and rt["p50_ms"] <= rt["p99_ms"] <= rt["max_ms"]
    et = read_trace(tmp_path / "ecu_trace.csv")
    heard = et["sim_tick"] >= 0
    np.testing.assert_allclose(et["t"][heard], et["sim_tick"][heard] * 1e-3)  # on the simulator's time base
    assert np.all(np.diff(et["ecu_t"]) > 0)


def test_in_process_blf_log_reads_back(short_run):
    out, _, _ = short_run  # in-process, --log run.blf
    log = read_log(out / "run.blf")
    assert tx_of_log(log, "VEHICLE_SIM") == node_json(out, "sim")["tx"]
    assert json.loads((out / "summary.json").read_text())["frames_logged"] == len(log) > 3000
