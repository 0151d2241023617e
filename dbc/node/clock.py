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


def freeze_heap() -> None:
    """Collect once, then move every object alive into the collector's permanent generation (``gc.freeze``):
    the full collections that a loop's allocations trigger now and then would otherwise walk every object
    numba, cantools and python-can left behind at start-up, for milliseconds, in the middle of a tick."""
    gc.collect()
    gc.freeze()


class Ticker:
    """A periodic clock with absolute deadlines; times are integer ns of ``time.perf_counter_ns``."""

    def __init__(self, period_ns: int, start_ns: int | None = None) -> None:
        self.period_ns = period_ns
        self.start_ns = time.perf_counter_ns() if start_ns is None else start_ns
        self.k = 0  #: the next tick
        self.lateness_ns: list[int] = []
        self.released_ns: int | None = None  #: when a frame released the last tick [ns]; None: it came due

    def due_ns(self) -> int:
        """When the next tick is due [ns, perf_counter]."""
        return self.start_ns + self.k * self.period_ns

    def wait(
        self, bus, handle: Callable, own: frozenset[int] = frozenset(), released: Callable[[], int | None] | None = None
    ) -> int:
        """Wait until the next tick is due, handing every frame that arrives on ``bus`` meanwhile (but those of
        the ids in ``own``: udp_multicast echoes a node's own frames) to ``handle``; return how late the tick
        starts [ns]. ``released``, asked after each frame handled: None, or the time [ns] the frame released the
        tick at (a task activated by a message's reception): the tick starts at once, before it is due, late by
        the time since its release (``released_ns`` says when, None for a tick that came due)."""
        due = self.due_ns()
        while (left := due - time.perf_counter_ns()) > 0:
            msg = bus.recv((left - SPIN_NS) / 1e9 if left > SPIN_NS else 0.0)
            if msg is not None and msg.arbitration_id not in own:
                handle(msg)
                if released is not None and (at := released()) is not None:
                    return self.mark(at)
        return self.mark()

    def mark(self, released_ns: int | None = None) -> int:
        """The next tick starts now, as it came due or released at ``released_ns``: record and return its
        lateness [ns]."""
        self.released_ns = released_ns
        late = time.perf_counter_ns() - (self.due_ns() if released_ns is None else released_ns)
        self.lateness_ns.append(late)
        self.k += 1
        return late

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
        stalled = np.zeros(a.size, dtype=bool)
        stalls = 0
        i = 0
        for start in np.flatnonzero(a > STALL_NS):  # each stall and its catch-up, until a tick is on time again
            if start < i:
                continue
            stalls += 1
            i = start
            while i < a.size and a[i] >= period_ns:
                stalled[i] = True
                i += 1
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


def percentiles_ms(samples_ns: list[int]) -> dict:
    """p50, p99 and max of durations [ns] in ms, with the count (a round trip's figures)."""
    a = np.asarray(samples_ns, dtype=float)
    if a.size == 0:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None, "count": 0}
    return {
        "p50_ms": float(np.percentile(a, 50) / 1e6),
        "p99_ms": float(np.percentile(a, 99) / 1e6),
        "max_ms": float(a.max() / 1e6),
        "count": int(a.size),
    }
