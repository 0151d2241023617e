"""Helpers for tests that run absim's processes: read run folders and CAN logs back."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import can

from dbc.codec import Codec
from dbc.runtime import frame_digest

CODEC = Codec.from_file()


def absim_run(absim: str, out: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([absim, "run", "--out", str(out), *args], capture_output=True, text=True, timeout=timeout)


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
