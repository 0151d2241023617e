"""The test suite's wall time: README's test command, ``python -m pytest -q``, run once as CI runs it. Not a test.

    .venv/bin/python benchmarks/bench_tests.py [--write FILE | --no-write]

It runs the suite from the repository's root with this interpreter (pytest's addopts: two pytest-xdist workers)
and writes the wall time and pytest's last line (tests passed, skipped, failed) to docs/figures/tests.md; it exits
with pytest's status.
"""

from __future__ import annotations

import argparse
import os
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
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "pytest", "-q"], cwd=figure_file.ROOT, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    last = (res.stdout.strip().splitlines() or ["(no output)"])[-1]
    out(f"python -m pytest -q: {wall:.0f} s ({wall / 60:.1f} min) wall, exit {res.returncode}")
    out(f"pytest: {last}")
    if res.returncode:
        sys.stderr.write(res.stdout[-8000:])
    out.write(args.write, __doc__)
    return res.returncode


if __name__ == "__main__":
    sys.exit(main())
