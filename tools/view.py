"""``absim view DIR``: open a run's recording in the Rerun viewer."""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
from pathlib import Path

from dbc.errors import ConfigError

RECORDINGS = ("run.rrd", "replay.rrd")


def recording_in(folder: Path) -> Path:
    """The recording of a run folder (or a .rrd path itself)."""
    if folder.suffix == ".rrd" and folder.is_file():
        return folder
    for name in RECORDINGS:
        if (folder / name).is_file():
            return folder / name
    raise ConfigError(f"{folder}: no {' or '.join(RECORDINGS)} here (is it a run or replay folder?)")


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser("view", help="open a run's Rerun recording in the viewer",
                        description="Open DIR/run.rrd in the Rerun viewer where one can be started (a display "
                        "exists); otherwise print the command that opens it.")
    ap.add_argument("dir", type=Path, metavar="DIR", help="a run folder (or a .rrd file)")
    ap.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    rrd = recording_in(args.dir)
    cmd = [sys.executable, "-m", "rerun", str(rrd)]
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print(f"no display here to start the viewer on; on a machine with one, run:\n  rerun {shlex.quote(str(rrd))}")
        return 0
    subprocess.Popen(cmd, start_new_session=True)
    print(f"opened {rrd} in the Rerun viewer")
    return 0
