"""Real time for the nodes: a deadline ticker that waits on the bus, and lateness figures that keep host
stalls apart from ordinary ticks.

The ticker keeps absolute deadlines (python-can's periodic tasks do the same): tick k is due at
start + k period whatever happened before, so jitter never accumulates into drift; a node that falls behind
catches up as fast as it can. Between deadlines a node does not sleep: it waits on its bus (``wait``), so a
frame is handled, and time-stamped, as it arrives. Linux's default timer slack (50 us) would make every wake
late by that much: the process asks for 1 ns (``precise_timers``), and the last ``SPIN_NS`` before a deadline
are polled.

A shared host stalls a process for 150-300 ms now and then. A tick later than ``STALL_NS`` starts a stall,
and the ticks that catch up after it, until one starts within a period again, belong to that stall:
``Lateness`` gives p50/p99/max and deadline misses of the ordinary ticks, and the stalls beside them, so that
neither hides the other.
"""

from __future__ import annotations

import ctypes
import gc
import os
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

STALL_NS = 20_000_000  #: a tick later than 20 ms is a host stall, not an ordinary late tick
SPIN_NS = 100_000  #: the last 0.1 ms before a deadline are polled, not slept


def precise_timers() -> None:
    """Linux: timer slack of 1 ns for this thread's process, so that timed waits wake on time."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(29, 1)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


#: SCHED_FIFO priority of the real-time processes (the nodes and the bus server): above every ordinary
#: process, far below the kernel's own real-time threads
FIFO_PRIORITY = 10


def realtime_priority(priority: int = FIFO_PRIORITY) -> str:
    """Linux: run this process under SCHED_FIFO at ``priority``, as a real-time task on an ECU test bench
    runs, so that a recorder or a test suite on the same two cores cannot delay a tick (the kernel keeps 5 %
    of every second for the rest: /proc/sys/kernel/sched_rt_runtime_us). Returns what the process got: the
    policy, or why it stays an ordinary process (no permission, another OS)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (OSError, AttributeError) as e:
        return f"normal (no SCHED_FIFO: {e})"


CPU_LATENCY = "/dev/cpu_dma_latency"  #: Linux's PM QoS request for the CPUs' idle exit latency
AWAKE = "CPUs kept from halting when idle"  #: what ``keep_cpus_awake`` says when it holds the request
_awake: list[int] = []  #: the open request of this process, if it made one: it lasts while the file is open


def keep_cpus_awake() -> str:
    """Linux: ask for an idle exit latency of 0 us for as long as this process lives, as real-time test tools
    do (cyclictest): an idle CPU then polls instead of halting. On a virtual machine a halted vCPU gives its core
    back to the host, and the next frame's wake-up waits for the host to run it again and finds its caches cold
    (a real-time run's round trip and lateness: ``benchmarks/bench_bus.py``, docs/figures/speed.md). The cost: the
    CPUs spin while the run lasts. Returns what was got, or why not (no permission: the device is root's)."""
    if _awake:
        return AWAKE
    try:
        fd = os.open(CPU_LATENCY, os.O_WRONLY)
    except OSError as e:
        return f"CPUs may halt when idle (no {CPU_LATENCY}: {e.strerror})"
    try:
        os.write(fd, (0).to_bytes(4, "little", signed=True))  # the request: a binary s32, in us
    except OSError as e:
        os.close(fd)
        return f"CPUs may halt when idle ({CPU_LATENCY}: {e.strerror})"
    _awake.append(fd)
    return AWAKE


def freeze_heap() -> None:
    """Move every object alive into the collector's permanent generation (``gc.freeze``): the full collections
    that a loop's allocations trigger now and then would otherwise walk every object numba, cantools and
    python-can left behind at start-up, in the middle of a tick, long enough to make it late. No collection
    first: at a node's start it finds next to nothing to free (a handful of objects) and walks the whole heap for
    that, tenths of a second on each node's way to ready (``absim run``'s startup_stages_s, ``ready``)."""
    gc.freeze()


LATE_FRAMES = 16  #: frames a tick that is due already takes from the bus before it starts without one


class Ticker:
    """A periodic clock with absolute deadlines; times are integer ns of ``time.perf_counter_ns``."""

    def __init__(self, period_ns: int, start_ns: int | None = None) -> None:
        self.period_ns = period_ns
        self.start_ns = time.perf_counter_ns() if start_ns is None else start_ns
        self.k = 0  #: the next tick
        self.lateness_ns: list[int] = []
        self.released_ns: int | None = None  #: when a frame released the last tick [ns]; None: it came due
        self._released: list[int] = []  #: the first and the last released tick (indices of lateness_ns)

    def due_ns(self) -> int:
        """When the next tick is due [ns, perf_counter]."""
        return self.start_ns + self.k * self.period_ns

    def wait(
        self, bus, handle: Callable[[object], int | None], own: frozenset[int] = frozenset(), releases: bool = False
    ) -> int:
        """Wait until the next tick is due, handing every frame that arrives on ``bus`` meanwhile (but those of
        the ids in ``own``: udp_multicast echoes a node's own frames) to ``handle``; return how late the tick
        starts [ns]. ``releases``: ``handle`` returns None, or the time [ns] the frame released the tick at (a
        task activated by a message's reception): the tick starts at once, before it is due, late by the time
        since its release (``released_ns`` says when, None for a tick that came due)."""
        due = self.due_ns()
        while (left := due - time.perf_counter_ns()) > 0:
            msg = bus.recv((left - SPIN_NS) / 1e9 if left > SPIN_NS else 0.0)
            if msg is not None and msg.arbitration_id not in own:
                if (at := handle(msg)) is not None and releases:
                    return self.mark(at)
        # due already (a node behind its frames): a frame queued meanwhile releases the tick, rather than a tick
        # without it and then a second one with it at once, twice the work while the node is behind
        for _ in range(LATE_FRAMES if releases else 0):
            if (msg := bus.recv(0.0)) is None:
                break
            if msg.arbitration_id not in own and (at := handle(msg)) is not None:
                return self.mark(at)
        return self.mark()

    def mark(self, released_ns: int | None = None) -> int:
        """The next tick starts now, as it came due or released at ``released_ns``: record and return its
        lateness [ns]."""
        self.released_ns = released_ns
        late = time.perf_counter_ns() - (self.due_ns() if released_ns is None else released_ns)
        if released_ns is not None:
            i = len(self.lateness_ns)
            self._released = [self._released[0] if self._released else i, i]
        self.lateness_ns.append(late)
        self.k += 1
        return late

    def while_released(self) -> list[int]:
        """The lateness of the ticks from the first released by a frame to the last [ns] (all of them, if none
        was): a node whose ticks follow a sender's frames, while they come; the ticks it runs on its deadlines
        before the sender starts and after it stops idle, and are never late."""
        if not self._released:
            return self.lateness_ns
        first, last = self._released
        return self.lateness_ns[first : last + 1]

    def shift(self, delay_ns: int) -> None:
        """Move every later deadline by delay_ns (a node aligning its ticks to a sender's); an earlier deadline
        never falls before now."""
        self.start_ns += max(delay_ns, time.perf_counter_ns() - self.due_ns())

    def now_ns(self) -> int:
        """Time since the ticker started [ns]."""
        return time.perf_counter_ns() - self.start_ns


class Lateness(NamedTuple):
    """How late ticks started: ordinary ticks' figures, and the host stalls apart."""

    p50_ms: float
    p99_ms: float
    max_ms: float
    deadline_misses: int  #: ordinary ticks that started a whole period or more late
    ticks: int  #: all ticks
    stalls: int  #: host stalls: ticks later than STALL_NS, with the catch-up after each
    stall_ticks: int  #: ticks that belong to a stall
    stall_max_ms: float  #: the longest stall

    @classmethod
    def of(cls, lateness_ns: list[int] | np.ndarray, period_ns: int) -> Lateness:
        a = np.asarray(lateness_ns, dtype=np.int64)
        stalled, stalls = stall_mask(a, period_ns)
        ordinary = a[~stalled]
        if ordinary.size == 0:
            p50 = p99 = top = 0.0
        else:
            p50, p99 = (float(np.percentile(ordinary, q) / 1e6) for q in (50, 99))
            top = float(ordinary.max() / 1e6)
        return cls(
            p50,
            p99,
            top,
            int(np.count_nonzero(ordinary >= period_ns)),
            int(a.size),
            stalls,
            int(stalled.sum()),
            float(a[stalled].max() / 1e6) if stalled.any() else 0.0,
        )


def stall_mask(a: np.ndarray, period_ns: int) -> tuple[np.ndarray, int]:
    """Which of the durations ``a`` [ns] belong to a host stall, and how many stalls: one longer than STALL_NS
    starts a stall, and those after it belong to it until one is within a period again (the catch-up)."""
    stalled = np.zeros(a.size, dtype=bool)
    stalls = 0
    i = 0
    for start in np.flatnonzero(a > STALL_NS):
        if start < i:
            continue
        stalls += 1
        i = start
        while i < a.size and a[i] >= period_ns:
            stalled[i] = True
            i += 1
    return stalled, stalls


def round_trips_ms(samples_ns: list[int], period_ns: int) -> dict:
    """A round trip's figures [ms] from its durations [ns], in the order the answers came: p50, p99 and max of
    the ordinary ones, the count of all, and the host stalls apart as ``Lateness`` keeps them (an answer later
    than STALL_NS starts one, the answers caught up after it belong to it): a stall of either node holds up
    every answer that crosses it, and the catch-up after it would otherwise be the p99 of a short run."""
    a = np.asarray(samples_ns, dtype=np.int64)
    stalled, stalls = stall_mask(a, period_ns)
    ordinary = a[~stalled].astype(float)
    figures = {"p50_ms": None, "p99_ms": None, "max_ms": None}
    if ordinary.size:
        figures = {
            "p50_ms": float(np.percentile(ordinary, 50) / 1e6),
            "p99_ms": float(np.percentile(ordinary, 99) / 1e6),
            "max_ms": float(ordinary.max() / 1e6),
        }
    return {
        **figures,
        "count": int(a.size),
        "stalls": stalls,
        "stall_answers": int(stalled.sum()),
        "stall_max_ms": float(a[stalled].max() / 1e6) if stalled.any() else 0.0,
    }
