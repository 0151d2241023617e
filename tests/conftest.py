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
