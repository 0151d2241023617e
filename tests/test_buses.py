"""``absim run`` on python-can's other buses: udp_multicast and SocketCAN (vcan0).

Both run inside a private network namespace (``unshare -n``, as root) that the test makes, so no frame
ever reaches the machine's real network interfaces:

- udp_multicast, on the IPv4 group 239.74.163.2 with a TTL of 1: in the new namespace only ``lo`` exists,
  and it is down. The preamble brings it up, marks it multicast, and routes 224.0.0.0/4 to it. Without that
  route, joining the group fails with ENODEV. The kernel then loops the group's datagrams back to every
  member on this host (IP_MULTICAST_LOOP is on by default).
- SocketCAN: ``ip link add dev vcan0 type vcan`` in the namespace. That needs the kernel's vcan module.
  Without it the test is skipped and says why. If the namespace cannot have a vcan0 but the machine already
  has one, the test uses that vcan0 instead (a vcan carries frames only between the sockets of this host).

Every test checks the same things: the run succeeds, the summary names the bus, no frame was rejected,
and the CAN log read back with python-can holds every frame each node sent. It compares the count per id
with the node's ``tx.per_id``, and the CRC-32 digest over each sender's frames in log order with the
node's ``tx.digest``. On udp_multicast the two senders' frames may interleave differently in the log, but
each sender's own order must survive.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import can
import pytest

from dbc.codec import Codec
from dbc.node.runtime import frame_digest

DATA = Path(__file__).parent / "data"
SCENARIO = DATA / "bus_short.toml"  # 0.5 s from 30 m/s: a run of a few seconds
TIMEOUT_S = 120
SENDERS = {"sim": "VEHICLE_SIM", "ecu": "ECU"}  # run-folder json name -> DBC node

MCAST_GROUP = "239.74.163.2"  # IPv4, administratively scoped; never the IPv6 default group
MCAST_NETNS = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo"
VCAN_NETNS = "ip link set lo up; ip link add dev vcan0 type vcan; ip link set vcan0 up"


def _env() -> dict[str, str]:
    return {**os.environ, "RERUN_ANALYTICS": "0", "MPLBACKEND": "Agg"}


def _in_netns(preamble: str, argv: list[str]) -> list[str]:
    """``argv`` run inside a new network namespace, after ``preamble`` has set the namespace up."""
    # set -e stops at the first preamble command that fails (the commands are joined by ";", not "&&":
    # set -e ignores a failure on the left of "&&"); "$@" passes argv through unchanged; exec makes absim
    # the process that the timeout kills
    return ["unshare", "-n", "sh", "-c", f'set -e; {preamble}; exec "$@"', "sh", *argv]


def _netns_or_skip(preamble: str, what: str) -> None:
    """Skip unless ``unshare -n`` and ``ip`` exist and ``preamble`` succeeds in a new namespace."""
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            pytest.skip(f"{what}: no `{tool}` on this machine (a private network namespace is needed)")
    try:
        res = subprocess.run(_in_netns(preamble, ["true"]), capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"{what}: cannot make a private network namespace: {e}")
    if res.returncode != 0:
        pytest.skip(
            f"{what}: `unshare -n sh -c '{preamble}'` failed (exit {res.returncode}): "
            f"{(res.stderr or res.stdout).strip()}"
        )


def _run(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT_S, env=_env(), stdin=subprocess.DEVNULL)


def _absim_argv(absim: str, out: Path, *bus: str) -> list[str]:
    return [absim, "run", str(SCENARIO), "--out", str(out), "--mode", "lockstep", *bus]


def _tx_of(frames: list[can.Message]) -> dict:
    """What ``frames`` are, in the form of a node's ``TxLog.summary()``: counts per id and the digest."""
    crc, counts = 0, {}
    for m in frames:
        crc = frame_digest(crc, m.arbitration_id, m.data)
        counts[m.arbitration_id] = counts.get(m.arbitration_id, 0) + 1
    return {
        "frames": len(frames),
        "per_id": {f"0x{k:03X}": v for k, v in sorted(counts.items())},
        "digest": f"{crc:08x}",
    }


def _check_run(res: subprocess.CompletedProcess, out: Path, bus_words: tuple[str, ...]) -> None:
    assert res.returncode == 0, f"absim run failed (exit {res.returncode}):\n{res.stdout}\n{res.stderr}\n" + "\n".join(
        f"--- {p.name}:\n{p.read_text()[-2000:]}" for p in sorted(out.glob("*.out"))
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "lockstep"
    for word in bus_words:
        assert word in summary["bus"], summary["bus"]
    assert summary["frames_rejected"] == 0
    assert summary["answers_missed"] == 0
    assert summary["ticks"] == summary["ecu_ticks"] > 0
    assert summary["stop_time_s"] == pytest.approx(0.5, abs=2e-3)

    codec = Codec.from_file()
    with can.LogReader(str(out / summary["log"])) as reader:
        log = list(reader)
    ids = {name: codec.ids_sent_by(node) for name, node in SENDERS.items()}
    assert not ids["sim"] & ids["ecu"], "the DBC gives each frame id one sender"
    stray = {f"0x{m.arbitration_id:03X}" for m in log} - {f"0x{i:03X}" for s in ids.values() for i in s}
    assert not stray, f"frames in the log that no node sends: {sorted(stray)}"
    total = 0
    for name in SENDERS:
        node = json.loads((out / f"{name}.json").read_text())
        for word in bus_words:
            assert word in node["bus"], (name, node["bus"])
        tx = node["tx"]
        assert tx["frames"] > 0, name
        assert {int(k, 16) for k in tx["per_id"]} <= ids[name], (name, tx["per_id"])
        seen = _tx_of([m for m in log if m.arbitration_id in ids[name]])
        assert seen["per_id"] == tx["per_id"], f"{name}: frames per id in the log vs sent"
        assert seen["digest"] == tx["digest"], f"{name}: the log's frames differ from those sent, or their order does"
        total += tx["frames"]
    assert len(log) == summary["frames_logged"] == total


def test_udp_multicast_in_a_private_netns(tmp_path, absim):
    if importlib.util.find_spec("msgpack") is None:
        pytest.skip("udp_multicast: python-can's udp_multicast needs msgpack (pip install 'python-can[multicast]')")
    _netns_or_skip(MCAST_NETNS, "udp_multicast")
    bus = ["-i", "udp_multicast", "-c", MCAST_GROUP, "--bus-kwargs", "hop_limit=1"]
    res = _run(_in_netns(MCAST_NETNS, _absim_argv(absim, tmp_path, *bus)))
    _check_run(res, tmp_path, ("udp_multicast", MCAST_GROUP))


ECHO_CHECK = """
import argparse, can
from dbc.node.bus import add_bus_arguments, open_bus
ap = argparse.ArgumentParser(); add_bus_arguments(ap)
ns = ap.parse_args(["-i", "udp_multicast", "-c", "{group}", "--bus-kwargs", "hop_limit=1"])
with open_bus(ns) as a, open_bus(ns) as b, can.Bus(interface="udp_multicast", channel="{group}", hop_limit=1) as raw:
    for k in range(20):
        a.send(can.Message(arbitration_id=0x100 + k, data=bytes([k]), is_extended_id=False))
    heard = [b.recv(5.0) for _ in range(20)]
    print([m.arbitration_id - 0x100 for m in heard])
    print(a.recv(0.2))  # its own frames never come back
    print(len([m for m in iter(lambda: raw.recv(0.2), None)]))  # python-can's own bus hears them all
"""


def test_a_udp_multicast_node_never_hears_its_own_frames_and_the_others_hear_them_all():
    """dbc.node.bus: python-can's udp_multicast echoes a node's frames back to it; the nodes' bus drops the
    echoes (not another node's frames, nor what python-can's own bus on the group hears)."""
    if importlib.util.find_spec("msgpack") is None:
        pytest.skip("udp_multicast: python-can's udp_multicast needs msgpack (pip install 'python-can[multicast]')")
    _netns_or_skip(MCAST_NETNS, "udp_multicast")
    code = ECHO_CHECK.format(group=MCAST_GROUP)
    res = _run(_in_netns(MCAST_NETNS, [sys.executable, "-c", code]))
    assert res.returncode == 0, res.stderr
    assert res.stdout.split("\n")[:3] == [str(list(range(20))), "None", "20"]


def test_socketcan_vcan0(tmp_path, absim):
    bus = ["-i", "socketcan", "-c", "vcan0"]
    argv = _absim_argv(absim, tmp_path, *bus)
    netns_error = None
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        netns_error = "no `unshare` or `ip` on this machine"
    else:
        try:
            probe = subprocess.run(_in_netns(VCAN_NETNS, ["true"]), capture_output=True, text=True, timeout=30)
            if probe.returncode != 0:
                netns_error = f"`ip link add dev vcan0 type vcan` failed: {(probe.stderr or probe.stdout).strip()}"
        except (OSError, subprocess.TimeoutExpired) as e:
            netns_error = str(e)
    if netns_error is None:
        res = _run(_in_netns(VCAN_NETNS, argv))
    elif Path("/sys/class/net/vcan0").exists():
        res = _run(argv)  # the machine's own vcan0: local to this host, like the namespace's
    else:
        pytest.skip(
            f"socketcan: no vcan0 on this machine and none can be made in a private network namespace "
            f"({netns_error}); the kernel lacks the vcan module"
        )
    _check_run(res, tmp_path, ("socketcan", "vcan0"))
