"""Replay's brake carry-over: the observer's input over the interval that ends at a wheel-speed sample is the
newest brake-pressure frame before that sample in the file (in an absim log, the command the ECU sent after
the sample before), held from chunk to chunk; a silence of the brake pressure is reported, and the pressure
before it held through it."""

from __future__ import annotations

import math

import numpy as np

from tools.replay.held import Held
from tools.replay.logfile import Frames, Reporter
from tools.replay.signalmap import Channel
from tools.replay.timebase import TickTrack, TimeBase, has_tick


class BrakeCarry:
    """The brake pressure [Pa] in force at each wheel-speed sample of one replay."""

    def __init__(self, channel: Channel, time: TimeBase, report: Reporter) -> None:
        self.channel, self.time, self.report = channel, time, report
        msg = channel.message
        #: the brake frames' ticks, on the tick time base (a brake message without a Tick is not gap-checked there)
        self.track = TickTrack(msg.get_signal_by_name("Tick")) if time.use_tick and has_tick(msg) else None
        self.pressure = Held()
        self.last_time = math.nan  #: time of the last brake frame on the time base [s]

    def gaps(self, frames: Frames, rows: np.ndarray, data: np.ndarray) -> None:
        """Report each brake frame (at ``rows``, payloads ``data``) more than three cycles after the one before."""
        msg = self.channel.message
        if self.time.use_tick:
            if self.track is None:
                return
            times, period = self.track.ticks(data) * self.time.tick_s, self.time.tick_s
        else:
            times, period = frames.t[rows], (msg.cycle_time / 1000.0 if msg.cycle_time else None)
            if period is None and times.size > 1:
                period = float(np.median(np.diff(times)))
        if not times.size or period is None:
            return
        dt = times - np.concatenate(([self.last_time], times[:-1]))
        for i in np.flatnonzero(dt > 3.0 * period):  # nan before the first frame: never a gap
            self.report(
                "gap",
                frames.loc[rows[i]],
                f"{msg.name}: {dt[i]:.4g} s since the frame before (cycle {period:.4g} s); the pressure "
                f"before it was held meanwhile",
            )
        self.last_time = float(times[-1])

    def at(self, frames: Frames, rows: np.ndarray, pb: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """The pressure [Pa] in force at each wheel-speed sample (rows ``samples``), given the brake frames at
        ``rows`` with pressures ``pb`` [Pa]; 0 Pa before the first brake frame, which is reported."""
        if not self.pressure.seen and samples.size:
            first = int(np.searchsorted(samples, rows[0])) if rows.size else samples.size  # samples before it
            if first > 1:  # the very first sample powers up with dt = 0: it needs no input
                self.report(
                    "gap",
                    frames.loc[samples[0]],
                    f"no {self.channel} before the first {first} wheel-speed sample(s): 0 Pa assumed",
                )
        return self.pressure.at(rows, pb, samples)
