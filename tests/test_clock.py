"""dbc.node.clock: ordinary lateness and host stalls kept apart, on lateness series made up in ns; the ticker's
release by a frame, on a real python-can bus."""

from __future__ import annotations

import os
import time

import can
import numpy as np
import pytest

from dbc.node.clock import STALL_NS, Lateness, Ticker, round_trips_ms

MS = 1_000_000


def test_a_stall_and_its_catch_up_are_counted_apart_from_ordinary_ticks():
    # 1 ms ticks: 200 on time, a 60 ms stall, the catch-up (59, 58, ... 1 ms late), then on time again
    ordinary = [20_000] * 200
    stall = [60 * MS - k * MS for k in range(60)]  # 60 ms down to 1 ms: every one a period or more late
    after = [30_000] * 100
    lat = Lateness.of([*ordinary, *stall, *after], MS)
    assert lat.ticks == 360 and lat.stalls == 1 and lat.stall_ticks == 60
    assert lat.stall_max_ms == pytest.approx(60.0)
    assert lat.deadline_misses == 0 and lat.max_ms == pytest.approx(0.03)  # the ordinary ticks' own figures


def test_late_ticks_short_of_a_stall_are_deadline_misses():
    series = [10_000] * 97 + [2 * MS, 5 * MS, STALL_NS]  # 20 ms exactly is not yet a stall
    lat = Lateness.of(series, MS)
    assert lat.stalls == 0 and lat.deadline_misses == 3 and lat.max_ms == pytest.approx(20.0)


def test_two_stalls_and_no_ticks():
    series = [0] * 10 + [30 * MS, 0] + [0] * 10 + [50 * MS, 40 * MS, 0]
    lat = Lateness.of(series, MS)
    assert (lat.stalls, lat.stall_ticks, lat.stall_max_ms) == (2, 3, pytest.approx(50.0))
    assert Lateness.of([], MS) == Lateness(0.0, 0.0, 0.0, 0, 0, 0, 0, 0.0)


def test_round_trip_figures_keep_a_host_stall_apart():
    """Ordinary answers' p50/p99/max; an answer held 50 ms by a stall and the two caught up after it (still a
    period or more late) are the stall's, the first answer on time again is ordinary."""
    ordinary = [k * 10_000 for k in range(1, 101)]  # 0.01 .. 1.00 ms
    rt = round_trips_ms(ordinary, MS)
    assert rt["count"] == 100 and rt["max_ms"] == pytest.approx(1.0) and rt["stalls"] == 0
    assert rt["p50_ms"] == pytest.approx(0.505) and rt["p99_ms"] == pytest.approx(0.9901)
    held = ordinary[:50] + [50 * MS, 49 * MS, 3 * MS, MS // 2] + ordinary[50:]
    rt = round_trips_ms(held, MS)
    assert (rt["count"], rt["stalls"], rt["stall_answers"]) == (104, 1, 3)
    assert rt["stall_max_ms"] == pytest.approx(50.0) and rt["max_ms"] == pytest.approx(1.0)
    assert rt["p50_ms"] == pytest.approx(np.percentile(ordinary + [MS // 2], 50) / 1e6)
    assert round_trips_ms([], MS) == {
        "p50_ms": None,
        "p99_ms": None,
        "max_ms": None,
        "count": 0,
        "stalls": 0,
        "stall_answers": 0,
        "stall_max_ms": 0.0,
    }


def test_a_real_time_process_keeps_the_cpus_from_halting():
    """``keep_cpus_awake``: the kernel's idle latency request reads 0 us while the process holds it, asked once
    however often it is called; where the device is not writable (not root) the process says why not."""
    import subprocess
    import sys

    from dbc.node.clock import CPU_LATENCY

    code = (
        "import os\nfrom dbc.node.clock import CPU_LATENCY, keep_cpus_awake\n"
        "print(keep_cpus_awake()); print(keep_cpus_awake())\n"
        "print(sum(os.path.realpath(f'/proc/self/fd/{fd}') == CPU_LATENCY for fd in os.listdir('/proc/self/fd')))\n"
        "print(int.from_bytes(open(CPU_LATENCY, 'rb').read(4), 'little', signed=True) if os.path.exists(CPU_LATENCY)"
        " else -1)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    got, again, held, value = res.stdout.split("\n")[:4]
    if not os.access(CPU_LATENCY, os.W_OK):
        assert got == again and got.startswith("CPUs may halt when idle (") and CPU_LATENCY in got
        pytest.skip(f"{CPU_LATENCY} is not writable here")
    assert got == again == "CPUs kept from halting when idle"
    assert int(held) == 1 and int(value) == 0  # one request of its own (0 is also the least any other can hold)


def releasing(seen: list[int], frame_id: int, at_ns: int):
    """A frame handler that notes each frame's id in ``seen``; a frame of ``frame_id`` releases the tick at at_ns."""

    def handle(msg: can.Message) -> int | None:
        seen.append(msg.arbitration_id)
        return at_ns if msg.arbitration_id == frame_id else None

    return handle


def test_a_frame_releases_the_tick_before_it_is_due_and_its_lateness_counts_from_the_release():
    """The ECU's real-time tick (``ecu.node._realtime``): a frame that releases the tick starts it at once, a
    minute before its deadline, on a real python-can bus; a frame that does not release it is only handled."""
    with (
        can.Bus(interface="virtual", channel="clock-release", receive_own_messages=False) as sender,
        can.Bus(interface="virtual", channel="clock-release") as bus,
    ):
        ticker = Ticker(period_ns=60_000_000_000)
        ticker.mark()  # tick 0 at the start; tick 1 due a minute later
        assert ticker.released_ns is None
        sender.send(can.Message(arbitration_id=0x20, data=b"\x00", is_extended_id=False))  # handled, not a release
        sender.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False))
        seen: list[int] = []
        release_at = time.perf_counter_ns()
        handle = releasing(seen, 0x10, release_at)

        late = ticker.wait(bus, handle, releases=True)
        assert seen == [0x20, 0x10] and ticker.k == 2
        assert ticker.released_ns == release_at and 0 <= late == ticker.lateness_ns[-1]
        assert ticker.due_ns() == ticker.start_ns + 2 * ticker.period_ns  # the deadlines stay absolute


def test_a_tick_already_due_is_released_by_a_frame_queued_meanwhile():
    """A node behind its frames (the deadline passed while it worked): the releasing frame already queued starts
    the tick, instead of a tick without it at once and a second with it straight after."""
    with (
        can.Bus(interface="virtual", channel="clock-late", receive_own_messages=False) as sender,
        can.Bus(interface="virtual", channel="clock-late") as bus,
    ):
        ticker = Ticker(period_ns=1_000_000, start_ns=time.perf_counter_ns() - 60_000_000_000)  # due a minute ago
        sender.send(can.Message(arbitration_id=0x20, data=b"\x00", is_extended_id=False))
        sender.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False))
        sender.send(can.Message(arbitration_id=0x30, data=b"\x02", is_extended_id=False))
        seen: list[int] = []
        release_at = time.perf_counter_ns()
        handle = releasing(seen, 0x10, release_at)

        ticker.wait(bus, handle, releases=True)
        assert seen == [0x20, 0x10] and ticker.released_ns == release_at and ticker.k == 1
        ticker.wait(bus, handle)  # no release: the deadline alone, frames left queued
        assert seen == [0x20, 0x10] and ticker.released_ns is None and ticker.k == 2


def test_a_followers_lateness_counts_the_ticks_while_frames_release_them():
    """The ECU's real-time figures: the ticks it idles on its deadlines before the simulator's first frame and
    after its last are left out; between them every tick counts, released or not."""
    ticker = Ticker(period_ns=MS)
    for late, released in ((0, False), (0, False), (3, True), (7, False), (5, True), (0, False)):
        ticker.mark(time.perf_counter_ns() - late * MS if released else None)
    kept = ticker.while_released()
    assert len(kept) == 3 and kept[0] >= 3 * MS and kept[2] >= 5 * MS
    assert Ticker(period_ns=MS).while_released() == []
