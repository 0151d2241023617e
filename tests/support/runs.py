"""Helpers for tests that run absim's processes: read run folders and CAN logs back."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import can

from dbc import secoc
from dbc.codec import Codec
from dbc.messages import SECURED
from dbc.node.runtime import frame_digest

CODEC = Codec.from_file()
DATA = Path(__file__).parents[1] / "data"
#: the SecOC keys of the nodes the tests start by hand (each test session makes its own)
KEYS = secoc.Keys.generate(SECURED)
#: the options of conftest's shared ``short_run`` (in-process, the CAN log as BLF, a Rerun viewer that is not
#: there), which a test may give a run of its own with one more (``--interpreted``) to compare the two
SHORT_RUN = ("--in-process", "--log", "run.blf", "--rerun-connect", "rerun+http://127.0.0.1:9/proxy")


def assert_authentic(log: list[can.Message], key_file: Path) -> None:
    """Every frame of ``log`` passes a receiver with the keys of ``key_file``: no MAC or freshness rejected."""
    rx = Codec.from_file(keys=secoc.load_keys(key_file))
    for m in log:
        rx.decode(m, 0)  # one instant: no timeouts; the checks of every frame, in order
    counts = rx.counts()
    assert (counts.auth, counts.freshness, counts.crc, counts.counter) == (0, 0, 0, 0), counts
    assert counts.accepted == len(log)


def write_test_keys(folder: Path) -> Path:
    """``KEYS`` as a key file (mode 0600) in ``folder``, for a node's ``--key-file``."""
    path = folder / "test.key"
    if not path.exists():
        secoc.write_keys(path, KEYS)
    return path


def bus_client(bus_args: list[str]) -> can.BusABC:
    """A python-can bus of the test's own on the bus that ``bus_args`` (``start_bus_server``'s) name."""
    url = bus_args[bus_args.index("-c") + 1]
    secret = bus_args[bus_args.index("--bus-kwargs") + 1].split("=", 1)[1]
    return can.Bus(interface="absim", channel=url, secret_file=secret)


def absim_run(absim: str, out: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([absim, "run", "--out", str(out), *args], capture_output=True, text=True, timeout=timeout)


def start_run(absim: str, out: Path, scenario: Path, *args: str, settle_s: float = 0.5) -> subprocess.Popen:
    """``absim run SCENARIO ARGS`` in the background, returned once its simulator is on the bus and running."""
    import time

    proc = subprocess.Popen(
        [absim, "run", str(scenario), "--out", str(out), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not (out / ".sim.ready").exists():
        assert proc.poll() is None and time.monotonic() < deadline, "the run did not start"
        time.sleep(0.02)
    time.sleep(settle_s)
    return proc


def read_log(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


def frames_of(log: list[can.Message], node: str) -> list[can.Message]:
    ids = CODEC.ids_sent_by(node)
    return [m for m in log if m.arbitration_id in ids]


def tx_of_log(log: list[can.Message], node: str) -> dict:
    """What the log says ``node`` sent, in the form of the nodes' own ``TxLog.summary()``."""
    frames = frames_of(log, node)
    crc, per_id = 0, {}
    for m in frames:
        crc = frame_digest(crc, m.arbitration_id, m.data)
        per_id[f"0x{m.arbitration_id:03X}"] = per_id.get(f"0x{m.arbitration_id:03X}", 0) + 1
    return {"frames": len(frames), "per_id": dict(sorted(per_id.items())), "digest": f"{crc:08x}"}


def node_json(out: Path, name: str) -> dict:
    return json.loads((out / f"{name}.json").read_text())


def pids(out: Path) -> list[int]:
    """The pids the nodes of a run wrote into their ready files."""
    return [int(p.read_text()) for p in out.glob(".*.ready")]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead too
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def rrd_series(path: Path, entity: str) -> tuple:
    """(tick, sim_time [s], value) of a scalar entity in a .rrd, sorted by tick, read with rerun's RrdReader."""
    import numpy as np
    from rerun.chunk import RrdReader

    ticks, times, values = [], [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or "tick" not in chunk.timeline_names:
            continue
        rb = chunk.to_record_batch()
        ticks += rb.column("tick").to_pylist()
        times += (rb.column("sim_time").cast("int64").to_numpy() / 1e9).tolist()
        values += [v[0] for v in rb.column("Scalars:scalars").to_pylist()]
    order = np.argsort(ticks, kind="stable")
    return np.array(ticks)[order], np.array(times)[order], np.array(values, dtype=float)[order]


def blueprint_rows(rrd: Path) -> dict[str, dict]:
    """Every entity of a .rrd's (one) blueprint: its path -> {component: pyarrow column}, read with RrdReader."""
    from rerun.chunk import RrdReader

    r = RrdReader(rrd)
    (bp,) = r.blueprints()
    rows: dict[str, dict] = {}
    for chunk in r.stream(store=bp):
        rb = chunk.to_record_batch()
        rows.setdefault(chunk.entity_path, {}).update({n: rb.column(n) for n in rb.schema.names if ":" in n})
    return rows


def rrd_texts(path: Path) -> list[tuple[str, str, str]]:
    """(entity, level, text) of every text log entry in a .rrd."""
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        if "TextLog:text" in rb.schema.names:
            for level, text in zip(rb.column("TextLog:level").to_pylist(), rb.column("TextLog:text").to_pylist()):
                out.append((chunk.entity_path, level[0] if level else None, text[0]))
    return out


def exchange(bus, tx: Codec, k: int) -> dict:
    """Send tick k on ``bus`` as the simulator does and wait for the ECU's BrakeCommand answering it (decoded)."""
    import time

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
