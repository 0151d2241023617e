"""A replay user's DBC as the open collections write them (``tools.replay.user_dbc``), and the brake signals cars log
(``tools.replay.signalmap``): real DBC text loaded by cantools, real logs replayed through the compiled observer.

``tests/data/toyota_style.dbc`` is the cleaned-up DBC, written for these tests in the style of opendbc's
Toyota files (big-endian 15-bit wheel speeds with an offset, fault bits beside them); each variant below adds
one thing that the collections hold and cantools refuses strictly.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import can
import cantools
import numpy as np
import pyarrow.parquet as pq
import pytest

from dbc.base.errors import ConfigError, DbcError
from ecu.calibration import Calibration, ModelCalibration
from ecu.firmwares.observer_smc import ObserverSmc
from tests.support.runs import DATA
from tests.support.synthetic import write_log
from tools.loop.closed_loop import LoopConfig, paper_controller, run_loop
from tools.replay.engine import Replay, ReplayOptions
from tools.replay.logfile import LogFile, Problems
from tools.replay.signalmap import load_signal_map, read_signal_map
from tools.replay.user_dbc import load_user_dbc
from vehicle_sim.road import ThetaProfile

CLEAN, FORCE_MAP = DATA / "toyota_style.dbc", DATA / "toyota_style_signals.toml"
T0 = 1.7e9
KB, R = ModelCalibration().kb, 0.323

#: what the collections' DBCs hold and cantools refuses strictly, each outside the messages replay reads
OVERLAP = """
BO_ 1571 PCS_HUD: 8 XXX
 SG_ PCS_INDICATOR : 7|2@0+ (1,0) [0|3] "" XXX
 SG_ SET_ME_X10 : 3|8@0+ (1,0) [0|255] "" XXX
 SG_ PCS_TEMP : 15|8@0+ (1,0) [0|255] "" XXX
"""
VALUE_TABLE = 'VAL_ 1553 DISTANCE_LINES 0 "off" 1 "on" ;\n'  # UI_SETTING has no such signal
WIDE_ID = """
BO_ 419364936 TPMS_STATUS: 8 XXX
 SG_ TPMS_WARNING : 0|2@1+ (1,0) [0|3] "" XXX
"""
WIDE_ID_REFS = (
    'CM_ BO_ 419364936 "tyre pressures, an extended id written without bit 31";\n'
    'BA_ "GenMsgCycleTime" BO_ 419364936 100;\nVAL_ 419364936 TPMS_WARNING 0 "ok" 1 "low" ;\n'
)
DIGIT_NAMES = """
BO_ 1275 2017_STATUS: 8 XXX
 SG_ 4WD_ENGAGED : 0|1@1+ (1,0) [0|1] "" XXX
"""
DIGIT_REFS = 'VAL_ 1275 4WD_ENGAGED 0 "off" 1 "on" ;\n'
UNCLOSED = '\nCM_ "Front radar target"\n'  # before the next message, as in opendbc's Toyota radar DBC
VARIANTS = {
    "overlapping signals": (OVERLAP, "", {"layout"}),
    "a value table without a signal": ("", VALUE_TABLE, {"value_table"}),
    "an 11-bit id that is really extended": (WIDE_ID, WIDE_ID_REFS, {"wide_id"}),
    "names starting with a digit": (DIGIT_NAMES, DIGIT_REFS, {"digit_name"}),
    "a comment without its semicolon": (UNCLOSED + WIDE_ID, WIDE_ID_REFS, {"unclosed", "wide_id"}),
    "all at once": (
        OVERLAP + UNCLOSED + WIDE_ID + DIGIT_NAMES,
        VALUE_TABLE + WIDE_ID_REFS + DIGIT_REFS,
        {"layout", "value_table", "wide_id", "digit_name", "unclosed"},
    ),
}


def variant(tmp_path: Path, messages: str, statements: str, name: str = "car.dbc") -> Path:
    """The clean DBC with messages added after its last message and statements at its end."""
    text = CLEAN.read_text()
    cut = text.index("\nCM_ ")
    path = tmp_path / name
    path.write_text(text[:cut] + messages + text[cut:] + statements)
    return path


def mapped(path: Path = FORCE_MAP) -> dict[str, str]:
    return read_signal_map(path).messages()


def write_map(tmp_path: Path, table: str) -> Path:
    """The force map with its brake table swapped for another kind of brake signal."""
    text = FORCE_MAP.read_text()
    brake = {
        "brake_force": text[text.index("[brake_force]") :],
        "brake_torque": '[brake_torque]\nmessage = "BRAKE_MODULE"\nsignal = "BRAKE_TORQUE_FL"\nunit = "Nm"\n',
        "brake_pressure": '[brake_pressure]\nmessage = "BRAKE_MODULE"\nsignal = "BRAKE_PRESSURE"\nunit = "bar"\n'
        "gain = 0.0005\n",
    }[table]
    path = tmp_path / f"{table}.toml"
    path.write_text(text[: text.index("[brake_force]")] + brake)
    return path


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """The observer loop on the plant at 1 ms (the truth), logged as the Toyota-style car's bus would carry it:
    wheel speeds every 10 ms, and the brake module every 10 ms with the same brake input as a master-cylinder
    pressure (1 bar = 50 Pa of the model), a force at the tyre and a torque, each applied over the ms before;
    every 100 ms a frame of each message the variants add."""
    r = run_loop(
        LoopConfig(
            mode="observer",
            t_end=1.5,
            theta=ThetaProfile.constant(1.0),
            calibration=Calibration(controller=paper_controller("observer")),
        )
    )
    db = cantools.database.load_file(CLEAN)
    ws, bm = db.get_message_by_name("WHEEL_SPEEDS"), db.get_message_by_name("BRAKE_MODULE")
    msgs = []
    for j in range(1, r.t.size):
        if j % 10 == 5:
            pb = r.pb[j - 1]
            data = bm.encode(
                {
                    "BRAKE_PRESSURE": pb / 50.0,
                    "BRAKE_FORCE_FL": KB * pb / R,
                    "BRAKE_TORQUE_FL": KB * pb,
                    "BRAKE_PEDAL_PRESSED": 1,
                    "COUNTER": j // 10 % 16,
                }
            )
            msgs.append(can.Message(timestamp=T0 + r.t[j], arbitration_id=bm.frame_id, is_extended_id=False, data=data))
        if j % 10 == 0:
            kmh = r.omega[j] * R * 3.6
            data = ws.encode({s.name: 0 if s.name.endswith("FAULT") else kmh for s in ws.signals})
            msgs.append(
                can.Message(timestamp=T0 + r.t[j] + 1e-5, arbitration_id=ws.frame_id, is_extended_id=False, data=data)
            )
        if j % 100 == 50:  # the messages the variants add, on the bus too: PCS_HUD, TPMS_STATUS (extended), 2017_STATUS
            for can_id, ext in ((0x623, False), (0x18FF0048, True), (0x4FB, False)):
                msgs.append(
                    can.Message(
                        timestamp=T0 + r.t[j] + 2e-5,
                        arbitration_id=can_id,
                        is_extended_id=ext,
                        data=bytes([1, 2, 3, 4, 5, 6, 7, 8]),
                    )
                )
    log = tmp_path_factory.mktemp("toyota") / "drive.log"
    write_log(str(log), msgs)
    return r, log


def replayed(log: Path, db, smap) -> dict[str, np.ndarray]:
    rp = Replay(ObserverSmc(), smap, LogFile(log), Problems(), ReplayOptions(), db, False)
    cols = [rp.feed(c)[0] for c in LogFile(log).chunks(101)]
    return {k: np.concatenate([c[k] for c in cols]) for k in cols[0]}


@pytest.fixture(scope="module")
def clean_replay(drive):
    _, log = drive
    db = cantools.database.load_file(CLEAN)
    return replayed(log, db, load_signal_map(FORCE_MAP, db))


# -- lenient loading -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", VARIANTS)
def test_each_collection_style_dbc_replays_as_its_cleaned_up_version(name, drive, clean_replay, tmp_path):
    messages, statements, kinds = VARIANTS[name]
    path = variant(tmp_path, messages, statements)
    with pytest.raises(DbcError, match=f"cannot load DBC {path}"):
        load_user_dbc(path, mapped(), strict=True)  # cantools refuses it strictly
    dbc = load_user_dbc(path, mapped())
    assert {i.kind for i in dbc.ignored} == kinds
    _, log = drive
    got = replayed(log, dbc.db, load_signal_map(FORCE_MAP, dbc.db))
    assert got.keys() == clean_replay.keys() and got["v_hat"].size == 150
    for k in got:
        np.testing.assert_array_equal(got[k], clean_replay[k], err_msg=k)


def test_what_a_lenient_load_repairs_reads_as_the_file_means_it(tmp_path):
    name = "all at once"
    dbc = load_user_dbc(variant(tmp_path, *VARIANTS[name][:2]), mapped())
    db = dbc.db
    tpms = db.get_message_by_name("TPMS_STATUS")
    assert tpms.is_extended_frame and tpms.frame_id == 0x18FF0048 and tpms.cycle_time == 100
    assert tpms.comment.startswith("tyre pressures") and tpms.signals[0].choices == {0: "ok", 1: "low"}
    status = db.get_message_by_name("2017_STATUS")  # its own name, not the one it was parsed under
    assert [s.name for s in status.signals] == ["4WD_ENGAGED"] and status.signals[0].choices == {0: "off", 1: "on"}
    assert status.decode(b"\x01" + bytes(7)) == {"4WD_ENGAGED": "on"}
    assert len(db.get_message_by_name("PCS_HUD").signals) == 3  # loaded as written
    assert db.get_message_by_name("UI_SETTING").get_signal_by_name("UNITS").choices == {1: "km", 2: "miles"}
    details = [i.detail for i in dbc.ignored]
    assert any("SET_ME_X10" in d and "PCS_HUD" in d for d in details)
    assert any(d.startswith("VAL_ 1553 DISTANCE_LINES: UI_SETTING has no signal DISTANCE_LINES") for d in details)
    assert any("0x18FF0048 is wider than 11 bits: read as extended" in d for d in details)
    assert any("2017_STATUS" in d for d in details) and any("4WD_ENGAGED" in d for d in details)


def test_an_id_wider_than_29_bits_drops_its_message_and_keeps_line_numbers(tmp_path):
    # as opendbc's toyota_2017_ref_pt.dbc has them: bit 30 set, no CAN id; then a slip cantools still refuses
    path = variant(
        tmp_path,
        '\nBO_ 1075054137 BDB1F01_14: 8 CGW\n SG_ DOOR : 0|1@1+ (1,0) [0|1] "" XXX\n',
        'VAL_ 1075054137 DOOR 0 "shut" ;\n',
    )
    dbc = load_user_dbc(path, mapped())
    assert [i.kind for i in dbc.ignored] == ["no_can_id"] and "wider than 29 bits" in dbc.ignored[0].detail
    assert "BDB1F01_14" not in [m.name for m in dbc.db.messages]
    text = path.read_text() + "BO_ 1664 CLUSTER_F: 8 XXX\n SG_ LONG_DIST : 7|13@1+ (0.03,0) [0|255] XXX\n"
    path.write_text(text)
    line = text.count("\n")  # the SG_ without its unit: what cantools cannot read is named by the file's line
    with pytest.raises(DbcError, match=f"cannot load DBC {path}: .*Invalid syntax at line {line}"):
        load_user_dbc(path, mapped())


@pytest.mark.parametrize(
    "change, message",
    [
        (
            (" SG_ WHEEL_SPEED_FL : 22|15", " SG_ WHEEL_SPEED_FL : 25|15"),
            "WHEEL_SPEEDS, which replay reads WHEEL_SPEED_FL from, is not well defined: The signals ",
        ),
        (
            ("BO_ 170 WHEEL_SPEEDS", "BO_ 419364936 WHEEL_SPEEDS"),
            "WHEEL_SPEEDS, which replay reads WHEEL_SPEED_FL from, is not well defined: WHEEL_SPEEDS's "
            "standard id 0x18FF0048 is wider than 11 bits",
        ),
        (
            ("VAL_ 548 BRAKE_PEDAL_PRESSED", "VAL_ 548 BRAKE_PEDAL"),
            "BRAKE_MODULE, which replay reads BRAKE_FORCE_FL from, is not well defined: VAL_ 548 "
            "BRAKE_PEDAL: BRAKE_MODULE has no signal BRAKE_PEDAL",
        ),
        (
            (" SG_ COUNTER : 51|4", " SG_ 1ST_COUNTER : 51|4"),
            "BRAKE_MODULE, which replay reads BRAKE_FORCE_FL from, is not well defined: signal name "
            "1ST_COUNTER (in BRAKE_MODULE) starts with a digit",
        ),
    ],
)
def test_a_problem_inside_a_mapped_message_stays_an_error(tmp_path, change, message):
    old, new = change
    text = CLEAN.read_text()
    assert old in text
    path = tmp_path / "car.dbc"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(DbcError) as e:
        load_user_dbc(path, mapped())
    assert str(e.value).startswith(f"cannot load DBC {path}: ") and message in str(e.value)


def test_replay_warns_once_records_it_and_strict_dbc_refuses(drive, clean_replay, absim, tmp_path):
    _, log = drive
    path = variant(tmp_path, *VARIANTS["all at once"][:2])
    out = tmp_path / "out"
    res = subprocess.run(
        [absim, "replay", str(log), "--out", str(out), "--dbc", str(path), "--signals", str(FORCE_MAP)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    warnings = [line for line in res.stderr.splitlines() if "warning" in line]
    assert len(warnings) == 1 and res.stderr.count("\n") == 1
    for what in (
        "PCS_HUD",
        "DISTANCE_LINES",
        "TPMS_STATUS",
        "2017_STATUS",
        "4WD_ENGAGED",
        "CM_ at line",
        "--strict-dbc",
    ):
        assert what in warnings[0], what
    s = json.loads((out / "summary.json").read_text())
    assert s["dbc_load"]["mode"] == "lenient"
    assert {i["kind"] for i in s["dbc_load"]["ignored"]} == VARIANTS["all at once"][2]
    assert s["signals"]["brake_force"] == "BRAKE_MODULE.BRAKE_FORCE_FL" and s["problems"]["total"] == 0
    assert s["frames_by_message"] == {
        "WHEEL_SPEEDS": 150,
        "BRAKE_MODULE": 150,
        "2017_STATUS": 15,
        "PCS_HUD": 15,
        "TPMS_STATUS": 15,
    }  # its id read as extended, the names as the file gives them
    t = pq.read_table(out / "estimates.parquet")
    for k in ("v_hat", "theta_hat", "pb"):
        np.testing.assert_array_equal(t[k].to_numpy(), clean_replay[k], err_msg=k)
    strict = subprocess.run(
        [
            absim,
            "replay",
            str(log),
            "--out",
            str(tmp_path / "strict"),
            "--dbc",
            str(path),
            "--signals",
            str(FORCE_MAP),
            "--strict-dbc",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert strict.returncode == 1 and not (tmp_path / "strict").exists()
    assert strict.stderr.startswith(f"absim replay: error: cannot load DBC {path}: ") and strict.stderr.count("\n") == 1


# -- the brake signals cars log ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "table, step", [("brake_pressure", 0.01 * 50.0), ("brake_torque", 0.1 / KB), ("brake_force", 0.5 * R / KB)]
)
def test_a_pressure_a_torque_and_a_force_give_the_same_input_and_estimates(table, step, drive, clean_replay, tmp_path):
    r, log = drive
    db = cantools.database.load_file(CLEAN)
    smap = load_signal_map(write_map(tmp_path, table), db, kb=KB)
    assert smap.brake_table == table
    got = replayed(log, db, smap)
    # the input over the interval before each sample is the brake frame 5 ms before it: Pb at ms j - 6
    at = np.round((got["log_time"] - 1e-5 - T0) / 1e-3).astype(int)
    truth = r.pb[np.maximum(at - 6, 0)]
    assert np.max(np.abs(got["pb"][1:] - truth[1:])) <= step / 2 + 1e-9  # to the DBC's step: the gain is right
    assert np.max(np.abs(got["v_hat"] - clean_replay["v_hat"])) < 1e-3
    assert np.max(np.abs(got["theta_hat"] - clean_replay["theta_hat"])) < 1e-3


def test_brake_torque_and_force_convert_through_kb_and_the_radius(tmp_path):
    db = cantools.database.load_file(CLEAN)
    torque, force = write_map(tmp_path, "brake_torque"), write_map(tmp_path, "brake_force")
    assert load_signal_map(torque, db, kb=0.5).brake.scale == pytest.approx(1 / 0.5, rel=1e-15)
    torque.write_text(torque.read_text().replace('unit = "Nm"', 'unit = "kN·m"') + "gain = 0.5\n")
    assert load_signal_map(torque, db, kb=0.5).brake.scale == pytest.approx(1e3 * 0.5 / 0.5, rel=1e-15)
    assert load_signal_map(force, db, kb=0.5).brake.scale == pytest.approx(R / 0.5, rel=1e-15)
    force.write_text(force.read_text().replace('unit = "N"', 'unit = "kN"').replace("radius = 0.323 ", "radius = 0.3 "))
    assert load_signal_map(force, db, kb=0.85).brake.scale == pytest.approx(1e3 * 0.3 / 0.85, rel=1e-15)


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "",
            "no brake signal: the observer's input is the brake torque on the wheel (kb Pb, eq 4), so the map needs "
            "one brake signal: [brake_pressure] (message, signal, unit Pa/kPa/MPa/bar/psi, gain), [brake_torque] ",
        ),
        (
            '[brake_force]\nmessage = "BRAKE_MODULE"\nsignal = "BRAKE_FORCE_FL"\nunit = "N"\n',
            "[brake_force]: missing radius",
        ),
        (
            '[brake_torque]\nmessage = "BRAKE_MODULE"\nsignal = "BRAKE_TORQUE_FL"\nunit = "N"\n',
            "[brake_torque] unit: 'N' is not one of N·m, Nm, kN·m",
        ),
        (
            '[brake_torque]\nmessage = "B"\nsignal = "T"\nunit = "Nm"\n[brake_force]\nmessage = "B"\nsignal = "F"\n'
            'unit = "N"\nradius = 0.3\n',
            "[brake_torque] and [brake_force]: give one brake signal, not 2",
        ),
        (
            '[brake_torque]\nmessage = "BRAKE_MODULE"\nsignal = "BRAKE_TORQUE_FL"\nunit = "Nm"\ngain = 0\n',
            "[brake_torque] gain: expected a positive number",
        ),
    ],
)
def test_a_map_without_one_usable_brake_signal_is_named(tmp_path, text, message):
    path = tmp_path / "map.toml"
    wheel = FORCE_MAP.read_text()
    path.write_text(wheel[: wheel.index("[brake_force]")] + text)
    with pytest.raises(ConfigError) as e:
        read_signal_map(path)
    assert str(e.value).startswith(f"{path}: ") or str(e.value).startswith(f"{path} [")
    assert message in str(e.value) and "\n" not in str(e.value)
