"""Teardown that always holds: no process outlives a SIGKILLed ``absim run`` and every log it wrote reads back;
SIGTERM and SIGHUP end a run as Ctrl-C does; an ECU that stops answering is detected; a run folder in use is
locked; a child blocked on a lock still dies with its parent."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
import uuid
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from dbc.node.lifeline import PARENT_ENV
from dbc.node.runtime import read_trace
from tests.support.runs import DATA, node_json, read_log, tx_of_log
from tools.run.lock import is_locked

#: the killed-at-random campaign: how many kills (ABSIM_TEARDOWN_KILLS for a longer one), from which seed
KILLS = int(os.environ.get("ABSIM_TEARDOWN_KILLS", "5"))
SEED = int(os.environ.get("ABSIM_TEARDOWN_SEED", "11"))
#: where in a run a kill lands: a random delay after one of these files appears, so that every phase of a run
#: is hit whatever the machine's speed: None, up to 1.5 s after the start (imports, the lock, the bus server
#: starting), the nodes joining the bus, the run itself, the teardown (the simulator's recording finished),
#: the end (the summary written: the recording's merge and the plot)
PHASES = (None, ".ecu.ready", ".sim.ready", ".sim.recorded", "summary.json")
#: the nodes' tick interpreted (the same source): the start-up without numba's, the teardown the same
KERNEL = "--interpreted"
GONE_WITHIN_S = 30.0  #: the longest a killed run's processes may take to finish their files and go [s]
MARK = "ABSIM_TEARDOWN_RUN"  #: every process of a run inherits this variable: how a test finds them all


def run_processes(mark: str) -> list[tuple[int, str]]:
    """The live processes (zombies excluded) that carry ``MARK=mark`` in their environment."""
    found = []
    needle = f"{MARK}={mark}".encode()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            if needle not in (proc / "environ").read_bytes().split(b"\0"):
                continue
            if (proc / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                continue
            found.append((int(proc.name), (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()[:160]))
        except OSError:
            continue
    return found


def wait_gone(mark: str, within_s: float = GONE_WITHIN_S) -> list[tuple[int, str]]:
    """Wait until no process of run ``mark`` is left (at most ``within_s``); the ones still there."""
    deadline = time.monotonic() + within_s
    while (left := run_processes(mark)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


def start(absim: str, out: Path, *args: str) -> tuple[subprocess.Popen, str]:
    """``absim run --out out ARGS`` in the background, its processes marked; (the Popen, the mark)."""
    mark = uuid.uuid4().hex
    proc = subprocess.Popen(
        [absim, "run", "--out", str(out), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, MARK: mark},
    )
    return proc, mark


def wait_for(path: Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> bool:
    """Wait until ``path`` exists; False if ``proc`` ended first."""
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if proc.poll() is not None:
            return path.exists()
        assert time.monotonic() < deadline, f"{path.name} did not appear"
        time.sleep(0.01)
    return True


def read_back(out: Path) -> None:
    """Every log a run left in ``out`` reads back whole: the CAN log with python-can, each .rrd with rerun, the
    traces, and summary.json (written atomically) if there is one."""
    from rerun.chunk import RrdReader

    if (out / "can.log").exists():
        read_log(out / "can.log")
    for rrd in sorted(out.glob("*.rrd")):
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "RRD file has no footer")  # a killed node's: read to its end
            for _ in RrdReader(rrd).stream():
                pass
    for trace in out.glob("*_trace.csv"):
        read_trace(trace)
    if (out / "summary.json").exists():
        json.loads((out / "summary.json").read_text())


@dataclass
class Kill:
    phase: str | None
    delay_s: float
    out: Path
    killed: bool = False  #: False: the run had ended before the kill came
    left: list = field(default_factory=list)
    gone_s: float = 0.0  #: from the kill to the last of the run's processes gone [s]


def kill_at(absim: str, scenario: Path, trial: Kill) -> Kill:
    proc, mark = start(absim, trial.out, str(scenario), KERNEL)
    try:
        reached = trial.phase is None or wait_for(trial.out / trial.phase, proc)
        time.sleep(trial.delay_s)
        if reached and proc.poll() is None:
            proc.kill()
            trial.killed = True
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    t_kill = time.monotonic()
    trial.left = wait_gone(mark)
    trial.gone_s = time.monotonic() - t_kill
    return trial


def test_sigkill_at_random_moments_leaves_no_process_and_every_log_readable(tmp_path, absim):
    """``absim run`` SIGKILLed at seeded random moments of each phase of a run, two runs at a time: every
    process of each run is gone soon after, each log it wrote reads back, and its folder is no longer locked."""
    rng = random.Random(SEED)
    scenario = tmp_path / "tiny.toml"
    scenario.write_text('name = "tiny"\n[end]\nt_max = 0.3\n')
    phases = [p for _ in range(-(-KILLS // len(PHASES))) for p in rng.sample(PHASES, len(PHASES))][:KILLS]
    trials = [Kill(p, rng.uniform(0.0, 1.5 if p is None else 0.3), tmp_path / f"run{i}") for i, p in enumerate(phases)]
    with ThreadPoolExecutor(2) as pool:
        done = list(pool.map(lambda t: kill_at(absim, scenario, t), trials))
    for t in done:
        print(
            f"kill {t.delay_s:.2f} s after {t.phase or 'the start'}: {'killed' if t.killed else 'ended first'}, "
            f"all gone {t.gone_s:.2f} s later"
        )
    for t in done:
        assert not t.left, f"kill after {t.phase} + {t.delay_s:.2f} s left {t.left}"
        read_back(t.out)
        assert not is_locked(t.out)
    assert sum(t.killed for t in done) >= KILLS - 2  # the kills landed in runs, not after them


def long_stop(tmp_path: Path) -> Path:
    """A stop long enough to outlast another command's start on a loaded host: a pedal so light (200 Pa, about
    0.3 m/s^2) that the car would take over a minute of simulated time to stop from 30 m/s."""
    path = tmp_path / "long.toml"
    path.write_text('name = "long"\n[driver]\npressure = "0:200"\n[end]\nt_max = 600.0\n')
    return path


@dataclass
class Stopped:
    proc: subprocess.Popen
    mark: str
    out: Path
    stdout: str = ""
    stderr: str = ""
    left: list = field(default_factory=list)
    second: subprocess.CompletedProcess | None = None  #: a second absim run into the same folder meanwhile


def _signalled(absim: str, out: Path, scenario: Path, sig: int, probe: bool) -> Stopped:
    proc, mark = start(absim, out, str(scenario), KERNEL)
    run = Stopped(proc, mark, out)
    try:
        assert wait_for(out / ".sim.ready", proc), proc.communicate()[1]
        time.sleep(0.3)
        if probe:
            run.second = subprocess.run(
                [absim, "run", str(DATA / "short.toml"), "--out", str(out)], capture_output=True, text=True, timeout=120
            )
        assert proc.poll() is None, "the run ended before the signal"
        proc.send_signal(sig)
        run.stdout, run.stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    run.left = wait_gone(mark)
    return run


def _hung(absim: str, out: Path) -> Stopped:
    proc, mark = start(absim, out, str(DATA / "short.toml"), KERNEL, "--ecu-hang-at", "0.3")
    run = Stopped(proc, mark, out)
    run.stdout, run.stderr = proc.communicate(timeout=180)
    run.left = wait_gone(mark)
    return run


@pytest.fixture(scope="module")
def stopped_runs(tmp_path_factory, absim):
    """Three runs side by side: one ended by SIGTERM (a second run tried into its folder first), one by
    SIGHUP, one whose ECU hangs at 0.3 s."""
    root = tmp_path_factory.mktemp("stopped")
    scenario = long_stop(root)
    with ThreadPoolExecutor(3) as pool:
        term = pool.submit(_signalled, absim, root / "term", scenario, signal.SIGTERM, True)
        hup = pool.submit(_signalled, absim, root / "hup", scenario, signal.SIGHUP, False)
        hung = pool.submit(_hung, absim, root / "hung")
        return {"SIGTERM": term.result(), "SIGHUP": hup.result(), "hung": hung.result()}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_end_a_run_like_ctrl_c(stopped_runs, sig):
    run = stopped_runs[sig.name]
    assert run.proc.returncode == 128 + sig, run.stderr
    assert f"interrupted by {sig.name}" in run.stderr
    assert not run.left
    log = read_log(run.out / "can.log")
    assert tx_of_log(log, "ECU") == node_json(run.out, "ecu")["tx"]  # the ECU stopped cleanly: all it sent is logged
    s = json.loads((run.out / "summary.json").read_text())
    assert s["interrupted"] is True and s["signal"] == sig.name and s["frames_logged"] == len(log)
    assert s["bus"].startswith("absim ws://127.0.0.1:")  # the real bus, though the run did not end by itself
    assert not list(run.out.glob("*.tmp")) and not list(run.out.glob(".*.partial"))  # nothing half-written left
    read_back(run.out)


def test_a_second_run_into_a_folder_in_use_fails_at_once(stopped_runs):
    run = stopped_runs["SIGTERM"]
    second = run.second
    assert second.returncode == 1
    lines = second.stderr.strip().splitlines()
    assert lines == [
        f"absim run: error: --out {run.out}: in use by another absim run (pid {run.proc.pid}); "
        "wait for it to end or choose another folder"
    ]
    # the first run's folder is its own: every frame its nodes sent is in its log, nothing of the second's
    log = read_log(run.out / "can.log")
    assert tx_of_log(log, "VEHICLE_SIM") == node_json(run.out, "sim")["tx"]


def test_an_ecu_that_stops_answering_is_detected(stopped_runs):
    run = stopped_runs["hung"]
    assert run.proc.returncode == 1, run.stderr
    assert "the ECU stopped answering at 0.300 s without dying (hung)" in run.stderr
    assert not run.left
    s = json.loads((run.out / "summary.json").read_text())
    assert s["ecu_hung_at_s"] == pytest.approx(0.3) and "ecu_exit" not in s
    assert s["driver_fallback"] and s["ticks"] == 1000 and s["ecu_ticks"] == 300
    assert node_json(run.out, "ecu")["hung_at_s"] == pytest.approx(0.3)
    # on the bus: the ECU's last BrakeCommand answers tick 299, and nothing it sends comes after
    from tests.support.runs import CODEC

    log = read_log(run.out / "can.log")
    ecu_ids = CODEC.ids_sent_by("ECU")
    commands = [CODEC.db.decode_message(m.arbitration_id, m.data)["Tick"] for m in log if m.arbitration_id == 0x110]
    assert commands[-1] == 299
    last_ecu = max(i for i, m in enumerate(log) if m.arbitration_id in ecu_ids)
    assert log[last_ecu].arbitration_id == 0x110
    read_back(run.out)


CHILD = textwrap.dedent("""
    import os, sys, threading
    from pathlib import Path
    from dbc.node.lifeline import die_with_parent
    from dbc.node.runtime import install_stop_handlers
    install_stop_handlers(grace_s=0.5)
    die_with_parent()
    Path(sys.argv[1]).write_text(str(os.getpid()))
    lock = threading.Lock()
    lock.acquire()
    lock.acquire()  # for ever: a stop that never comes to its clean point
""")
PARENT = textwrap.dedent(
    """
    import os, subprocess, sys, time
    out = open(sys.argv[3], "w")
    subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]], stderr=out,
                     env={**os.environ, "%s": str(os.getpid())})
    time.sleep(60)
"""
    % PARENT_ENV
)


def test_a_child_blocked_on_a_lock_still_dies_with_its_parent(tmp_path):
    """SIGKILL the parent of a node-like child blocked for ever on a lock: PR_SET_PDEATHSIG's SIGTERM sets
    its stop flag, which its lock ignores; the exit timer ends it, and its output says where it was."""
    pid_file, err = tmp_path / "child.pid", tmp_path / "child.err"
    child = _kill_the_parent_of(CHILD, pid_file, err)
    assert not _alive(child)
    text = err.read_text()
    where = next(i for i, line in enumerate(CHILD.splitlines(), 1) if "for ever" in line)
    assert "Timeout" in text and "most recent call first" in text and f"line {where} in <module>" in text


def test_a_child_whose_parent_died_before_it_tied_itself_dies_at_once(tmp_path):
    """The kernel signals a parent's death only after PR_SET_PDEATHSIG: a child whose parent was already gone
    must notice by itself."""
    pid_file, flag = tmp_path / "child.pid", tmp_path / "survived"
    code = textwrap.dedent(f"""
        import os, sys, time
        from pathlib import Path
        from dbc.node.lifeline import die_with_parent
        Path(sys.argv[1]).write_text(str(os.getpid()))
        while os.getppid() == int(os.environ["{PARENT_ENV}"]):
            time.sleep(0.01)  # the parent dies first
        die_with_parent()
        Path({str(flag)!r}).write_text("survived")
    """)
    child = _kill_the_parent_of(code, pid_file, tmp_path / "err")
    assert not _alive(child) and not flag.exists(), (tmp_path / "err").read_text()


def _kill_the_parent_of(child_code: str, pid_file: Path, err: Path) -> int:
    """Start ``PARENT`` with ``child_code`` as its child, SIGKILL the parent once the child wrote its pid, and
    give the child 10 s to die; returns the child's pid."""
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, child_code, str(pid_file), str(err)], cwd=Path(__file__).parents[1]
    )
    deadline = time.monotonic() + 30
    while not pid_file.exists() or not pid_file.read_text():
        assert parent.poll() is None and time.monotonic() < deadline
        time.sleep(0.01)
    child = int(pid_file.read_text())
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 10
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.02)
    return child


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
