"""The ECU process on a real bus (the default python-can-remote server): lockstep answers, the fault
when wheel speed stops and the recovery when it returns, all in simulated time (tick numbers)."""

from __future__ import annotations

import signal

import numpy as np

from dbc.codec import Codec
from dbc.messages import BrakeMode, FaultFlag
from dbc.node.runtime import read_trace
from tests.support.runs import KEYS, exchange


def test_ecu_faults_when_wheel_speed_stops_and_recovers_when_it_returns(ecu_on_bus):
    bus, out, ecu = ecu_on_bus
    tx = Codec.from_file(keys=KEYS)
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
