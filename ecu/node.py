"""The ECU process: ``absim ecu`` / ``python -m ecu``. Runs until stopped (SIGTERM or Ctrl-C).

Lockstep (the default): the ECU computes on arrival. It collects the simulator's batch for a tick and,
when WheelSpeedFront closes it, decodes the batch at that tick's time (tick x period), runs one tick and
answers with the same tick; BrakeCommand is the last frame of its answer.

Real-time: a tick per period of the wall clock, released by the simulator's wheel-speed frame as it arrives
(a task activated by a cyclic message), or, when no frame comes, on its deadline half a period after the frame
was due; each tick takes the newest valid wheel speed. At the end it reports how late ordinary ticks started
(p50, p99, max: a released tick from the frame's arrival, a timed one from its deadline), the deadline misses
and the host stalls apart.

``--hang-at S``: the fault of an ECU that stops answering without dying. From the first tick at or after
simulated time S the firmware's task neither reads nor sends a frame; the process lives on and stops when
told, and ecu.json says when the task hung (``hung_at_s``).
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from pathlib import Path

from dbc.base.errors import ConfigError
from dbc.base.scenario_file import vehicle_model
from dbc.codec import Codec
from dbc.messages import unwrap_tick
from dbc.node import shell
from dbc.node.bus import LocalBus
from dbc.node.clock import Lateness, Ticker
from dbc.node.runtime import STOP, node_main, stop_reason
from dbc.node.startup import STAGES
from dbc.node.telemetry import RerunOptions
from ecu.app import BLOCK, EcuApp
from ecu.car_app import CarEcuApp
from ecu.diag.nvm import NAME as NVM
from ecu.diag.script import load_script
from ecu.diag.service import Diagnostics
from ecu.scenario import add_firmware_argument, bus_firmware, bus_firmware4

NODE = "ECU"  #: the node in the DBC
SPEC = shell.Node(
    name="ecu",  # its files: ecu_trace.csv, ecu.json, ecu.rrd; its Rerun entities /ecu/...
    sender=NODE,
    scenario_help="scenario file (TOML) with the [ecu] calibration",
    interpreted_help="run the tick's maths interpreted (the same source, for debugging) instead of compiled",
)
#: real time: a tick whose wheel-speed frame is this fraction of a period late runs without it
WATCHDOG = 0.5


def recording(app: EcuApp) -> dict:
    """What the ECU records, by the recorder's names (``dbc.node.recorder.handle.Recorder``, ``dbc.node.shell.Shell``):
    its trace's columns, its Rerun entities, the app's events, and its bus health with each block of the app's
    records (``EcuApp.record_to``: blocks of ``BLOCK``, ``dbc.node.record_layout``)."""
    return {"columns": app.columns, "signals": app.entities, "events": app.events, "health_every": BLOCK}


def _own_arguments(ap: argparse.ArgumentParser) -> None:
    add_firmware_argument(ap)
    ap.add_argument(
        "--hang-at",
        type=float,
        default=None,
        metavar="S",
        help="fault: from simulated time S on, the firmware's task neither reads nor sends a frame "
        "(the process lives on)",
    )
    ap.add_argument(
        "--nvm",
        type=Path,
        default=None,
        metavar="PATH",
        help="the ECU's non-volatile memory (fault memory, security secret; docs/diagnostics.md), read at start-up "
        "and kept up to date (default: ecu_nvm.json in --out; without --out, none)",
    )
    ap.add_argument(
        "--diag",
        type=Path,
        default=None,
        metavar="SCRIPT",
        help="a tester's UDS requests at simulated times (TOML: ecu.diag.script), answered and recorded",
    )


def add_arguments(ap: argparse.ArgumentParser) -> None:
    shell.add_arguments(ap, SPEC, _own_arguments)


def run(args: argparse.Namespace) -> int:
    """The process (``dbc.node.shell.run``): the scenario's calibration and firmware, then ``serve``."""
    return shell.run(args, SPEC, _start)


def _start(args: argparse.Namespace, setup: shell.Setup):
    if args.hang_at is not None and not math.isfinite(args.hang_at):
        raise ConfigError(f"--hang-at {args.hang_at}: not a time")
    car = vehicle_model(setup.doc, setup.origin) == "two-track"
    fw = (bus_firmware4 if car else bus_firmware)(setup.doc, setup.origin, args.firmware)
    codec = Codec.from_file(tick_s=fw.calibration.controller.tick, keys=setup.keys)
    STAGES.mark("codec")  # and the firmware
    # compiled (or loaded from the cache) before ready; a four-wheel car's ECU answers with four pressures
    app = (CarEcuApp if car else EcuApp)(fw, codec, compiled=not args.interpreted)
    STAGES.mark("kernels")
    nvm = args.nvm if args.nvm is not None else (args.out / NVM if args.out is not None else None)
    diag = Diagnostics(app, nvm, script=load_script(args.diag) if args.diag is not None else ())

    def serve_on(bus, launch: shell.Launch) -> dict:
        return serve(
            app,
            bus,
            out=launch.out,
            mode=launch.mode,
            bus_desc=launch.bus_desc,
            rerun=launch.rerun,
            priority=launch.priority,
            hang_at=args.hang_at,
            faults=setup.faults,
            diag=diag,
        )

    return serve_on


def serve(
    app: EcuApp,
    bus,
    out: Path | None,
    mode: str,
    bus_desc: str = "",
    stop: threading.Event | None = None,
    rerun: RerunOptions = RerunOptions(enabled=False),
    priority: str = "normal",
    hang_at: float | None = None,
    faults=(),
    diag: Diagnostics | None = None,
) -> dict:
    """Run the ECU on ``bus`` until ``stop`` is set (by default ``STOP``: SIGTERM or SIGINT); write
    ecu_trace.csv, ecu.json (and ecu.rrd) into ``out``. ``priority`` says how the process is scheduled (for the
    report: the process entry point asks for SCHED_FIFO, a thread of another program never does). ``hang_at``
    [s]: the task hangs from the first simulator tick at or after it (``--hang-at``). ``faults``
    (``dbc.node.faults``): the frame faults on the ECU's own messages act in its send path. ``diag``: the UDS
    server (``ecu.diag``), served beside the tick on its own thread; the node hands it the diagnostic frames."""
    node = shell.Shell(
        SPEC,
        app.codec,
        out=out,
        mode=mode,
        tick_s=app.tick_s,
        rerun=rerun,
        faults=faults,
        **recording(app),
    )
    period = round(app.tick_s * 1e9)
    stats: dict = {"mode": mode, "bus": bus_desc, "tick_s": app.tick_s, "firmware": app.fw.name, "end": "stopped"}
    stop = STOP if stop is None else stop
    hang_tick = math.inf if hang_at is None else math.ceil(hang_at / app.tick_s - 1e-9)
    hung: list[int] = []  #: the tick the task hung at, once it has

    def running() -> bool:
        if hung:  # the task is stuck: nothing more in or out, until the process is told to stop
            stop.wait()
        return not stop.is_set()

    def hangs(tick: int) -> bool:
        if tick < hang_tick:
            return False
        if not hung:
            hung.append(tick)
            stats["hung_at_s"] = tick * app.tick_s
            node.event(tick * app.tick_s, tick, "ERROR", f"ECU task hung at {tick * app.tick_s:.3f} s (--hang-at)")
        return True

    ticker = None
    node.event(0.0, 0, "INFO", f"ECU started ({mode}, {bus_desc}, firmware {app.fw.name})")

    send, lockstep = node.send, mode == "lockstep"
    app.record_to(node.record_rows)  # the records its compiled tick writes, a block at a time
    wall = None if lockstep else node.rec.wall_ns

    def answer(t_ns: int, late_ms: float = 0.0) -> None:
        # the faults' windows in simulated ticks: lockstep's time is the tick's; real time's, the newest wheel speed's
        send(
            bus, t_ns // period if lockstep else max(app.answer_tick, 0), app.step, t_ns, late_ms, wall() if wall else 0
        )
        if diag is not None:
            diag.at_tick(t_ns, late_ms, not lockstep)

    link = diag.start(bus) if diag is not None else None

    node.ready()
    stats["priority"] = priority
    try:
        if mode == "lockstep":
            _lockstep(app, bus, answer, period, running, hangs, link)
        else:
            ticker = Ticker(period)
            _realtime(app, bus, answer, ticker, running, hangs, round(WATCHDOG * period), link)
        stats["end"] = stop_reason() if stop is STOP else "stopped"
    finally:
        if diag is not None:
            diag.stop()
            stats["diagnostics"] = diag.summary()
        app.hand_over()
        if ticker is not None:
            stats["lateness"] = Lateness.of(ticker.while_released(), period)._asdict()  # while the simulator ran
        stats.update(ticks=app.k, commands_clamped=app.clamped, **node.report())
        if app.last is not None:
            stats["last"] = app.last._asdict()
        tick = max(app.answer_tick, 0)
        node.finish(stats, tick * app.tick_s, tick, f"ECU {stats['end']} after {app.k} ticks")
    return stats


def _lockstep(app: EcuApp, bus, answer, period: int, running, hangs, link=None) -> None:
    """Compute on arrival: collect the simulator's batch for a tick and, when WheelSpeedFront closes it, decode
    the batch at that tick's time (tick x period) and answer. On an in-process segment that can deliver
    frames at once (``LocalBus.deliver_to``) the answer is computed within the simulator's send. ``hangs(tick)``:
    whether the task hangs before it answers ``tick``. ``link``: the UDS server's ISO-TP link, which takes the
    diagnostic frames (they bypass the codec)."""
    own = app.codec.ids_sent_by(NODE)
    diag_ids, feed = (link.ids, link.feed) if link is not None else (frozenset(), None)
    front = app.codec.db.get_message_by_name("WheelSpeedFront").frame_id
    batch = []
    last_tick = -1  # unwrapped

    def on_frame(msg) -> None:
        nonlocal last_tick
        if msg.arbitration_id in own:
            return
        if msg.arbitration_id in diag_ids:
            feed(msg)
            return
        tick16 = app.codec.peek_tick(msg) if msg.arbitration_id == front else None
        if tick16 is None:
            batch.append(msg)
            return
        tick = unwrap_tick(last_tick, tick16)
        if hangs(tick):
            batch.clear()
            return
        t_ns = tick * period
        rejected = app.codec.auth_rejections()
        app.receive(msg, t_ns)  # the wheel speed first: only an authentic one moves the clock and asks an answer
        if app.codec.auth_rejections() != rejected:
            return  # forged, replayed or corrupted: its tick is not to be trusted
        last_tick = tick
        for m in batch:
            app.receive(m, t_ns)
        batch.clear()
        answer(t_ns)

    if isinstance(bus, LocalBus):
        bus.deliver_to(on_frame)
        while running():
            time.sleep(0.05)
        return
    while running():
        msg = bus.recv(0.1)
        if msg is not None:
            on_frame(msg)


def _realtime(app: EcuApp, bus, answer, ticker: Ticker, running, hangs, watchdog_ns: int, link=None) -> None:
    """A tick per period, released by the simulator's wheel-speed frame, as a task activated by a cyclic
    message's reception: each valid wheel-speed frame starts a tick at once, and the next is due a period and
    ``watchdog_ns`` after it, when it runs without a new frame (a frame that late, or none, as the firmware's
    timeouts expect). The ticker's deadlines are absolute between releases. Frames are decoded as they arrive, on
    the ECU's own clock (``t_ns``, which never jumps). A released tick's lateness counts from the frame's arrival
    at the node (the time the frame took on the bus, and to wake the node, is in the simulator's round trip), a
    timed one's from its deadline."""
    own = app.codec.ids_sent_by(NODE)
    diag_ids, feed = (link.ids, link.feed) if link is not None else (frozenset(), None)
    period = ticker.period_ns
    t0 = time.perf_counter_ns()

    def handle(msg) -> int | None:
        """Decode ``msg``; a valid wheel-speed frame releases the tick, at its arrival [ns, perf_counter]."""
        if msg.arbitration_id in diag_ids:
            feed(msg)
            return None
        now = time.perf_counter_ns()
        d = app.receive(msg, now - t0)
        return now if d is not None and d.name == "WheelSpeedFront" else None

    while running():
        late = ticker.wait(bus, handle, own, releases=True)
        if ticker.released_ns is not None:  # the next tick: the next frame, or the watchdog
            ticker.shift(ticker.released_ns + period + watchdog_ns - ticker.due_ns())
        if not hangs(app.answer_tick):
            answer(time.perf_counter_ns() - t0, late / 1e6)


def main(argv: list[str] | None = None) -> int:
    return node_main("python -m ecu", __doc__, add_arguments, run, argv)
