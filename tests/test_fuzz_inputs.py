"""Property-based fuzzing of every input path with hypothesis: the scenario loader, the signal map, the codec's
parser and every log reader (through the whole replay), fed random and mutated inputs.

The property is the same everywhere: an input is either accepted, and then what it gives is sound (finite
numbers, consistent columns, outputs that read back), or refused with absim's own error (``ConfigError``,
``LogError``), whose text names the file. Never another exception, never a hang.

Each test runs a bounded number of examples (``EXAMPLES``), so the suite stays fast;
``benchmarks/fuzz_inputs.py`` runs the same checks (the ``check_*`` functions and ``*_inputs`` strategies
below) for many more. Seeds are real files: the example scenarios, tests/data's signal map and DBC, and logs
written by python-can's own writers.
"""

from __future__ import annotations

import datetime
import functools
import json
import math
import shutil
import tempfile
from pathlib import Path

import can
import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc.base.errors import ConfigError, LogError
from dbc.base.scenario_file import load_scenario
from dbc.codec import Codec, load_file
from ecu.calibration import Calibration
from ecu.firmwares.observer_smc import ObserverSmc
from ecu.scenario import ecu_config
from tests.support.synthetic import drive_frames, write_log
from tools.replay.engine import ReplayOptions
from tools.replay.logfile import MAX_TIMESTAMP, LogFile, Problems
from tools.replay.signalmap import load_signal_map
from vehicle_sim.scenario import sim_scenario

ROOT = Path(__file__).parent.parent
DATA = Path(__file__).parent / "data"
#: examples per test in the suite; the benchmark runs many more
EXAMPLES = {"scenario": 120, "signal_map": 100, "codec": 150, "log": 8, ".mf4": 3}
#: every format replay reads, plain and gzipped
LOG_FORMATS = (".log", ".asc", ".trc", ".csv", ".blf", ".db", ".mf4", ".log.gz", ".asc.gz", ".csv.gz", ".trc.gz")

_SETTINGS = dict(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture],
)


# -- mutations of a seed ------------------------------------------------------------------------------------

#: what a careless edit or a hostile file puts in: numbers no parser expects, separators, control bytes
TOKENS = [
    b"nan",
    b"inf",
    b"-inf",
    b"-1",
    b"0",
    b"1e308",
    b"1e400",
    b"99999999999999999999",
    b"0x",
    b"\x00",
    b"\xff",
    b"\xef\xbb\xbf",
    b"\r\n",
    b"\n",
    b" ",
    b"#",
    b"=",
    b":",
    b",",
    b"[",
    b"]",
    b"{",
    b"}",
    b'"',
    b"'",
    b"(",
    b")",
    b"Rx",
    b"Tx",
    b"can0",
    b"FFFFFFFF",
    b"#R",
    b"e",
    b"\xc3\xa9",
    b"\xed\xa0\x80",
]

_ops = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 1 << 30), st.integers(0, 255)),
    st.tuples(st.just("delete"), st.integers(0, 1 << 30), st.integers(1, 64)),
    st.tuples(st.just("insert"), st.integers(0, 1 << 30), st.sampled_from(TOKENS) | st.binary(max_size=12)),
    st.tuples(st.just("copy"), st.integers(0, 1 << 30), st.integers(0, 1 << 30), st.integers(1, 80)),
    st.tuples(st.just("truncate"), st.integers(0, 1 << 30)),
)


def mutate(seed: bytes, ops: list[tuple]) -> bytes:
    """``seed`` edited by ``ops`` (positions taken modulo the length as it is when each op applies)."""
    b = bytearray(seed)
    for op in ops:
        n = len(b) + 1
        if op[0] == "flip" and b:
            b[op[1] % len(b)] = op[2]
        elif op[0] == "delete":
            i = op[1] % n
            del b[i : i + op[2]]
        elif op[0] == "insert":
            i = op[1] % n
            b[i:i] = op[2]
        elif op[0] == "copy":
            src = op[2] % n
            b[op[1] % n : op[1] % n] = b[src : src + op[3]]
        elif op[0] == "truncate":
            del b[op[1] % n :]
    return bytes(b)


def mutated(seed: bytes) -> st.SearchStrategy[bytes]:
    return st.lists(_ops, min_size=1, max_size=8).map(functools.partial(mutate, seed))


# -- TOML documents ---------------------------------------------------------------------------------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (datetime.date, datetime.datetime)):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def to_toml(doc: dict) -> str:
    """A dict of top-level values and tables (one level of sub-tables, as ``[ecu.model]``) as TOML text."""
    lines, tables = [], []
    for k, v in doc.items():
        (tables if isinstance(v, dict) else lines).append((k, v))
    out = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in lines]
    for name, t in tables:
        subs = [(k, v) for k, v in t.items() if isinstance(v, dict)]
        out.append(f"[{json.dumps(name)}]")
        out += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in t.items() if not isinstance(v, dict)]
        for sub, values in subs:
            out.append(f"[{json.dumps(name)}.{json.dumps(sub)}]")
            out += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in values.items() if not isinstance(v, dict)]
    return "\n".join(out) + "\n"


_knot = st.tuples(
    st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10, 10),
    st.floats(allow_nan=True, allow_infinity=True) | st.integers(-5, 10**6),
)
_knots = st.lists(_knot, max_size=6).map(lambda ks: ",".join(f"{t}:{y}" for t, y in ks)) | st.text(max_size=20)
_scalar = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.floats(-1e3, 1e3)
    | st.integers(-10, 10)
    | st.integers(-(10**400), 10**400)
    | st.booleans()
    | st.text(max_size=8)
    | st.dates()
    | st.lists(st.integers(0, 3), max_size=3)
)

VEHICLE_KEYS = [
    "v0",
    "vr0",
    "variant",
    "kappa",
    "r",
    "J",
    "m",
    "kb",
    "sigma0",
    "sigma1",
    "sigma2",
    "mu_c",
    "mu_s",
    "vs",
    "L",
    "alpha",
    "g",
    "sigma_v",
    "sigma_w",
    "nonsense",
]
ECU_KEYS = {
    "model": ["kb", "m", "r", "J", "sigma0", "mu_s", "vs"],
    "observer": ["k", "gamma", "theta_init", "theta_min", "theta_max", "max_substep", "tau_eq", "delta"],
    "controller": ["m1", "m2", "delta", "pb_max", "tick"],
    "supervisor": ["driver_threshold", "v_min"],
}


def _table(keys: list[str], values=_scalar) -> st.SearchStrategy[dict]:
    return st.dictionaries(st.sampled_from(keys), values, max_size=4)


scenario_docs = st.fixed_dictionaries(
    {},
    optional={
        "tick": _scalar | st.floats(1e-4, 0.1),
        "name": _scalar,
        "vehicle": _table(VEHICLE_KEYS, _scalar | st.sampled_from(["lumped", "average"])),
        "road": st.fixed_dictionaries({}, optional={"theta": _knots | _scalar}),
        "driver": st.fixed_dictionaries({}, optional={"pressure": _knots | _scalar}),
        "end": _table(["t_max", "v_stop"], _scalar | st.floats(0, 20)),
        "ecu": st.fixed_dictionaries({}, optional={k: _table(v) for k, v in ECU_KEYS.items()}),
        "extra": _table(["x"]),
    },
)

SCENARIO_SEEDS = [p.read_bytes() for p in sorted((ROOT / "tools" / "scenarios").glob("*.toml"))]

#: what the scenario fuzzers feed: random bytes, generated TOML documents, mutated example scenarios
scenario_inputs = st.one_of(
    st.binary(max_size=200),
    scenario_docs.map(lambda d: to_toml(d).encode()),
    st.sampled_from(SCENARIO_SEEDS).flatmap(mutated),
    scenario_docs.map(lambda d: to_toml(d).encode("utf-16")),
)


def _write(raw: bytes, name: str) -> Path:
    folder = Path(tempfile.mkdtemp(prefix="absim-fuzz-"))
    path = folder / name
    path.write_bytes(raw)
    return path


def check_scenario(raw: bytes) -> None:
    """A scenario is refused with a ConfigError naming its file, or gives a simulator and ECU part whose every
    number is finite and whose keys agree."""
    path = _write(raw, "scenario.toml")
    try:
        doc, origin = load_scenario(path)
        sc = sim_scenario(doc, origin)
        cal, limits = ecu_config(doc, origin)
    except ConfigError as e:
        assert str(path) in str(e), e
        return
    finally:
        shutil.rmtree(path.parent)
    numbers = [
        sc.v0,
        sc.vr0,
        sc.t_max,
        sc.v_stop,
        sc.tick,
        *sc.theta.times,
        *sc.theta.values,
        *sc.driver.times,
        *sc.driver.values,
        limits.v_min,
        limits.driver_threshold,
        cal.observer.max_substep,
    ]
    assert all(math.isfinite(x) for x in numbers), numbers
    assert sc.v0 > sc.v_stop and 0 <= sc.vr0 < sc.v0 and sc.tick <= sc.t_max
    assert cal.observer.theta_min <= cal.observer.theta_init <= cal.observer.theta_max


# -- the signal map -------------------------------------------------------------------------------------------

CAR_DB = load_file(DATA / "car.dbc")
_names = st.sampled_from(["WHEEL_SPEEDS", "WHEEL_SPEED_FL", "BRAKE_PRESSURE", "BRAKE_PRESSURE_FL", "nope", ""])
_units = st.sampled_from(["rad/s", "rpm", "km/h", "m/s", "Pa", "kPa", "bar", "psi", "Nm", "N·m", "N", "kN", "furlong"])
signal_map_docs = st.fixed_dictionaries(
    {},
    optional={
        "wheel_speed": st.fixed_dictionaries(
            {},
            optional={
                "message": _names | _scalar,
                "signal": _names | _scalar,
                "unit": _units | _scalar,
                "radius": _scalar,
                "gain": _scalar,
            },
        ),
        **{
            table: st.fixed_dictionaries(
                {},
                optional={
                    "message": _names | _scalar,
                    "signal": _names | _scalar,
                    "unit": _units | _scalar,
                    "gain": _scalar,
                    "radius": _scalar,
                },
            )
            for table in ("brake_pressure", "brake_torque", "brake_force")
        },
        "other": _table(["x"]),
    },
)

signal_map_inputs = st.one_of(
    st.binary(max_size=200),
    signal_map_docs.map(lambda d: to_toml(d).encode()),
    mutated((DATA / "car_signals.toml").read_bytes()),
)


def check_signal_map(raw: bytes) -> None:
    """A signal map is refused with a ConfigError naming its file, or maps both signals with finite scales."""
    path = _write(raw, "signals.toml")
    try:
        smap = load_signal_map(path, CAR_DB)
    except ConfigError as e:
        assert str(path) in str(e), e
        return
    finally:
        shutil.rmtree(path.parent)
    assert math.isfinite(smap.wheel.scale) and smap.wheel.scale > 0
    assert math.isfinite(smap.brake.scale) and smap.brake.scale > 0


# -- the codec's parser ---------------------------------------------------------------------------------------

_CODEC = Codec.from_file(tick_s=1e-3)
_ABSIM_IDS = [m.frame_id for m in _CODEC.db.messages]
frames_in = st.lists(
    st.tuples(
        st.sampled_from(_ABSIM_IDS) | st.integers(0, 0x7FF) | st.integers(0, 0x1FFFFFFF),
        st.binary(max_size=64),
        st.booleans(),
        st.integers(0, 15) | st.none(),
        st.booleans(),
        st.integers(-(2**40), 2**62),
    ),
    min_size=1,
    max_size=40,
)


def check_codec(frames: list[tuple]) -> None:
    """The codec's parser takes any frame: a rejected one is counted and gives None, an accepted one the
    message's signals; it never raises. Frames with a good CRC are made too, so that payloads get unpacked."""
    codec = _CODEC  # one parser for every example: the state a frame leaves is the next one's input
    for frame_id, data, extended, dlc, seal, t_ns in frames:
        frame_id &= 0x1FFFFFFF if extended else 0x7FF  # the id a frame can carry
        slot = codec._by_id.get(frame_id)
        if seal and slot is not None and slot.e2e is not None and len(data) == slot.length:
            from dbc import e2e

            data = bytes([e2e.crc(data, slot.e2e.data_ids)]) + data[1:]
        msg = can.Message(
            arbitration_id=frame_id,
            data=data,
            is_extended_id=extended,
            is_fd=len(data) > 8,
            check=False,
        )
        if dlc is not None:
            msg.dlc = dlc
        decoded = codec.decode(msg, t_ns)
        codec.peek_tick(msg)
        codec.check_timeouts(t_ns)
        if decoded is not None:
            assert set(decoded.signals) <= {s.name for s in slot.message.signals}
    assert sum(codec.totals()) >= 0


# -- every log reader, through the replay -----------------------------------------------------------------

DB = load_file()
FW = ObserverSmc(Calibration())


@functools.cache
def log_seed(suffix: str) -> bytes:
    """A short drive (60 ticks of the absim DBC's frames) as python-can writes it in ``suffix``'s format."""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"seed{suffix}"
        write_log(str(path), drive_frames(60))
        return path.read_bytes()


def log_inputs(suffix: str) -> st.SearchStrategy[bytes]:
    return st.one_of(mutated(log_seed(suffix)), st.binary(max_size=300))


def check_log(raw: bytes, suffix: str, chunk: int = 64) -> None:
    """A log of ``suffix``'s format, however garbled, replays into a folder that holds a summary saying how it
    ended and, if any sample was replayed, a table that reads back with that many rows, or nothing else; the
    only errors are absim's, naming the file. Its frames read one by one (``--to-bus``'s path) too."""
    from tools.replay.driver import OUTPUTS, replay_log
    from tools.replay.signalmap import absim_map

    path = _write(raw, f"fuzz{suffix}")
    out = path.parent / "out"
    out.mkdir()
    try:
        log = LogFile(path, Problems())
        try:
            summary = replay_log(log, FW, absim_map(DB), DB, True, ReplayOptions(), out, rerun=False, chunk=chunk)
        except LogError as e:
            assert str(path) in str(e), e
            summary = json.loads((out / "summary.json").read_text())
            assert summary["outcome"] == "failed" and summary["stopped"] == str(e)
        else:
            assert summary["outcome"] == "completed" and summary["samples"] > 0
        assert json.loads((out / "summary.json").read_text())["samples"] == summary["samples"]
        names = sorted(p.name for p in out.iterdir())
        if summary["samples"]:
            assert names == ["estimates.parquet", "summary.json"], names
            assert pq.read_table(out / "estimates.parquet").num_rows == summary["samples"]
        else:
            assert names == ["summary.json"], names
        assert set(names) <= set(OUTPUTS)
        for msg, _ in LogFile(path, Problems()).messages():
            assert abs(msg.timestamp) <= MAX_TIMESTAMP
    finally:
        shutil.rmtree(path.parent)


# -- the tests ----------------------------------------------------------------------------------------------


@settings(max_examples=EXAMPLES["scenario"], **_SETTINGS)
@given(scenario_inputs)
def test_a_scenario_file_is_refused_by_name_or_sound(raw):
    check_scenario(raw)


@settings(max_examples=EXAMPLES["signal_map"], **_SETTINGS)
@given(signal_map_inputs)
def test_a_signal_map_is_refused_by_name_or_sound(raw):
    check_signal_map(raw)


@settings(max_examples=EXAMPLES["codec"], **_SETTINGS)
@given(frames_in)
def test_the_codec_parser_takes_any_frame(frames):
    check_codec(frames)


@pytest.mark.parametrize("suffix", LOG_FORMATS)
def test_every_log_reader_takes_any_file(suffix):
    if ".mf4" in suffix:
        pytest.importorskip("asammdf")

    @settings(max_examples=EXAMPLES.get(suffix, EXAMPLES["log"]), **_SETTINGS)  # asammdf takes 1 s a garbled file
    @given(log_inputs(suffix))
    def fuzz(raw):
        check_log(raw, suffix)

    fuzz()


def test_the_mutations_reach_the_parsers():
    """The fuzzers are not vacuous: the unmutated seeds are accepted (a scenario, a map, a replay with
    samples), and a seed mutated at its first number is refused or reported."""
    check_scenario(SCENARIO_SEEDS[0])
    check_signal_map((DATA / "car_signals.toml").read_bytes())
    path = _write((DATA / "car_signals.toml").read_bytes().replace(b"0.323", b"nan"), "signals.toml")
    with pytest.raises(ConfigError, match=r"radius: expected a positive number"):
        load_signal_map(path, CAR_DB)
    for suffix in (".log", ".blf"):
        p = _write(log_seed(suffix), f"seed{suffix}")
        out = p.parent / "out"
        out.mkdir()
        from tools.replay.driver import replay_log
        from tools.replay.signalmap import absim_map

        s = replay_log(LogFile(p, Problems()), FW, absim_map(DB), DB, True, ReplayOptions(), out, rerun=False)
        assert s["samples"] == 60 and s["outcome"] == "completed" and np.isfinite(s["final"]["v_hat"])
        shutil.rmtree(p.parent)
