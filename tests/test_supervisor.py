"""The supervisor holds a firmware's command in [0, the driver's demand], on the bus and in the closed loop
alike, and says that it did: a user's firmware file that asks for a negative pressure, or for more than the
driver's demand, runs to the end of its stop and its clamped ticks are counted and logged."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dbc.messages import BrakeMode, FaultFlag
from dbc.node.runtime import read_trace
from ecu.firmware import (
    EO_CLAMPED,
    EO_FAULTS,
    EO_MODE,
    EO_PB_CMD,
    ES_CLAMPED_HIGH,
    ES_CLAMPED_LOW,
    FirmwareKernel,
    ecu_tick,
)
from ecu.interface import I_DRIVER_PB, Firmware
from ecu.supervisor import CLAMP_HIGH, CLAMP_LOW, CLAMP_NONE, WHEEL_FRESH
from tests.support.runs import CODEC, DATA, absim_run, read_log, rrd_texts
from tools.scoreboard.board import case, run_row

TINY = DATA / "tiny-average.toml"

#: A careless user's firmware file, of two classes that share one step (its docstring), by the test's name
CARELESS = DATA / "careless_firmware.py"
CLASSES = {"negative": "Negative", "greedy": "Greedy"}


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_a_command_out_of_bounds_is_held_in_them_counted_and_the_same_in_the_closed_loop(tmp_path, absim, name):
    spec = f"{CARELESS}:{CLASSES[name]}"
    out = tmp_path / "run"
    res = absim_run(absim, out, str(TINY), "--in-process", "--firmware", spec)
    assert res.returncode == 0, res.stderr  # the ECU lives: never an unencodable command

    sent = np.array(
        [
            CODEC.db.decode_message(m.arbitration_id, m.data, decode_choices=False)["BrakePressureCmd"]
            for m in read_log(out / "can.log")
            if m.arbitration_id == 0x110
        ]
    )
    c = case("tiny", "average", TINY)
    loop = run_row(c, spec)
    demand = float(np.max(c.cfg.driver.values))
    assert loop.pb.min() >= 0.0 and loop.pb.max() <= demand  # the closed loop holds it in bounds too ...
    expected = np.array([CODEC.quantize("BrakeCommand", {"BrakePressureCmd": p})["BrakePressureCmd"] for p in loop.pb])
    assert sent.size == 400 and expected.size >= sent.size
    np.testing.assert_allclose(sent, expected[: sent.size], atol=0.01)  # ... and the bus puts its commands out

    et = read_trace(out / "ecu_trace.csv")
    active = et["mode"] == BrakeMode.ABS_ACTIVE
    low, high = active & (et["pb_control"] < 0.0), active & (et["pb_control"] > et["pb_cmd"] + 1.0)
    assert np.all(et["pb_cmd"][active] >= 0.0) and np.all(et["pb_cmd"][low] == 0.0)
    below, above = int(np.count_nonzero(low)), int(np.count_nonzero(high))
    clamped = {"below_zero": below, "above_demand": above}
    if name == "negative":
        assert below > 50 and above == 0
    else:
        assert above > 50 and below == 0
    assert json.loads((out / "ecu.json").read_text())["commands_clamped"] == clamped
    # the closed loop clamps the same ticks the same way, and counts them as the ECU does (with its one tick past
    # the bus run's last)
    on_bus = np.where(low, CLAMP_LOW, np.where(high, CLAMP_HIGH, CLAMP_NONE))
    np.testing.assert_array_equal(loop.clamped[: sent.size], on_bus)
    past = loop.clamped[sent.size :]
    below_past, above_past = int(np.sum(past == CLAMP_LOW)), int(np.sum(past == CLAMP_HIGH))
    assert loop.commands_clamped == {"below_zero": below + below_past, "above_demand": above + above_past}
    assert json.loads((out / "summary.json").read_text())["commands_clamped"] == clamped
    said = [(level, text) for e, level, text in rrd_texts(out / "run.rrd") if e == "/ecu/events" and "held" in text]
    level = "WARN" if name == "negative" else "INFO"
    assert len(said) == 1 and said[0][0] == level, said  # the first clamp of its kind, once; the others counted


def _ask_start(st, inp, p):
    st[0] = 0.0


def _ask_step(st, inp, p, out):
    return p[0][0]


class Asks(Firmware):
    """Commands ``pb`` [Pa] on every tick."""

    STATE = ("unused",)
    start = staticmethod(_ask_start)
    step = staticmethod(_ask_step)

    def __init__(self, pb: float) -> None:
        super().__init__()
        self.pb = pb

    def params(self):
        return (np.array([self.pb]),)


@pytest.mark.parametrize(
    "asked, sent, low",
    [
        (-5.0, 0.0, 1),  # a brake only pushes
        (2e7, 2e7, 0),  # no driver: no upper bound
        (1e4, 1e4, 0),
    ],
)
def test_the_tick_without_a_driver_holds_the_command_at_0_or_above_and_counts_it(asked, sent, low):
    """The closed loop without a driver runs the ECU's tick unsupervised: only the lower bound holds."""
    fk = FirmwareKernel(Asks(asked), compiled=False, supervise=False)
    tick = fk.of(ecu_tick)
    st, es, inp, sig, eo = fk.new_state()
    for _ in range(3):
        tick(st, es, inp, True, WHEEL_FRESH, True, 0, fk.p_ecu, fk.p, sig, eo)
    assert eo[EO_PB_CMD] == sent and eo[EO_MODE] == BrakeMode.ABS_ACTIVE and eo[EO_FAULTS] == 0
    assert (es[ES_CLAMPED_LOW], es[ES_CLAMPED_HIGH]) == (3 * low, 0)
    assert eo[EO_CLAMPED] == (CLAMP_LOW if low else CLAMP_NONE)


def test_a_nan_command_is_a_fault_not_a_clamp():
    fk = FirmwareKernel(Asks(float("nan")), compiled=False)
    tick = fk.of(ecu_tick)
    st, es, inp, sig, eo = fk.new_state()
    inp[I_DRIVER_PB] = 5000.0
    tick(st, es, inp, True, WHEEL_FRESH, True, 0, fk.p_ecu, fk.p, sig, eo)
    assert eo[EO_MODE] == BrakeMode.FAULT and eo[EO_FAULTS] == FaultFlag.OBSERVER_DIVERGED
    assert eo[EO_PB_CMD] == 5000.0 and eo[EO_CLAMPED] == CLAMP_NONE and es[ES_CLAMPED_LOW] == 0
