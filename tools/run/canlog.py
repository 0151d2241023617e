"""The logger node: every frame on the bus into a standard CAN log (python-can's ``can.Logger``).

The format follows the file's suffix: candump ``.log`` (absolute timestamps, the default), ``.asc``, ``.blf``
and the others python-can writes. The file is flushed every 50 ms, so a crash of any process (this one
included) leaves a log that python-can reads back, short of at most the last 50 ms.
"""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from dbc.node import placement
from dbc.node.lean import node_process
from dbc.node.lifeline import die_with_parent
from dbc.node.runtime import STOP, STOP_GRACE_S, exit_now, install_stop_handlers, node_main, signal_ready, write_json

if TYPE_CHECKING:
    import can

# python-can (and dbc.node.bus, which imports it) only inside the functions: ``python -m tools.run.canlog`` first
# decides whether asammdf may load (only for a .mf4 log, see the end), and that must precede ``import can``.

FLUSH_EVERY_S = 0.05
POLL_S = 0.005  #: how often the logger takes what the bus queued for it [s]
DEEP_BUFFER = 1 << 20  #: a datagram socket's receive buffer that holds a poll's frames many times over [B]
#: the formats the logger writes, flushes every FLUSH_EVERY_S and replay reads back: python-can's SQLite writer
#: cannot be flushed (the logger fails at its first flush), its ".txt" is a printout no reader reads, it writes
#: no gzipped .blf, and its .trc writer drops CAN FD frames, which the secured frames are
LOG_FORMATS = (".log", ".asc", ".blf", ".csv", ".mf4", ".log.gz", ".asc.gz", ".csv.gz")


def check_log_name(name: str) -> None:
    """ConfigError unless ``name`` is a plain file name (no folder: the log goes into the run folder) whose
    suffix is one of ``LOG_FORMATS``; checked before a run starts anything."""
    from dbc.base.errors import ConfigError

    if not name or Path(name).name != name or name in (".", ".."):
        raise ConfigError(f"--log {name!r}: give a file name, without a folder (the log goes into the run folder)")
    if not any(name.lower().endswith(suffix) and len(name) > len(suffix) for suffix in LOG_FORMATS):
        why = next(
            (text for suffix, text in _REFUSED.items() if name.lower().removesuffix(".gz").endswith(suffix)),
            "no CAN log format has that suffix",
        )
        raise ConfigError(f"--log {name!r}: {why}; use one of {', '.join(LOG_FORMATS)}")


#: formats python-can writes that a run's log cannot use, and why
_REFUSED = {
    ".trc": "python-can's .trc writer drops CAN FD frames, and absim's secured frames are CAN FD",
    ".db": "python-can's SQLite writer breaks the logger at its first flush",
}


class FlushingLogger:
    """``can.Logger`` that pushes buffered frames to the file on ``flush()``."""

    def __init__(self, path: Path) -> None:
        import can

        from tools.run.candump import write_batch

        self._write_batch = write_batch
        self.path = path
        self.writer = can.Logger(str(path))
        self._blf = isinstance(self.writer, can.BLFWriter)
        self._candump = type(self.writer) is can.CanutilsLogWriter  # exactly it: a subclass may write otherwise
        self.frames = 0

    def __call__(self, msg: can.Message) -> None:
        self.writer.on_message_received(msg)
        self.frames += 1

    def take(self, frames: list[can.Message]) -> None:
        """Log ``frames``, in order: what calling the logger on each does, in one go for a candump log."""
        if self._candump:
            self._write_batch(self.writer, frames)
        else:
            for msg in frames:
                self.writer.on_message_received(msg)
        self.frames += len(frames)

    def flush(self) -> None:
        # BLF packs frames into compressed containers: write the open one out (python-can does this itself
        # only when a container fills up or on stop)
        if self._blf:
            self.writer._flush()
        self.writer.file.flush()

    def stop(self) -> None:
        self.writer.stop()


def log_bus(
    bus: can.BusABC, logger: FlushingLogger, stop: threading.Event = STOP, poll_s: float | None = POLL_S
) -> None:
    """Record until ``stop`` is set (by default ``STOP``: SIGTERM or SIGINT), then take what is still queued;
    flush the log every ``FLUSH_EVERY_S``.

    Every ``poll_s`` [s] the logger takes what the bus queued for it, and between two polls it sleeps instead of
    waiting on the bus: a node whose frame wakes a waiting logger pays for the wake-up in its send (on another
    core an inter-processor interrupt, dear on a VM: ``dbc.node.placement``), at every frame of every tick. The frames'
    timestamps are the bus's (the bus server's, the kernel's), not the logger's. None: wait for each frame, for a
    datagram bus (udp_multicast) whose socket buffer could not be made deep enough to hold the frames between
    two polls (``_deep_receive_buffer``)."""
    last_flush = time.monotonic()
    drain = getattr(bus, "drain", None)  # ``LocalBus.drain``: every frame queued, without python-can's recv
    while not stop.is_set():
        if poll_s is None:
            if (msg := bus.recv(FLUSH_EVERY_S)) is not None:
                logger(msg)
        elif not stop.wait(poll_s):  # what is queued, written in one go (the in-process segment drains at once)
            logger.take(drain() if drain is not None else list(iter(lambda: bus.recv(0.0), None)))
        if (now := time.monotonic()) - last_flush >= FLUSH_EVERY_S:
            logger.flush()
            last_flush = now
    drain_into(bus, logger)


def drain_into(bus: can.BusABC, logger: FlushingLogger, within_s: float = 1.0) -> None:
    """Frames already queued on the bus are the run's last ones: take them too (for at most ``within_s``,
    since a real bus with other traffic never falls quiet)."""
    end = time.monotonic() + within_s
    while time.monotonic() < end and (msg := bus.recv(0.1)) is not None:
        logger(msg)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    from dbc.node.bus import add_bus_arguments

    ap.add_argument("--log", type=Path, required=True, help="CAN log to write; the suffix picks the format")
    ap.add_argument("--ready-dir", type=Path, default=None, help="folder for the ready signal (absim run)")
    ap.add_argument("--realtime-priority", action="store_true", help="run under SCHED_FIFO, as a real-time run's nodes")
    add_bus_arguments(ap)


def _deep_receive_buffer(bus: can.BusABC, size: int = 8 << 20) -> bool:
    """A bus of datagrams (python-can's udp_multicast, SocketCAN) drops what the socket's receive buffer cannot
    hold while the logger sleeps or waits for a core: give the logger's socket 8 MB (as root beyond the system's
    rmem_max). Whether the buffer holds at least ``DEEP_BUFFER`` now; a stream (the bus server's websocket) or
    a bus with no socket of its own queues without loss: True."""
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None) or getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket) or sock.type == socket.SOCK_STREAM:
        return True
    for option in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        try:
            if option is not None:
                sock.setsockopt(socket.SOL_SOCKET, option, size)
                break
        except OSError:
            continue
    try:
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= DEEP_BUFFER
    except OSError:
        return False


def run(args: argparse.Namespace) -> int:
    from dbc.node.bus import open_bus
    from dbc.node.clock import FIFO_PRIORITY, realtime_priority

    placement.apply(placement.SIDE)  # it takes every frame, but no tick waits for it
    install_stop_handlers(STOP_GRACE_S)
    die_with_parent()  # SIGTERM: the log is closed whole (a BLF's last container written) before the logger exits
    if args.realtime_priority:  # above every ordinary process (a datagram bus drops what a logger that waits for a
        # core cannot take), below the nodes and the bus server: its poll's batch never holds a tick off a core
        realtime_priority(FIFO_PRIORITY - 1)
    logger = FlushingLogger(args.log)
    try:
        with open_bus(args) as bus:
            deep = _deep_receive_buffer(bus)
            signal_ready(args.ready_dir, "logger")
            log_bus(bus, logger, poll_s=POLL_S if deep else None)
    finally:
        logger.stop()
        if args.ready_dir is not None:
            write_json(args.ready_dir / "logger.json", {"frames": logger.frames, "log": str(args.log)})
    return 0


def main(argv: list[str] | None = None) -> int:
    return node_main("python -m tools.run.canlog", __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    node_process()  # the logger's own process, before python-can is imported: asammdf only for a .mf4 log
    exit_now(main())  # no teardown: the log is closed
