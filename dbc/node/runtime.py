"""What every node process needs besides its maths: a deadline ticker, a crash-safe trace, clean stops.

Only node modules (``dbc.node.shell``, ``ecu.node``, ``vehicle_sim.node``, ``tools.run.canlog``) use this; the
maths never does.
"""

from __future__ import annotations

import contextlib
import csv
import faulthandler
import glob
import io
import json
import os
import signal
import stat
import threading
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import NoReturn

import numpy as np

from dbc.base.errors import ConfigError


class Trace:
    """A CSV time series, flushed every ``flush_every`` rows so a killed process leaves a readable file
    (at most the last unflushed rows are lost)."""

    def __init__(self, path: Path, columns: list[str], flush_every: int = 50) -> None:
        self.path = path
        self._f = open_fresh(path, "w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(columns)
        self._f.flush()
        self._n = 0
        self._flush_every = flush_every

    def row(self, values) -> None:
        self._w.writerow(values)
        self._n += 1
        if self._n % self._flush_every == 0:
            self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """A trace as columns of floats; a last line cut short by a crash (no newline yet) is dropped, as is any row
    of another length."""
    text = path.read_text()
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    head, _, body = text.partition("\n")
    if not head:
        return {}
    header = next(csv.reader([head]))
    if not body:
        return {name: np.zeros(0) for name in header}
    try:  # numpy's parser, in C: faster than the csv module on a whole trace
        data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, comments=None).reshape(-1, len(header))
    except ValueError:  # a row of another length: row by row
        rows = [r for r in csv.reader(body.splitlines()) if len(r) == len(header)]
        data = np.array(rows, dtype=float) if rows else np.zeros((0, len(header)))
    return {name: data[:, i] for i, name in enumerate(header)}


def write_json(path: Path, doc: dict) -> None:
    """Write JSON atomically: a reader sees the old file or the new one, never half of one."""
    write_text_atomic(path, json.dumps(doc, indent=1) + "\n")


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically: to a temporary name beside it, then renamed."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def partial_name(path: Path) -> Path:
    """Where ``atomic_output`` writes ``path`` until it is complete: a hidden name in the same folder (so the
    rename is atomic), unique to this process, that no reader of ``path`` looks at."""
    return path.with_name(f".{path.name}.{os.getpid()}.partial")


@contextlib.contextmanager
def atomic_output(path: Path) -> Iterator[Path]:
    """Yield a temporary path to write ``path``'s content to; renamed to ``path`` when the block ends, deleted
    if it raises. A failed or killed writer leaves the old file or the new one whole, never half of one (a
    SIGKILL may leave the hidden ``partial_name``, which ``remove_partials`` clears)."""
    tmp = partial_name(path)
    clear_for_output(tmp)  # writers open it by name: whatever stands there (a link) goes first, never followed
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def clear_for_output(path: Path) -> None:
    """Remove what stands at ``path`` (a file, a symbolic link, a FIFO, a socket) so that it is written fresh:
    the link itself goes, never what it points to. ConfigError for a folder there, which is refused, not emptied."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{path}: a folder stands where a file is written; remove it or choose another folder")
    path.unlink(missing_ok=True)


def create_fresh(path: Path, mode: int = 0o644) -> int:
    """A descriptor of a new file at ``path`` (``clear_for_output`` first), opened for writing with O_EXCL and
    O_NOFOLLOW: a link put there meanwhile is refused (FileExistsError), never followed."""
    clear_for_output(path)
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, mode)


def open_fresh(path: Path, mode: str = "w", **kwargs):
    """``open(path, mode)`` on a file made by ``create_fresh`` (``mode`` "w" or "wb")."""
    return os.fdopen(create_fresh(path), mode, **kwargs)


def remove_partials(folder: Path, names: Iterable[str]) -> None:
    """Delete what killed writers left of ``names`` in ``folder`` (``partial_name`` of any process)."""
    for name in names:
        for stale in folder.glob(f".{glob.escape(name)}.*.partial"):
            stale.unlink(missing_ok=True)


def signal_ready(out: Path | None, node: str) -> None:
    """Tell the supervising ``absim run`` that this node is on the bus (a file, so no pipe can block)."""
    if out is not None:
        with open_fresh(out / f".{node}.ready") as f:
            f.write(str(os.getpid()))


#: Set by SIGTERM, SIGINT or SIGHUP: a node's loops check it between ticks and stop at a clean point, so every
#: frame it sent is also in its report and its ``finally`` blocks run to the end.
STOP = threading.Event()
_stopped_by: list[str] = []
_handling: list[int] = []  #: the signal whose handler sets STOP (only the first one does)
#: How long a node may take to stop once told [s]: past it, the process ends (exit 1) with every thread's
#: traceback in its output. ``absim run`` sends SIGKILL 5 s after SIGTERM in any case.
STOP_GRACE_S = 4.0


def install_stop_handlers(grace_s: float | None = None) -> None:
    """SIGTERM, SIGINT and SIGHUP set ``STOP``. With ``grace_s`` [s], the first of them also arms faulthandler's
    exit timer: a thread of the interpreter's own that needs no lock of Python's, so that a stop which blocks
    (a lock, a socket, a wait that never ends) still ends the process, and its output says where it was."""

    def _stop(signum, frame):
        _stopped_by.append(signal.Signals(signum).name)
        # A second signal runs its handler inside the first one's, between two bytecodes, maybe inside
        # STOP.set(), whose lock is not re-entrant: a nested handler that called it too would wait on that lock
        # for ever (a parent's death brings SIGTERM and SIGHUP together). So only the first handler goes on.
        if _handling:
            return
        _handling.append(signum)
        if grace_s is not None:  # armed before anything that takes a lock
            faulthandler.dump_traceback_later(grace_s, exit=True)
        STOP.set()

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, _stop)


def stop_reason() -> str:
    """How the node was told to stop (e.g. ``stopped by SIGTERM``), or ``stopped``."""
    return f"stopped by {_stopped_by[0]}" if _stopped_by else "stopped"


class TxLog:
    """What a node put on the bus: frames per id and a digest of (id, data) in order, so a test can check
    that the CAN log holds every frame, in order, byte for byte. The digest folds the frames in batches of
    ``FOLD_EVERY`` (a CRC over the frames one after the other is the CRC over their concatenation), so that a
    frame costs a count and two appends: a node never changes a frame it sent."""

    FOLD_EVERY = 256  #: frames noted before they are folded into the digest

    def __init__(self) -> None:
        self.counts: dict[int, int] = {}
        self._crc = 0
        self._pending: list[bytes] = []  #: each frame's id (4 bytes, little-endian) and payload, not folded yet
        self._ids: dict[int, bytes] = {}  #: an id's 4 bytes, made once

    def send(self, bus, frames) -> None:
        """Put ``frames`` on ``bus`` in order, each noted as it goes out; in one write where the bus can
        (``send_many``: absim's bus interface)."""
        send_many = getattr(bus, "send_many", None)
        if send_many is not None and len(frames) > 1:
            send_many(frames)
            self.add_all(frames)
            return
        for f in frames:
            bus.send(f)
            self.add(f)

    def add(self, msg) -> None:
        """Note one frame."""
        self.add_all((msg,))

    def add_all(self, frames) -> None:
        """Note each of ``frames``, in order."""
        counts, pending, ids = self.counts, self._pending, self._ids
        for f in frames:
            i = f.arbitration_id
            counts[i] = counts.get(i, 0) + 1
            pending.append(ids.get(i) or ids.setdefault(i, i.to_bytes(4, "little")))
            pending.append(f.data)
        if len(pending) >= 2 * self.FOLD_EVERY:
            self._fold()

    def _fold(self) -> None:
        self._crc = zlib.crc32(b"".join(self._pending), self._crc)
        self._pending.clear()

    def summary(self) -> dict:
        self._fold()
        return {
            "frames": sum(self.counts.values()),
            "per_id": per_id(self.counts),
            "digest": f"{self._crc:08x}",
        }


def per_id(counts: dict[int, int]) -> dict[str, int]:
    """Frame counts by CAN id as a report writes them: ``"0x100"`` -> count, in the order of the ids."""
    return {f"0x{k:03X}": v for k, v in sorted(counts.items())}


def frame_digest(crc: int, frame_id: int, data: bytes) -> int:
    """Running CRC-32 over frames: fold one frame's id and payload into ``crc``."""
    return zlib.crc32(frame_id.to_bytes(4, "little") + data, crc)


def exit_now(status: int) -> NoReturn:
    """End a node's process with ``status`` once ``main`` has returned (its files written and closed, its bus
    shut, its threads joined): its output flushed, then ``os._exit``, without the interpreter's teardown of
    everything numba, cantools and python-can built, which takes tenths of a second at each run's end
    (``absim run``'s end_stages_s)."""
    import sys

    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def node_main(prog: str, doc: str, add_arguments, run, argv: list[str] | None = None) -> int:
    """A node's command line: its arguments, then ``run``; an absim error is one ``error:`` line."""
    import argparse
    import sys

    from dbc.base.errors import AbsimError, one_line

    ap = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    add_arguments(ap)
    args = ap.parse_args(argv)
    try:
        return run(args)
    except AbsimError as e:
        print(f"{prog}: error: {one_line(str(e))}", file=sys.stderr)
        return 1
