"""The ECU process on a real bus (the default python-can-remote server): lockstep answers, the fault
when wheel speed stops and the recovery when it returns, all in simulated time (tick numbers)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from dbc.codec import Codec
from dbc.messages import BrakeMode, FaultFlag
from dbc.runtime import read_trace
from tools.run import start_bus_server


@pytest.fixture
def ecu_on_bus(tmp_path):
    server, bus_args, _ = start_bus_server(tmp_path)
    ecu = subprocess.Popen([sys.executable, "-m", "ecu", "--out", str(tmp_path), *bus_args],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while not (tmp_path / ".ecu.ready").exists():
            assert ecu.poll() is None and time.monotonic() < deadline, ecu.stdout.read() if ecu.poll() is not None else "timeout"
            time.sleep(0.02)
        with can.Bus(interface="remote", channel=bus_args[-1]) as bus:
            yield bus, tmp_path, ecu
    finally:
        if ecu.poll() is None:  # the test stops the ECU itself; this is for a test that failed first
            ecu.kill()
            ecu.wait(10)
        server.stop()


def exchange(bus, tx: Codec, k: int) -> dict:
    """Send tick k as the simulator does and wait for the ECU's answer to it."""
    if k % 10 == 0:
        bus.send(tx.encode("DriverBrakeDemand", {"DriverPressure": 5000.0}))
    bus.send(tx.encode("WheelSpeedFront", {"WheelSpeedFL": 92.0 - 0.02 * k, "WheelSpeedFR": 92.0}, tick=k))
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        m = bus.recv(1.0)
        if m is not None and m.arbitration_id == 0x110:
            d = tx.db.decode_message(m.arbitration_id, m.data, decode_choices=False)
            if d["Tick"] == k:
                return d
    raise AssertionError(f"no answer to tick {k}")


def test_ecu_faults_when_wheel_speed_stops_and_recovers_when_it_returns(ecu_on_bus):
    bus, out, ecu = ecu_on_bus
    tx = Codec.from_file()
    modes = {k: exchange(bus, tx, k)["BrakeMode"] for k in [*range(30), *range(40, 60)]}  # 10 ms without wheel speed
    assert all(modes[k] == BrakeMode.ABS_ACTIVE for k in range(30))
    assert modes[40] == modes[41] == BrakeMode.FAULT  # stale, then debouncing the return
    assert all(modes[k] == BrakeMode.ABS_ACTIVE for k in range(42, 60))
    ecu.send_signal(signal.SIGTERM)
    assert ecu.wait(10) == 0  # a clean stop on SIGTERM
    tr = read_trace(out / "ecu_trace.csv")
    faults = dict(zip(tr["sim_tick"].astype(int), tr["faults"].astype(int)))
    assert faults[29] == 0 and faults[40] & FaultFlag.WHEEL_SPEED_TIMEOUT and faults[42] == 0
    assert np.all(np.isfinite(tr["v_hat"]))
