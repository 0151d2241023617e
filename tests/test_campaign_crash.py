"""One run cannot sink a campaign: on a real LocalCluster (127.0.0.1), a firmware that segfaults its worker at one
point and loops for ever at another becomes two failed rows naming firmware, point and cause, and every other run
completes. A firmware that cannot even load fails the command before it starts, in one line naming the file."""

from __future__ import annotations

import subprocess
import textwrap
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from dbc.base.errors import ConfigError
from tools.loop.firmware_probe import TIMEOUT_ENV, check_firmware

#: a firmware that crashes its worker at 30-40 m/s and never returns faster (its docstring)
CRASH = Path(__file__).parent / "data" / "crash_firmware.py"


def test_a_crashing_firmware_is_failed_rows_and_every_other_run_completes(tmp_path, absim):
    (tmp_path / "short.toml").write_text('name = "short"\n[vehicle]\nv0 = 20.0\n[end]\nt_max = 1.0\n')
    (tmp_path / "spec.toml").write_text(
        textwrap.dedent(f"""
        [campaign]
        name = "crashing"
        scenario = "short.toml"
        firmwares = ["observer-smc", "{CRASH}:Crash"]
        [grid]
        "vehicle.v0" = [20.0, 35.0, 45.0]
        """)
    )
    argv = [absim, "campaign", "spec.toml", "--out", "out", "--workers", "2", "--run-timeout", "4", "--quiet"]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    rows = {(r["firmware"], r["vehicle.v0"]): r for r in pq.read_table(tmp_path / "out" / "runs.parquet").to_pylist()}
    assert len(rows) == 6
    failed = {k: r["error"] for k, r in rows.items() if r["status"] == "failed"}
    assert failed == {
        (f"{CRASH}:Crash", 35.0): f"firmware {CRASH}:Crash at point 1: its worker process was killed by signal 11 "
        "(SIGSEGV)",
        (f"{CRASH}:Crash", 45.0): f"firmware {CRASH}:Crash at point 2: timed out after 4 s",
    }
    assert all(rows[("observer-smc", v)]["pb_total_variation"] is not None for v in (20.0, 35.0, 45.0))


#: [s] the probe's bound: room for the import on a loaded machine; an import that never returns waits it out, asleep
#: (an import that spins the CPU is the same timeout to the probe, and would only burn a core for it)
BOUND_S = 10


@pytest.mark.parametrize(
    "source, cause",
    [
        ("import sys\nsys.exit(3)\n", "import failed: exit(3)"),
        ("import os\nos._exit(0)\n", "its process exited with status 0 during import, unfinished"),
        ("import os\nos._exit(4)\n", "its process exited with status 4 during import"),
        ("import ctypes\nctypes.string_at(0)\n", "its process was killed by signal 11 (SIGSEGV) during import"),
        ("import time\nwhile True:\n    time.sleep(1)\n", f"import did not return within {BOUND_S} s"),
        ("raise RuntimeError('no licence')\n", "failed to load: RuntimeError: no licence"),
    ],
    ids=["SystemExit", "os._exit(0)", "os._exit(4)", "segfault", "endless", "raises"],
)
def test_a_firmware_that_cannot_load_is_one_line(tmp_path, monkeypatch, source, cause):
    (tmp_path / "bad.py").write_text(source + "\nclass X:\n    pass\n")
    monkeypatch.setenv(TIMEOUT_ENV, str(BOUND_S))
    spec = f"{tmp_path / 'bad.py'}:X"
    with pytest.raises(ConfigError) as e:
        check_firmware(spec, None, "--firmware")
    assert str(e.value).startswith(f"--firmware: firmware {spec}: ") and str(e.value).endswith(cause), e.value
    assert "\n" not in str(e.value)


def test_a_firmware_that_segfaults_in_its_first_ticks_stops_absim_run(tmp_path, absim):
    (tmp_path / "fast.toml").write_text("[vehicle]\nv0 = 35.0\n[end]\nt_max = 1.0\n")
    res = subprocess.run(
        [absim, "run", "fast.toml", "--firmware", f"{CRASH}:Crash", "--out", "r"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert res.returncode == 1 and res.stderr.strip().splitlines() == [
        f"absim run: error: --firmware: firmware {CRASH}:Crash: its process was killed by signal 11 "
        "(SIGSEGV) during first ticks"
    ], res.stderr
    assert not (tmp_path / "r").exists()  # refused before the run folder was touched


def test_a_firmware_file_that_is_a_fifo_is_refused_never_imported(tmp_path):
    import os

    os.mkfifo(tmp_path / "fw.py")  # no writer: an import would block for ever
    spec = f"{tmp_path / 'fw.py'}:X"
    with pytest.raises(ConfigError, match=r"^--firmware: firmware .*fw.py:X: .*fw.py: a FIFO, not a firmware file$"):
        check_firmware(spec, None, "--firmware")
