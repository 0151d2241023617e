"""The replay driver: one log from file to outputs (``replay_log``), on three threads, with a progress bar.

This thread reads (python-can's readers are Python and set the pace), a worker decodes and writes the
outputs, and ``Replay.stream`` runs the compiled observer on a third, without the GIL. An earlier replay's
outputs are removed first; this one's are written under partial names and renamed when it ends, also when it
stops early (``--strict``, Ctrl-C, SIGTERM), so nothing replayed so far is lost and a SIGKILL leaves nothing
half-written in their place; ``summary.json``, written last, says how it ended (docs/inputs.md).
"""

from __future__ import annotations

import contextlib
import os
import queue
import sys
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
from cantools.database.can import Database

from dbc.base.errors import AbsimError, ConfigError, LogError
from dbc.node.runtime import STOP, partial_name, remove_partials, write_json
from ecu.firmwares.observer_smc import ObserverSmc
from ecu.interface import Firmware
from tools.replay.engine import Replay, ReplayOptions
from tools.replay.logfile import Frames, LogFile
from tools.replay.signalmap import SignalMap
from tools.replay.summary import FrameCount, no_samples, replay_summary
from tools.replay.user_dbc import Leniency

#: what a replay writes into its folder
OUTPUTS = ("summary.json", "replay.rrd", "estimates.csv", "estimates.parquet")


def replay_log(
    log: LogFile,
    fw: ObserverSmc,
    smap: SignalMap,
    db: Database,
    absim: bool,
    opts: ReplayOptions,
    out: Path,
    table: str = "parquet",
    rerun: bool = True,
    progress: bool = False,
    chunk: int = 1 << 16,
    ignored: tuple[Leniency, ...] = (),
    shadow: Firmware | None = None,
) -> dict:
    """Replay ``log`` into ``out`` through the observer of ``fw`` (and, with ``opts.shadow``, the firmware
    ``shadow``, by default ``fw``); returns the summary (also written to out/summary.json, on failure too).
    ``chunk``: frames read at a time; ``ignored``: what a lenient load of the DBC ignored, for the summary."""
    start = time.perf_counter()
    rp = Replay(fw, smap, log, log.problems, opts, db, absim, shadow=shadow)
    clear_outputs(log, out)
    outputs = _Outputs(out, log, rp.columns(), table, rerun)
    count = FrameCount()
    error: str | None = None
    try:
        error = _read(log, rp, outputs, count, chunk, _Progress(log) if progress else None)
    except KeyboardInterrupt:
        error = "interrupted"
        raise
    except BaseException as e:  # recorded in the summary, then the CLI reports it
        error = str(e) if isinstance(e, AbsimError) else f"{type(e).__name__}: {e}"
        raise
    finally:
        if error is None and not rp.samples:
            error = no_samples(log, smap, db, count)
        kept = outputs.close(error, rp)
        summary = replay_summary(
            log=log,
            rp=rp,
            absim=absim,
            opts=opts,
            count=count,
            db=db,
            elapsed=time.perf_counter() - start,
            error=error,
            kept=kept,
            ignored=ignored,
        )
        write_json(out / "summary.json", summary)
    if not rp.samples and error != "interrupted":
        raise LogError(error)
    return summary


def clear_outputs(log: LogFile, out: Path) -> None:
    """Remove an earlier replay's outputs from ``out`` (its summary before the rest), so that none of them is
    ever left beside this one's; ConfigError if the log itself is one of them."""
    if log.path.name in OUTPUTS and log.path.resolve().parent == out.resolve():
        raise ConfigError(
            f"{log.path}: the log is one of the outputs a replay into {out} replaces; choose another --out"
        )
    for name in OUTPUTS:
        (out / name).unlink(missing_ok=True)
    remove_partials(out, OUTPUTS)


def _read(
    log: LogFile, rp: Replay, outputs: _Outputs, count: FrameCount, chunk: int, bar: _Progress | None
) -> str | None:
    """Read ``log`` on this thread and hand its chunks to a worker that replays them into ``outputs``;
    "interrupted" where a stop signal (SIGTERM, Ctrl-C) ended it early, None where it read the log to its end."""
    handoff = _Handoff()
    pool = ThreadPoolExecutor(1, thread_name_prefix="replay")
    worker = pool.submit(_write, rp, handoff, outputs)
    try:
        for frames in log.chunks(chunk):
            count.add(frames)
            handoff.put(frames, worker)
            if STOP.is_set():
                break
            if bar is not None:
                bar.update(count.frames)
        handoff.close(worker)
        worker.result()
        return "interrupted" if STOP.is_set() else None
    finally:
        handoff.close(worker, discard=True)
        pool.shutdown(wait=True)
        if bar is not None:
            bar.done()


def _write(rp: Replay, chunks: Iterable[Frames], outputs: _Outputs) -> None:
    """The worker: each chunk replayed and written, until the chunks end or a stop signal."""
    for cols, status in rp.stream(chunks):
        outputs.write(cols, status)
        if STOP.is_set():  # stopped while the reader was already done: stop here too
            break


class _Outputs:
    """This replay's table and (with ``rerun``) recording, written under partial names and, when it ends, renamed
    into place whole (or removed, where it got no sample)."""

    def __init__(self, out: Path, log: LogFile, columns: tuple[str, ...], table: str, rerun: bool) -> None:
        # pyarrow only here (`absim replay --help` and `--to-bus` need it not), rerun only for a recording
        from tools.replay.table import TableSink

        self.log = log
        self.final = {"table": out / f"estimates.{table}", "recording": out / "replay.rrd" if rerun else None}
        self.recording = None
        if rerun:
            from tools.replay.output import RecordingSink

            self.recording = RecordingSink(partial_name(self.final["recording"]))
        self.table = TableSink(partial_name(self.final["table"]), log.unit, columns, table)
        self.reported = 0  #: the log's problems already in the recording as events

    def write(self, cols: dict[str, np.ndarray], status: dict[str, np.ndarray] | None) -> None:
        """One chunk's samples and logged status, and the problems found since the chunk before as events."""
        self.table.samples(cols)
        rec = self.recording
        if rec is None:
            return
        rec.samples(cols)
        if status is not None:
            rec.status(status)
        t_now = float(cols["t"][-1]) if cols["t"].size else 0.0
        examples = self.log.problems.examples
        for p in examples[self.reported :]:
            rec.event(t_now, "WARN", str(p))
        self.reported = len(examples)

    def close(self, error: str | None, rp: Replay) -> dict[str, Path]:
        """Close both (whichever fails), with ``error`` as the recording's last event; the outputs kept, by key."""
        with contextlib.ExitStack() as closing:
            closing.callback(self.table.close)
            if self.recording is not None:
                closing.callback(self.recording.close)
                if error:
                    self.recording.event(rp.last_row["t"] if rp.last_row else 0.0, "ERROR", f"replay stopped: {error}")
        # what was replayed is kept, whole; a replay that got no sample leaves no empty table or recording
        kept = {}
        for key, path in self.final.items():
            if path is not None and rp.samples:
                os.replace(partial_name(path), path)
                kept[key] = path
            elif path is not None:
                partial_name(path).unlink(missing_ok=True)
        return kept


class _Handoff:
    """Chunks from the reading thread to the worker, at most two waiting; iterating it is the worker's side."""

    _END = object()

    def __init__(self) -> None:
        self.q: queue.Queue = queue.Queue(maxsize=2)
        self.closed = False

    def put(self, item: Frames, worker: Future) -> None:
        while True:
            if worker.done():  # it failed (its error, here) or it was stopped: nothing more to hand over
                worker.result()
                return
            try:
                self.q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def close(self, worker: Future, discard: bool = False) -> None:
        """No more chunks; with discard, drop those still waiting (the replay is stopping on an error)."""
        if self.closed:
            return
        self.closed = True
        if discard:
            with contextlib.suppress(queue.Empty):
                while True:
                    self.q.get_nowait()
        while not worker.done():
            try:
                self.q.put(self._END, timeout=0.1)
                return
            except queue.Full:
                continue

    def __iter__(self) -> Iterator[Frames]:
        while (item := self.q.get()) is not self._END:
            yield item


class _Progress:
    """A one-line progress bar on stderr, redrawn at most every 0.2 s."""

    def __init__(self, log: LogFile) -> None:
        self.log = log
        self.start = self.last = time.perf_counter()

    def update(self, frames: int) -> None:
        now = time.perf_counter()
        if now - self.last < 0.2:
            return
        self.last = now
        f = self.log.progress
        done = f"[{'#' * int(f * 30):<30}] {f:4.0%} " if f is not None else ""
        print(
            f"\r{self.log.path.name} {done}{frames / 1e6:.2f} M frames {now - self.start:.1f} s",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def done(self) -> None:
        print(file=sys.stderr)
