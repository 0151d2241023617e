"""The simulator process: ``absim sim`` / ``python -m vehicle_sim``.

Lockstep (the default): the simulator is the time master. It publishes tick k, waits for the ECU's
BrakeCommand carrying tick k (up to --answer-timeout of wall time), then integrates one tick. Once an
answer is missed it stops waiting, runs on with what it has (zero-order hold, then the driver's pressure
after the codec's timeout) and waits again as soon as answers return.

Real-time: the same exchange on the wall clock, one tick per period, never waiting for the ECU.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import time
from pathlib import Path

from dbc import secoc
from dbc.base.errors import ConfigError
from dbc.base.scenario_file import load_scenario
from dbc.codec import Codec
from dbc.messages import TICK_MODULUS
from dbc.node.bus import add_bus_arguments, describe, open_bus
from dbc.node.clock import Lateness, Ticker, freeze_heap, percentiles_ms, precise_timers, realtime_priority
from dbc.node.faults import SendPath, add_fault_argument, all_faults
from dbc.node.lifeline import die_with_parent
from dbc.node.recorder import Recorder
from dbc.node.runtime import (
    STOP,
    STOP_GRACE_S,
    TxLog,
    install_stop_handlers,
    node_main,
    signal_ready,
    stop_reason,
    write_json,
)
from dbc.node.telemetry import RerunOptions, add_rerun_arguments, options_from
from vehicle_sim.answers import Answers
from vehicle_sim.app import SimApp, SimTick
from vehicle_sim.scenario import sim_scenario

NODE = "VEHICLE_SIM"


#: the Rerun entities /sim/<signal>, each an expression over sim_trace.csv's columns (computed by the recorder)
SIGNALS = {
    "z": "z",
    "v": "v",
    "omega": "omega",
    "r_omega": "v + x3",
    "vr": "-x3",
    "slip": "slip",
    "theta": "theta",
    "pb_applied": "pb_applied",
    "pb_source": "source",
    "distance": "distance",
    "accel": "accel",
    "driver_pb": "driver_pb",
}


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--scenario", type=Path, default=None, help="scenario file (TOML); default: the built-in scenario")
    ap.add_argument(
        "--mode", choices=("lockstep", "realtime"), default="lockstep", help="time mode (default: lockstep)"
    )
    ap.add_argument("--out", type=Path, default=None, help="folder for sim_trace.csv and sim.json")
    ap.add_argument(
        "--answer-timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="lockstep: wall seconds to wait for the ECU's answer to a tick (default: 2)",
    )
    ap.add_argument(
        "--start-after",
        type=Path,
        action="append",
        default=[],
        metavar="FILE",
        help="wait until FILE exists before the first tick (absim run: the other nodes' ready files)",
    )
    secoc.add_key_argument(ap)
    add_fault_argument(ap)
    ap.add_argument(
        "--interpreted",
        action="store_true",
        help="integrate with the plant step interpreted (the same source, for debugging) instead of compiled",
    )
    add_bus_arguments(ap)
    add_rerun_arguments(ap)


def run(args: argparse.Namespace) -> int:
    """The process: signals, the scenario, the bus, then ``serve``."""
    install_stop_handlers(STOP_GRACE_S)
    die_with_parent(signal.SIGKILL)  # the compiled plant step may keep any handler from running
    if not 0 < args.answer_timeout < math.inf:  # nan too: a lockstep wait that never ends, or never waits
        raise ConfigError(f"--answer-timeout {args.answer_timeout}: must be a positive number of seconds")
    doc, origin = load_scenario(args.scenario)
    sc = sim_scenario(doc, origin)
    codec = Codec.from_file(tick_s=sc.tick, keys=secoc.node_keys(args.key_file))
    app = SimApp(
        sc, codec, compiled=not args.interpreted, faults=tuple(all_faults(doc, origin, args.fault))
    )  # compiles before ready
    precise_timers()
    # real time: the process under SCHED_FIFO, so that no recorder or test suite delays a tick (not lockstep,
    # which runs as fast as it can and would leave the recorders no core)
    priority = realtime_priority() if args.mode == "realtime" else "normal"
    with open_bus(args) as bus:
        serve(
            app,
            bus,
            args.out,
            args.mode,
            args.answer_timeout,
            describe(args),
            options_from(args, "sim"),
            start_after=args.start_after,
            priority=priority,
        )
    return 0


def serve(
    app: SimApp,
    bus,
    out: Path | None,
    mode: str,
    answer_timeout: float = 2.0,
    bus_desc: str = "",
    rerun: RerunOptions = RerunOptions(enabled=False),
    start_after: list[Path] = (),
    priority: str = "normal",
) -> dict:
    """Run the simulation on ``bus`` to its end; write sim_trace.csv, sim.json (and sim.rrd) into ``out``.
    The first tick waits until every file of ``start_after`` exists (or a stop). ``priority`` says how the
    process is scheduled (the process entry point asks for SCHED_FIFO; a thread of another program never does)."""
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    tx = TxLog()
    path = SendPath(
        app.faults, {m.name: m.frame_id for m in app.codec.db.messages if NODE in m.senders}, app.scenario.tick
    )
    rec = Recorder(
        "sim",
        out / "sim_trace.csv" if out else None,
        SimTick._fields,
        rerun,
        app.codec,
        NODE,
        mode == "realtime",
        signals=SIGNALS,
        events=app.events,
    )
    rec.event(0.0, 0, "INFO", f"simulator started ({mode}, {bus_desc})")
    record = _recorder(rec, tx)
    stats = {"mode": mode, "bus": bus_desc, "answers_missed": 0}
    while not all(Path(f).exists() for f in start_after) and not STOP.is_set():
        time.sleep(0.005)
    signal_ready(out, "sim")  # ready means running: the first tick follows at once
    freeze_heap()
    stats["priority"] = priority
    stats["start_unix"] = time.time()  #: when the simulated part began: what came before is start-up
    t_start = time.perf_counter()
    try:
        if mode == "lockstep":
            stats["answers_missed"] = _lockstep(app, bus, record, tx, answer_timeout, path)
        else:
            stats.update(_realtime(app, bus, record, tx, path))
    finally:
        reason = "end" if app.done() else stop_reason()
        stats["wall_s"] = time.perf_counter() - t_start  #: wall time of the simulated part [s]
        summary = {
            **stats,
            "end": reason,
            "ticks": app.k,
            "t_end_s": app.t,
            "v_final": float(app.x[1]),
            "distance_m": float(app.x[3]),
            "ecu_silent_from_s": app.ecu_silent_from_s(),
            "tx": tx.summary(),
            "rx": dataclasses.asdict(app.codec.counts()),
            "authenticated": app.codec.authenticated,
            "auth_alarms_s": app.auth_alarms,
            "stale_command_ticks": app.stale_command_ticks,
            **(
                {"faults_dropped": {f"0x{k:03X}": v for k, v in sorted(path.dropped.items())}}
                if path or path.freeze
                else {}
            ),
            "events": app.events,
        }
        if out:
            write_json(out / "sim.json", summary)
        rec.close(app.t, app.k, f"simulator stopped: {reason} at {app.t:.3f} s, v = {app.x[1]:.2f} m/s")
    return summary


def _recorder(rec: Recorder, tx: TxLog):
    """What the loops call after each tick: the row to the recorder (the CSV trace and the telemetry)."""

    def record(r: SimTick) -> None:
        rec.tick(r.t, r.tick, r, tx.counts)

    return record


def _send(app: SimApp, bus, tx: TxLog, path: SendPath) -> list:
    """Tick k's frames through the simulator's frame faults onto the bus; returns what went out."""
    for name in path.freeze:
        app.codec.freeze_counter(name, path.frozen(name, app.k))
    frames = path.frames(app.frames(), app.k)
    tx.send(bus, frames)
    return frames


def _lockstep(app: SimApp, bus, record, tx: TxLog, answer_timeout: float, path: SendPath | None = None) -> int:
    own = app.codec.ids_sent_by(NODE)
    path = path if path is not None else SendPath((), {}, app.scenario.tick)
    answers = Answers(app, path)
    missed, waiting = 0, True
    while not app.done() and not STOP.is_set():
        sent = _send(app, bus, tx, path)
        t_ns = app.t_ns()
        heard = app.command
        deadline = time.monotonic() + (answer_timeout if waiting else 0.0)
        if answers.active:  # count the answers' frames, whatever the faults did to them
            expected, arrived = answers.expected(sent), 0
            while arrived < expected:
                msg = bus.recv(max(0.0, deadline - time.monotonic()))
                if msg is None:
                    break
                if msg.arbitration_id not in own:
                    arrived += msg.arbitration_id == answers.brake
                    app.receive(msg, t_ns)
            if arrived < expected:
                missed += 1
            waiting = arrived > 0 or expected == 0 or app.command is not heard
            record(app.advance())
            continue
        while not app.answered():
            msg = bus.recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                break
            if msg.arbitration_id not in own:
                app.receive(msg, t_ns)
        if not app.answered():
            missed += 1
        # Wait for the next answer unless the ECU is silent: once it is heard again (even answering an old
        # tick, late), lockstep resumes; while it is dead, the simulator runs on without waiting.
        waiting = app.command is not heard
        record(app.advance())
    return missed


def _realtime(app: SimApp, bus, record, tx: TxLog, path: SendPath | None = None) -> dict:
    """One tick per period of the wall clock on absolute deadlines, never waiting for the ECU. Between deadlines
    it waits on the bus, so that each BrakeCommand is stamped as it arrives: the round trip is from the
    wheel-speed frame's send to the arrival of the BrakeCommand that echoes its tick."""
    own = app.codec.ids_sent_by(NODE)
    period = round(app.scenario.tick * 1e9)
    sent: dict[int, int] = {}  #: tick modulo the wire's range -> when its WheelSpeedFront went out [ns]
    round_trips: list[int] = []

    def handle(msg) -> None:
        d = app.receive(msg, app.t_ns())
        if d is not None and d.name == "BrakeCommand" and (t_sent := sent.pop(d.tick, None)) is not None:
            round_trips.append(time.perf_counter_ns() - t_sent)

    ticker = Ticker(period)
    ticker.mark()
    path = path if path is not None else SendPath((), {}, app.scenario.tick)
    while not app.done() and not STOP.is_set():
        _send(app, bus, tx, path)
        sent[app.k % TICK_MODULUS] = time.perf_counter_ns()
        if len(sent) > 64:  # an answer that has not come within 64 ticks never will
            del sent[next(iter(sent))]
        ticker.wait(bus, handle, own)
        record(app.advance())
    return {
        "lateness": Lateness.of(ticker.lateness_ns, period)._asdict(),
        "round_trip_ms": percentiles_ms(round_trips),
        "answers_missed": app.k - len(round_trips),
    }


def main(argv: list[str] | None = None) -> int:
    return node_main("python -m vehicle_sim", __doc__, add_arguments, run, argv)
