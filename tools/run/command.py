"""``absim run``: a braking run end to end, each node a process of its own on a real CAN bus.

With no bus flags the bus is absim's bus server (``tools.run.bus_server``) bound to 127.0.0.1 on a free port, which
relays python-can-remote's frames between the nodes (reliable and ordered, like a CAN segment; no root, no kernel CAN),
and which the run starts and stops. With python-can's flags (``-i socketcan -c vcan0``, ``-i udp_multicast -c
239.74.163.2``, ...) the nodes use that bus instead. ``--in-process`` runs the simulator, the ECU and the logger as
threads of one process on an in-process CAN segment (``dbc.node.bus.LocalBus``), frames still packed and checked by the
DBC codec.

Teardown: when the simulator ends (the vehicle stopped, or the scenario's time is up) the ECU, the logger
and the server are stopped in that order, each with SIGTERM, then SIGKILL after 5 s. Ctrl-C, SIGTERM and
SIGHUP do the same (``tools.run.signals``). If the logger or the bus dies the run stops at once. If the ECU
dies, or stops answering while it lives (hangs), the run goes on, as a car does: the simulator falls back to
the driver's pressure, and the summary and the exit status say so. Every process of the run dies with it,
even after a SIGKILL (``dbc.node.lifeline``), and holds the run folder's lock while it lives (``tools.run.lock``):
a second run into the same folder fails at once.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from dbc.base.errors import NodeError
from dbc.node import placement
from dbc.node.bus import add_bus_arguments
from dbc.node.faults import add_fault_argument
from dbc.node.runtime import write_json
from dbc.node.startup import Stages
from ecu.diag.nvm import NAME as NVM
from ecu.diag.nvm import check_path as check_nvm
from ecu.diag.script import load_script
from ecu.scenario import add_firmware_argument
from tools.run import folder, recording, report, timeline
from tools.run import lock as run_lock
from tools.run.in_process import InProcessNodes
from tools.run.outcome import EcuEnd, silent_ecu
from tools.run.plan import RunPlan, plan_run
from tools.run.processes import READY_TIMEOUT_S, NodeProcesses
from tools.run.signals import RUN_SIGNALS

END_TIMEOUT_S = 60.0  #: the longest the plot may take at the end [s]


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser(
        "run",
        help="a braking run end to end: bus, logger, simulator and ECU as separate processes",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "scenario",
        nargs="?",
        type=Path,
        default=None,
        metavar="SCENARIO",
        help="scenario file (TOML); default: the built-in scenario (the paper's observer run)",
    )
    ap.add_argument("--out", type=Path, default=Path("runs/default"), help="run folder (default: runs/default)")
    add_firmware_argument(ap, "the ECU's firmware")
    ap.add_argument(
        "--mode", choices=("lockstep", "realtime"), default="lockstep", help="time mode (default: lockstep)"
    )
    ap.add_argument(
        "--in-process", action="store_true", help="all nodes as threads of this process on an in-process CAN segment"
    )
    ap.add_argument(
        "--no-limit",
        action="store_true",
        help="run even where the run's estimated outputs (2 GiB) or wall clock (1 h) are above the limit",
    )
    ap.add_argument(
        "--log",
        default="can.log",
        metavar="NAME",
        help="CAN log file in the run folder; .log (candump, default), .asc, .blf, .csv, .mf4 or .gz of a text format",
    )
    ap.add_argument(
        "--interpreted",
        action="store_true",
        help="the ECU's tick and the plant interpreted (the same source, for debugging) instead of compiled",
    )
    ap.add_argument(
        "--key-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="the SecOC keys (absim keygen writes a key file); default: new keys for this run, in DIR/secoc.key",
    )
    add_fault_argument(ap)
    g = ap.add_argument_group("Rerun (the recording is always saved as DIR/run.rrd)")
    g.add_argument(
        "--rerun-connect",
        default=None,
        metavar="URL",
        help="also stream live to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    g.add_argument(
        "--rerun-spawn", action="store_true", help="start a viewer (where a display exists) and stream to it"
    )
    g = ap.add_argument_group("faults")
    g.add_argument(
        "--ecu-hang-at",
        type=float,
        default=None,
        metavar="S",
        help="the ECU stops answering without dying from simulated time S on (absim ecu --hang-at)",
    )
    ap.add_argument(
        "--diag",
        type=Path,
        default=None,
        metavar="SCRIPT",
        help="a tester's UDS requests at simulated times (TOML, docs/diagnostics.md), answered by the ECU and recorded",
    )
    ap.add_argument(
        "--nvm",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"the ECU's NVM file (fault memory, security secret; default {NVM} in --out): a run that names the "
        "file an earlier run left goes on from its fault memory",
    )
    add_bus_arguments(ap)
    ap.set_defaults(handler=_run)


@dataclass(frozen=True)
class Run:
    """A run under way, as the steps after its plan need it."""

    out: Path  #: the run folder
    log: Path  #: the CAN log, in ``out``
    mode: str  #: lockstep or realtime
    rerun_id: str  #: the recording's id, shared by every node's .rrd
    connect: str | None  #: the live viewer's URL, if any
    t_start: float  #: when the command started (``time.time()``) [s]
    nvm: Path  #: the ECU's NVM file (--nvm, or in ``out``)
    stages: Stages  #: the command's stages, for the timeline (``tools.run.timeline``)


def _run(args: argparse.Namespace) -> int:
    """The command: under its signals (``tools.run.signals``), the run checked whole (``tools.run.plan``) before
    anything starts, then the run folder locked and cleared, then the run."""
    t_start = time.time()
    stages = Stages()
    stages.begin()
    with RUN_SIGNALS.installed():
        plan = plan_run(args)
        if args.diag is not None:
            load_script(args.diag)  # a bad script fails here, before anything starts
        check_nvm(args.nvm or args.out / NVM)
        with run_lock.hold(args.out):  # before anything in it is touched: a second run fails here
            key_file = folder.prepare(args.out, args.log, plan.keys, args.key_file)
            stages.mark("planned")
            return _run_planned(args, plan, key_file, t_start, stages)


def _run_planned(args: argparse.Namespace, plan: RunPlan, key_file: Path, t_start: float, stages: Stages) -> int:
    """The nodes run, then the run's outputs and what the command says of it; its exit status. An interrupted or
    failed run still writes its summary and recording before the exception goes on."""
    nvm = args.nvm or args.out / NVM
    run = Run(args.out, args.out / args.log, args.mode, f"absim-{uuid.uuid4()}", _viewer(args), t_start, nvm, stages)
    # a core of its own for the nodes' chain while they run (dbc.node.placement), lockstep or real time; in-process
    # this thread is the chain. Else this thread stays on every core, so that the nodes it starts import and
    # compile on all of them (each moves to the chain's core once built), and its layout thread imports beside it
    role = placement.CHAIN if args.in_process else None
    with placement.reserve(role):
        layout = _start_layout(run, args.in_process)
        nodes = _nodes(args, plan, key_file, run)
        try:
            ecu = nodes.run()
        except (KeyboardInterrupt, NodeError) as e:
            RUN_SIGNALS.shield()
            _record_stopped(run, plan, nodes, layout, e)
            raise
    RUN_SIGNALS.shield()  # the run is over: a signal now waits for its outputs
    ecu = _judged(ecu, run.out, plan)
    summary = _finish(run, plan, nodes.bus, ecu, layout)
    _print_figures(run, summary)
    _print_warnings(summary)
    return _exit_status(ecu)


def _nodes(args: argparse.Namespace, plan: RunPlan, key_file: Path, run: Run) -> NodeProcesses | InProcessNodes:
    """The run's nodes: threads of this process (--in-process), else processes of their own."""
    if args.in_process:
        return InProcessNodes(
            plan.sim,
            plan.ecu,
            run.out,
            run.log,
            run.mode,
            run.rerun_id,
            run.connect,
            hang_at=args.ecu_hang_at,
            faults=plan.faults,
            diag_script=load_script(args.diag) if args.diag is not None else (),
            nvm=run.nvm,
        )
    node_argv = [
        "--key-file",
        str(key_file),
        "--rerun-recording-id",
        run.rerun_id,
        *(["--rerun-connect", run.connect] if run.connect else []),
    ]
    return NodeProcesses(args, run.out, run.log, node_argv, injector=plan.bus_faults, stages=run.stages)


def _judged(ecu: EcuEnd, out: Path, plan: RunPlan) -> EcuEnd:
    """An ECU the simulator stopped hearing, told apart by its own report (ecu.json, written as it stopped): hung,
    or alive with its commands lost on the way (``tools.run.outcome.silent_ecu``)."""
    if ecu.hung_at_s is None:
        return ecu
    brake_id = plan.ecu.codec.db.get_message_by_name("BrakeCommand").frame_id
    tick = plan.firmware.calibration.controller.tick
    return silent_ecu(ecu.hung_at_s, report.read_json(out / "ecu.json"), tick, brake_id)


def _start_layout(run: Run, in_process: bool) -> threading.Thread:
    """The recording's layout and the plot's imports on a thread while the nodes' processes run: seconds of
    imports (not in-process, where they would take that time from the nodes' threads: then the end does them)."""
    layout = threading.Thread(
        target=_prepare_outputs, args=(run.out, run.rerun_id, run.connect), name="prepare", daemon=True
    )
    if not in_process:
        layout.start()
    elif run.connect:  # the live viewer's layout before its first data (imports the SDK here, only with a viewer)
        _send_live_layout(run.connect, run.rerun_id)
    return layout


def _join_layout(layout: threading.Thread) -> None:
    """Wait for the layout (it may be writing what ``recording.finish`` needs); if it hangs, ``recording.finish``
    writes the layout itself."""
    if layout.is_alive():
        layout.join(READY_TIMEOUT_S)


def _summary_fields(run: Run, plan: RunPlan, ecu: EcuEnd) -> dict:
    """What the command adds to summary.json: the faults, what became of the ECU, the wall-clock figures."""
    faults = {"faults": [f.spec() for f in plan.faults]} if plan.faults else {}
    return {**faults, **ecu.summary_fields(), **timing(run.out, run.t_start, run.stages)}


def _record_stopped(
    run: Run, plan: RunPlan, nodes: NodeProcesses | InProcessNodes, layout: threading.Thread, e: BaseException
) -> None:
    """The summary and recording of what an interrupted or failed run got to (its nodes are down, their files
    closed)."""
    interrupted = isinstance(e, KeyboardInterrupt)
    how = {"interrupted": True, "signal": str(e) or "SIGINT"} if interrupted else {"failed": str(e)}
    _join_layout(layout)
    report.summarize(
        run.out, run.log, run.mode, nodes.bus, {**_summary_fields(run, plan, nodes.ecu), **how}, nvm=run.nvm
    )
    event = (0.0, "WARN", "run interrupted") if interrupted else (0.0, "ERROR", "run failed")
    recording.finish(run.out, run.rerun_id, [event], plan.scenario.tick)


def _finish(run: Run, plan: RunPlan, bus: str, ecu: EcuEnd, layout: threading.Thread) -> dict:
    """summary.json, run.png and run.rrd with the run's events; returns the summary."""
    _join_layout(layout)
    summary = report.summarize(
        run.out, run.log, run.mode, bus, _summary_fields(run, plan, ecu), with_plot=False, nvm=run.nvm
    )
    run.stages.mark("summary")
    # the plot beside the recording's merge (a process of its own): a second off the command's end
    plotter = threading.Thread(target=report.plot_run, args=(run.out,), name="plot", daemon=True)
    plotter.start()
    events = [(0.0, "INFO", f"absim run: {run.mode} on {bus}")]
    events += [(f.at, "WARN", f"fault injected: {f.spec()}") for f in plan.faults]
    events += ecu.events()
    events.append((summary["stop_time_s"] or 0.0, "INFO", f"stopped after {summary['stop_distance_m']:.1f} m"))
    recording.finish(run.out, run.rerun_id, events, plan.scenario.tick)
    run.stages.mark("rrd_merge")
    plotter.join(END_TIMEOUT_S)
    if plotter.is_alive():
        print(f"absim run: warning: the plot took over {END_TIMEOUT_S:.0f} s; no run.png", file=sys.stderr)
    run.stages.mark("plot")
    if end := timeline.end(run.out, run.stages):  # the end's stages, once they are over
        summary["end_stages_s"] = end
        write_json(run.out / "summary.json", summary)
    return summary


def _print_figures(run: Run, summary: dict) -> None:
    """The run's figures on stdout: the stop, the frames, and in real time the ECU's lateness and the round trip."""
    print(
        f"{run.out}: stopped after {summary['stop_distance_m']:.1f} m in {summary['stop_time_s']:.3f} s "
        f"(v {summary['v_final']:.2f} m/s); {summary['frames_logged']} frames in {run.log.name}, "
        f"{summary['frames_rejected']} rejected; summary.json, run.png, run.rrd"
    )
    if lat := summary.get("tick_lateness_ms"):
        stalls = summary.get("host_stalls", {})
        print(
            f"ECU tick lateness: p50 {lat['p50_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms; "
            f"{summary['deadline_misses']} of {summary['ecu_ticks']} deadlines missed besides "
            f"{stalls.get('ecu', {}).get('count', 0)} host stall(s)"
        )
    if (rt := summary.get("round_trip_ms")) and rt.get("count"):
        stalled = f" besides {rt['stall_answers']} answers held by {rt['stalls']} host stall(s)" if rt["stalls"] else ""
        if rt["p50_ms"] is not None:
            print(
                f"command round trip: p50 {rt['p50_ms']:.3f} ms, p99 {rt['p99_ms']:.3f} ms, max {rt['max_ms']:.3f} ms"
                f"{stalled}"
            )


def _print_warnings(summary: dict) -> None:
    """On stderr: frames that failed SecOC authentication, and a simulator that missed its deadlines."""
    auth = summary["authentication"]
    if auth["attack_detected"]:
        counts = ", ".join(
            f"{node} {r['auth']} bad MAC + {r['freshness']} stale" for node, r in auth["rejected"].items()
        )
        at = auth["auth_failures_at_s"]
        print(
            f"absim run: warning: frames failing SecOC authentication were rejected ({counts})"
            + (f"; AUTH_FAILURES raised at {at:.3f} s" if at is not None else ""),
            file=sys.stderr,
        )
    if summary.get("sim_deadline_misses"):
        print(
            f"absim run: warning: the simulator missed {summary['sim_deadline_misses']} of {summary['ticks']} "
            "deadlines: this machine cannot run the plant in real time at this tick",
            file=sys.stderr,
        )


def _exit_status(ecu: EcuEnd) -> int:
    """1 where the ECU died or hung (the run went on without it), 3 where it lived but its commands were lost on
    the way (``EcuEnd.status``), 128 + the signal where one came after the nodes had ended (the outputs are
    complete), else 0; each said on stderr."""
    status = ecu.status
    if (said := ecu.message()) is not None:
        print(said, file=sys.stderr)
    if (late := RUN_SIGNALS.first()) is not None:  # it came after the nodes had ended
        print(f"absim run: {late.name} after the run had ended; its outputs are complete", file=sys.stderr)
        return 128 + late.signum
    return status


def _prepare_outputs(out: Path, recording_id: str, connect: str | None) -> None:
    """What the run's end needs and can be done while the nodes run: the recording's layout (and the live
    viewer's, with --rerun-connect), and matplotlib imported for the plot (a second each, off the command's
    end). It runs beside the nodes' start-up, which is busy importing anyway: a lockstep exchange, waiting on
    wake-ups, suffers more from a busy core (so, where the run reserved one for them, off it)."""
    placement.apply(placement.SIDE)
    try:
        recording.write_blueprint(out / recording.BLUEPRINT, recording_id)
    except Exception as e:  # recording.finish tries again, and says so if it cannot
        (out / recording.BLUEPRINT).unlink(missing_ok=True)
        print(f"absim run: warning: the recording's layout: {e}", file=sys.stderr)
    if connect:
        _send_live_layout(connect, recording_id)
    try:
        report.plotting()
    except Exception:  # the plot itself reports what is wrong, at the end
        pass


def _send_live_layout(connect: str, recording_id: str) -> None:
    try:
        recording.send_live_blueprint(connect, recording_id)
    except Exception as e:  # the viewer shows the data in its own layout then
        print(f"absim run: warning: the live viewer's layout: {e}", file=sys.stderr)


def timing(out: Path, t_start: float, stages: Stages) -> dict:
    """The run's wall-clock figures from the simulator's report: ``wall_s`` (the simulated part),
    ``startup_s`` (from the command's start to the simulated part), where it went (``startup_stages_s``:
    ``tools.run.timeline``) and ``realtime_factor`` (simulated s per wall s)."""
    try:
        sim = json.loads((out / "sim.json").read_text())
    except (OSError, ValueError):
        return {}
    wall, start, t_end = sim.get("wall_s"), sim.get("start_unix"), sim.get("t_end_s")
    if wall is None or start is None:
        return {}
    return {
        "wall_s": wall,
        "startup_s": start - t_start,
        "startup_stages_s": timeline.startup(out, stages),
        "realtime_factor": t_end / wall if wall > 0 else None,
    }


def _viewer(args: argparse.Namespace) -> str | None:
    """The viewer URL to stream to: --rerun-connect's, or that of a viewer --rerun-spawn starts."""
    if not args.rerun_spawn:
        return args.rerun_connect
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print(
            "absim run: warning: no display to start a Rerun viewer on; the recording goes to the run folder",
            file=sys.stderr,
        )
        return args.rerun_connect
    import rerun as rr

    rr.spawn(connect=False)
    return args.rerun_connect or "rerun+http://127.0.0.1:9876/proxy"
