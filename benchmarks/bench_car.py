"""Benchmark: the four-wheel car's stop as one compiled call, open loop and closed, against real time.

    .venv/bin/python benchmarks/bench_car.py [--repeat R] [--write FILE | --no-write]

Each row is a whole stop of the two-track car (``vehicle_sim.two_track``) at a 1 ms tick, pressures held, in
``tests.support.car_loop``'s compiled loop (no firmware, no bus): the state advanced by ``car_advance`` in substeps
of at most 0.5 ms (``MAX_STEP``), the loads and thetas recorded each tick, the lane driver steering where the row
says so. Best of R runs (``perf_counter``; the compile is loaded from the cache before timing), and the best of
their CPU times (``process_time``: what the process itself spent, which a shared machine's load moves far less than
the wall clock). The real-time factor is simulated time over wall time (cpu: over CPU time); issue 24 asks >= 100x
of the two-track closed loop, of which this is the world's share. The closed-loop rows are that goal's figure:
``tools.loop.car_loop``'s compiled loop of the car's simulator tick and the four-wheel ECU tick (the vehicle layer,
the firmware on each wheel), on the library's scenario files with their firmware (the paper's observer SMC) and a
row with peak-seeking. The machine is shared: the load average in the head moves every figure.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from figure_file import Printout, add_write_argument

# the test helpers (tests.support) are not installed: the repository root on the path
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dbc.base.scenario_file import load_scenario  # noqa: E402
from tests.support.car_loop import run_car  # noqa: E402
from tools.loop.car_loop import run_car_loop, scenario_car_loop  # noqa: E402
from vehicle_sim.lane_driver import DriverParams  # noqa: E402
from vehicle_sim.road_map import PlaceProfile, RoadMap  # noqa: E402

SPLIT = RoadMap.split(right=PlaceProfile.constant(4.0), left=PlaceProfile.constant(1.0))
CASES = {
    "100 km/h dry, 1000 Pa, rolling": dict(v0=27.8, pb=(1000.0,) * 4),
    "100 km/h dry, locked": dict(v0=27.8, pb=(1e5,) * 4),
    "100 km/h split-mu, 500 Pa, driver": dict(v0=27.8, pb=(500.0,) * 4, road=SPLIT, driver=DriverParams()),
    "50 km/h split-mu, 500 Pa, driver": dict(v0=13.9, pb=(500.0,) * 4, road=SPLIT, driver=DriverParams()),
}
LIBRARY = Path(__file__).resolve().parents[1] / "tools" / "scenarios"
#: closed-loop rows: (scenario file, firmware spec or None for the file's own)
LOOPS = {
    "closed loop straight-100, observer SMC": ("straight-100", None),
    "closed loop split-mu (100 km/h), observer SMC": ("split-mu", None),
    "closed loop straight-100, peak-seeking": ("straight-100", "peak-seeking"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per case; the best counts (default 5)")
    add_write_argument(ap, "car.md")
    args = ap.parse_args()
    out = Printout("The four-wheel car's stop, compiled: open loop and closed", __file__, ("numba",))
    run_car(t_end=0.01)  # compiled, or loaded from the cache, outside the timing
    out(f"{'case':46} {'stop (s)':>9} {'wall (s)':>9} {'x real time':>12} {'us/tick':>8} {'x (cpu)':>8}")
    for name, case in CASES.items():
        (wall, cpu), r = best_of(args.repeat, lambda case=case: run_car(t_end=20.0, **case))
        sim = float(r["t"][-1])
        out(f"{name:46} {sim:9.3f} {wall:9.3f} {sim / wall:12.1f} {wall / len(r.rows) * 1e6:8.1f} {sim / cpu:8.1f}")
    for name, (scenario, firmware) in LOOPS.items():
        cfg, fw = scenario_car_loop(*load_scenario(LIBRARY / f"{scenario}.toml"), firmware)
        run_car_loop(cfg, fw)  # compiled, or loaded from the cache, outside the timing
        (wall, cpu), r = best_of(args.repeat, lambda cfg=cfg, fw=fw: run_car_loop(cfg, fw))
        sim = float(r["t"][-1])
        out(f"{name:46} {sim:9.3f} {wall:9.3f} {sim / wall:12.1f} {wall / len(r['t']) * 1e6:8.1f} {sim / cpu:8.1f}")
    out.write(args.write, __doc__)


def best_of(repeat: int, run):
    """((the best wall time, the best CPU time) [s], the last result) of ``repeat`` calls of ``run``."""
    wall = cpu = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        r = run()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return (wall, cpu), r


if __name__ == "__main__":
    main()
