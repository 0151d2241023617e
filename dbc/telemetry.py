"""Every signal of a node on the Rerun timeline, buffered and sent in columns off the tick's critical path.

A ``rr.log`` call costs tens of microseconds; at 1 kHz with dozens of signals that would eat the tick. The
tick only appends one tuple to a list; a background thread swaps the list out every ``flush_s`` and sends
each signal as one ``rr.send_columns`` chunk. Every entity carries the simulated time (``sim_time``, a
duration timeline) and the simulator's ``tick`` (a sequence), so the simulator's and the ECU's entities
line up exactly; real-time runs add the wall clock (``wall_time``).

Both nodes of a run log into one recording (application id ``absim`` and the recording id ``absim run``
chooses), each to its own sinks: a .rrd file and/or a running viewer. Telemetry never blocks or crashes
the control loop: a viewer that cannot be reached is dropped with a warning and the file sink stays.
"""

from __future__ import annotations

import argparse
import socket
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import rerun as rr

APP_ID = "absim"
LEVELS = {"INFO": rr.TextLogLevel.INFO, "WARN": rr.TextLogLevel.WARN, "ERROR": rr.TextLogLevel.ERROR}


@dataclass(frozen=True)
class RerunOptions:
    recording_id: str | None = None  #: shared by the nodes of a run; None makes a fresh one
    save: Path | None = None  #: this node's .rrd
    connect: str | None = None  #: gRPC URL of a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy
    enabled: bool = True


def add_rerun_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("Rerun")
    g.add_argument("--rerun-recording-id", default=None, metavar="ID", help="recording id shared by the nodes of a run")
    g.add_argument("--rerun-save", type=Path, default=None, metavar="RRD",
                   help="this node's recording (default with --out: OUT/<node>.rrd)")
    g.add_argument("--rerun-connect", default=None, metavar="URL", help="stream live to a running viewer at URL")
    g.add_argument("--no-rerun", action="store_true", help="no Rerun telemetry")


def options_from(args: argparse.Namespace, node: str) -> RerunOptions:
    save = args.rerun_save
    if save is None and getattr(args, "out", None) is not None:
        save = args.out / f"{node}.rrd"
    # with nowhere to send it to, the SDK would hold the whole recording in memory: no telemetry then
    enabled = not args.no_rerun and (save is not None or args.rerun_connect is not None)
    return RerunOptions(args.rerun_recording_id, save, args.rerun_connect, enabled)


def viewer_reachable(url: str, timeout: float = 0.5) -> bool:
    """Whether something listens at the viewer URL's host and port."""
    u = urlparse(url)
    try:
        with socket.create_connection((u.hostname or "127.0.0.1", u.port or 9876), timeout=timeout):
            return True
    except OSError:
        return False


class Telemetry:
    """One node's signals: ``row`` per tick (cheap), ``event`` for text logs, ``close`` at the end."""

    def __init__(self, node: str, fields: Sequence[str], opts: RerunOptions, flush_s: float = 0.1) -> None:
        self.node = node
        self.fields = tuple(fields)
        self.rec = rr.RecordingStream(APP_ID, recording_id=opts.recording_id)
        sinks = []
        if opts.save is not None:
            sinks.append(rr.FileSink(str(opts.save)))
        if opts.connect:
            if viewer_reachable(opts.connect):
                sinks.append(rr.GrpcSink(opts.connect))
            else:
                print(f"{node}: warning: no Rerun viewer at {opts.connect}; recording to {opts.save or 'nothing'} only",
                      file=sys.stderr)
        self.rec.set_sinks(*sinks)
        self._rows: list[tuple] = []
        self._events: list[tuple] = []
        self._lock = threading.Lock()  # uncontended but for the swap every flush_s: ~0.1 us a tick
        self._flush_s = flush_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"{node}-rerun", daemon=True)
        self._thread.start()

    def row(self, t_s: float, tick: int, values: Sequence[float], wall_ns: int | None = None) -> None:
        """One tick's values, in the order of ``fields``; t_s is simulated time [s]."""
        with self._lock:
            self._rows.append((t_s, tick, wall_ns, values))

    def event(self, t_s: float, tick: int, level: str, text: str) -> None:
        """A text log entry (mode change, fault, fallback, start, stop) at simulated time t_s [s]."""
        with self._lock:
            self._events.append((t_s, tick, level, text))

    def _loop(self) -> None:
        while not self._stop.wait(self._flush_s):
            self._flush()

    def _flush(self) -> None:
        with self._lock:  # the tick waits at most for these two swaps, never for the sending
            rows, self._rows = self._rows, []
            events, self._events = self._events, []
        try:
            if rows:
                self._send_rows(rows)
            for t_s, tick, level, text in events:
                self.rec.set_time("sim_time", duration=sim_time_ns(np.array([t_s]))[0])
                self.rec.set_time("tick", sequence=tick)
                self.rec.log(f"/{self.node}/events", rr.TextLog(text, level=LEVELS.get(level, rr.TextLogLevel.INFO)))
            # down to the file now, so a node killed at any moment leaves all but the last flush_s recorded
            self.rec.flush(timeout_sec=1.0)
        except Exception as e:  # telemetry must never take the node down
            print(f"{self.node}: warning: Rerun logging failed: {e}", file=sys.stderr)

    def _send_rows(self, rows: list[tuple]) -> None:
        t = sim_time_ns(np.fromiter((r[0] for r in rows), float, len(rows)))
        ticks = np.fromiter((r[1] for r in rows), np.int64, len(rows))
        indexes = [rr.TimeColumn("sim_time", duration=t), rr.TimeColumn("tick", sequence=ticks)]
        if rows[0][2] is not None:
            indexes.append(rr.TimeColumn("wall_time", timestamp=np.array([r[2] for r in rows], dtype="datetime64[ns]")))
        values = np.array([r[3] for r in rows], dtype=float)
        for i, name in enumerate(self.fields):
            self.rec.send_columns(f"/{self.node}/{name}", indexes=indexes, columns=rr.Scalars.columns(scalars=values[:, i]))

    def close(self) -> None:
        """Send what is buffered and close the sinks (the .rrd is complete after this)."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._flush()
        self.rec.flush(timeout_sec=5.0)
        self.rec.disconnect()


def sim_time_ns(t_s: np.ndarray) -> np.ndarray:
    """Simulated times [s] as whole nanoseconds, so tick k sits at exactly k x period on the timeline."""
    return np.round(t_s * 1e9).astype("timedelta64[ns]")


def wall_ns() -> int:
    """Wall-clock time [ns since the epoch] for the ``wall_time`` timeline."""
    return time.time_ns()


class BusHealth:
    """A node's view of the bus as telemetry: frames sent per message, frames accepted per message, and
    the rejected ones by reason, cumulative; ``rejections`` tells what was newly rejected, as it happens."""

    REASONS = (("crc", "bad CRC"), ("counter", "unexpected alive counter"), ("length", "wrong length"),
               ("unknown_id", "unknown id"), ("timeouts", "message timeout"))

    def __init__(self, codec, node: str) -> None:
        self.codec = codec
        msgs = codec.db.messages
        self.sent = [(m.name, m.frame_id) for m in msgs if node in m.senders]
        self.received = [m.name for m in msgs if node not in m.senders]
        self.fields = [f"bus/tx/{n}" for n, _ in self.sent] + [f"bus/rx/{n}" for n in self.received] + \
            [f"bus/rejected/{r}" for r, _ in self.REASONS]
        self._last = {r: 0 for r, _ in self.REASONS}

    def values(self, tx_counts: dict[int, int]) -> list[float]:
        total = self.codec.counts()
        return [*(tx_counts.get(i, 0) for _, i in self.sent), *(self.codec.counts(n).accepted for n in self.received),
                *(getattr(total, r) for r, _ in self.REASONS)]

    def rejections(self) -> list[str]:
        total = self.codec.counts()
        out = []
        for r, text in self.REASONS:
            n = getattr(total, r)
            if n > self._last[r]:
                out.append(f"rejected {n - self._last[r]} frame(s): {text} ({n} so far)" if r != "timeouts"
                           else f"a message timed out ({n} so far)")
                self._last[r] = n
        return out


class NodeTelemetry:
    """What a node streams each tick: its signals with the bus health after them, the rejections and the
    node's own events (``events``, a list the node's app appends (t, level, text) to) as text logs."""

    def __init__(self, name: str, signals: Sequence[str], codec, dbc_node: str, events: list, opts: RerunOptions,
                 realtime: bool) -> None:
        self.health = BusHealth(codec, dbc_node)
        self.tel = Telemetry(name, [*signals, *self.health.fields], opts)
        self.realtime = realtime
        self._events = events
        self._seen = 0

    def tick(self, t_s: float, tick: int, values: Sequence[float], tx_counts: dict[int, int]) -> None:
        self.tel.row(t_s, tick, (*values, *self.health.values(tx_counts)), wall_ns() if self.realtime else None)
        for text in self.health.rejections():
            self.tel.event(t_s, tick, "WARN", text)
        for _, level, text in self._events[self._seen:]:
            self.tel.event(t_s, tick, level, text)
        self._seen = len(self._events)

    def event(self, t_s: float, tick: int, level: str, text: str) -> None:
        self.tel.event(t_s, tick, level, text)

    def close(self, t_s: float, tick: int, text: str) -> None:
        self.tel.event(t_s, tick, "INFO", text)
        self.tel.close()
