"""Shared fixtures. Runs that take seconds are computed once per session."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from ecu.calibration import Calibration
from tools.closed_loop import LoopConfig, paper_controller, run_loop
from vehicle_sim.road import ThetaProfile


@pytest.fixture(scope="session")
def observer_run_dry():
    """The observer-based loop on a dry road from 30 m/s for 2 s (observer started off by 0.1 m/s)."""
    cfg = LoopConfig(
        mode="observer", t_end=2.0, theta=ThetaProfile.constant(1.0), calibration=Calibration(controller=paper_controller("observer"))
    )
    return run_loop(cfg)


@pytest.fixture(scope="session")
def absim():
    """The installed ``absim`` console script (beside this interpreter, as in the venv CI makes)."""
    import shutil
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("absim")
    found = str(exe) if exe.exists() else shutil.which("absim")
    assert found, "the absim console script is installed (pip install -e '.[test]')"
    return found


@pytest.fixture(scope="session", autouse=True)
def rerun_cli_without_analytics(tmp_path_factory):
    """The rerun CLI writes an analytics setting on first use: tests give it a home of their own, with
    analytics disabled, and every process they start inherits it."""
    home = tmp_path_factory.mktemp("rerun-home")
    os.environ["XDG_CONFIG_HOME"] = str(home / "config")
    os.environ["XDG_DATA_HOME"] = str(home / "data")
    subprocess.run([sys.executable, "-m", "rerun", "analytics", "disable"], check=True, capture_output=True)
    yield


_NODE_MARKERS = ("-m ecu", "-m vehicle_sim", "-m tools.canlog", "-m can_remote", "rerun_cli")


def _absim_processes() -> set[tuple[int, str]]:
    """Processes of absim's nodes (and its bus server) on this machine, by command line."""
    from pathlib import Path

    found = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z" and any(m in cmd for m in _NODE_MARKERS):
            found.add((int(proc.name), cmd.strip()))
    return found


@pytest.fixture(autouse=True)
def no_process_left_behind():
    """Fails the test that leaves a node, a bus server or a viewer running."""
    import time

    before = _absim_processes()
    yield
    deadline = time.monotonic() + 5
    while (left := _absim_processes() - before) and time.monotonic() < deadline:
        time.sleep(0.1)  # give a teardown in progress a moment
    assert not left, f"processes left running: {sorted(left)}"
