"""dbc.bulk against cantools frame by frame: absim.dbc and a DBC of awkward layouts, and the E2E CRC against dbc.e2e."""

from __future__ import annotations

import math
import random
import warnings
from pathlib import Path

import cantools
import numpy as np
import pytest
from cantools.database.can import Message, Signal

from dbc import bulk, e2e
from dbc.codec import Codec
from dbc.messages import MESSAGES

ROWS = 300

#: Motorola and Intel, signed, odd lengths across byte boundaries, 1 bit, 64 bit, IEEE floats, and a 64-byte
#: CAN FD frame with signals in its last bytes and 64-bit signals that straddle 9 bytes.
USER_DBC = """VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 1 Motorola: 8 A
 SG_ M12 : 7|12@0+ (0.1,-20) [0|0] "" B
 SG_ MS13 : 11|13@0- (1,0) [0|0] "" B
 SG_ Flag : 30|1@0+ (1,0) [0|0] "" B
 SG_ MS5 : 29|5@0- (3,-7) [0|0] "" B
 SG_ M9 : 24|9@0+ (0.25,1.5) [0|0] "" B
 SG_ MS24 : 47|24@0- (0.001,0) [0|0] "m" B

BO_ 2 Intel: 8 A
 SG_ IS7 : 3|7@1- (1,0) [0|0] "" B
 SG_ I1 : 10|1@1+ (1,0) [0|0] "" B
 SG_ IS19 : 11|19@1- (0.5,-3) [0|0] "" B
 SG_ IU13 : 30|13@1+ (2,100) [0|0] "" B
 SG_ IS21 : 43|21@1- (1e-05,0.125) [0|0] "" B

BO_ 3 WideIntel: 8 A
 SG_ U64 : 0|64@1+ (1,0) [0|0] "" B

BO_ 4 WideMotorola: 8 A
 SG_ S64 : 7|64@0- (1,0) [0|0] "" B

BO_ 5 Floats: 8 A
 SG_ F32 : 0|32@1- (1,0) [0|0] "" B
 SG_ F32BE : 39|32@0- (0.5,1) [0|0] "" B

BO_ 6 Double: 8 A
 SG_ F64 : 0|64@1- (1,0) [0|0] "" B

BO_ 7 Fd: 64 A
 SG_ Head : 0|8@1+ (1,0) [0|0] "" B
 SG_ Span : 300|64@1+ (1,0) [0|0] "" B
 SG_ SpanBE : 370|64@0+ (1,0) [0|0] "" B
 SG_ TailBE : 484|13@0+ (0.01,0) [0|0] "" B
 SG_ TailLE : 500|12@1- (1,0) [0|0] "" B

BO_ 8 Short: 3 A
 SG_ ShortB0 : 0|8@1+ (1,0) [0|0] "" B
 SG_ ShortBE : 13|11@0- (0.5,0) [0|0] "" B
 SG_ ShortLE : 14|5@1- (1,0) [0|0] "" B

BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","StandardCAN_FD","ExtendedCAN_FD";
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "VFrameFormat" BO_ 7 14;
SIG_VALTYPE_ 5 F32 : 1;
SIG_VALTYPE_ 5 F32BE : 1;
SIG_VALTYPE_ 6 F64 : 2;
"""

MUX_DBC = """VERSION ""

NS_ :

BS_:

BU_: A

BO_ 9 Muxed: 8 A
 SG_ Mux M : 0|8@1+ (1,0) [0|0] "" A
 SG_ Low m0 : 8|8@1+ (1,0) [0|0] "" A
 SG_ High m1 : 8|16@1+ (1,0) [0|0] "" A
"""


def random_raw(signal: Signal, rng: random.Random) -> list[int | float]:
    """ROWS raw values of a signal over its whole bit range, its extremes (and 0, -1, +-inf) first."""
    n = signal.length
    if signal.is_float:
        cast = np.float32 if n == 32 else np.float64
        special = [0.0, -0.0, 1.0, -1.5, math.inf, -math.inf, float(np.finfo(cast).max), float(np.finfo(cast).tiny)]
        return special + [
            float(cast(rng.gauss(0, 1) * 10 ** rng.randrange(-30, 30))) for _ in range(ROWS - len(special))
        ]
    lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signal.is_signed else (0, (1 << n) - 1)
    edges = sorted({lo, hi, 0, -1 if signal.is_signed else 1})
    return edges + [rng.randint(lo, hi) for _ in range(ROWS - len(edges))]


def random_physical(signal: Signal, rng: random.Random) -> list[float]:
    """ROWS valid physical values: scale * raw + offset for raw values inside the DBC range, its ends first."""
    bits_lo, bits_hi = (
        (-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1)
        if signal.is_signed
        else (0, (1 << signal.length) - 1)
    )
    lo = max(bits_lo, math.ceil((signal.minimum - signal.offset) / signal.scale))
    hi = min(bits_hi, math.floor((signal.maximum - signal.offset) / signal.scale))
    raws = [lo, hi] + [rng.randint(lo, hi) for _ in range(ROWS - 2)]
    # a product that rounds a hair beyond the range is pulled back in; cantools rounds it to the same raw
    return [min(max(r * signal.scale + signal.offset, signal.minimum), signal.maximum) for r in raws]


def assert_matches_cantools(message: Message, frames: list[bytes]) -> None:
    """Bulk raw and physical values of every signal equal cantools' per-frame decode, exactly."""
    data = bulk.frame_matrix(frames, message.length)
    raw_expected = [message.decode(f, decode_choices=False, scaling=False) for f in frames]
    expected = [message.decode(f, decode_choices=False) for f in frames]
    decoded = bulk.decode_message(data, message)
    columnwise = bulk.decode_message(np.asfortranarray(data), message)  # bytes of a row not side by side
    assert decoded.keys() == {s.name for s in message.signals}
    for signal in message.signals:
        raw_dtype = np.float64 if signal.is_float else np.int64 if signal.is_signed else np.uint64
        raw = bulk.raw_signal(data, signal)
        assert raw.dtype == raw_dtype, signal.name
        np.testing.assert_array_equal(
            raw, np.array([r[signal.name] for r in raw_expected], dtype=raw_dtype), err_msg=signal.name
        )
        # both compute float(raw) * scale + offset in float64 (cantools in exact integers for integer scale and
        # offset, which the values here keep below 2**53): equal bit for bit, no tolerance needed
        values = decoded[signal.name]
        assert values.dtype == np.float64 and values.shape == (len(frames),)
        np.testing.assert_array_equal(values, np.array([float(e[signal.name]) for e in expected]), err_msg=signal.name)
        np.testing.assert_array_equal(columnwise[signal.name], values, err_msg=signal.name)


@pytest.fixture(scope="module")
def absim_db():
    return cantools.database.load_file(Path(__file__).parents[1] / "dbc" / "absim.dbc")


@pytest.fixture(scope="module")
def user_db():
    return cantools.database.load_string(USER_DBC, "dbc")


def test_every_absim_message_decodes_as_cantools_does(absim_db):
    for message in absim_db.messages:
        rng = random.Random(message.name)
        columns = {s.name: random_physical(s, rng) for s in message.signals}
        frames = [bytes(message.encode({name: col[i] for name, col in columns.items()})) for i in range(ROWS)]
        assert_matches_cantools(message, frames)


def test_user_dbc_layouts_decode_as_cantools_does(user_db):
    assert user_db.get_message_by_name("Fd").is_fd and user_db.get_message_by_name("Fd").length == 64
    assert user_db.get_message_by_name("Floats").get_signal_by_name("F32").is_float
    for message in user_db.messages:
        rng = random.Random(message.name)
        columns = {s.name: random_raw(s, rng) for s in message.signals}
        frames = [
            bytes(message.encode({name: col[i] for name, col in columns.items()}, scaling=False, strict=False))
            for i in range(ROWS)
        ]
        assert_matches_cantools(message, frames)


def test_float_nans_decode_quietly(user_db):
    message = user_db.get_message_by_name("Floats")
    # F32 a signalling NaN, F32BE a quiet one
    data = bulk.frame_matrix([bytes.fromhex("010080ff") + bytes.fromhex("7fc00000")], 8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        values = bulk.decode_message(data, message)
    assert np.isnan(values["F32"]).all() and np.isnan(values["F32BE"]).all()
    assert all(math.isnan(v) for v in message.decode(bytes(data[0]), decode_choices=False).values())


def test_named_signals_only(user_db):
    message = user_db.get_message_by_name("Motorola")
    data = bulk.frame_matrix([bytes(range(8)), bytes(range(8, 16))], 8)
    assert list(bulk.decode_message(data, message, ["MS24", "Flag"])) == ["MS24", "Flag"]


def test_unknown_signal_is_a_key_error_naming_the_message(absim_db):
    message = absim_db.get_message_by_name("WheelSpeedFront")
    with pytest.raises(KeyError, match=r"WheelSpeedFront has no signal WheelSpeedXX; its signals: Crc, AliveCounter"):
        bulk.decode_message(np.zeros((3, message.length), np.uint8), message, ["WheelSpeedFL", "WheelSpeedXX"])


def test_multiplexed_message_is_refused():
    message = cantools.database.load_string(MUX_DBC, "dbc").get_message_by_name("Muxed")
    with pytest.raises(NotImplementedError, match="Muxed"):
        bulk.decode_message(np.zeros((1, 8), np.uint8), message)


def test_frame_matrix_shape_and_length_check():
    data = bulk.frame_matrix([b"\x01\x02", bytearray(b"\x03\x04")], 2)
    np.testing.assert_array_equal(data, [[1, 2], [3, 4]])
    assert data.dtype == np.uint8 and bulk.frame_matrix([], 8).shape == (0, 8)
    with pytest.raises(ValueError):
        bulk.frame_matrix([b"\x01\x02", b"\x03"], 2)


def test_signal_beyond_the_frame_is_refused(user_db):
    tail = user_db.get_message_by_name("Fd").get_signal_by_name("TailLE")
    with pytest.raises(ValueError, match="TailLE needs 64 bytes"):
        bulk.decode_signal(np.zeros((1, 8), np.uint8), tail)


@pytest.mark.parametrize("length", [2, 8, 64])
def test_e2e_crc_equals_the_scalar_crc_on_random_payloads(length):
    rng = np.random.default_rng(length)
    data = rng.integers(0, 256, size=(4096, length), dtype=np.uint8)
    data[:, 1] = (data[:, 1] & 0xF0) | (np.arange(4096) % 16)  # every counter value, many times
    for data_ids in (MESSAGES["WheelSpeedFront"].e2e.data_ids, rng.integers(0, 256, 16).tolist()):
        got = bulk.e2e_crc(data, data_ids)
        assert got.dtype == np.uint8
        np.testing.assert_array_equal(got, [e2e.crc(row.tobytes(), data_ids) for row in data])


def test_e2e_crc_of_codec_frames_is_their_byte_0():
    codec, rng = Codec.from_file(), random.Random(3)
    frames = [
        codec.encode(
            "WheelSpeedFront", {"WheelSpeedFL": rng.uniform(0, 300), "WheelSpeedFR": rng.uniform(0, 300)}, tick=k
        )
        for k in range(40)
    ]
    data = bulk.frame_matrix([f.data for f in frames], 16)
    np.testing.assert_array_equal(data[:, 1] & 0x0F, np.arange(40) % 16)  # the codec's counter went round
    np.testing.assert_array_equal(bulk.e2e_crc(data, MESSAGES["WheelSpeedFront"].e2e.data_ids), data[:, 0])
    ticks = bulk.decode_message(data, codec.db.get_message_by_name("WheelSpeedFront"), ["Tick"])["Tick"]
    np.testing.assert_array_equal(ticks, np.arange(40))
