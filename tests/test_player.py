"""tools.replay.player on python-can's virtual bus, playing logs python-can itself wrote, on simulated time.

``SimTime``'s sleep advances the simulated clock; before it does, it stamps every frame the receiving bus
has got with the simulated time. The player sends only between sleeps and the virtual bus delivers inside
``send``, so that stamp is the simulated time the frame went out, and the player's schedule can be checked
to 1e-9 s without ever looking at the wall clock.
"""

from __future__ import annotations

import argparse
import math
import threading
import uuid
from pathlib import Path

import can
import pytest

from dbc.base.errors import BusError, ConfigError
from tools.replay.logfile import LogFile, Problems
from tools.replay.player import PlayOptions, PlayStats, add_play_arguments, options_from, play

T0 = 1_700_000_000.0  # [s] absolute start of the logs, as a recorder stamps them
EPS = 1e-9  # [s]


class SimTime:
    """Simulated time [s] for ``play``'s clock and sleep, and what ``rx`` received, stamped with it."""

    def __init__(self, rx: can.BusABC, stop: threading.Event | None = None, stop_after: int | None = None) -> None:
        self.now = 123.25  # anything but 0: the schedule is relative to the clock at the start
        self.rx = rx
        self.got: list[tuple[float, can.Message]] = []  #: (send time [s], frame)
        self.stop, self.stop_after = stop, stop_after

    def clock(self) -> float:
        return self.now

    def sleep(self, d: float) -> None:
        assert d > 0, "the player sleeps only when it has time to wait"
        self.collect()
        if self.stop is not None and len(self.got) >= self.stop_after:
            self.stop.set()
        self.now += d

    def collect(self) -> None:
        while (msg := self.rx.recv(0.0)) is not None:
            self.got.append((self.now, msg))

    def times(self) -> list[float]:
        return [t for t, _ in self.got]


@pytest.fixture
def buses():
    """(player's bus, receiving bus) on a virtual channel of this test's own."""
    channel = f"absim-test-{uuid.uuid4().hex}"
    with (
        can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as tx,
        can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as rx,
    ):
        yield tx, rx


def frames_50() -> list[can.Message]:
    """50 frames over 0.6 s: standard and extended ids, CAN FD (with and without BRS, ESI), a remote frame,
    two frames on one timestamp, and an error frame in the middle."""
    msgs = []
    t = 0.0
    for k in range(50):
        t += 0.0 if k == 21 else 0.0125 if k % 4 else 0.0031  # k=21 shares frame 20's timestamp
        kw: dict = {"arbitration_id": 0x100 + k, "is_extended_id": False, "data": bytes([k, 255 - k, k & 7])}
        if k == 7:
            kw.update(arbitration_id=0x18DAF110, is_extended_id=True, data=bytes(range(8)))
        elif k in (12, 40):
            kw.update(is_fd=True, bitrate_switch=k == 12, error_state_indicator=k == 40, data=bytes(range(k, k + 64)))
        elif k == 30:
            kw.update(is_remote_frame=True, dlc=4, data=b"")
        elif k == 33:
            kw.update(arbitration_id=0, is_error_frame=True, data=bytes(8))
        msgs.append(can.Message(timestamp=T0 + round(t, 6), **kw))
    return msgs


def write_log(path: Path, msgs: list[can.Message]) -> Path:
    with can.Logger(path) as writer:
        for m in msgs:
            writer.on_message_received(m)
    return path


def offsets(msgs: list[can.Message]) -> list[float]:
    """Each frame's time after the first [s], computed as the player's schedule is."""
    return [m.timestamp - msgs[0].timestamp for m in msgs]


def frame(m: can.Message) -> tuple:
    """What of a frame goes on the bus."""
    return (
        m.arbitration_id,
        m.is_extended_id,
        m.is_remote_frame,
        m.is_error_frame,
        m.is_fd,
        m.bitrate_switch,
        m.error_state_indicator,
        m.dlc,
        bytes(m.data),
    )


def read_back(path: Path, error_frames: bool = False) -> list[can.Message]:
    return [m for m, _ in LogFile(path).messages() if error_frames or not m.is_error_frame]


@pytest.mark.parametrize("speed", [1.0, 4.0])
@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_every_frame_goes_out_in_order_on_the_logs_schedule(tmp_path, buses, suffix, speed):
    tx, rx = buses
    written = frames_50()
    path = write_log(tmp_path / f"drive{suffix}", written)
    expected = read_back(path)
    # python-can's writer and reader keep ids, flags and data (a candump remote frame loses its dlc) and
    # the times between frames
    data_frames = [m for m in written if not m.is_error_frame]
    assert [frame(m)[:7] + frame(m)[8:] for m in expected] == [frame(m)[:7] + frame(m)[8:] for m in data_frames]
    assert offsets(expected) == pytest.approx(offsets(data_frames), abs=1e-5)

    sim = SimTime(rx)
    stats = play(LogFile(path), tx, PlayOptions(speed=speed), stop=threading.Event(), clock=sim.clock, sleep=sim.sleep)
    sim.collect()

    assert [frame(m) for _, m in sim.got] == [frame(m) for m in expected]
    assert all(m.channel != "drive" and m.timestamp > T0 for _, m in sim.got)  # stamped by the bus, not the log
    sent = [t - sim.got[0][0] for t in sim.times()]
    assert sent == pytest.approx([o / speed for o in offsets(expected)], abs=EPS)
    span = offsets(expected)[-1]
    assert stats.frames == len(expected) == 49 and stats.loops == 1
    assert stats.log_seconds == pytest.approx(span, abs=EPS)
    assert stats.wall_seconds == pytest.approx(span / speed, abs=EPS)
    assert 0 <= stats.max_late_s <= EPS


def test_plays_on_the_real_clock_by_default(tmp_path, buses):
    """time.perf_counter and time.sleep: every frame arrives (durations are not checked: machines stall)."""
    tx, rx = buses
    path = write_log(tmp_path / "drive.log", frames_50())
    stats = play(LogFile(path), tx, PlayOptions(speed=20.0), stop=threading.Event())
    got = []
    while (msg := rx.recv(0.0)) is not None:
        got.append(msg)
    assert [frame(m) for m in got] == [frame(m) for m in read_back(path)]
    assert stats.frames == 49 and stats.wall_seconds > 0 and stats.max_late_s >= 0


def test_error_frames_go_out_only_when_asked(tmp_path, buses):
    tx, rx = buses
    path = write_log(tmp_path / "drive.log", frames_50())
    sim = SimTime(rx)
    stats = play(
        LogFile(path),
        tx,
        PlayOptions(include_error_frames=True),
        stop=threading.Event(),
        clock=sim.clock,
        sleep=sim.sleep,
    )
    sim.collect()
    assert stats.frames == 50
    assert [frame(m) for _, m in sim.got] == [frame(m) for m in read_back(path, error_frames=True)]
    assert [m.is_error_frame for _, m in sim.got].index(True) == 33


def test_loop_plays_the_log_again_from_the_start_of_its_schedule(tmp_path, buses):
    tx, rx = buses
    path = write_log(tmp_path / "drive.blf", frames_50())
    expected = read_back(path)
    n = len(expected)
    sim = SimTime(rx)
    stats = play(
        LogFile(path), tx, PlayOptions(speed=2.0, loop=3), stop=threading.Event(), clock=sim.clock, sleep=sim.sleep
    )
    sim.collect()

    assert stats.frames == 3 * n and stats.loops == 3
    assert [frame(m) for _, m in sim.got] == [frame(m) for m in expected] * 3
    times = sim.times()
    for k in range(3):
        passed = times[k * n : (k + 1) * n]
        assert [t - passed[0] for t in passed] == pytest.approx([o / 2.0 for o in offsets(expected)], abs=EPS)
        if k:  # the next pass starts as the last one ends
            assert passed[0] == pytest.approx(times[k * n - 1], abs=EPS)
    assert stats.log_seconds == pytest.approx(3 * offsets(expected)[-1], abs=EPS)


def silence_log(path: Path) -> Path:
    """Frames at 0, 0.1, 0.2 s, then 10 s of silence, then 10.2, 10.3 s."""
    ts = (0.0, 0.1, 0.2, 10.2, 10.3)
    return write_log(
        path,
        [
            can.Message(timestamp=T0 + t, arbitration_id=0x10 + k, is_extended_id=False, data=b"\x01")
            for k, t in enumerate(ts)
        ],
    )


@pytest.mark.parametrize(
    ("max_pause", "speed", "sent"),
    [
        (1.0, 1.0, [0.0, 0.1, 0.2, 1.2, 1.3]),  # the default cuts the 10 s to 1 s
        (0.5, 2.0, [0.0, 0.05, 0.1, 0.35, 0.4]),  # the cut is in log time, then played at speed
        (math.inf, 1.0, [0.0, 0.1, 0.2, 10.2, 10.3]),
        (0.0, 1.0, [0.0] * 5),
    ],
)
def test_max_pause_cuts_a_long_silence(tmp_path, buses, max_pause, speed, sent):
    tx, rx = buses
    path = silence_log(tmp_path / "silence.log")
    sim = SimTime(rx)
    stats = play(
        LogFile(path),
        tx,
        PlayOptions(speed=speed, max_pause=max_pause),
        stop=threading.Event(),
        clock=sim.clock,
        sleep=sim.sleep,
    )
    sim.collect()
    assert [t - sim.got[0][0] for t in sim.times()] == pytest.approx(sent, abs=1e-6)  # the log keeps microseconds
    assert stats.frames == 5
    assert stats.log_seconds == pytest.approx(sent[-1] * speed, abs=1e-6)


def test_a_frame_whose_timestamp_goes_back_goes_out_at_once(tmp_path, buses):
    tx, rx = buses
    ts = (0.0, 1.0, 2.0, 1.5, 2.5)
    path = write_log(
        tmp_path / "back.log",
        [can.Message(timestamp=T0 + t, arbitration_id=k, is_extended_id=False) for k, t in enumerate(ts)],
    )
    seen = []
    problems = Problems(report=seen.append)
    sim = SimTime(rx)
    stats = play(
        LogFile(path, problems), tx, PlayOptions(loop=2), stop=threading.Event(), clock=sim.clock, sleep=sim.sleep
    )
    sim.collect()
    assert [t - sim.got[0][0] for t in sim.times()] == pytest.approx([0, 1, 2, 2, 3] + [3, 4, 5, 5, 6], abs=1e-6)
    assert [m.arbitration_id for _, m in sim.got] == [0, 1, 2, 3, 4] * 2
    assert stats.max_late_s <= EPS
    assert problems.counts == {"backwards": 1}  # reported once, not once a pass
    assert seen[0].where.endswith("back.log line 4")


def test_stop_ends_the_play_early_and_counts_what_went_out(tmp_path, buses):
    tx, rx = buses
    path = write_log(tmp_path / "drive.log", frames_50())
    stop = threading.Event()
    sim = SimTime(rx, stop=stop, stop_after=20)
    stats = play(LogFile(path), tx, PlayOptions(), stop=stop, clock=sim.clock, sleep=sim.sleep)
    sim.collect()
    assert 20 <= stats.frames == len(sim.got) < 49
    assert stats.loops == 0
    assert [frame(m) for _, m in sim.got] == [frame(m) for m in read_back(path)[: stats.frames]]


def test_loop_0_plays_until_stopped(tmp_path, buses):
    tx, rx = buses
    path = write_log(tmp_path / "drive.log", frames_50())
    stop = threading.Event()
    sim = SimTime(rx, stop=stop, stop_after=120)
    stats = play(LogFile(path), tx, PlayOptions(loop=0), stop=stop, clock=sim.clock, sleep=sim.sleep)
    sim.collect()
    assert stats.loops == 2 and stats.frames == len(sim.got) >= 120


def test_an_empty_log_plays_once_even_until_stopped(tmp_path, buses):
    tx, rx = buses
    path = tmp_path / "empty.log"
    path.write_text("")
    sim = SimTime(rx)
    assert play(
        LogFile(path), tx, PlayOptions(loop=0), stop=threading.Event(), clock=sim.clock, sleep=sim.sleep
    ) == PlayStats(0, 1, 0.0, 0.0, 0.0)


def test_a_refused_frame_is_a_bus_error_naming_it(tmp_path, buses):
    tx, _ = buses
    path = write_log(tmp_path / "drive.log", frames_50())
    tx.shutdown()
    with pytest.raises(BusError, match=r"frame 1 of pass 1 \(.*drive\.log line 1\)"):
        play(LogFile(path), tx, stop=threading.Event(), clock=lambda: 0.0, sleep=lambda d: None)


@pytest.mark.parametrize(
    "kw",
    [
        {"speed": 0.0},
        {"speed": -1.0},
        {"speed": math.nan},
        {"loop": -1},
        {"loop": 1.5},
        {"max_pause": -0.1},
        {"max_pause": math.nan},
    ],
)
def test_bad_options_are_config_errors(kw):
    with pytest.raises(ConfigError):
        PlayOptions(**kw)


def test_command_line_flags():
    ap = argparse.ArgumentParser()
    add_play_arguments(ap)
    assert options_from(ap.parse_args([])) == PlayOptions()
    assert options_from(ap.parse_args(["--speed", "2", "--loop", "0", "--max-pause", "inf"])) == PlayOptions(
        speed=2.0, loop=0, max_pause=math.inf
    )
    help_text = ap.format_help()
    assert "(default: 1)" in help_text and "(default: 1 s)" in help_text
    with pytest.raises(ConfigError, match="speed"):
        options_from(ap.parse_args(["--speed", "0"]))
