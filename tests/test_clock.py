"""dbc.node.clock: ordinary lateness and host stalls kept apart, on lateness series made up in ns; the ticker's
release by a frame, on a real python-can bus."""

from __future__ import annotations

import time

import can
import pytest

from dbc.node.clock import STALL_NS, Lateness, Ticker, percentiles_ms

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


def test_round_trip_percentiles():
    rt = percentiles_ms([k * 10_000 for k in range(1, 101)])  # 0.01 .. 1.00 ms
    assert rt["count"] == 100 and rt["max_ms"] == pytest.approx(1.0)
    assert rt["p50_ms"] == pytest.approx(0.505) and rt["p99_ms"] == pytest.approx(0.9901)
    assert percentiles_ms([]) == {"p50_ms": None, "p99_ms": None, "max_ms": None, "count": 0}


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
