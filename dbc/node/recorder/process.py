"""The recorder process, ``python -m dbc.node.recorder``: the only process that imports rerun and pyarrow.

It takes a node's records from the rings in the memory they share (``dbc.node.recorder.protocol``) in
batches, writes the trace (what ``dbc.node.runtime.read_trace`` reads) and the .rrd (``send_columns`` per
batch, text logs on ``/<node>/events``) and finishes both on end of file, whether the node closed the pipe or
died: even a SIGKILLed node leaves a complete trace and .rrd up to its last health sample. Last, it writes
``.<node>.recorded`` beside the trace (``dbc.node.recorder.handle.wait_recorded`` waits for it).

The Rerun signals are expressions over the columns (``"vr_hat": "-x3_hat"``), computed on whole batches;
records of tick < 0 (no place on the simulator's timeline yet) go to the trace only. New rejections in the
bus health samples become WARN events.
"""

from __future__ import annotations

import csv
import faulthandler
import io
import json
import mmap
import os
import signal
import sys
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from dbc.node import placement
from dbc.node.record_layout import P_T, P_TICK, P_WALL, PREFIX
from dbc.node.recorder.protocol import (
    CLOSE,
    CONFIG,
    DATA,
    EVENT,
    POLL_S,
    REJECTED,
    RINGS,
    TAKEN,
    WRITTEN,
    Stream,
    slot,
    warn,
)
from dbc.node.startup import process_start_unix
from dbc.node.telemetry import APP_ID, log_event, sim_time_ns, viewer_reachable

#: The recorder sends its batches to Rerun every EMIT_ROWS records or EMIT_S of wall time, whichever comes
#: first: one ``send_columns`` costs about as much whatever its length, so long batches are cheap per record
#: (at a 1 kHz tick a live viewer sees the data a second late, then)
EMIT_ROWS = 1000
EMIT_S = 1.0
TRACE_ROWS, TRACE_S = 500, 0.25  #: the recorder writes the trace every TRACE_ROWS records or TRACE_S [s]
#: From the end of its input (or a SIGTERM), how long the recorder may take to finish its files [s]: past it,
#: it exits with its traceback in its output, so that nothing in Rerun can keep it (and the run's lock) for ever
FINISH_S = 20.0


class Ring:
    """The recorder's side of a ring in the shared memory: ``capacity`` records of ``width`` doubles from
    ``offset`` [B] on, record k in ``slot(k, skew, capacity)``; ``taken`` records so far."""

    def __init__(self, mm: mmap.mmap, offset: int, width: int, capacity: int, skew: int) -> None:
        self.mm, self.offset, self.width, self.capacity, self.skew = mm, offset, width, capacity, skew
        self.taken = 0

    def take(self, upto: int) -> np.ndarray:
        """Records ``taken`` to ``upto`` - 1, copied out (an array of ``width`` columns); ``ValueError`` where
        ``upto`` is no count of this ring (behind what was taken, or more than it holds)."""
        n = upto - self.taken
        if n < 0 or n > self.capacity:
            raise ValueError(f"a ring of {self.capacity} records said to hold {n}")
        if not n:
            return np.empty((0, self.width))
        first = slot(self.taken, self.skew, self.capacity)
        parts = [(first, min(n, self.capacity - first))]
        if n > parts[0][1]:
            parts.append((0, n - parts[0][1]))  # around the end
        out = np.concatenate(
            [np.frombuffer(self.mm, np.float64, k * self.width, self.offset + i * self.width * 8) for i, k in parts]
        ).reshape(-1, self.width)
        self.taken = upto
        return out


class Files:
    """The recorder's side: the node's CSV trace and its Rerun recording."""

    def __init__(self, cfg: dict) -> None:
        self.name = cfg["name"]
        self.columns = cfg["columns"]
        self.fields = cfg["health"]
        self.realtime = cfg["realtime"]
        self.wall_base_ns = int(cfg["wall_base_ns"])
        self.marker = Path(cfg["marker"]) if cfg["marker"] else None
        self.rows = 0
        self.closed = False  #: the node closed the recording (else it died)
        self.last = (0.0, 0)  #: (t [s], tick) of the newest row on the timeline
        #: each rejection's (name, meaning, column in a health sample, after its PREFIX), by the fields' names (a
        #: node without bus health sends none)
        self._reasons = [(r, what, PREFIX + self.fields.index(REJECTED + r)) for r, what in cfg["rejections"]]
        self._rejected = [0] * len(self._reasons)
        self._pending: list[np.ndarray] = []
        self.pending_rows = 0  #: rows waiting for ``emit``
        self._pending_health: list[np.ndarray] = []
        self._said: set[str] = set()
        self._trace_rows: list[np.ndarray] = []  #: rows for the trace, not written yet
        self._trace_n = 0
        self._traced = time.monotonic()  #: when rows last went down to the trace
        self._f = self._csv = None
        if cfg["trace"]:
            import pyarrow as pa
            import pyarrow.csv

            self._f = open(cfg["trace"], "wb")
            header = io.StringIO()
            csv.writer(header).writerow(self.columns)
            self._f.write(header.getvalue().encode())
            self._f.flush()
            # Arrow's writer: the shortest text that reads back as the same double, and faster than the csv
            # module on batches of hundreds of records, slower on a few: hence TRACE_ROWS
            self._schema = pa.schema([(f"c{i}", pa.float64()) for i in range(len(self.columns))])
            self._csv = pyarrow.csv.CSVWriter(
                self._f, self._schema, write_options=pyarrow.csv.WriteOptions(include_header=False)
            )
        self.rr = self.rec = None
        if cfg["rerun"]:
            self._open_rerun(cfg["rerun"])
        self.signals = {sig: compile(expr, f"<signal {sig}>", "eval") for sig, expr in cfg["signals"].items()}
        rings = cfg["rings"]
        width, hwidth = PREFIX + len(self.columns), PREFIX + len(self.fields)
        size = DATA + rings["rows"] * width * 8 + rings["health"] * hwidth * 8
        self._mm = mmap.mmap(rings["fd"], size)
        os.close(rings["fd"])
        self._rows = Ring(self._mm, DATA, width, rings["rows"], rings["skew"])
        self._health = Ring(self._mm, DATA + rings["rows"] * width * 8, hwidth, rings["health"], 0)
        self.ready_unix = time.time()  #: when the files were open and the SDK imported (the marker says it)

    def take(self, rows: int, health: int) -> None:
        """The rings' records up to the node's counts ``rows`` and ``health``: the rows to the trace and the
        telemetry, the samples to the telemetry; then the node may write over their slots."""
        block, hblock = self._rows.take(rows), self._health.take(health)
        TAKEN.pack_into(self._mm, WRITTEN.size, self._rows.taken, self._health.taken)
        if len(block):
            self.on_rows(block)
        if len(hblock):
            self.on_health(hblock)

    def take_last(self) -> None:
        """What the node wrote up to its last counts in the memory: after the end of its input (closed, or
        the node dead), the rows after its last message too."""
        self.take(*WRITTEN.unpack_from(self._mm, 0))

    def _open_rerun(self, opts: dict) -> None:
        try:
            import rerun as rr

            rec = rr.RecordingStream(APP_ID, recording_id=opts["recording_id"])
            sinks = []
            if opts["save"]:
                sinks.append(rr.FileSink(opts["save"]))
            if opts["connect"]:
                if viewer_reachable(opts["connect"]):
                    sinks.append(rr.GrpcSink(opts["connect"]))
                else:
                    warn(
                        self.name,
                        f"no Rerun viewer at {opts['connect']}; recording to {opts['save'] or 'nothing'} only",
                    )
            rec.set_sinks(*sinks)
            self.rr, self.rec = rr, rec
        except Exception as e:  # the trace still gets written
            warn(self.name, f"no Rerun recording ({e})")

    def on_rows(self, block: np.ndarray) -> None:
        if self._f is not None:
            self._trace_rows.append(block[:, PREFIX:])
            self._trace_n += len(block)
        self.rows += len(block)
        if self.rec is not None:
            self._pending.append(block)
            self.pending_rows += len(block)
        on = block[block[:, P_TICK] >= 0]
        if len(on):
            self.last = (float(on[-1, P_T]), int(on[-1, P_TICK]))

    def on_health(self, block: np.ndarray) -> None:
        if self.rec is None:
            return
        block = block[block[:, P_TICK] >= 0]  # before the first tick on the timeline: counted at the next sample
        self._pending_health.append(block)
        for row in block.tolist():
            for i, (reason, what, at) in enumerate(self._reasons):
                n = row[at]
                if n > self._rejected[i]:
                    text = (
                        f"a message timed out ({n:.0f} so far)"
                        if reason == "timeouts"
                        else f"rejected {n - self._rejected[i]:.0f} frame(s): {what} ({n:.0f} so far)"
                    )
                    self.on_event(row[P_T], int(row[P_TICK]), "WARN", text)
                    self._rejected[i] = n

    def on_event(self, t_s: float, tick: int, level: str, text: str) -> None:
        if self.rec is None:
            return
        if tick < 0:
            t_s, tick = 0.0, 0
        try:
            log_event(self.rec, f"/{self.name}/events", t_s, level, text, tick)
        except Exception as e:  # one bad entry must not end the recording
            self._say("event", f"Rerun logging failed: {e}")

    def pending(self) -> bool:
        """Whether something waits for ``emit``."""
        return bool(self._trace_rows or self._pending or self._pending_health)

    def flush_trace(self, force: bool = False) -> None:
        """The trace's rows down to the file once ``TRACE_ROWS`` have come or ``TRACE_S`` has passed (all of
        them with ``force``): the CSV follows the node within a quarter of a second."""
        if not self._trace_rows:
            return
        if not force and self._trace_n < TRACE_ROWS and time.monotonic() - self._traced < TRACE_S:
            return
        import pyarrow as pa

        block = np.concatenate(self._trace_rows)
        self._trace_rows, self._trace_n, self._traced = [], 0, time.monotonic()
        cols = np.ascontiguousarray(block.T)
        self._csv.write_batch(pa.RecordBatch.from_arrays([pa.array(c) for c in cols], schema=self._schema))
        self._f.flush()

    def emit(self) -> None:
        """The trace down to the file, the batches to Rerun."""
        self.flush_trace(force=True)
        rows, self._pending, self.pending_rows = self._pending, [], 0
        health, self._pending_health = self._pending_health, []
        try:
            if rows:
                self._send(np.concatenate(rows), self.signals, dict(zip(self.columns, range(len(self.columns)))))
            if health:
                self._send(
                    np.concatenate(health), {f: f for f in self.fields}, {f: i for i, f in enumerate(self.fields)}
                )
        except Exception as e:  # Rerun's trouble is no reason to stop the trace
            self._say("send", f"Rerun logging failed: {e}")

    def _send(self, block: np.ndarray, signals: Mapping, index: Mapping[str, int]) -> None:
        rr = self.rr
        block = block[block[:, P_TICK] >= 0]
        if not len(block):
            return
        indexes = [
            rr.TimeColumn("sim_time", duration=sim_time_ns(block[:, P_T])),
            rr.TimeColumn("tick", sequence=block[:, P_TICK].astype(np.int64)),
        ]
        if self.realtime:
            wall = (self.wall_base_ns + block[:, P_WALL].astype(np.int64)).astype("datetime64[ns]")
            indexes.append(rr.TimeColumn("wall_time", timestamp=wall))
        values = np.ascontiguousarray(block[:, PREFIX:].T)
        cols = {name: values[i] for name, i in index.items()}
        for sig, expr in signals.items():
            # an expression over whole columns: the node's own code, names checked at its start
            v = cols[expr] if isinstance(expr, str) else eval(expr, {"__builtins__": {}}, cols)
            v = np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=float), (len(block),)))
            self.rec.send_columns(f"/{self.name}/{sig}", indexes=indexes, columns=rr.Scalars.columns(scalars=v))

    def finish(self) -> None:
        """Everything to the files and the files closed, each step whatever the others did; then the marker."""
        try:
            self.emit()
            if self.rec is not None:
                if not self.closed:
                    self.on_event(
                        *self.last,
                        "WARN",
                        f"{self.name}'s recording ends here: the node stopped without closing it (killed?)",
                    )
                self.rec.flush(timeout_sec=5.0)
                self.rec.disconnect()
        except Exception as e:
            warn(self.name, f"could not finish the Rerun recording: {e}")
        try:
            if self._f is not None:
                self._csv.close()
                self._f.close()
        except OSError as e:
            warn(self.name, f"could not finish the trace: {e}")
        if self.marker is not None:
            tmp = self.marker.with_name(self.marker.name + ".tmp")
            doc = {"pid": os.getpid(), "rows": self.rows, "closed": self.closed}
            # the recorder's start-up and end, for absim run's timeline (dbc.node.startup)
            doc.update(start_unix=process_start_unix(), ready_unix=self.ready_unix, finished_unix=time.time())
            tmp.write_text(json.dumps(doc) + "\n")
            os.replace(tmp, self.marker)  # atomically: whoever sees it sees finished files

    def _say(self, key: str, text: str) -> None:
        if key not in self._said:
            self._said.add(key)
            warn(self.name, text)


def main() -> int:
    """The recorder process: the config, then batches until end of file, then the files finished."""

    def stop(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        faulthandler.dump_traceback_later(FINISH_S, exit=True)
        raise SystemExit(0)  # through the finally below: the files are finished all the same

    placement.apply(placement.SIDE)  # off the core of the node's tick, if the run reserved one
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the node stops first and closes the pipe: that ends us
    try:  # an ordinary process, whatever the node runs as: a real-time one (SCHED_FIFO) would compete with it
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.nice(10)  # and a polite one: on two cores the nodes' ticks go first, the recording catches up
    except (OSError, AttributeError):
        pass
    stream = Stream(sys.stdin.fileno())
    os.set_blocking(stream.fd, False)
    while not (first := stream.messages(limit=1)) and not stream.eof:
        if not stream.read():
            time.sleep(POLL_S)
    if not first:
        return 0  # the node went before it said anything
    kind, cfg = first[0]
    if kind != CONFIG:
        raise SystemExit(f"recorder: expected the config first, got message kind {kind}")
    files = Files(cfg)
    try:
        emitted = time.monotonic()
        while True:
            for kind, payload in stream.messages():
                if kind == RINGS:
                    files.take(*payload)
                elif kind == EVENT:
                    files.on_event(*payload)
                elif kind == CLOSE:
                    files.closed = True
            if stream.eof:
                files.take_last()
                break
            files.flush_trace()
            # large batches to Rerun: few, long chunks, whatever the node's flush rate
            if files.pending() and (files.pending_rows >= EMIT_ROWS or time.monotonic() - emitted >= EMIT_S):
                files.emit()
                emitted = time.monotonic()
            if not stream.read():
                time.sleep(POLL_S)
    except ValueError as e:
        warn(files.name, f"recorder: {e}; recording stops here")
    finally:
        faulthandler.dump_traceback_later(FINISH_S, exit=True)
        files.finish()
    return 0
