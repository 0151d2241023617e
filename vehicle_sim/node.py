"""The simulator process: ``absim sim`` / ``python -m vehicle_sim``.

Lockstep (the default): the simulator is the time master. It publishes tick k, waits for the ECU's
BrakeCommand carrying tick k (up to --answer-timeout of wall time), then integrates one tick. Once an
answer is missed it stops waiting, runs on with what it has (zero-order hold, then the driver's pressure
after the codec's timeout) and waits again as soon as answers return.

Real-time: the same exchange on the wall clock, one tick per period, never waiting for the ECU.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from dbc.base.errors import ConfigError
from dbc.codec import Codec
from dbc.diagnostics import diagnostic_ids
from dbc.messages import TICK_MODULUS
from dbc.node import shell
from dbc.node.clock import Lateness, Ticker, round_trips_ms
from dbc.node.runtime import STOP, node_main, stop_reason
from dbc.node.startup import STAGES
from dbc.node.telemetry import RerunOptions
from vehicle_sim.answers import Answers
from vehicle_sim.app import SimApp, record_fields
from vehicle_sim.car_record import car_geometry
from vehicle_sim.scenario import sim_scenario

NODE = "VEHICLE_SIM"  #: the node in the DBC
SPEC = shell.Node(
    name="sim",  # its files: sim_trace.csv, sim.json, sim.rrd; its Rerun entities /sim/...
    sender=NODE,
    scenario_help="scenario file (TOML); default: the built-in scenario",
    interpreted_help="integrate with the plant step interpreted (the same source, for debugging) instead of compiled",
)


def _own_arguments(ap: argparse.ArgumentParser) -> None:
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


def add_arguments(ap: argparse.ArgumentParser) -> None:
    shell.add_arguments(ap, SPEC, _own_arguments)


def run(args: argparse.Namespace) -> int:
    """The process (``dbc.node.shell.run``): the scenario, the plant, then ``serve``."""
    return shell.run(args, SPEC, _start)


def _start(args: argparse.Namespace, setup: shell.Setup):
    if not 0 < args.answer_timeout < math.inf:  # nan too: a lockstep wait that never ends, or never waits
        raise ConfigError(f"--answer-timeout {args.answer_timeout}: must be a positive number of seconds")
    sc = sim_scenario(setup.doc, setup.origin)
    codec = Codec.from_file(tick_s=sc.tick, keys=setup.keys)
    STAGES.mark("codec")
    app = SimApp(sc, codec, compiled=not args.interpreted, faults=setup.faults)  # compiles before ready
    STAGES.mark("kernels")

    def serve_on(bus, launch: shell.Launch) -> dict:
        return serve(
            app,
            bus,
            out=launch.out,
            mode=launch.mode,
            answer_timeout=args.answer_timeout,
            bus_desc=launch.bus_desc,
            rerun=launch.rerun,
            start_after=args.start_after,
            priority=launch.priority,
        )

    return serve_on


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
    columns, signals = record_fields(app.scenario)
    node = shell.Shell(
        SPEC,
        app.codec,
        out=out,
        mode=mode,
        tick_s=app.scenario.tick,
        columns=columns,
        signals=signals,
        events=app.events,
        rerun=rerun,
        faults=app.faults,
    )
    node.event(0.0, 0, "INFO", f"simulator started ({mode}, {bus_desc})")
    stats = {"mode": mode, "bus": bus_desc, "answers_missed": 0}
    while not all(Path(f).exists() for f in start_after) and not STOP.is_set():
        time.sleep(0.005)
    STAGES.mark("others")  # the other nodes ready
    node.ready()  # ready means running: the first tick follows at once
    stats["priority"] = priority
    stats["start_unix"] = time.time()  #: when the simulated part began: what came before is start-up
    t_start = time.perf_counter()
    try:
        if mode == "lockstep":
            stats["answers_missed"] = _lockstep(app, bus, node, answer_timeout)
        else:
            stats.update(_realtime(app, bus, node))
    finally:
        reason = "end" if app.done() else stop_reason()
        stats["wall_s"] = time.perf_counter() - t_start  #: wall time of the simulated part [s]
        summary = {
            **stats,
            "end": reason,
            "ticks": app.k,
            "t_end_s": app.t,
            "v_final": app.speed,
            "distance_m": app.distance,
            **({"car": app.car_stats.summary()} if app.car_stats is not None else {}),
            **({"car_geometry": car_geometry(app.scenario.car)} if app.scenario.car is not None else {}),
            "ecu_silent_from_s": app.ecu_silent_from_s(),
            **node.report(),
            "authenticated": app.codec.authenticated,
            "auth_alarms_s": app.auth_alarms,
            "stale_command_ticks": app.stale_command_ticks,
            "events": app.events,
        }
        node.finish(summary, app.t, app.k, f"simulator stopped: {reason} at {app.t:.3f} s, v = {app.speed:.2f} m/s")
    return summary


def _lockstep(app: SimApp, bus, node: shell.Shell, answer_timeout: float) -> int:
    own = app.codec.ids_sent_by(NODE) | diagnostic_ids().all()  # and the ECU's diagnostics: not ours
    answers = Answers(app, node.path)
    send, record = node.send, node.record
    missed, waiting = 0, True
    while not app.done() and not STOP.is_set():
        sent = send(bus, app.k, app.frames)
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
            r = app.advance()
            record(r.t, r.tick, r)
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
        r = app.advance()
        record(r.t, r.tick, r)
    return missed


def _realtime(app: SimApp, bus, node: shell.Shell) -> dict:
    """One tick per period of the wall clock on absolute deadlines, never waiting for the ECU. Between deadlines
    it waits on the bus, so that each BrakeCommand is stamped as it arrives: the round trip is from the
    wheel-speed frame's send to the arrival of the brake command that echoes its tick."""
    own = app.codec.ids_sent_by(NODE) | diagnostic_ids().all()  # and the ECU's diagnostics: not ours
    period = round(app.scenario.tick * 1e9)
    sent: dict[int, int] = {}  #: tick modulo the wire's range -> when its WheelSpeedFront went out [ns]
    round_trips: list[int] = []

    def handle(msg) -> None:
        d = app.receive(msg, app.t_ns())
        # the command that echoes a tick: BrakeCommand, or the four-wheel car's WheelBrakeCommand
        if d is not None and d.name in app.commands and (t_sent := sent.pop(d.tick, None)) is not None:
            round_trips.append(time.perf_counter_ns() - t_sent)

    ticker = Ticker(period)
    ticker.mark()
    send, record = node.send, node.record
    while not app.done() and not STOP.is_set():
        send(bus, app.k, app.frames)
        sent[app.k % TICK_MODULUS] = time.perf_counter_ns()
        if len(sent) > 64:  # an answer that has not come within 64 ticks never will
            del sent[next(iter(sent))]
        ticker.wait(bus, handle, own)
        r = app.advance()
        record(r.t, r.tick, r)  # the row to the recorder (the CSV trace and the telemetry)
    return {
        "lateness": Lateness.of(ticker.lateness_ns, period)._asdict(),
        "round_trip_ms": round_trips_ms(round_trips, period),
        "answers_missed": app.k - len(round_trips),
    }


def main(argv: list[str] | None = None) -> int:
    return node_main("python -m vehicle_sim", __doc__, add_arguments, run, argv)
