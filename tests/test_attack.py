"""A forger on the default bus of a live ``absim run``: the attack of issue 11 changes nothing.

The forger is an insider: it has the run's bus secret (so it gets past the bus server, as a compromised node
would) but not the SecOC keys. It sends, for every wheel-speed frame it hears, a BrakeCommand of 0 Pa with the
public E2E CRC and Data IDs, the current Tick and the next alive counter, racing the ECU; and it replays every
genuine BrakeCommand it hears. The simulator applies exactly what it applies in the unattacked run, and the run
reports the attack."""

from __future__ import annotations

import subprocess
import threading
import time

import can
import numpy as np

from dbc.codec import Codec
from dbc.e2e import crc
from dbc.messages import MESSAGES, BrakeMode
from dbc.node.runtime import read_trace
from tests.support.runs import node_json, read_log

FRONT, COMMAND = 0x100, 0x110


def forge(bus: can.BusABC, stop: threading.Event, sent: list[int]) -> None:
    pdu = Codec.from_file().db.get_message_by_name("BrakeCommand")
    data_ids = MESSAGES["BrakeCommand"].e2e.data_ids
    counter = 0
    while not stop.is_set():
        try:
            m = bus.recv(0.05)
        except Exception:  # noqa: BLE001 - the run ended and its bus server with it
            return
        if m is None:
            continue
        if m.arbitration_id == COMMAND:
            counter = m.data[1] & 0x0F
            bus.send(can.Message(arbitration_id=COMMAND, data=m.data, is_fd=True, is_extended_id=False))  # a replay
            sent[1] += 1
        elif m.arbitration_id == FRONT:
            tick = m.data[2] | m.data[3] << 8
            counter = (counter + 1) % 16
            data = bytearray(
                pdu.encode(
                    {
                        "Crc": 0,
                        "AliveCounter": counter,
                        "BrakeMode": int(BrakeMode.ABS_ACTIVE),
                        "Tick": tick,
                        "BrakePressureCmd": 0.0,
                        "SecOCFreshness": tick,
                        "SecOCMac": 0,
                    }
                )
            )
            data[0] = crc(data, data_ids)  # a valid E2E: the CRC and Data IDs are public
            bus.send(can.Message(arbitration_id=COMMAND, data=data, is_fd=True, is_extended_id=False))
            sent[0] += 1


def test_a_forger_with_the_bus_secret_but_no_key_changes_nothing(default_run, absim, tmp_path):
    baseline, _ = default_run
    out = tmp_path / "attacked"
    proc = subprocess.Popen(
        [absim, "run", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    stop, sent = threading.Event(), [0, 0]
    try:
        deadline = time.monotonic() + 120
        while not (out / ".bus_server.port").exists() or not (out / "bus.secret").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the run did not start its bus"
            time.sleep(0.01)
        url = f"ws://127.0.0.1:{int((out / '.bus_server.port').read_text())}/"
        with can.Bus(interface="absim", channel=url, secret_file=str(out / "bus.secret")) as bus:
            forger = threading.Thread(target=forge, args=(bus, stop, sent))
            forger.start()
            stdout, stderr = proc.communicate(timeout=300)
            stop.set()
            forger.join(10)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert sent[0] > 1000 and sent[1] > 1000, sent  # it attacked most of the stop's 5200 ticks
    # the plant applied, tick for tick, what it applied without the forger
    attacked, clean = read_trace(out / "sim_trace.csv"), read_trace(baseline / "sim_trace.csv")
    np.testing.assert_array_equal(attacked["pb_applied"], clean["pb_applied"])
    np.testing.assert_array_equal(attacked["v"], clean["v"])
    # the attack is counted by kind, reported and said
    sim = node_json(out, "sim")
    # (a forgery whose freshness lies behind the last genuine one counts as stale, before its MAC is computed)
    assert sim["rx"]["auth"] > 0 and sim["rx"]["freshness"] >= sent[1], sim["rx"]
    assert sim["rx"]["auth"] + sim["rx"]["freshness"] >= 0.95 * sum(sent), (sim["rx"], sent)
    assert sim["rx"]["counter"] == 0  # no genuine frame lost to a counter the forger disturbed
    summary = node_json(out, "summary")
    auth = summary["authentication"]
    assert auth["on"] and auth["attack_detected"] and auth["auth_failures_at_s"] is not None
    assert (
        summary["driver_fallback"] is False
        and summary["stop_distance_m"] == node_json(baseline, "summary")["stop_distance_m"]
    )
    assert "frames failing SecOC authentication were rejected" in stderr and "AUTH_FAILURES raised" in stderr
    assert any("AUTH_FAILURES" in text for _, _, text in sim["events"])
    # the forged frames are on the bus and in the log: the log is the evidence
    forged = [m for m in read_log(out / "can.log") if m.arbitration_id == COMMAND]
    assert len(forged) >= len([m for m in read_log(baseline / "can.log") if m.arbitration_id == COMMAND]) + sent[0]
