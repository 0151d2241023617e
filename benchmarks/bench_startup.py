"""How long absim's commands and node processes take to start: wall time against ``import numpy``. Not a test.

    .venv/bin/python benchmarks/bench_startup.py [--repeat N] [--root DIR ...] [--write FILE | --no-write]

Each command below is started as a fresh process, the commands alternated round-robin N times, and the
fastest of each counts (start-up is noisy; the minimum is what the code costs, the rest is the machine).
Every figure is printed with its ratio to ``python -c "import numpy"`` measured in the same run, so
runs on different machines compare. ``--root DIR`` measures another checkout of absim (e.g. a
``git worktree add /tmp/base HEAD~3``) with this interpreter, DIR first on PYTHONPATH; given more than
once, the checkouts are measured alternated too, so a before/after shares the machine's mood.

The node entry points (``python -m ecu --help`` ...) are what ``absim run`` starts: they block asammdf
before python-can is imported (``dbc.node.lean``); a bare ``import ecu.node`` does not, since a library import
must not change what the rest of the process can import.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from figure_file import Printout, add_write_argument

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
ABSIM = str(Path(PY).with_name("absim"))

#: (label, argv); the first is the reference every ratio is taken against.
COMMANDS: tuple[tuple[str, list[str]], ...] = (
    ('python -c "import numpy"', [PY, "-c", "import numpy"]),
    ("absim --help", [ABSIM, "--help"]),
    ("absim ecu --help", [ABSIM, "ecu", "--help"]),
    ('python -c "import ecu.node"', [PY, "-c", "import ecu.node"]),
    ('python -c "import vehicle_sim.node"', [PY, "-c", "import vehicle_sim.node"]),
    ("python -m ecu --help", [PY, "-m", "ecu", "--help"]),
    ("python -m vehicle_sim --help", [PY, "-m", "vehicle_sim", "--help"]),
    ("python -m tools.run.canlog --help", [PY, "-m", "tools.run.canlog", "--help"]),
)


def wall_time(argv: list[str], env: dict[str, str], cwd: Path) -> float:
    """Seconds from start to exit of one process; a failing command stops the benchmark."""
    t0 = time.perf_counter()
    res = subprocess.run(argv, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed (exit {res.returncode}): {res.stderr.strip()[-500:]}")
    return dt


def env_for(root: Path) -> dict[str, str]:
    """The environment that runs checkout ``root``: first on PYTHONPATH (before the editable install's finder)."""
    env = dict(os.environ, RERUN_ANALYTICS="0", MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH", "")) if p)
    return env


def measure(repeat: int, roots: list[Path]) -> dict[tuple[Path, str], float]:
    """Best wall time of each (checkout, command) over ``repeat`` alternated rounds."""
    runs = [(root, label, argv, env_for(root)) for root in roots for label, argv in COMMANDS]
    for root, _, argv, env in runs:  # one warm-up round: the OS's file cache, .pyc files
        wall_time(argv, env, root)
    best = {(root, label): float("inf") for root, label, _, _ in runs}
    for _ in range(repeat):
        for root, label, argv, env in runs:
            best[root, label] = min(best[root, label], wall_time(argv, env, root))
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10, metavar="N", help="alternated rounds; best of N (default: 10)")
    ap.add_argument(
        "--root",
        type=Path,
        action="append",
        default=None,
        metavar="DIR",
        help="an absim checkout to measure; repeatable (default: this one)",
    )
    add_write_argument(ap, "startup.md")
    args = ap.parse_args()
    out = Printout("Start-up of absim's commands and nodes", __file__, ())
    roots = list(dict.fromkeys(r.resolve() for r in args.root or [ROOT]))
    best = measure(args.repeat, roots)
    width = max(len(label) for label, _ in COMMANDS)
    for root in roots:
        ref = best[root, COMMANDS[0][0]]
        out(f"start-up of {root}, best of {args.repeat} alternated rounds (Python {sys.version.split()[0]}):")
        for label, _ in COMMANDS:
            t = best[root, label]
            out(f"  {label:<{width}}  {t * 1e3:7.0f} ms  {t / ref:5.2f}x numpy")
    out.write(args.write, __doc__)
    return 0


if __name__ == "__main__":
    sys.exit(main())
