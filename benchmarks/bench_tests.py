"""The test suite's wall time: README's test command, ``python -m pytest -q``, run once as CI runs it. Not a test.

    .venv/bin/python benchmarks/bench_tests.py [--write FILE | --no-write]

It runs the suite from the repository's root with this interpreter (pytest's addopts: pytest-xdist workers,
one more than the cores, ``tests/conftest.py``) and writes the wall time, the CPU time and pytest's last line
(tests passed, skipped, failed) to docs/figures/tests.md; it exits with pytest's status. The CPU time (user +
system of pytest and of every process it started and waited for, ``getrusage(RUSAGE_CHILDREN)``) is what the
suite costs whatever else the machine runs: on two cores kept busy the wall time is about half of it.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time

import figure_file


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    figure_file.add_write_argument(ap, "tests.md")
    args = ap.parse_args()
    out = figure_file.Printout("The test suite's wall time", __file__, ("pytest", "pytest-xdist"))
    env = {**os.environ, "RERUN_ANALYTICS": "0", "MPLBACKEND": "Agg"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "pytest", "-q"], cwd=figure_file.ROOT, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    user, system = after.ru_utime - before.ru_utime, after.ru_stime - before.ru_stime
    cpu = user + system
    last = (res.stdout.strip().splitlines() or ["(no output)"])[-1]
    out(f"python -m pytest -q: {wall:.0f} s ({wall / 60:.1f} min) wall, exit {res.returncode}")
    out(f"CPU: {cpu:.0f} s (user {user:.0f} s, system {system:.0f} s), {cpu / wall:.2f} cores busy on average")
    out(f"pytest: {last}")
    if res.returncode:
        sys.stderr.write(res.stdout[-8000:])
    out.write(args.write, __doc__)
    return res.returncode


if __name__ == "__main__":
    sys.exit(main())
