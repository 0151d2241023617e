"""The run's cores (``dbc.node.placement``): a core reserved for the nodes' chain by a real lock file, the plan
passed to real child processes, which pin themselves to their role's cores."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from dbc.node import placement
from dbc.node.placement import CHAIN, ENV, SIDE, Cores

CPUS = frozenset(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else frozenset()
multicore = pytest.mark.skipif(len(CPUS) < 2, reason="needs two cores")


@pytest.fixture(autouse=True)
def own_lock_folder(tmp_path, monkeypatch):
    """The core locks in a folder of the test's own (TMPDIR, for this process and the children it starts): other
    runs on the machine hold the real temp folder's cores now and then, and no test may depend on them."""
    locks = tmp_path / "locks"
    locks.mkdir()
    monkeypatch.setenv("TMPDIR", str(locks))
    monkeypatch.setattr(tempfile, "tempdir", None)  # gettempdir() reads TMPDIR again


def child_placed(role: str) -> tuple[list[int], int]:
    """The cores and the scheduling policy a new process ends up with after ``placement.apply(role)``, with this
    process's environment."""
    code = (
        f"import json, os; from dbc.node import placement; placement.apply({role!r}); "
        "print(json.dumps([sorted(os.sched_getaffinity(0)), os.sched_getscheduler(0)]))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    cores, policy = json.loads(res.stdout)
    return cores, policy


def child_cores(role: str) -> list[int]:
    return child_placed(role)[0]


def test_the_plan_reads_back_and_nonsense_is_no_plan():
    cores = Cores(frozenset({1}), frozenset({0, 2}))
    assert cores.text() == "chain=1 side=0,2"
    assert Cores.parse(cores.text()) == cores
    for bad in ("", "chain=1", "chain=x side=0", "side=0 chain=", "chain=1 side=0 =", "garbage"):
        assert Cores.parse(bad) is None, bad


@pytest.mark.parametrize(
    ("plan", "role"),
    [
        ("chain=-1 side=0", CHAIN),
        ("chain=0 side=-2", SIDE),
        (f"chain={2**70} side=0", CHAIN),
        ("chain=0 side=99999", SIDE),
    ],
)
def test_a_plan_of_cores_that_cannot_be_pins_nothing_and_the_node_starts(monkeypatch, plan, role):
    """A garbage ``ABSIM_CORES`` in the environment of a node started by hand: nothing pinned, no traceback."""
    monkeypatch.setenv(ENV, plan)
    assert child_cores(role) == sorted(CPUS)


def test_without_a_plan_nothing_is_pinned(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    assert placement.apply(CHAIN) is None
    assert child_cores(SIDE) == sorted(CPUS)


@multicore
def test_a_run_reserves_a_core_for_its_chain_and_its_processes_pin_themselves():
    before = os.sched_getaffinity(0)
    policy = os.sched_getscheduler(0)
    with placement.reserve(SIDE) as cores:
        assert cores is not None  # the test's own lock folder: every core is free
        assert len(cores.chain) == 1 and cores.chain | cores.side == CPUS and not cores.chain & cores.side
        assert os.environ[ENV] == cores.text()
        assert os.sched_getaffinity(0) == cores.side  # the caller, in its role
        assert child_placed(CHAIN) == (sorted(cores.chain), os.SCHED_BATCH)  # the chain hands over, never preempts
        assert child_placed(SIDE) == (sorted(cores.side), os.SCHED_OTHER)
    assert ENV not in os.environ
    assert os.sched_getaffinity(0) == before and os.sched_getscheduler(0) == policy


@multicore
def test_a_process_started_by_the_chain_for_the_side_begins_on_the_side_cores():
    # a node of the chain starts its recorder: the child must not spend its start-up (imports) on the chain's core
    code = "import json, os; print(json.dumps(sorted(os.sched_getaffinity(0))))"  # before it could pin itself
    with placement.reserve(CHAIN) as cores:
        assert cores is not None
        with placement.starting(SIDE):
            res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        assert json.loads(res.stdout) == sorted(cores.side)
        assert os.sched_getaffinity(0) == cores.chain  # the caller back on the chain's core
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        assert json.loads(res.stdout) == sorted(cores.chain), "without it a child starts where its parent runs"


def reserving() -> tuple[subprocess.Popen, Cores | None]:
    """A process that reserves its run's cores and holds them until its stdin closes, with its plan."""
    code = (
        "import sys; from dbc.node import placement\n"
        "with placement.reserve('chain') as c:\n"
        "    print(c.text() if c else 'none', flush=True)\n"
        "    sys.stdin.readline()\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    return proc, Cores.parse(proc.stdout.readline().strip())


def release(proc: subprocess.Popen) -> None:
    proc.stdin.close()
    assert proc.wait(30) == 0


@multicore
def test_two_runs_at_once_never_share_a_chain_core_and_a_released_core_is_free_again():
    a, first = reserving()
    b, second = reserving()
    try:
        assert first is not None and first.chain == {min(CPUS)}
        if second is not None:
            assert second.chain.isdisjoint(first.chain)
        release(a)
        c, third = reserving()  # a's core is free again: the next run may take it
        release(c)
        assert third is not None and (third.chain == first.chain or second is None or third.chain != second.chain)
    finally:
        for p in (a, b):
            if p.poll() is None:
                release(p)


@multicore
def test_the_chain_thread_is_itself_again_after_the_run():
    """In-process the command's own thread is the chain: after the run its cores and policy are as before."""
    before = (os.sched_getaffinity(0), os.sched_getscheduler(0))
    with placement.reserve(CHAIN) as cores:
        assert cores is not None
        assert (os.sched_getaffinity(0), os.sched_getscheduler(0)) == (cores.chain, os.SCHED_BATCH)
    assert (os.sched_getaffinity(0), os.sched_getscheduler(0)) == before


NO_TEMP = (
    'mount -t tmpfs -o ro tmpfs "$0"; cd "$0"; mount -t tmpfs -o ro tmpfs /tmp; mount -t tmpfs -o ro tmpfs /var/tmp'
)


def test_without_any_usable_temp_folder_nothing_is_reserved_and_the_run_goes_on(tmp_path):
    """/tmp, /var/tmp and the working folder read-only (a private mount namespace): no lock file can be had, so no
    core is reserved, and the run is not refused for it."""
    code = "from dbc.node import placement\nwith placement.reserve('side') as c:\n    print(c)\n"
    needed = (sys.executable, sys.prefix, sys.base_prefix, placement.__file__)
    hidden = [p for p in needed if any(Path(p).resolve().is_relative_to(t) for t in ("/tmp", "/var/tmp"))]
    if hidden:  # the read-only mounts would hide the interpreter or absim itself
        pytest.skip(f"the interpreter or absim lives in a temp folder ({hidden[0]}), which the test mounts over")
    ro = tmp_path / "ro"
    ro.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("TMPDIR", "TEMP", "TMP")}
    argv = ["unshare", "-m", "sh", "-c", f'set -e; {NO_TEMP}; exec "$@"', str(ro), sys.executable, "-c", code]
    # the probe: the same preamble, then `exec` of nothing (sh's "$@" is empty)
    try:
        probe = subprocess.run(argv[:6], capture_output=True, text=True, timeout=30, env=env)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"no private mount namespace: {e}")
    if probe.returncode != 0:
        pytest.skip(f"no private mount namespace: {probe.stderr.strip()}")
    res = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "None"
