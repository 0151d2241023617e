"""The node shell: what the ECU's and the simulator's processes do around their own app, written once.

A node module (``ecu.node``, ``vehicle_sim.node``) keeps what is its own: its app, its own arguments, its
time loops and what its report says. The shell holds the rest:

* ``add_arguments``: the flags every node takes (``--scenario``, ``--mode``, ``--out``, the SecOC key file,
  ``--fault``, ``--interpreted``, the bus and Rerun flags), around the node's own;
* ``run``: the process's start: stop handlers, the tie to the parent, the scenario, its faults and the SecOC
  keys (``Setup``), the app built (and compiled) before the bus is opened, the timers and the priority;
* ``Shell``, around a node's ``serve``: the send path with the node's frame faults (``send``), what the node
  sent (``TxLog``), the recorder (``record``, ``event``), the ready file (``ready``) and the report
  (``<name>.json``, ``finish``), whose transmit and receive part is ``report``.

A node's files are named for it: ``<name>_trace.csv``, ``<name>.json``, ``<name>.rrd``, ``.<name>.ready``.
"""

from __future__ import annotations

import argparse
import signal
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dbc import secoc
from dbc.base.scenario_file import load_scenario
from dbc.node import placement
from dbc.node.bus import add_bus_arguments, describe, open_bus
from dbc.node.clock import freeze_heap, keep_cpus_awake, precise_timers, realtime_priority
from dbc.node.faults import Fault, SendPath, add_fault_argument, all_faults
from dbc.node.lifeline import die_with_parent
from dbc.node.recorder.handle import HEALTH_EVERY, Recorder
from dbc.node.runtime import STOP_GRACE_S, TxLog, install_stop_handlers, per_id, signal_ready, write_json
from dbc.node.startup import STAGES
from dbc.node.telemetry import RerunOptions, add_rerun_arguments, options_from


@dataclass(frozen=True)
class Node:
    """What names a node process: ``name``, its files and Rerun entities (``"ecu"``: ecu_trace.csv, ecu.json,
    ecu.rrd, .ecu.ready, /ecu/...); ``sender``, its name in the DBC (its messages are those it sends); the
    help of its ``--scenario`` and ``--interpreted``."""

    name: str
    sender: str
    scenario_help: str
    interpreted_help: str


def add_arguments(ap: argparse.ArgumentParser, node: Node, own: Callable[[argparse.ArgumentParser], None]) -> None:
    """The flags of ``node``: the common ones, with ``own`` adding the node's own after ``--out``."""
    ap.add_argument("--scenario", type=Path, default=None, help=node.scenario_help)
    ap.add_argument(
        "--mode", choices=("lockstep", "realtime"), default="lockstep", help="time mode (default: lockstep)"
    )
    ap.add_argument("--out", type=Path, default=None, help=f"folder for {node.name}_trace.csv and {node.name}.json")
    own(ap)
    secoc.add_key_argument(ap)
    add_fault_argument(ap)
    ap.add_argument("--interpreted", action="store_true", help=node.interpreted_help)
    add_bus_arguments(ap)
    add_rerun_arguments(ap)


@dataclass(frozen=True)
class Setup:
    """What a node process starts from: the scenario document and where it came from (for messages), the
    run's faults (the scenario's and ``--fault``'s) and the SecOC keys of ``--key-file``."""

    doc: dict
    origin: str
    faults: tuple[Fault, ...]
    keys: object


@dataclass(frozen=True)
class Launch:
    """How the process serves: the run folder, the time mode, the bus (as the report names it), the node's
    Rerun options and how the process is scheduled (``"normal"`` or what ``realtime_priority`` got)."""

    out: Path | None
    mode: str
    bus_desc: str
    rerun: RerunOptions
    priority: str


#: a node's start: from its arguments and the setup, the app built and a function that serves it on a bus
Start = Callable[[argparse.Namespace, Setup], Callable[[object, Launch], object]]


def run(args: argparse.Namespace, node: Node, start: Start) -> int:
    """The process of ``node``: signals, the scenario, the app (``start``: compiled, or loaded from the
    cache, before the node reports ready), the bus, then the node's serve until it ends or is stopped."""
    STAGES.begin()  # the interpreter's start and the imports: the first stage of the start-up
    install_stop_handlers(STOP_GRACE_S)
    die_with_parent(signal.SIGKILL)  # compiled code may keep any handler from running: no clean stop to wait for
    doc, origin = load_scenario(args.scenario)
    faults = tuple(all_faults(doc, origin, args.fault))
    setup = Setup(doc=doc, origin=origin, faults=faults, keys=secoc.node_keys(args.key_file))
    STAGES.mark("setup")
    serve = start(args, setup)  # marks its own stages (codec, kernels)
    STAGES.mark("app")
    # onto the chain's core once built: the two nodes' imports and compiles do not share one core
    placement.apply(placement.CHAIN)
    precise_timers()
    # real time: the process under SCHED_FIFO, so that no recorder or test suite delays a tick (not lockstep,
    # which runs as fast as it can and would leave the recorders no core)
    priority = f"{realtime_priority()}, {keep_cpus_awake()}" if args.mode == "realtime" else "normal"
    with open_bus(args) as bus:
        STAGES.mark("bus")
        rerun = options_from(args, node.name)
        serve(bus, Launch(out=args.out, mode=args.mode, bus_desc=describe(args), rerun=rerun, priority=priority))
    return 0


class Shell:
    """One node's frames out and records, around its ``serve``. ``tick_s`` [s]: the node's tick,
    which the frame faults' windows count in; ``columns``, ``signals``, ``events``, ``health_every``: the
    recorder's (see ``dbc.node.recorder.handle.Recorder``); ``faults``: the run's faults, of which the frame faults on
    the node's own messages act in ``send``. Creates ``out`` (None: no files)."""

    def __init__(
        self,
        node: Node,
        codec,
        *,
        out: Path | None,
        mode: str,
        tick_s: float,
        columns: tuple[str, ...],
        signals: dict[str, str],
        events: list,
        rerun: RerunOptions,
        faults=(),
        health_every: int = HEALTH_EVERY,
    ) -> None:
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
        self.name, self.codec, self.out = node.name, codec, out
        self.tx = TxLog()
        own = {m.name: m.frame_id for m in codec.db.messages if node.sender in m.senders}
        self.path = SendPath(faults, own, tick_s)
        self.rec = Recorder(
            node.name,
            out / f"{node.name}_trace.csv" if out else None,
            columns,
            rerun,
            codec,
            node.sender,
            mode == "realtime",
            signals=signals,
            events=events,
            tx_counts=self.tx.counts,
            health_every=health_every,
        )
        STAGES.mark("recorder")  # its process started (it gets ready beside the node: its marker says when)
        #: a tick's row (the values of ``columns``) at simulated time t_s [s] and the simulator's tick:
        #: ``record(t_s, tick, row)``; ``record_rows(rows)``: whole records a compiled tick wrote, a few ticks' at
        #: a time (the recorder's own methods: no call between)
        self.record, self.record_rows = self.rec.tick, self.rec.tick_rows

    def event(self, t_s: float, tick: int, level: str, text: str) -> None:
        """A text event (``INFO``, ``WARN``, ``ERROR``) at simulated time t_s [s] and ``tick``."""
        self.rec.event(t_s, tick, level, text)

    def send(self, bus, tick: int, batch: Callable, *args) -> list:
        """Tick ``tick``'s frames, ``batch(*args)``, through the node's frame faults onto ``bus``; returns what
        went out. The alive counters a fault freezes are frozen before ``batch`` encodes them."""
        path = self.path
        for name in path.freeze:
            self.codec.freeze_counter(name, path.frozen(name, tick))
        frames = path.frames(batch(*args), tick)
        self.tx.send(bus, frames)  # what the faults let out is what the node sent
        return frames

    def ready(self) -> None:
        """Keep the collector off what was built so far, then tell ``absim run`` the node is on the bus: the
        collection is start-up, and must not run while the other nodes' first ticks wait on this one."""
        freeze_heap()
        STAGES.mark("ready")
        signal_ready(self.out, self.name)

    def report(self) -> dict:
        """The report's bus part: what the node sent (``tx``), what it received (``rx``, the codec's counts),
        the cores it ran on (``cores``, ``dbc.node.placement``), when its start-up's stages ended (``startup``,
        ``dbc.node.startup``; a process's only) and, with frame faults, what they took off the bus per id
        (``faults_dropped``)."""
        doc = {"tx": self.tx.summary(), "rx": self.codec.counts()._asdict(), "cores": placement.cores()}
        if startup := STAGES.doc():
            doc["startup"] = startup
        if self.path or self.path.freeze:
            doc["faults_dropped"] = per_id(self.path.dropped)
        return doc

    def finish(self, report: dict, t_s: float, tick: int, text: str) -> None:
        """Write ``report`` (``<name>.json``) first, so that it survives whatever closing the other files
        does; then log ``text`` at t_s [s] and ``tick`` and close the recorder (the trace and .rrd complete)."""
        if self.out:
            write_json(self.out / f"{self.name}.json", report)
        self.rec.close(t_s, tick, text)
