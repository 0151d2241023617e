"""Play a CAN log onto a bus with its recorded timing, as can-utils' canplayer or python-can's ``can.player``
(``MessageSync``) do, so that a live ``absim ecu`` can be driven by a recorded drive.

- The schedule is absolute: frame i is due at ``start + (t_i - t_0 - cut) / speed``, where ``cut`` is the
  log time taken out of silences longer than ``max_pause``. A late frame does not push back the ones after
  it, so sleep jitter never adds up to drift.
- Each pass re-reads the file (a log may not fit in memory) and starts the schedule again at its first frame.
- A frame whose timestamp goes back is due with the frame before it, i.e. at once; the first pass reports
  it to the log's ``Problems`` as ``backwards``. Its lateness is not counted in ``max_late_s``.
- Frames of every channel in the log go to the one bus, each as a fresh ``can.Message`` with the log's id,
  flags, dlc and data: the log's channel and timestamp never reach the interface.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import can

from dbc.base.errors import BusError, ConfigError
from dbc.node.runtime import STOP
from tools.replay.logfile import LogFile, Problems

_POLL = 0.1  # longest single sleep [s]: a stop is noticed within this even in a long pause
_SEND_TIMEOUT = 1.0  # [s] a bus that takes no frame for this long is reported rather than waited on for ever


@dataclass(frozen=True)
class PlayOptions:
    speed: float = 1.0  #: playback rate: 2.0 plays twice as fast; > 0
    loop: int = 1  #: passes over the log; 0 = until stopped
    #: a silence longer than this [s of log time] is cut to this (canplayer's -g, MessageSync's skip);
    #: inf keeps every pause, 0 sends the frames back to back
    max_pause: float = 1.0
    include_error_frames: bool = False  #: also send the log's error frames (few interfaces can)

    def __post_init__(self) -> None:
        if not self.speed > 0:  # also refuses nan
            raise ConfigError(f"playback speed must be > 0 (2 plays twice as fast), got {self.speed}")
        if isinstance(self.loop, bool) or not isinstance(self.loop, int) or self.loop < 0:
            raise ConfigError(f"loop count must be a whole number >= 0 (0 = until stopped), got {self.loop!r}")
        if not self.max_pause >= 0:
            raise ConfigError(f"max pause must be >= 0 s (inf keeps every pause), got {self.max_pause}")


class PlayStats(NamedTuple):
    frames: int  #: frames sent, over all passes
    loops: int  #: passes played to the end
    log_seconds: float  #: log time played [s], summed over passes, after the max_pause cuts
    wall_seconds: float  #: time the play took on ``clock`` [s]; about log_seconds / speed
    max_late_s: float  #: how late the worst frame went out against its schedule [s]


class _Pass(NamedTuple):
    sent: int
    log_seconds: float  #: schedule position of the last frame sent [s of log time]
    max_late_s: float
    finished: bool  #: reached the end of the log (not stopped)


def play(
    log: LogFile,
    bus: can.BusABC,
    opts: PlayOptions = PlayOptions(),
    stop: threading.Event = STOP,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
    sign: Callable[[can.Message], can.Message] | None = None,
) -> PlayStats:
    """Send ``log``'s frames on ``bus`` on their recorded schedule (module docstring), ``opts.loop`` times or
    until ``stop`` is set. ``clock`` [s] and ``sleep`` [s] are the time it plays by; ``sign``, if given, turns
    each frame into the one sent (``Codec.authenticate``: SecOC trailers of the tester's own).

    A frame the bus refuses (``can.CanError``) raises BusError naming the frame; what the log cannot read goes
    to ``log.problems``. An empty log plays once, even with ``loop=0``."""
    started = clock()
    frames = loops = 0
    log_seconds = max_late = 0.0
    while not stop.is_set() and (opts.loop == 0 or loops < opts.loop):
        # the first pass reports what the log cannot read; later ones read the same file again, silently
        source = log if loops == 0 else LogFile(log.path, Problems())
        p = _play_pass(source, bus, opts, stop, clock, sleep, loops, sign)
        frames += p.sent
        log_seconds += p.log_seconds
        max_late = max(max_late, p.max_late_s)
        if not p.finished:
            break
        loops += 1
        if p.sent == 0:  # nothing to play: looping until stopped would only re-read the file
            break
    return PlayStats(frames, loops, log_seconds, clock() - started, max_late)


def _play_pass(
    log: LogFile,
    bus: can.BusABC,
    opts: PlayOptions,
    stop: threading.Event,
    clock: Callable[[], float],
    sleep: Callable[[float], None],
    index: int,
    sign: Callable[[can.Message], can.Message] | None,
) -> _Pass:
    sent = 0
    played = max_late = 0.0
    start = base = prev = None  # wall time of the first frame; log time the schedule counts from; last frame's
    for msg, loc in log.messages():
        if msg.is_error_frame and not opts.include_error_frames:
            continue
        t = msg.timestamp
        if start is None:
            start, base, prev = clock(), t, t
        dt = t - prev
        if dt > opts.max_pause:
            base += dt - opts.max_pause
        elif dt < 0:
            base += dt  # due with the frame before
            if index == 0:
                log.problems.add(
                    "backwards", log.where(loc), f"timestamp {-dt:.6f} s before the frame before; sent at once"
                )
        prev = max(prev, t)  # after a frame from the past, the next is measured from the latest before it
        pos = t - base  # schedule position [s of log time]; t - t_0 exactly while nothing is cut
        deadline = start + pos / opts.speed
        while (wait := deadline - clock()) > 0 and not stop.is_set():
            sleep(min(wait, _POLL))
        if stop.is_set():
            return _Pass(sent, played, max_late, False)
        if dt >= 0:
            max_late = max(max_late, clock() - deadline)
        try:
            bus.send(sign(_fresh(msg)) if sign is not None else _fresh(msg), timeout=_SEND_TIMEOUT)
        except can.CanError as e:
            raise BusError(
                f"cannot send frame {sent + 1} of pass {index + 1} ({log.where(loc)}) on {bus.channel_info}: {e}"
            ) from e
        sent += 1
        played = pos
    return _Pass(sent, played, max_late, True)


def _fresh(msg: can.Message) -> can.Message:
    """The frame of ``msg`` alone: no channel, no timestamp, for the interface to stamp as it sends."""
    return can.Message(
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        dlc=msg.dlc,
        data=msg.data,
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
    )


_DEFAULTS = PlayOptions()


def add_play_arguments(ap: argparse.ArgumentParser) -> None:
    """Add ``--speed``, ``--loop`` and ``--max-pause`` to ``ap``; ``options_from`` reads them."""
    g = ap.add_argument_group("playback (the log's own timing)")
    g.add_argument(
        "--speed",
        type=float,
        default=_DEFAULTS.speed,
        metavar="X",
        help=f"playback rate: 2 plays twice as fast, 0.5 at half speed (default: {_DEFAULTS.speed:g})",
    )
    g.add_argument(
        "--loop",
        type=int,
        default=_DEFAULTS.loop,
        metavar="N",
        help=f"play the log N times; 0 = until stopped (default: {_DEFAULTS.loop})",
    )
    g.add_argument(
        "--max-pause",
        type=float,
        default=_DEFAULTS.max_pause,
        metavar="S",
        help=f"cut a silence longer than S seconds of log time to S; inf keeps every pause, 0 sends "
        f"back to back (default: {_DEFAULTS.max_pause:g} s)",
    )


def options_from(args: argparse.Namespace) -> PlayOptions:
    """The PlayOptions of the flags ``add_play_arguments`` added; ConfigError names a bad value."""
    return PlayOptions(speed=args.speed, loop=args.loop, max_pause=args.max_pause)
