"""The fault memory: debouncing, ISO 14229-1's status bits, the freeze frame at confirmation, aging over
operation cycles; its NVM file written atomically, read back, and a corrupt one reported and replaced."""

from __future__ import annotations

import json
import math

import pytest

from dbc.base.errors import ConfigError
from ecu.diag import dtc, nvm
from ecu.diag.dids import LIVE
from ecu.diag.dtc import (
    AGING_CYCLES,
    CLEARED,
    CONFIRMED,
    FAILED_SINCE_CLEAR,
    NOT_COMPLETED_THIS_CYCLE,
    PENDING,
    SPECS,
    TEST_FAILED,
    TEST_FAILED_THIS_CYCLE,
    WARNING_INDICATOR,
)
from ecu.diag.monitor import Monitor

FROZEN = tuple(d.encode(7.0) for d in LIVE)


def feed(memory, name, results, t=1.0):
    for failed in results:
        memory = dtc.report(memory, {name: failed}, lambda: FROZEN, t)
    return memory


def test_codes_round_trip_and_every_dtc_has_its_own_number():
    assert dtc.dtc_number("C0035-31") == 0x403531 and dtc.dtc_number("U3000-49") == 0xF00049
    assert all(dtc.dtc_code(s.number) == s.code for s in SPECS.values())
    assert len({s.number for s in SPECS.values()}) == len(SPECS)


def test_a_failure_confirms_only_after_its_debounce_and_a_pass_in_between_starts_over():
    spec = SPECS["driver_missing"]
    need = math.ceil(dtc.FDC_MAX / spec.inc)
    mem = feed(dtc.FaultMemory(), "driver_missing", [True] * (need - 1))
    assert mem.status("driver_missing") == CLEARED and mem.records["driver_missing"].freeze is None
    mem = feed(mem, "driver_missing", [False, True])  # a pass jumps the counter back: not confirmed yet
    assert not mem.status("driver_missing") & CONFIRMED
    mem = feed(mem, "driver_missing", [True] * need, t=2.5)
    rec = mem.records["driver_missing"]
    bits = TEST_FAILED | TEST_FAILED_THIS_CYCLE | PENDING | CONFIRMED | FAILED_SINCE_CLEAR | WARNING_INDICATOR
    assert rec.status == bits and rec.freeze == FROZEN and rec.confirmed_s == 2.5 and rec.occurrences == 1
    mem = feed(mem, "driver_missing", [False] * 30)  # healed: testFailed goes, confirmed stays
    assert mem.status("driver_missing") == bits & ~TEST_FAILED


def test_operation_cycles_clear_pending_and_the_lamp_and_age_out_a_confirmed_dtc():
    mem = feed(dtc.FaultMemory(), "driver_missing", [True] * 5 + [False] * 30)
    mem = dtc.new_cycle(mem)  # the cycle it failed in ended: pending and the lamp stay
    assert mem.status("driver_missing") & (PENDING | WARNING_INDICATOR) == PENDING | WARNING_INDICATOR
    mem = feed(mem, "driver_missing", [False] * 30)
    mem = dtc.new_cycle(mem)  # a cycle that passed: pending and the lamp go
    status = mem.status("driver_missing")
    assert status & CONFIRMED and not status & (PENDING | WARNING_INDICATOR) and status & NOT_COMPLETED_THIS_CYCLE
    for _ in range(AGING_CYCLES - 2):
        mem = dtc.new_cycle(mem)
    assert mem.status("driver_missing") & CONFIRMED and mem.records["driver_missing"].aging == AGING_CYCLES - 1
    mem = dtc.new_cycle(mem)
    assert not mem.status("driver_missing") & CONFIRMED and mem.records["driver_missing"].freeze is None


def test_clear_resets_one_dtc_or_all_and_refuses_an_unknown_group():
    mem = feed(dtc.FaultMemory(), "driver_missing", [True] * 5)
    mem = feed(mem, "auth_failures", [True] * 5)
    one = dtc.clear(mem, SPECS["driver_missing"].number)
    assert one.status("driver_missing") == CLEARED and one.status("auth_failures") & CONFIRMED
    assert all(r.status == CLEARED for r in dtc.clear(mem, 0xFFFFFF).records.values())
    assert dtc.clear(mem, 0x123456) is None


def test_the_stuck_monitor_fails_a_wheel_that_holds_still_while_the_others_slow():
    m = Monitor()
    valid = dict.fromkeys(("WheelSpeedFront", "WheelSpeedRear", "DriverBrakeDemand"), True)
    results = []
    for i in range(30):
        t = i * 0.01
        others = 90.0 - 40 * t
        wheels = {"fl": 80.0, "fr": others, "rl": others, "rr": others}
        results.append(m.sample(valid, wheels, 0, False, None, t))
    assert not results[5]["wheel_fl_stuck"] and results[-1]["wheel_fl_stuck"]
    assert not any(r["wheel_fr_stuck"] for r in results)
    assert results[0]["wheel_rr_implausible"] is False and results[0]["tick_overrun"] is None


def test_a_wheel_far_off_the_others_is_implausible_but_not_tested_while_the_abs_controls_a_wheel():
    """Split-mu: the icy right wheels in ABS control run half the dry ones' speed. Outside ABS control that is an
    implausible sensor; in control it is what the road does, and the test waits (None: not tested)."""
    valid = dict.fromkeys(("WheelSpeedFront", "WheelSpeedRear", "DriverBrakeDemand"), True)
    wheels = {"fl": 80.0, "fr": 40.0, "rl": 80.0, "rr": 79.0}
    free = Monitor().sample(valid, wheels, 0, False, None, 0.0)
    assert free["wheel_fr_implausible"] is True and free["wheel_rl_implausible"] is False
    braking = Monitor().sample(valid, wheels, 0, False, None, 0.0, in_control=True)
    assert all(braking[f"wheel_{w}_implausible"] is None for w in ("fr", "rl", "rr"))
    assert braking["wheel_fr_stuck"] is False  # the other monitors still run


def test_nvm_round_trips_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "nvm.json"
    mem = feed(dtc.FaultMemory(), "wheel_fl_stuck", [True] * 10, t=3.25)
    stored = nvm.Nvm(dtc.new_cycle(mem), bytes(range(16)))
    nvm.save(path, stored)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nvm.json"]
    assert path.stat().st_mode & 0o077 == 0  # it holds the secret
    back = nvm.load(path, pytest.fail)
    assert back == stored


@pytest.mark.parametrize(
    "text",
    [
        "",
        "{not json",
        '{"format": "absim-nvm/0"}',
        '{"format": "absim-nvm/1", "secret": "00", "cycles": 1, "dtcs": {}}',
        json.dumps({"format": "absim-nvm/1", "secret": "00" * 16, "cycles": 1, "dtcs": {"driver_missing": {}}}),
    ],
)
def test_a_corrupt_nvm_is_reported_kept_aside_and_replaced(tmp_path, text):
    path = tmp_path / "nvm.json"
    path.write_text(text)
    said = []
    got = nvm.load(path, said.append)
    assert len(said) == 1 and str(path) in said[0] and "corrupt" in said[0]
    assert (tmp_path / "nvm.json.corrupt").read_text() == text
    assert got.memory == dtc.FaultMemory() and nvm.load(path, pytest.fail) == got  # a fresh file in its place


def test_a_folder_named_as_the_nvm_is_an_error_and_stays_where_it_is(tmp_path):
    folder = tmp_path / "runs"
    (folder / "default").mkdir(parents=True)
    with pytest.raises(ConfigError, match=r"--nvm .*runs: not a file"):
        nvm.load(folder, pytest.fail)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"] and (folder / "default").is_dir()


def test_a_tick_overrun_is_tested_only_while_the_frame_that_releases_the_tick_comes():
    m = Monitor()
    valid = dict.fromkeys(("WheelSpeedFront", "WheelSpeedRear", "DriverBrakeDemand"), True)
    wheels = dict.fromkeys(("fl", "fr", "rl", "rr"), 50.0)
    assert m.sample(valid, wheels, 0, False, True, 0.0)["tick_overrun"] is True
    assert m.sample(valid, wheels, 0, False, False, 0.01)["tick_overrun"] is False
    silent = {**valid, "WheelSpeedFront": False}  # the simulator stopped: the watchdog's ticks, due for no frame
    assert m.sample(silent, wheels, 0, False, True, 0.02)["tick_overrun"] is None


def test_silence_is_no_missing_frame_but_one_frame_gone_while_its_peer_comes_is():
    m = Monitor()
    names = ("WheelSpeedFront", "WheelSpeedRear", "DriverBrakeDemand")
    wheels = dict.fromkeys(("fl", "fr", "rl", "rr"), 50.0)
    m.sample(dict.fromkeys(names, True), wheels, 0, False, None, 0.0)
    # the simulator stops: the wheel frames (1 ms cycle) time out 45 ms before the driver's demand (10 ms cycle)
    ending = m.sample({**dict.fromkeys(names, False), "DriverBrakeDemand": True}, wheels, 0, False, None, 0.01)
    assert {k: v for k, v in ending.items() if k.endswith("_missing")} == dict.fromkeys(
        [*(f"wheel_{w}_missing" for w in ("fl", "fr", "rl", "rr")), "driver_missing"], None
    )
    rear_gone = m.sample({**dict.fromkeys(names, True), "WheelSpeedRear": False}, wheels, 0, False, None, 0.02)
    assert rear_gone["wheel_rl_missing"] and rear_gone["wheel_rr_missing"]
    assert rear_gone["wheel_fl_missing"] is None  # its peer, the rear frame, is gone: not tested meanwhile
    driver_gone = m.sample({**dict.fromkeys(names, True), "DriverBrakeDemand": False}, wheels, 0, False, None, 0.03)
    assert driver_gone["driver_missing"] is True
