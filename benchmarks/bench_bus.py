"""How fast ``absim run`` goes on each bus, and how late real-time ticks start. Not a test.

    .venv/bin/python benchmarks/bench_bus.py [--scenario FILE] [--repeat N] [--keep DIR]

It measures these in one run, one after another:

- lockstep simulated seconds per wall second on (a) the default bus (python-can-remote on 127.0.0.1),
  (b) ``--in-process``, (c) udp_multicast inside a private network namespace, and (d) SocketCAN vcan0.
  (c) and (d) print "skipped: <why>" when the machine cannot run them. The wall time is taken around the
  whole ``absim run`` subprocess and nothing is subtracted from it. Each bus also gets a run of 2 ticks,
  whose wall time is printed as the start-up overhead (imports, node start-up, teardown, summary, plot).
- the real-time tick lateness at a 1 ms tick on the default bus: p50/p99/max and the deadline misses
  from summary.json (the ECU's ticker), for a real-time run of the whole scenario.

udp_multicast uses the IPv4 group 239.74.163.2 with a TTL of 1, inside ``unshare -n``, where only ``lo``
exists. The preamble brings ``lo`` up, marks it multicast and routes 224.0.0.0/4 to it, so no datagram can
reach a real interface. vcan0 is made in a private namespace too, or the machine's own vcan0 is used if
it has one.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from importlib.util import find_spec
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "tests" / "data" / "bus_bench.toml"
ABSIM = Path(sys.executable).with_name("absim")
TIMEOUT_S = 600
TINY_T_MAX = 0.002  # a 2-tick run: what the run costs besides simulating

MCAST_GROUP = "239.74.163.2"
MCAST_NETNS = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo"
VCAN_NETNS = "ip link set lo up; ip link add dev vcan0 type vcan; ip link set vcan0 up"


def in_netns(preamble: str, argv: list[str]) -> list[str]:
    """``argv`` in a new network namespace, after ``preamble`` (set -e: the first failing command stops it)."""
    return ["unshare", "-n", "sh", "-c", f'set -e; {preamble}; exec "$@"', "sh", *argv]


def netns_problem(preamble: str) -> str | None:
    """Why ``preamble`` cannot run in a private network namespace, or None if it can."""
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"no `{tool}` on this machine"
    try:
        res = subprocess.run(in_netns(preamble, ["true"]), capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"unshare -n failed: {e}"
    if res.returncode != 0:
        return f"`unshare -n sh -c '{preamble}'` failed: {(res.stderr or res.stdout).strip()}"
    return None


class Bus:
    """One way to run ``absim run``: extra argv and an optional network-namespace preamble."""

    def __init__(self, name: str, args: list[str], netns: str | None = None, skip: str | None = None) -> None:
        self.name, self.args, self.netns, self.skip = name, args, netns, skip

    def argv(self, scenario: Path, out: Path, mode: str = "lockstep") -> list[str]:
        argv = [str(ABSIM), "run", str(scenario), "--out", str(out), "--mode", mode, *self.args]
        return in_netns(self.netns, argv) if self.netns else argv


def buses() -> list[Bus]:
    out = [Bus("default (remote)", []), Bus("in-process", ["--in-process"])]
    mcast = ["-i", "udp_multicast", "-c", MCAST_GROUP, "--bus-kwargs", "hop_limit=1"]
    if find_spec("msgpack") is None:
        out.append(Bus("udp_multicast", mcast, skip="python-can's udp_multicast needs msgpack "
                                                    "(pip install 'python-can[multicast]')"))
    else:
        why = netns_problem(MCAST_NETNS)
        out.append(Bus("udp_multicast", mcast, MCAST_NETNS, skip=why and f"no private network namespace: {why}"))
    vcan = ["-i", "socketcan", "-c", "vcan0"]
    why = netns_problem(VCAN_NETNS)
    if why is None:
        out.append(Bus("socketcan vcan0", vcan, VCAN_NETNS))
    elif Path("/sys/class/net/vcan0").exists():
        out.append(Bus("socketcan vcan0", vcan))
    else:
        out.append(Bus("socketcan vcan0", vcan, skip=f"no vcan ({why})"))
    return out


def run(argv: list[str], out: Path) -> tuple[float, dict]:
    """Run ``argv``, return (wall seconds, summary.json); raise with the run's output if it fails."""
    env = {**os.environ, "RERUN_ANALYTICS": "0", "MPLBACKEND": "Agg"}
    t0 = time.perf_counter()
    res = subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT_S, env=env, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"exit {res.returncode}: {(res.stderr or res.stdout).strip()[-500:]}")
    return wall, json.loads((out / "summary.json").read_text())


def best_of(n: int, bus: Bus, scenario: Path, out: Path, mode: str = "lockstep") -> tuple[float, dict]:
    """The fastest of ``n`` runs (the least disturbed by whatever else the machine is doing)."""
    runs = [run(bus.argv(scenario, out, mode), out) for _ in range(n)]
    return min(runs, key=lambda r: r[0])


def tiny_scenario(scenario: Path, folder: Path) -> Path:
    text, n = re.subn(r"(?m)^(\s*t_max\s*=\s*)[0-9.eE+-]+", rf"\g<1>{TINY_T_MAX}", scenario.read_text())
    if n != 1:
        raise SystemExit(f"{scenario}: expected one t_max line in [end]")
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


def nproc() -> str:
    try:
        return subprocess.run(["nproc"], capture_output=True, text=True, timeout=10).stdout.strip()
    except OSError:
        return str(len(os.sched_getaffinity(0)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=SCENARIO, help=f"lockstep scenario (default: {SCENARIO.relative_to(ROOT)})")
    ap.add_argument("--repeat", type=int, default=1, metavar="N", help="runs per measurement, the fastest counts (default: 1)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the run folders here (default: a temp dir)")
    args = ap.parse_args()

    print(f"python-can {metadata.version('python-can')}, python-can-remote {metadata.version('python-can-remote')}, "
          f"python {sys.version.split()[0]}, nproc {nproc()}")
    print(f"scenario {args.scenario}; lockstep wall time around each `absim run`, best of {args.repeat}; "
          f"start-up = a {TINY_T_MAX * 1e3:.0f} ms run")
    tmp = tempfile.TemporaryDirectory(prefix="bench_bus-")
    root = args.keep or Path(tmp.name)
    root.mkdir(parents=True, exist_ok=True)
    tiny = tiny_scenario(args.scenario, Path(tmp.name))

    rows: list[tuple[Bus, dict | None]] = []
    for i, bus in enumerate(buses()):
        if bus.skip:
            rows.append((bus, None))
            continue
        out = root / f"{i}-{re.sub(r'[^a-z0-9]+', '_', bus.name)}"
        try:
            wall, summ = best_of(args.repeat, bus, args.scenario, out)
            tiny_wall, _ = best_of(args.repeat, bus, tiny, out.with_name(out.name + "-tiny"))
        except (RuntimeError, subprocess.TimeoutExpired) as e:
            bus.skip = f"failed: {e}"
            rows.append((bus, None))
            continue
        rows.append((bus, {"wall": wall, "sim": summ["stop_time_s"], "ticks": summ["ticks"], "startup": tiny_wall,
                           "frames": summ["frames_logged"], "rejected": summ["frames_rejected"]}))

    ref = next((r for b, r in rows if b.name == "in-process" and r), None)
    ref_rate = ref["sim"] / ref["wall"] if ref else None
    print()
    print(f"{'bus':<17} {'sim s':>6} {'wall s':>7} {'sim/wall':>9} {'vs in-proc':>10} {'start-up s':>10} "
          f"{'frames':>7} {'rejected':>8}")
    for bus, r in rows:
        if r is None:
            print(f"{bus.name:<17} skipped: {bus.skip}")
            continue
        rate = r["sim"] / r["wall"]
        rel = f"{rate / ref_rate:.2f}x" if ref_rate else "-"
        print(f"{bus.name:<17} {r['sim']:6.3f} {r['wall']:7.2f} {rate:9.3f} {rel:>10} {r['startup']:10.2f} "
              f"{r['frames']:7d} {r['rejected']:8d}")

    print()
    rt_bus = rows[0][0]
    rt_out = root / "realtime-default"
    try:
        wall, summ = run(rt_bus.argv(args.scenario, rt_out, "realtime"), rt_out)
    except (RuntimeError, subprocess.TimeoutExpired) as e:
        print(f"realtime, 1 ms tick, default bus: failed: {e}")
        return 1
    lat = summ.get("tick_lateness_ms") or {}
    sim_lat = json.loads((rt_out / "sim.json").read_text()).get("lateness") or {}
    print(f"realtime, {1e3 * float(_tick(args.scenario)):g} ms tick, default bus: {summ['stop_time_s']:.3f} s simulated "
          f"in {wall:.2f} s wall, {summ['ticks']} sim ticks, {summ['ecu_ticks']} ECU ticks")
    print(f"  ECU tick lateness (summary.json): p50 {lat.get('p50_ms', float('nan')):.3f} ms, "
          f"p99 {lat.get('p99_ms', float('nan')):.3f} ms, max {lat.get('max_ms', float('nan')):.3f} ms; "
          f"deadline misses {summ['deadline_misses']}")
    if sim_lat:
        print(f"  simulator tick lateness (sim.json): p50 {sim_lat['p50_ms']:.3f} ms, p99 {sim_lat['p99_ms']:.3f} ms, "
              f"max {sim_lat['max_ms']:.3f} ms; deadline misses {sim_lat['deadline_misses']}")
    print(f"  frames logged {summ['frames_logged']}, rejected {summ['frames_rejected']}")
    tmp.cleanup()
    return 0


def _tick(scenario: Path) -> float:
    import tomllib

    return tomllib.loads(scenario.read_text()).get("tick", 1e-3)


if __name__ == "__main__":
    sys.exit(main())
