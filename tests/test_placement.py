"""The run's cores (``dbc.node.placement``): a core reserved for the nodes' chain by a real lock file, the plan
passed to real child processes, which pin themselves to their role's cores."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dbc.node import placement
from dbc.node.placement import CHAIN, ENV, SIDE, Cores

CPUS = frozenset(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else frozenset()
multicore = pytest.mark.skipif(len(CPUS) < 2, reason="needs two cores")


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


def test_without_a_plan_nothing_is_pinned(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    assert placement.apply(CHAIN) is None
    assert child_cores(SIDE) == sorted(CPUS)


@multicore
def test_a_run_reserves_a_core_for_its_chain_and_its_processes_pin_themselves():
    before = os.sched_getaffinity(0)
    policy = os.sched_getscheduler(0)
    with placement.reserve(SIDE) as cores:
        if cores is None:  # every core's chain taken by runs of other tests at this moment
            pytest.skip("no free core")
        assert len(cores.chain) == 1 and cores.chain | cores.side == CPUS and not cores.chain & cores.side
        assert os.environ[ENV] == cores.text()
        assert os.sched_getaffinity(0) == cores.side  # the caller, in its role
        assert child_placed(CHAIN) == (sorted(cores.chain), os.SCHED_BATCH)  # the chain hands over, never preempts
        assert child_placed(SIDE) == (sorted(cores.side), os.SCHED_OTHER)
    assert ENV not in os.environ
    assert os.sched_getaffinity(0) == before and os.sched_getscheduler(0) == policy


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
        if first is None:
            pytest.skip("no free core")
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
        if cores is None:
            pytest.skip("no free core")
        assert (os.sched_getaffinity(0), os.sched_getscheduler(0)) == (cores.chain, os.SCHED_BATCH)
    assert (os.sched_getaffinity(0), os.sched_getscheduler(0)) == before
