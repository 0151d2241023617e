"""absim's speed, every figure of the compiled-tick issue side by side in one run. Not a test.

    .venv/bin/python benchmarks/bench_bus.py [--repeat N] [--realtime-s S] [--keep DIR] [--write FILE | --no-write]

Rows, each measured now, on this checkout, with its "before" measured again in the same run where the old
path still exists (the interpreted tick, python-can-remote's own server):

- a hand-over between two processes on one core against across two: what each link of a lockstep tick's chain
  costs, and why ``absim run`` puts the chain on one core (``dbc.node.placement``).

- lockstep: simulated seconds per wall second of ``absim run`` on the default bus (absim's bus server), on
  python-can-remote 0.3's server with the interpreted tick (the path before), ``--in-process``,
  udp_multicast inside a private network namespace and SocketCAN vcan0 (each "skipped: why" where the
  machine cannot). ``realtime_factor`` from summary.json is the simulated part alone; the whole command's
  wall time is printed beside it.
- real time at a 1 ms tick on the default bus for ``--realtime-s`` simulated seconds: the ECU's and the
  simulator's tick lateness (p50/p99/max of ordinary ticks), deadline misses besides host stalls, the stalls
  (a tick later than 20 ms and its catch-up), and the command round trip (wheel-speed frame sent to the
  BrakeCommand that echoes it arriving at the simulator), its answers held by a stall apart; ``--repeat`` runs,
  the one of the median round-trip p99 shown, with each run's p99.
- the closed loop with no bus (``tools.loop.closed_loop``), observer mode, compiled against interpreted.
- ``absim --help`` against ``python -c "import numpy"``; ``absim run`` of the default scenario, warm cache.
- the recording's cost on the ECU's tick (``benchmarks/bench_telemetry.py``, run as it is).

udp_multicast uses the IPv4 group 239.74.163.2 with a TTL of 1, inside ``unshare -n``, where only ``lo``
exists: the preamble brings ``lo`` up, marks it multicast and routes 224.0.0.0/4 to it, so no datagram can
reach a real interface. vcan0 is made in a private namespace too, or the machine's own vcan0 is used.
The table goes to docs/figures/speed.md (this benchmark's; ``--write FILE`` elsewhere, ``--no-write`` nowhere), with
the date, the machine, its load and the command.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from importlib.util import find_spec
from pathlib import Path

import figure_file

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "tests" / "data" / "bus_bench.toml"
ABSIM = Path(sys.executable).with_name("absim")
TIMEOUT_S = 900

MCAST_GROUP = "239.74.163.2"
MCAST_NETNS = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo"
VCAN_NETNS = "ip link set lo up; ip link add dev vcan0 type vcan; ip link set vcan0 up"
ENV = {**os.environ, "RERUN_ANALYTICS": "0", "MPLBACKEND": "Agg"}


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
    """One way to run ``absim run``: extra argv, an optional network-namespace preamble, an optional server."""

    def __init__(
        self, name: str, args: list[str], netns: str | None = None, skip: str | None = None, remote_server: bool = False
    ) -> None:
        self.name, self.args, self.netns, self.skip, self.remote_server = name, args, netns, skip, remote_server

    def argv(self, scenario: Path, out: Path, mode: str = "lockstep", extra: list[str] | None = None) -> list[str]:
        argv = [str(ABSIM), "run", str(scenario), "--out", str(out), "--mode", mode, *self.args, *(extra or [])]
        return in_netns(self.netns, argv) if self.netns else argv


def buses() -> list[Bus]:
    out = [
        Bus("default (absim bus server)", []),
        Bus("before: python-can-remote 0.3 server, interpreted tick", ["--interpreted"], remote_server=True),
        Bus("--in-process", ["--in-process"]),
    ]
    mcast = ["-i", "udp_multicast", "-c", MCAST_GROUP, "--bus-kwargs", "hop_limit=1"]
    if find_spec("msgpack") is None:
        out.append(Bus("udp_multicast", mcast, skip="python-can's udp_multicast needs msgpack"))
    else:
        why = netns_problem(MCAST_NETNS)
        out.append(
            Bus(
                "udp_multicast (private netns)", mcast, MCAST_NETNS, skip=why and f"no private network namespace: {why}"
            )
        )
    vcan = ["-i", "socketcan", "-c", "vcan0"]
    why = netns_problem(VCAN_NETNS)
    if why is None:
        out.append(Bus("socketcan vcan0", vcan, VCAN_NETNS))
    elif Path("/sys/class/net/vcan0").exists():
        out.append(Bus("socketcan vcan0", vcan))
    else:
        out.append(Bus("socketcan vcan0", vcan, skip=f"no vcan ({why})"))
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(argv: list[str], out: Path) -> tuple[float, dict]:
    """Run ``argv``, return (wall seconds, summary.json); raise with the run's output if it fails."""
    t0 = time.perf_counter()
    res = subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT_S, env=ENV, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"exit {res.returncode}: {(res.stderr or res.stdout).strip()[-500:]}")
    return wall, json.loads((out / "summary.json").read_text())


def run_on(bus: Bus, scenario: Path, out: Path, mode: str = "lockstep") -> tuple[float, dict]:
    """One ``absim run`` on ``bus``; a python-can-remote server of its own where the bus needs one."""
    if not bus.remote_server:
        return run(bus.argv(scenario, out, mode), out)
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "bench", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=ENV,
    )
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError("python-can-remote's server did not start") from None
                time.sleep(0.05)
        return run(bus.argv(scenario, out, mode, ["-i", "remote", "-c", f"ws://127.0.0.1:{port}/"]), out)
    finally:
        server.terminate()
        server.wait(10)


def best_of(n: int, fn):
    """The fastest of ``n`` calls of fn() -> (wall, ...): the least disturbed by the rest of the machine."""
    return min((fn() for _ in range(n)), key=lambda r: r[0])


def timed(argv: list[str], n: int) -> float:
    """The fastest wall time of ``n`` runs of a command [s]."""
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        subprocess.run(argv, capture_output=True, env=ENV, timeout=120, check=True)
        best = min(best, time.perf_counter() - t0)
    return best


def steal_s() -> float:
    """CPU seconds the hypervisor has taken from this machine so far (/proc/stat's steal), nan where unknown."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def realtime_scenario(seconds: float, folder: Path) -> Path:
    """A stop on ice from 40 m/s, ABS working throughout, cut at ``seconds`` of simulated time (it lasts ~10 s)."""
    path = folder / "realtime.toml"
    path.write_text(
        f'name = "realtime bench"\ntick = 0.001\n[vehicle]\nv0 = 40.0\n[road]\ntheta = "0:4"\n'
        f"[end]\nt_max = {seconds}\n"
    )
    return path


def handover_us(cpu_a: int, cpu_b: int, n: int = 20000) -> float:
    """One hand-over between two processes [us]: half a ping-pong of a 20-byte message over a socket pair, the
    parent pinned to ``cpu_a``, the child to ``cpu_b`` (what a lockstep tick's chain does at each link)."""
    a, b = socket.socketpair()
    pid = os.fork()
    if pid == 0:  # the child: answer every message, then leave without running the parent's cleanup
        try:
            os.sched_setaffinity(0, {cpu_b})
            for _ in range(n):
                b.send(b.recv(64))
        finally:
            os._exit(0)
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu_a})
    try:
        t = time.perf_counter()
        for _ in range(n):
            a.send(b"x" * 20)
            a.recv(64)
        return (time.perf_counter() - t) / n / 2 * 1e6
    finally:
        os.sched_setaffinity(0, before)
        os.waitpid(pid, 0)
        a.close()
        b.close()


def handover_row() -> tuple[str, str]:
    """The hand-over on one core against across two (``dbc.node.placement`` puts lockstep's chain on one)."""
    name = "hand-over between two processes (socket pair ping-pong), one core against two"
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return name, "skipped: one core"
    same = min(handover_us(cpus[0], cpus[0]) for _ in range(3))
    across = min(handover_us(cpus[0], cpus[1]) for _ in range(3))
    return name, f"one core **{same:.1f} us**, two cores **{across:.1f} us** ({across / same:.0f}x)"


def closed_loop_rows() -> list[tuple[str, str]]:
    from ecu.calibration import Calibration
    from tools.loop.closed_loop import LoopConfig, paper_controller, run_loop
    from vehicle_sim.road import ThetaProfile
    from vehicle_sim.scenario import DEFAULT_THETA

    base = dict(
        mode="observer",
        t_end=5.0,
        theta=ThetaProfile.parse(DEFAULT_THETA),
        calibration=Calibration(controller=paper_controller("observer")),
    )
    run_loop(LoopConfig(**{**base, "t_end": 0.01}))  # compiled (or loaded) outside the timing
    rows = []
    rates = {}
    for compiled, n in ((True, 5), (False, 1)):
        best = float("inf")
        for _ in range(n):
            t0 = time.perf_counter()
            r = run_loop(LoopConfig(**base, compiled=compiled))
            best = min(best, time.perf_counter() - t0)
        rates[compiled] = r.t[-1] / best
        rows.append(
            (
                f"closed loop, no bus, observer mode, 1 ms tick, {'compiled' if compiled else 'interpreted'}",
                f"{r.t[-1]:.3f} s simulated in {best * 1e3:.1f} ms: **{rates[compiled]:.0f}x real time**",
            )
        )
    rows.append(("closed loop: compiled / interpreted", f"{rates[True] / rates[False]:.0f}x"))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--scenario", type=Path, default=SCENARIO, help="lockstep scenario (default: tests/data/bus_bench.toml)"
    )
    ap.add_argument("--repeat", type=int, default=2, metavar="N", help="runs per lockstep figure, the fastest counts")
    ap.add_argument("--realtime-s", type=float, default=10.0, metavar="S", help="simulated seconds in real time")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the run folders here")
    figure_file.add_write_argument(ap, "speed.md")
    args = ap.parse_args()

    packages = ("python-can", "numba")
    load_at_start = figure_file.load()
    print(figure_file.machine(packages))
    tmp = tempfile.TemporaryDirectory(prefix="bench_bus-")
    root = args.keep or Path(tmp.name)
    root.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, str]] = []

    def row(name: str, value: str) -> None:
        rows.append((name, value))
        print(f"{name}: {value}", flush=True)

    # compile (or load) the kernels once, outside every timing
    run([str(ABSIM), "run", str(args.scenario), "--out", str(root / "warm"), "--in-process"], root / "warm")

    row(*handover_row())
    for i, bus in enumerate(buses()):
        if bus.skip:
            row(f"lockstep, {bus.name}", f"skipped: {bus.skip}")
            continue
        out = root / f"{i}-{re.sub(r'[^a-z0-9]+', '_', bus.name.lower())}"
        try:
            wall, s = best_of(args.repeat, lambda bus=bus, out=out: run_on(bus, args.scenario, out))
        except (RuntimeError, subprocess.TimeoutExpired) as e:
            row(f"lockstep, {bus.name}", f"failed: {e}")
            continue
        row(
            f"lockstep, {bus.name}",
            f"**{s['realtime_factor']:.2f}** simulated s per wall s ({s['stop_time_s']:.1f} s "
            f"in {s['wall_s']:.2f} s); whole command {wall:.1f} s, start-up {s['startup_s']:.1f} s; "
            f"{s['frames_logged']} frames, {s['frames_rejected']} rejected",
        )

    try:
        # a p99 over 10 s is 100 answers: one host hiccup of a few ms (short of a stall) moves it by tenths of a
        # ms from run to run, so real time runs --repeat times and the run of the median round-trip p99 is shown
        steal0, runs = steal_s(), []
        for k in range(args.repeat):
            rt_out = root / f"realtime-{k}"
            wall, s = run(buses()[0].argv(realtime_scenario(args.realtime_s, root), rt_out, "realtime"), rt_out)
            runs.append((json.loads((rt_out / "sim.json").read_text())["round_trip_ms"]["p99_ms"], k, wall, s))
        stolen = steal_s() - steal0
        cpu_s = sum(wall for _, _, wall, _ in runs) * (os.cpu_count() or 1)
        p99s = ", ".join(f"{p:.3f}" for p, *_ in runs)
        _, k, wall, s = sorted(runs)[len(runs) // 2]
        rt_out = root / f"realtime-{k}"
        row(
            "real time: CPU time the hypervisor took from this machine during the runs (/proc/stat steal)",
            f"{stolen:.1f} s of {cpu_s:.1f} s of CPU ({100 * stolen / cpu_s:.0f} %)"
            if stolen == stolen
            else "not reported by this kernel",
        )
        ecu_l = json.loads((rt_out / "ecu.json").read_text())["lateness"]
        sim_j = json.loads((rt_out / "sim.json").read_text())
        for who, lat in (("ECU", ecu_l), ("simulator", sim_j["lateness"])):
            ordinary = lat["ticks"] - lat["stall_ticks"]
            missed = 100 * lat["deadline_misses"] / max(ordinary, 1)
            row(
                f"real time, 1 ms tick, default bus, {s['stop_time_s']:.1f} s: {who} tick lateness, ordinary ticks",
                f"p50 {lat['p50_ms']:.3f} ms, **p99 {lat['p99_ms']:.3f} ms**, max {lat['max_ms']:.3f} ms; deadline "
                f"misses {lat['deadline_misses']} of {ordinary} ({missed:.2f} %); "
                f"host stalls {lat['stalls']} ({lat['stall_ticks']} ticks, longest {lat['stall_max_ms']:.0f} ms)",
            )
        rt = sim_j["round_trip_ms"]
        row(
            "real time: command round trip (wheel speed sent -> its BrakeCommand at the simulator)",
            f"p50 {rt['p50_ms']:.3f} ms, **p99 {rt['p99_ms']:.3f} ms**, max {rt['max_ms']:.1f} ms over "
            f"{rt['count'] - rt['stall_answers']} ordinary answers; host stalls {rt['stalls']} "
            f"({rt['stall_answers']} answers, longest {rt['stall_max_ms']:.0f} ms); "
            f"{sim_j['answers_missed']} ticks without their answer; {s['driver_fallback_ticks']} ticks on the driver's "
            f"pressure; the median of {len(runs)} runs (p99 of each: {p99s} ms), its other rows above",
        )
    except (RuntimeError, subprocess.TimeoutExpired, KeyError) as e:
        row("real time, 1 ms tick, default bus", f"failed: {e}")

    for name, value in closed_loop_rows():
        row(name, value)

    n = max(3, args.repeat)
    t_np = timed([sys.executable, "-c", "import numpy"], n)
    t_help = timed([str(ABSIM), "--help"], n)
    row(
        '`absim --help` against `python -c "import numpy"`',
        f"{t_help:.3f} s against {t_np:.3f} s: **{t_help / t_np:.2f}x**",
    )
    default_out = root / "default"
    wall, s = best_of(args.repeat, lambda: run([str(ABSIM), "run", "--out", str(default_out)], default_out))
    row(
        "`absim run` of the default scenario, warm cache, wall",
        f"**{wall:.1f} s** ({s['stop_time_s']:.2f} s simulated, "
        f"{s['wall_s']:.2f} s of it running, start-up {s['startup_s']:.1f} s)",
    )

    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_telemetry.py"), "--no-write"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=TIMEOUT_S,
    )
    row(
        "recording (traces, Rerun telemetry) on the ECU's compiled tick, on against off",
        (res.stdout.strip().splitlines() or [res.stderr.strip()[-300:]])[-1],
    )

    figure_file.write(
        args.write,
        figure_file.header("Speed", __file__, packages, load_at_start),
        ["| figure | measured |", "|---|---|", *(f"| {a} | {b} |" for a, b in rows)],
    )
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
