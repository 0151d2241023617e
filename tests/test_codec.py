"""The codec: round trips, pinned E2E vectors, and the parser's rejections, timeouts and debounce on simulated time."""

from __future__ import annotations

import json
import math
import random
import uuid
from pathlib import Path

import can
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from dbc import e2e
from dbc.codec import Codec, Decoded, RxCounts, load_file
from dbc.errors import ConfigError, DbcError, DecodeError
from dbc.messages import MESSAGES, TICK_MODULUS, BrakeMode

GOLDEN = json.loads((Path(__file__).parent / "data" / "dbc_golden.json").read_text())
MS = 1_000_000  # [ns]
FRONT = "WheelSpeedFront"
WHEELS = {"WheelSpeedFL": 92.88, "WheelSpeedFR": 92.875}


def crc8h2f(data: bytes) -> int:
    """CRC-8H2F bit by bit, straight from the AUTOSAR definition: poly 0x2F, init 0xFF, xorout 0xFF, no reflection."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@pytest.fixture(scope="module")
def db():
    return load_file()


def front_frames(n: int) -> list[can.Message]:
    """n consecutive WheelSpeedFront frames of a new sender (alive counters 0, 1, ...)."""
    tx = Codec.from_file()
    return [tx.encode(FRONT, WHEELS, tick=k) for k in range(n)]


def feed(rx: Codec, frames: list[can.Message], period_ns: int = MS) -> list[Decoded | None]:
    """Decode frames received at 0, period_ns, 2 period_ns, ..."""
    return [rx.decode(f, i * period_ns) for i, f in enumerate(frames)]


def samples(db, name: str, rng: random.Random) -> list[dict[str, float]]:
    """Payload values at both range edges, the middle and random points, per signal."""
    m = db.get_message_by_name(name)
    spec = MESSAGES[name]
    filled = {spec.tick} | ({spec.e2e.crc, spec.e2e.counter} if spec.e2e else set())
    sigs = [s for s in m.signals if s.name not in filled]
    rows = [
        {s.name: f(s) for s in sigs}
        for f in (lambda s: s.minimum, lambda s: s.maximum, lambda s: (s.minimum + s.maximum) / 2)
    ]
    rows += [{s.name: rng.uniform(s.minimum, s.maximum) for s in sigs} for _ in range(20)]
    return rows


# --- E2E profile 2 CRC ---------------------------------------------------------------------------------


@pytest.mark.parametrize("vector", GOLDEN["crc8h2f"], ids=lambda v: v["data"])
def test_bitwise_crc8h2f_reproduces_the_autosar_examples(vector):
    assert crc8h2f(bytes.fromhex(vector["data"])) == vector["crc"]


@pytest.mark.parametrize("vector", GOLDEN["profile2"], ids=lambda v: f"{v['data_id']:02X}-{v['frame']}")
def test_profile2_crc_golden_vectors(vector):
    frame, data_id = bytes.fromhex(vector["frame"]), vector["data_id"]
    ids = [data_id] * 16  # whatever the counter, this Data ID
    assert compute_profile2_crc(frame, data_id) == vector["crc"]
    assert crc8h2f(frame[1:] + bytes([data_id])) == vector["crc"]
    assert e2e.crc(frame, ids) == vector["crc"]


def test_table_crc_equals_cantools_on_random_frames():
    rng = random.Random(7)
    for _ in range(500):
        frame = bytes(rng.randrange(256) for _ in range(8))
        ids = [rng.randrange(256) for _ in range(16)]
        assert e2e.crc(frame, ids) == compute_profile2_crc(frame, ids[frame[1] & 0x0F])


def test_encoded_frames_match_the_golden_frames():
    tx, rx = Codec.from_file(), Codec.from_file()
    for i, g in enumerate(GOLDEN["frames"]):
        msg = tx.encode(g["message"], g["signals"], tick=g["tick"])
        assert (msg.arbitration_id, msg.data.hex()) == (g["id"], g["data"]), g
        spec = MESSAGES[g["message"]]
        if spec.e2e is not None:
            data_id = spec.e2e.data_ids[e2e.counter(msg.data)]
            assert msg.data[0] == crc8h2f(bytes(msg.data[1:]) + bytes([data_id]))
        got = rx.decode(
            can.Message(arbitration_id=g["id"], data=bytes.fromhex(g["data"]), is_extended_id=False), i * MS
        )
        assert got is not None and got.tick == (None if g["tick"] is None else g["tick"] % TICK_MODULUS)
        assert got.signals == pytest.approx(g["signals"], abs=1e-9)


# --- packer ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(MESSAGES))
def test_round_trip_every_message_within_its_resolution(db, name):
    tx, rx = Codec.from_file(), Codec.from_file()
    m = db.get_message_by_name(name)
    ticks = [0, 1, TICK_MODULUS - 1, TICK_MODULUS, 3 * TICK_MODULUS + 5]
    for i, values in enumerate(samples(db, name, random.Random(name))):
        tick = ticks[i % len(ticks)] if MESSAGES[name].tick else None
        msg = tx.encode(name, values, tick=tick)
        assert (msg.arbitration_id, msg.is_extended_id, msg.dlc, len(msg.data)) == (m.frame_id, False, 8, 8)
        got = rx.decode(msg, i * m.cycle_time * MS)
        assert got is not None and (got.name, got.t_ns) == (name, i * m.cycle_time * MS)
        assert got.tick == (None if tick is None else tick % TICK_MODULUS)
        assert got.signals.keys() == values.keys()
        for sig, value in values.items():
            scale = m.get_signal_by_name(sig).scale
            assert abs(got.signals[sig] - value) <= scale / 2 + 1e-9 * max(1.0, abs(value)), (
                sig,
                value,
                got.signals[sig],
            )
    assert rx.is_valid(name, i * m.cycle_time * MS)


def test_alive_counter_counts_per_message_and_wraps():
    tx = Codec.from_file()
    front = [e2e.counter(tx.encode(FRONT, WHEELS, tick=k).data) for k in range(33)]
    rear = e2e.counter(tx.encode("WheelSpeedRear", {"WheelSpeedRL": 1.0, "WheelSpeedRR": 1.0}, tick=0).data)
    assert front == [k % 16 for k in range(33)] and rear == 0


def test_saturate_clips_into_the_range():
    tx, rx = Codec.from_file(), Codec.from_file()
    counts = {
        "FaultFlags": 5,
        "RejectedCrc": 10_000,
        "RejectedCounter": -3,
        "RejectedLength": 0,
        "RejectedUnknownId": 4095,
        "Timeouts": 256,
    }
    got = rx.decode(tx.encode("EcuDiagnostic", counts, saturate=True), 0)
    assert got is not None
    assert got.signals == {**counts, "RejectedCrc": 4095, "RejectedCounter": 0, "Timeouts": 255}
    with pytest.raises(ConfigError, match="not a finite value"):
        tx.encode("EcuDiagnostic", {**counts, "Timeouts": math.nan}, saturate=True)


def test_enums_encode_as_their_values():
    tx, rx = Codec.from_file(), Codec.from_file()
    got = rx.decode(
        tx.encode("BrakeCommand", {"BrakeMode": BrakeMode.ABS_ACTIVE, "BrakePressureCmd": 1500.0}, tick=7), 0
    )
    assert got is not None and BrakeMode(got.signals["BrakeMode"]) is BrakeMode.ABS_ACTIVE and got.tick == 7


@pytest.mark.parametrize(
    "name,signals,tick,error,match",
    [
        ("NoSuchMessage", {}, None, DbcError, "no message 'NoSuchMessage' in the DBC"),
        (FRONT, {"WheelSpeedFL": 1.0}, 0, ConfigError, "WheelSpeedFront: missing signal WheelSpeedFR"),
        (FRONT, {**WHEELS, "Bogus": 1.0}, 0, ConfigError, "WheelSpeedFront: no signal Bogus in this message"),
        (FRONT, {**WHEELS, "Crc": 0}, 0, ConfigError, "WheelSpeedFront: Crc filled by the codec; do not pass them"),
        (FRONT, {**WHEELS, "AliveCounter": 0, "Tick": 3}, None, ConfigError, "AliveCounter, Tick filled by the codec"),
        (
            FRONT,
            {**WHEELS, "WheelSpeedFL": 327.68},
            0,
            ConfigError,
            r"WheelSpeedFront\.WheelSpeedFL: 327\.68 is outside \[0, 327\.675\]",
        ),
        (
            FRONT,
            {**WHEELS, "WheelSpeedFR": -0.001},
            0,
            ConfigError,
            r"WheelSpeedFront\.WheelSpeedFR: -0\.001 is outside",
        ),
        (
            FRONT,
            {**WHEELS, "WheelSpeedFL": math.nan},
            0,
            ConfigError,
            r"WheelSpeedFront\.WheelSpeedFL: nan is not a finite value",
        ),
        (FRONT, {**WHEELS, "WheelSpeedFL": math.inf}, 0, ConfigError, "inf is not a finite value"),
        (
            FRONT,
            {**WHEELS, "WheelSpeedFL": "fast"},
            0,
            ConfigError,
            r"WheelSpeedFront\.WheelSpeedFL: expected a number, got 'fast'",
        ),
        (FRONT, {**WHEELS, "WheelSpeedFL": None}, 0, ConfigError, "expected a number, got None"),
        (
            "BrakeCommand",
            {"BrakeMode": 3, "BrakePressureCmd": 0.0},
            0,
            ConfigError,
            r"BrakeCommand\.BrakeMode: 3 is outside \[0, 2\]",
        ),
        (
            "BrakeCommand",
            {"BrakeMode": 1, "BrakePressureCmd": 4.1e7},
            0,
            ConfigError,
            r"BrakeCommand\.BrakePressureCmd: 41000000\.0",
        ),
        (FRONT, WHEELS, None, ConfigError, "WheelSpeedFront: needs tick=, an integer >= 0, got None"),
        (FRONT, WHEELS, -1, ConfigError, "needs tick=, an integer >= 0, got -1"),
        (FRONT, WHEELS, 1.5, ConfigError, "needs tick=, an integer >= 0, got 1.5"),
        (
            "DriverBrakeDemand",
            {"DriverPressure": 0.0},
            4,
            ConfigError,
            "DriverBrakeDemand: has no tick signal, got tick=4",
        ),
    ],
)
def test_encode_rejects_bad_input_naming_message_and_signal(name, signals, tick, error, match):
    tx = Codec.from_file()
    with pytest.raises(error, match=match):
        tx.encode(name, signals, tick=tick)
    if name == FRONT:  # a refused frame does not use up a counter value
        assert e2e.counter(tx.encode(FRONT, WHEELS, tick=0).data) == 0


@pytest.mark.parametrize(
    "options,match",
    [
        ({"debounce": 0}, "debounce must be an integer of at least 1 frame, got 0"),
        ({"debounce": "3"}, "debounce must be an integer of at least 1 frame, got '3'"),
        ({"timeout_cycles": {"Nope": 3}}, "timeout_cycles names no such message: Nope"),
        ({"timeout_cycles": {FRONT: 0}}, "WheelSpeedFront: timeout_cycles must be an integer of at least 1, got 0"),
    ],
)
def test_codec_rejects_bad_options(options, match):
    with pytest.raises(ConfigError, match=match):
        Codec.from_file(**options)


def test_queries_reject_an_unknown_message_name():
    rx = Codec.from_file()
    with pytest.raises(DbcError, match="no message 'Nope'"):
        rx.is_valid("Nope", 0)
    with pytest.raises(DbcError, match="no message 'Nope'"):
        rx.counts("Nope")


# --- parser: rejections --------------------------------------------------------------------------------


def corrupted(msg: can.Message, byte: int, mask: int = 0x01) -> can.Message:
    data = bytearray(msg.data)
    data[byte] ^= mask
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=msg.is_extended_id)


@pytest.mark.parametrize("byte", [0, 1, 2, 4, 7], ids=lambda b: f"byte{b}")
def test_bad_crc_is_rejected_counted_and_does_not_advance_the_counter(byte):
    rx = Codec.from_file()
    f = front_frames(3)
    assert feed(rx, f[:1])[0] is not None
    assert rx.decode(corrupted(f[1], byte), 1 * MS) is None
    assert rx.counts(FRONT) == RxCounts(accepted=1, crc=1)
    assert rx.decode(f[1], 2 * MS) is not None, "the genuine frame with that counter still follows on"


def test_a_frame_under_another_id_fails_the_crc():
    rx = Codec.from_file()
    front = front_frames(1)[0]
    masquerade = can.Message(arbitration_id=0x101, data=front.data, is_extended_id=False)
    assert rx.decode(masquerade, 0) is None and rx.counts("WheelSpeedRear").crc == 1


def test_skipped_counter_is_rejected_counted_then_resynchronised():
    rx = Codec.from_file()
    f = front_frames(5)
    got = feed(rx, [f[0], f[2], f[3], f[4]])
    assert [g is not None for g in got] == [True, False, True, True]
    assert rx.counts(FRONT) == RxCounts(accepted=3, counter=1)


def test_repeated_counter_is_rejected_and_counted():
    rx = Codec.from_file()
    f = front_frames(2)
    got = feed(rx, [f[0], f[0], f[0], f[1]])
    assert [g is not None for g in got] == [True, False, False, True]
    assert rx.counts(FRONT) == RxCounts(accepted=2, counter=2)


def test_the_first_frame_is_accepted_whatever_its_counter():
    rx = Codec.from_file()
    f = front_frames(12)
    assert [g is not None for g in feed(rx, f[9:])] == [True, True, True]


@pytest.mark.parametrize(
    "data,dlc",
    [(b"\x00" * 7, 7), (b"", 0), (b"\x00" * 7, 8), (b"\x00" * 8, 7), (b"\x00" * 12, 12)],
    ids=["short", "empty", "dlc8-data7", "dlc7-data8", "fd12"],
)
def test_wrong_length_is_rejected_and_counted(data, dlc):
    rx = Codec.from_file()
    msg = can.Message(arbitration_id=0x100, data=data, dlc=dlc, is_extended_id=False, check=False)
    assert rx.decode(msg, 0) is None
    assert rx.counts(FRONT) == RxCounts(length=1)
    assert rx.counts().length == 1


def test_unknown_ids_are_counted_or_raise_on_request():
    rx = Codec.from_file()
    assert rx.decode(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False), 0) is None
    assert rx.decode(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=True), 0) is None
    assert rx.counts() == RxCounts(unknown_id=2)
    strict = Codec.from_file(raise_unknown=True)
    with pytest.raises(DecodeError, match="standard frame id 0x7FF is not in the DBC"):
        strict.decode(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False), 0)
    with pytest.raises(DecodeError, match="extended frame id 0x100"):
        strict.decode(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=True), 0)


def test_unprotected_messages_take_repeats():
    tx, rx = Codec.from_file(), Codec.from_file()
    status = tx.encode("SimStatus", {"BrakeSource": 1, "AppliedPressure": 10.0})
    assert all(g is not None for g in feed(rx, [status] * 4, period_ns=10 * MS))
    assert rx.is_valid("SimStatus", 30 * MS)


def test_garbage_never_raises():
    rng = random.Random(3)
    rx = Codec.from_file()
    ids = [0x100, 0x101, 0x110, 0x120, 0x200, 0x210, 0x300, 0x7FF, 0x0]
    for i in range(3000):
        data = bytes(rng.randrange(256) for _ in range(rng.choice([8, 8, 8, 0, 3, 9])))
        msg = can.Message(arbitration_id=rng.choice(ids), data=data, is_extended_id=rng.random() < 0.1, check=False)
        got = rx.decode(msg, i * MS)
        assert got is None or isinstance(got, Decoded)
    total = rx.counts()
    assert total.accepted + total.crc + total.counter + total.length + total.unknown_id == 3000
    assert min(total.accepted, total.crc, total.length, total.unknown_id) > 0


# --- parser: freshness, timeouts and debounce ----------------------------------------------------------


@pytest.mark.parametrize("debounce", [1, 2, 3])
def test_valid_from_the_first_frame_and_after_a_timeout_after_debounce_frames(debounce):
    rx = Codec.from_file(debounce=debounce)
    assert not rx.is_valid(FRONT, 0)
    valid = []
    for i, f in enumerate(front_frames(5)):
        rx.decode(f, i * MS)
        valid.append(rx.is_valid(FRONT, i * MS))
    assert valid == [True] * 5, "power-up: no stale value to distrust"
    valid = []
    for i, f in enumerate(front_frames(5)):
        rx.decode(f, (100 + i) * MS)  # after a 96 ms silence
        valid.append(rx.is_valid(FRONT, (100 + i) * MS))
    assert valid == [i + 1 >= debounce for i in range(5)]


def test_timeout_invalidates_and_fresh_frames_recover_after_the_debounce():
    tx, rx = Codec.from_file(), Codec.from_file(debounce=3)
    feed(rx, [tx.encode(FRONT, WHEELS, tick=k) for k in range(3)])  # at 0, 1, 2 ms
    timeout = 5 * MS  # 5 cycles of 1 ms
    assert rx.is_valid(FRONT, 2 * MS + timeout) and not rx.is_valid(FRONT, 2 * MS + timeout + 1)
    assert rx.check_timeouts(2 * MS + timeout) == ()
    assert rx.check_timeouts(2 * MS + timeout + 1) == (FRONT,)
    assert rx.check_timeouts(50 * MS) == (), "a timeout is reported once"
    assert not rx.is_valid(FRONT, 2 * MS + timeout)

    for _ in range(4):  # frames the receiver never saw: the counter jumps
        tx.encode(FRONT, WHEELS, tick=0)
    for k in range(3):
        assert rx.decode(tx.encode(FRONT, WHEELS, tick=k), (60 + k) * MS) is not None, (
            "taken as the first after a timeout"
        )
        assert rx.is_valid(FRONT, (60 + k) * MS) == (k == 2), "valid again on the third fresh frame"
    assert rx.counts(FRONT) == RxCounts(accepted=6, timeouts=1)


def test_timeout_is_noticed_by_decode_too_and_a_restarted_sender_is_accepted():
    rx = Codec.from_file(debounce=2)
    feed(rx, front_frames(5))  # counters 0..4, last at 4 ms
    restarted = front_frames(2)  # a new sender: counters 0, 1
    assert rx.decode(restarted[0], 20 * MS) is not None and not rx.is_valid(FRONT, 20 * MS)
    assert rx.decode(restarted[1], 21 * MS) is not None and rx.is_valid(FRONT, 21 * MS)
    assert rx.counts(FRONT).timeouts == 1


def test_sporadic_rejections_are_tolerated_until_the_timeout():
    rx = Codec.from_file()
    f = front_frames(8)
    feed(rx, f[:4])
    assert rx.decode(corrupted(f[4], 3), 4 * MS) is None
    assert rx.is_valid(FRONT, 4 * MS), "one bad frame is not used, and does not make the message stale"
    assert rx.decode(f[5], 5 * MS) is None, "counter skipped from 3 to 5"
    assert rx.decode(f[6], 6 * MS) is not None and rx.is_valid(FRONT, 6 * MS)
    assert not rx.is_valid(FRONT, 6 * MS + 5 * MS + 1)


def test_a_stuck_sender_never_becomes_valid():
    rx = Codec.from_file(debounce=2)
    frame = front_frames(1)[0]
    got = [rx.decode(frame, i * MS) for i in range(60)]
    assert not any(rx.is_valid(FRONT, i * MS) for i in range(60))
    assert sum(g is not None for g in got) == 10  # once at the start and once after each 6 ms timeout
    assert rx.counts(FRONT).timeouts == 9


def test_timeouts_are_multiples_of_the_cycle_time_and_overridable():
    tx = Codec.from_file()
    demand = tx.encode("DriverBrakeDemand", {"DriverPressure": 100.0})
    rx = Codec.from_file(debounce=1)
    rx.decode(demand, 0)
    assert rx.is_valid("DriverBrakeDemand", 50 * MS) and not rx.is_valid("DriverBrakeDemand", 50 * MS + 1)
    slow = Codec.from_file(debounce=1, timeout_cycles={FRONT: 10})
    slow.decode(front_frames(1)[0], 0)
    assert slow.is_valid(FRONT, 10 * MS) and not slow.is_valid(FRONT, 10 * MS + 1)


def test_never_received_is_invalid_and_not_a_timeout():
    rx = Codec.from_file()
    assert not rx.is_valid(FRONT, 0) and rx.check_timeouts(10**12) == () and rx.counts() == RxCounts()


# --- a real python-can bus -----------------------------------------------------------------------------


def test_lockstep_over_a_virtual_bus():
    """The simulator sends wheel speeds for tick k; the ECU answers with a command echoing k, across counter wraps."""
    channel = f"absim-test-{uuid.uuid4().hex}"
    sim, ecu = Codec.from_file(), Codec.from_file()
    with (
        can.Bus(interface="virtual", channel=channel) as sim_bus,
        can.Bus(interface="virtual", channel=channel) as ecu_bus,
    ):
        for k in range(40):
            t_ns = k * MS
            omega = 90.0 - 0.5 * k
            sim_bus.send(sim.encode(FRONT, {"WheelSpeedFL": omega, "WheelSpeedFR": omega}, tick=k))
            sim_bus.send(sim.encode("WheelSpeedRear", {"WheelSpeedRL": omega, "WheelSpeedRR": omega}, tick=k))
            inputs = [ecu.decode(ecu_bus.recv(timeout=1.0), t_ns) for _ in range(2)]
            assert [(d.name, d.tick) for d in inputs] == [(FRONT, k), ("WheelSpeedRear", k)]
            assert inputs[0].signals["WheelSpeedFL"] == pytest.approx(omega, abs=0.0025)
            pb = 100.0 * inputs[0].signals["WheelSpeedFL"]
            ecu_bus.send(
                ecu.encode(
                    "BrakeCommand", {"BrakeMode": BrakeMode.ABS_ACTIVE, "BrakePressureCmd": pb}, tick=inputs[0].tick
                )
            )
            cmd = sim.decode(sim_bus.recv(timeout=1.0), t_ns)
            assert cmd is not None and cmd.tick == k % TICK_MODULUS
            assert cmd.signals["BrakePressureCmd"] == pytest.approx(pb, abs=0.005)
        assert ecu.is_valid(FRONT, t_ns) and ecu.is_valid("WheelSpeedRear", t_ns) and sim.is_valid("BrakeCommand", t_ns)
        assert sim_bus.recv(timeout=0.0) is None and ecu_bus.recv(timeout=0.0) is None
    assert ecu.counts() == RxCounts(accepted=80) and sim.counts() == RxCounts(accepted=40)
