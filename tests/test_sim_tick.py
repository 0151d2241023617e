"""One simulator tick (``vehicle_sim.tick.quarter_tick``) on the bus and in the closed loop: the same scenario run
in-process on the bus and in the compiled closed loop drives the same plant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dbc.base.scenario_file import load_scenario
from dbc.node.runtime import read_trace
from tests.support.runs import CODEC, absim_run, node_json
from tools.loop.closed_loop import run_loop
from tools.loop.scenario import scenario_loop

SCENARIOS = Path(__file__).parents[1] / "tools" / "scenarios"
#: the wheel-speed frame's resolution [rad/s]: what the ECU on the bus and in the closed loop sees of the sensor
WHEEL_STEP = CODEC.db.get_message_by_name("WheelSpeedFront").get_signal_by_name("WheelSpeedFL").scale


@pytest.mark.parametrize("name", ["wheel-noise", "actuator-lag", "tooth-quantization"])
def test_the_bus_and_the_closed_loop_drive_the_same_plant(tmp_path, absim, name):
    """The sensor's noise (one seeded sequence), the tone wheel, the modulator and the clamp to [0, driver] are
    one tick: the ECU sees the same wheel speed on the bus as in the closed loop, to the frame's resolution, the
    plant follows the same trajectory and stops at the same distance."""
    scenario = SCENARIOS / f"{name}.toml"
    res = absim_run(absim, tmp_path, str(scenario), "--in-process")
    assert res.returncode == 0, res.stderr
    ref = run_loop(scenario_loop(*load_scenario(scenario)))
    bus = read_trace(tmp_path / "sim_trace.csv")  # tick k's state before its command, as the loop's rows
    n = len(bus["t"])
    assert n > 1000 and len(ref.t) == n + 1  # the loop's last row is the state that ended the stop
    np.testing.assert_array_equal(bus["tick"], np.arange(n))
    # the wheel speed the ECU decoded from each frame, against the loop's quantized measurement
    ecu = read_trace(tmp_path / "ecu_trace.csv")
    heard = ecu["sim_tick"] >= 0
    measured = ecu["omega"][heard]
    np.testing.assert_array_equal(ecu["sim_tick"][heard], np.arange(measured.size))
    assert np.max(np.abs(measured - ref.omega[: measured.size])) <= WHEEL_STEP
    # the plant's trajectory: a wheel speed one frame step apart moves it by far less than these bounds
    for column, i, atol in (("v", 1, 1e-6), ("x3", 2, 1e-6), ("distance", 3, 1e-6)):
        np.testing.assert_allclose(bus[column], ref.x[:n, i], rtol=0, atol=atol, err_msg=column)
    np.testing.assert_allclose(bus["pb_applied"], ref.pb_applied[:n], rtol=0, atol=0.01)  # one LSB of the frames
    stop_bus, stop_loop = node_json(tmp_path, "sim")["distance_m"], ref.x[-1, 3]
    assert stop_bus == pytest.approx(stop_loop, rel=1e-3)
