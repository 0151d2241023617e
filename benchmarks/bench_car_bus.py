"""Benchmark: ``absim run`` on the default bus, the four-wheel car's and the default scenario's, against issue 24's
goals. Not a test.

    .venv/bin/python benchmarks/bench_car_bus.py [--repeat N] [--write FILE | --no-write]

Rows, each beside its goal:

- ``absim run`` of the default scenario (the quarter car), warm cache: the whole command's wall time, best of N,
  with where its start-up and its end went (summary.json's ``startup_stages_s`` and ``end_stages_s``:
  ``tools.run.timeline``) for that run.
- ``absim run tools/scenarios/split-mu.toml`` (the two-track car, lockstep), warm cache: the whole command's wall
  time, best of N, its run.rrd's size, and lockstep's simulated seconds per wall second (``realtime_factor``).
- real time at a 1 ms tick on the default bus, the split-mu stop with four-wheel peak-seeking: each node's tick
  lateness (p99 of ordinary ticks), its deadline misses besides host stalls, and the command round trip (the
  wheel-speed frame sent to the WheelBrakeCommand that echoes it arriving at the simulator, p99); N runs, the
  one of the median round-trip p99 shown, with each run's p99.

Every ``absim run`` is a fresh command, as a user starts it; the kernels are compiled (or loaded) once before
any timing. The machine's load is in the head: on a shared machine every figure moves with it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from figure_file import Printout, add_write_argument

ROOT = Path(__file__).resolve().parents[1]
ABSIM = Path(sys.executable).with_name("absim")
SPLIT = ROOT / "tools" / "scenarios" / "split-mu.toml"
ENV = {**os.environ, "RERUN_ANALYTICS": "0", "MPLBACKEND": "Agg"}
TIMEOUT_S = 600
#: issue 24's goals
DEFAULT_WALL_S, CAR_WALL_S, CAR_RRD_MB, CAR_LOCKSTEP_X = 3.0, 8.0, 12.0, 2.0
LATENESS_P99_MS, MISSES_PCT, ROUND_TRIP_P99_MS = 0.3, 1.0, 1.0


def absim_run(out: Path, *argv: str) -> tuple[float, dict]:
    """One ``absim run ... --out out``: (its wall time [s], its summary.json); RuntimeError with its output if it
    fails."""
    t0 = time.perf_counter()
    res = subprocess.run(
        [str(ABSIM), "run", *argv, "--out", str(out)],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=TIMEOUT_S,
        stdin=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"absim run {' '.join(argv)}: exit {res.returncode}: {res.stderr.strip()[-500:]}")
    return wall, json.loads((out / "summary.json").read_text())


def best_run(n: int, out: Path, *argv: str) -> tuple[float, dict, int]:
    """The fastest of n runs: (wall [s], its summary, its run.rrd's size [B])."""
    best = None
    for _ in range(n):
        wall, s = absim_run(out, *argv)
        if best is None or wall < best[0]:
            best = (wall, s, (out / "run.rrd").stat().st_size)
    return best


def verdict(ok: bool) -> str:
    return "meets" if ok else "MISSES"


def stages(doc: dict) -> str:
    """A stage dict as ``name 0.12``, the longest first."""
    items = sorted(((k, v) for k, v in doc.items() if isinstance(v, float)), key=lambda kv: -kv[1])
    return ", ".join(f"{k} {v:.2f}" for k, v in items)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, metavar="N", help="runs per figure (default: 3)")
    add_write_argument(ap, "car-bus.md")
    args = ap.parse_args()
    out = Printout("absim run on the default bus: the car and the default scenario against issue 24", __file__)
    with tempfile.TemporaryDirectory(prefix="bench_car_bus-") as d:
        root = Path(d)
        absim_run(root / "warm-car", str(SPLIT), "--in-process")  # compiled or loaded, outside every timing
        absim_run(root / "warm", "--in-process")

        wall, s, _ = best_run(args.repeat, root / "default")
        at = s["startup_stages_s"]["at"]
        out(f"absim run, default scenario, whole command, best of {args.repeat}: {wall:.2f} s (goal <= "
            f"{DEFAULT_WALL_S:.0f} s: {verdict(wall <= DEFAULT_WALL_S)})")  # fmt: skip
        out(f"  stop {s['stop_time_s']:.2f} s simulated in {s['wall_s']:.2f} s; first tick at {at['first_tick']:.2f}"
            f" s, the end {s['end_stages_s']['total']:.2f} s")  # fmt: skip
        out("  start-up, when (from the command's start): " + ", ".join(f"{k} {v:.2f}" for k, v in at.items()))
        for node in ("ecu", "sim"):
            out(f"  start-up, {node} stages [s]: {stages(s['startup_stages_s'][node])}")
        out(f"  end stages [s]: {stages(s['end_stages_s'])}")

        wall, s, size = best_run(args.repeat, root / "car", str(SPLIT))
        mb = size / 1e6
        x = s["realtime_factor"]
        out(f"absim run split-mu.toml (two-track car, lockstep), whole command, best of {args.repeat}: {wall:.2f} s "
            f"(goal <= {CAR_WALL_S:.0f} s: {verdict(wall <= CAR_WALL_S)}); run.rrd {mb:.1f} MB (goal <= "
            f"{CAR_RRD_MB:.0f} MB: {verdict(mb <= CAR_RRD_MB)})")  # fmt: skip
        out(f"  lockstep, default bus: {x:.2f} simulated s per wall s ({s['stop_time_s']:.2f} s in {s['wall_s']:.2f}"
            f" s; goal >= {CAR_LOCKSTEP_X:.0f}x: {verdict(x >= CAR_LOCKSTEP_X)}); start-up {s['startup_s']:.2f} s, "
            f"the end {s['end_stages_s']['total']:.2f} s")  # fmt: skip

        runs = []
        for k in range(args.repeat):
            rt_out = root / f"realtime-{k}"
            _, s = absim_run(rt_out, str(SPLIT), "--mode", "realtime", "--firmware", "peak-seeking")
            sim = json.loads((rt_out / "sim.json").read_text())
            ecu = json.loads((rt_out / "ecu.json").read_text())
            runs.append((sim["round_trip_ms"]["p99_ms"], k, s, sim, ecu))
        p99s = ", ".join(f"{r[0]:.3f}" for r in runs)
        _, _, s, sim, ecu = sorted(runs, key=lambda r: r[0])[len(runs) // 2]
        out(f"real time, 1 ms tick, default bus, split-mu with four-wheel peak-seeking, {s['stop_time_s']:.2f} s "
            f"(the median of {len(runs)} runs by round-trip p99):")  # fmt: skip
        for who, lat in (("ECU", ecu["lateness"]), ("simulator", sim["lateness"])):
            ordinary = lat["ticks"] - lat["stall_ticks"]
            missed = 100 * lat["deadline_misses"] / max(ordinary, 1)
            out(f"  {who:9} tick lateness p50 {lat['p50_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms (goal <= "
                f"{LATENESS_P99_MS} ms: {verdict(lat['p99_ms'] <= LATENESS_P99_MS)}), max {lat['max_ms']:.3f} ms; "
                f"deadline misses {lat['deadline_misses']} of {ordinary} ({missed:.2f} %, goal <= {MISSES_PCT:.0f} %:"
                f" {verdict(missed <= MISSES_PCT)}); host stalls {lat['stalls']}")  # fmt: skip
        rt = sim["round_trip_ms"]
        out(f"  round trip p50 {rt['p50_ms']:.3f} ms, p99 {rt['p99_ms']:.3f} ms (goal <= {ROUND_TRIP_P99_MS} ms: "
            f"{verdict(rt['p99_ms'] <= ROUND_TRIP_P99_MS)}), max {rt['max_ms']:.1f} ms over {rt['count']} answers; "
            f"{sim['answers_missed']} ticks without their answer; p99 of each run: {p99s} ms")  # fmt: skip
    out.write(args.write, __doc__)
    return 0


if __name__ == "__main__":
    sys.exit(main())
