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
import contextlib
import json
import math
import os
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from dbc import secoc
from dbc.base.errors import AbsimError, ConfigError, NodeError
from dbc.base.scenario_file import load_scenario
from dbc.codec import Codec, load_file
from dbc.messages import SECURED
from dbc.node import bus_secret
from dbc.node.bus import LocalBus, add_bus_arguments, bus_argv, bus_given, describe
from dbc.node.faults import BUS_KINDS, add_fault_argument, all_faults, check_for_run
from dbc.node.lifeline import PARENT_ENV, held_fds
from dbc.node.recorder import wait_recorded
from dbc.node.runtime import remove_partials
from dbc.node.telemetry import RerunOptions
from ecu.app import EcuApp
from ecu.firmware import FirmwareKernel, ecu_tick
from ecu.scenario import add_firmware_argument, ecu_firmware
from tools.run import lock as run_lock
from tools.run import recording, report
from tools.run.canlog import check_log_name
from tools.run.signals import RUN_SIGNALS
from vehicle_sim.app import SimApp
from vehicle_sim.plant import Plant
from vehicle_sim.scenario import sim_scenario

RUN_FILES = (
    "sim.json",
    "ecu.json",
    "logger.json",
    "summary.json",
    "sim_trace.csv",
    "ecu_trace.csv",
    "run.png",
    "sim.rrd",
    "ecu.rrd",
    "run_meta.rrd",
    "run.rrd",
    ".sim.ready",
    ".ecu.ready",
    ".logger.ready",
    ".sim.recorder",
    ".ecu.recorder",
    ".sim.recorded",
    ".ecu.recorded",
    ".bus_server.port",
    "run_blueprint.rrd",
    "secoc.key",
    "bus.secret",
    "injector.json",
    ".injector.ready",
)
#: in the run folder, mode 0600: the run's SecOC keys (unless --key-file names others) and the bus server's secret
RUN_KEYS, BUS_SECRET = "secoc.key", "bus.secret"
IN_PROCESS_BUS = "local (in-process)"
READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0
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
    add_bus_arguments(ap)
    ap.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    """The command: its signals (``tools.run.signals``) and the run folder's lock around the run."""
    with RUN_SIGNALS.installed(), contextlib.ExitStack() as held:
        return _run_held(args, held)


def _run_held(args: argparse.Namespace, held: contextlib.ExitStack) -> int:
    t_start = time.time()
    check_log_name(args.log)
    if args.log in RUN_FILES:
        raise ConfigError(f"--log {args.log!r}: the run writes a file of that name itself; name the CAN log otherwise")
    # validate the whole scenario before anything starts
    doc, origin = load_scenario(args.scenario)
    sc = sim_scenario(doc, origin)
    fw = ecu_firmware(doc, origin, args.firmware)
    if fw.TRUTH:
        raise ConfigError(
            f"firmware {fw.name} reads the plant's true state, which no frame carries: it runs in the "
            f"closed loop (absim bench control), not on a bus"
        )
    if args.ecu_hang_at is not None and not math.isfinite(args.ecu_hang_at):
        raise ConfigError(f"--ecu-hang-at {args.ecu_hang_at}: not a time")
    faults = all_faults(doc, origin, args.fault)  # the scenario's [[fault]] entries and --fault
    check_for_run(faults, sc.tick)
    if args.in_process and any(f.kind in BUS_KINDS for f in faults):
        raise ConfigError(
            f"{next(f.where for f in faults if f.kind in BUS_KINDS)}: bus and process faults "
            "need the nodes as processes (not --in-process)"
        )
    compile_here = not args.interpreted and not (Plant.is_cached() and FirmwareKernel(fw).is_cached(ecu_tick))
    # what each node builds at start-up, so that nothing starts that would fail: interpreted first (a scenario
    # the DBC cannot carry is refused before any compile); compiled only where this process runs them
    # (in-process) or must fill the cache: the nodes load their own
    compiled = not args.interpreted and (args.in_process or compile_here)
    keys = secoc.load_keys(args.key_file, SECURED) if args.key_file else secoc.Keys.generate(SECURED)
    try:
        db = load_file()  # parsed once for both (each node has its own codec state)

        def apps(compiled: bool) -> tuple[SimApp, EcuApp]:
            return (
                SimApp(sc, Codec(db, tick_s=sc.tick, keys=keys), compiled=compiled, faults=tuple(faults)),
                EcuApp(fw, Codec(db, tick_s=fw.calibration.controller.tick, keys=keys), compiled=compiled),
            )

        sim, ecu = apps(False)
        if compile_here:
            # the apps compile both ticks into the on-disk cache here, once, so that the nodes only load them
            print(
                "absim run: compiling the tick (once for this version of absim; later runs load it from the cache)",
                file=sys.stderr,
                flush=True,
            )
        if compiled:
            sim, ecu = apps(True)
    except AbsimError as e:
        raise ConfigError(f"{origin}: {e}") from None
    if "timing" in args:
        raise ConfigError("--timing cannot be passed on to the nodes' processes: put it in python-can's config file")
    out: Path = args.out
    held.enter_context(run_lock.hold(out))  # before anything in it is touched: a second run fails here
    for name in (*RUN_FILES, args.log):
        (out / name).unlink(missing_ok=True)
    remove_partials(out, RUN_FILES)  # what a killed run's write_json left (dbc.node.runtime.atomic_output)
    log = out / args.log
    key_file = args.key_file or secoc.write_keys(out / RUN_KEYS, keys)
    extra: dict = {"faults": [f.spec() for f in faults]} if faults else {}
    bus = IN_PROCESS_BUS if args.in_process else describe(args) if bus_given(args) else "absim bus server (not started)"
    rerun_id = f"absim-{uuid.uuid4()}"
    connect = _viewer(args)
    # the recording's layout and the plot's imports while the nodes' processes run: seconds of imports (not
    # in-process, where they would take that time from the nodes' threads: then the end does them)
    layout = threading.Thread(target=_prepare_outputs, args=(out, rerun_id, connect), name="prepare", daemon=True)
    if not args.in_process:
        layout.start()
    elif connect:  # the live viewer's layout before its first data (imports the SDK here, only with a viewer)
        _send_live_layout(connect, rerun_id)
    try:
        if args.in_process:
            run_in_process(
                sim, ecu, out, log, args.mode, rerun_id, connect, extra, hang_at=args.ecu_hang_at, faults=faults
            )
        else:
            run_processes(
                args,
                out,
                log,
                extra,
                [
                    "--key-file",
                    str(key_file),
                    "--rerun-recording-id",
                    rerun_id,
                    *(["--rerun-connect", connect] if connect else []),
                ],
                injector=any(f.kind in BUS_KINDS for f in faults),
            )
    except (KeyboardInterrupt, NodeError) as e:
        # the nodes are down and their files closed: summarize and record what the run got to
        RUN_SIGNALS.shield()
        what = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
        how = {"interrupted": True, "signal": str(e) or "SIGINT"} if what == "interrupted" else {"failed": str(e)}
        if layout.is_alive():  # it may be writing the layout that recording.finish needs
            layout.join(READY_TIMEOUT_S)
        bus = extra.pop("bus", bus)
        report.summarize(out, log, args.mode, bus, {**extra, **timing(out, t_start), **how})
        recording.finish(out, rerun_id, [(0.0, "WARN" if what == "interrupted" else "ERROR", f"run {what}")], sc.tick)
        raise
    RUN_SIGNALS.shield()  # the run is over: a signal now waits for its outputs
    if layout.is_alive():
        layout.join(READY_TIMEOUT_S)  # if it hangs, recording.finish writes the layout itself
    bus = extra.pop("bus", bus)
    summary = report.summarize(out, log, args.mode, bus, {**extra, **timing(out, t_start)}, with_plot=False)
    # the plot beside the recording's merge (a process of its own): a second off the command's end
    plotter = threading.Thread(target=report.plot_run, args=(out,), name="plot", daemon=True)
    plotter.start()
    events = [(0.0, "INFO", f"absim run: {args.mode} on {bus}")]
    events += [(f.at, "WARN", f"fault injected: {f.spec()}") for f in faults]
    if extra.get("ecu_exit"):
        events.append((extra.get("ecu_died_at_s") or 0.0, "ERROR", f"the ECU died ({extra['ecu_exit']})"))
    if extra.get("ecu_hung_at_s") is not None:
        events.append((extra["ecu_hung_at_s"], "ERROR", "the ECU stopped answering (hung)"))
    events.append((summary["stop_time_s"] or 0.0, "INFO", f"stopped after {summary['stop_distance_m']:.1f} m"))
    recording.finish(out, rerun_id, events, sc.tick)
    plotter.join(END_TIMEOUT_S)
    if plotter.is_alive():
        print(f"absim run: warning: the plot took over {END_TIMEOUT_S:.0f} s; no run.png", file=sys.stderr)
    print(
        f"{out}: stopped after {summary['stop_distance_m']:.1f} m in {summary['stop_time_s']:.3f} s "
        f"(v {summary['v_final']:.2f} m/s); {summary['frames_logged']} frames in {log.name}, "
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
        print(f"command round trip: p50 {rt['p50_ms']:.3f} ms, p99 {rt['p99_ms']:.3f} ms, max {rt['max_ms']:.3f} ms")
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
    status = 0
    if extra.get("ecu_exit") is not None:
        print(
            f"absim run: the ECU died ({extra['ecu_exit']}) at {extra.get('ecu_died_at_s') or 0:.2f} s; "
            "the simulator fell back to the driver's pressure",
            file=sys.stderr,
        )
        status = 1
    elif extra.get("ecu_hung_at_s") is not None:
        print(
            f"absim run: the ECU stopped answering at {extra['ecu_hung_at_s']:.3f} s without dying (hung); "
            "the simulator fell back to the driver's pressure",
            file=sys.stderr,
        )
        status = 1
    if (late := RUN_SIGNALS.first()) is not None:  # it came after the nodes had ended
        print(f"absim run: {late.name} after the run had ended; its outputs are complete", file=sys.stderr)
        return 128 + late.signum
    return status


def _prepare_outputs(out: Path, recording_id: str, connect: str | None) -> None:
    """What the run's end needs and can be done while the nodes run: the recording's layout (and the live
    viewer's, with --rerun-connect), and matplotlib imported for the plot (a second each, off the command's
    end). It runs beside the nodes' start-up, which is busy importing anyway: a lockstep exchange, waiting on
    wake-ups, suffers more from a busy core."""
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


def timing(out: Path, t_start: float) -> dict:
    """The run's wall-clock figures from the simulator's report: ``wall_s`` (the simulated part),
    ``startup_s`` (from the command's start to the simulated part) and ``realtime_factor`` (simulated s per
    wall s)."""
    try:
        sim = json.loads((out / "sim.json").read_text())
    except (OSError, ValueError):
        return {}
    wall, start, t_end = sim.get("wall_s"), sim.get("start_unix"), sim.get("t_end_s")
    if wall is None or start is None:
        return {}
    return {"wall_s": wall, "startup_s": start - t_start, "realtime_factor": t_end / wall if wall > 0 else None}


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


def run_in_process(
    sim: SimApp,
    ecu: EcuApp,
    out: Path,
    log: Path,
    mode: str,
    rerun_id: str,
    connect: str | None,
    extra: dict,
    hang_at: float | None = None,
    faults=(),
) -> None:
    from ecu import node as ecu_node
    from tools.run.canlog import FlushingLogger, log_bus
    from vehicle_sim import node as sim_node

    # no digits in the name: a BLF log takes a channel number from the digits of a channel name
    channel = "absim-" + "".join(chr(ord("a") + int(c, 16)) for c in uuid.uuid4().hex[:8])
    stop = threading.Event()
    logger = FlushingLogger(log)
    segment: list = []
    with (
        LocalBus(segment, channel) as sim_bus,
        LocalBus(segment, channel) as ecu_bus,
        LocalBus(segment, channel) as log_bus_,
    ):
        opts = {name: RerunOptions(rerun_id, out / f"{name}.rrd", connect) for name in ("sim", "ecu")}
        failures: dict[str, BaseException] = {}

        def guarded(name, target, *a):
            def body():
                try:
                    target(*a)
                except BaseException as e:  # reported by the run, as a dead process would be
                    failures[name] = e

            return threading.Thread(target=body, name=name)

        threads = [
            guarded("logger", log_bus, log_bus_, logger, stop, True),  # the segment queues: take frames in batches
            guarded(
                "ecu",
                ecu_node.serve,
                ecu,
                ecu_bus,
                out,
                mode,
                IN_PROCESS_BUS,
                stop,
                opts["ecu"],
                "normal",
                hang_at,
                faults,
            ),
        ]
        for t in threads:
            t.start()
        try:
            sim_node.serve(sim, sim_bus, out, mode, 2.0, IN_PROCESS_BUS, opts["sim"])
        finally:
            stop.set()
            for t in threads:
                t.join(STOP_TIMEOUT_S)
            logger.stop()
    if "logger" in failures:
        raise NodeError(f"the logger failed: {failures['logger']!r}")
    if "ecu" in failures:
        extra["ecu_exit"] = f"raised {failures['ecu']!r}"
    elif (silent := sim.ecu_silent_from_s()) is not None:
        extra["ecu_hung_at_s"] = silent


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    out: Path

    def said(self) -> str:
        """What the child's output says about its end, for an error message: ``: <its last error line, else
        its last line> (see <its .out>)``, or ``; nothing in <its .out>``."""
        try:
            lines = [ln.strip() for ln in self.out.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            lines = []
        if not lines:
            return f"; nothing in {self.out}"
        errors = [ln for ln in lines if "error" in ln.lower()]
        return f": {(errors or lines)[-1][:300]} (see {self.out})"

    def stop(self) -> None:
        stop_together([self])


def stop_together(children: list[Child]) -> None:
    """SIGTERM to each child still running, then SIGKILL to any still running STOP_TIMEOUT_S later."""
    running = [c for c in children if c.proc.poll() is None]
    for c in running:
        c.proc.terminate()
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for c in running:
        try:
            c.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait()


def _spawn(name: str, argv: list[str], out: Path) -> Child:
    path = out / f"{name}.out"
    with open(path, "w") as f:
        # a session of its own: Ctrl-C reaches the run, which stops the nodes in order. No preexec_fn (this
        # process has threads: a fork's copy can block on a lock held at the fork): the child ties itself to
        # this process (dbc.node.lifeline) and inherits the run folder's lock.
        proc = subprocess.Popen(
            argv,
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            pass_fds=held_fds(),
            env={**os.environ, PARENT_ENV: str(os.getpid())},
        )
    return Child(name, proc, path)


def _wait_ready(child: Child, out: Path) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not (out / f".{child.name}.ready").exists():
        RUN_SIGNALS.check()
        if child.proc.poll() is not None:
            raise NodeError(f"{child.name} {_exit_text(child.proc.returncode)} before it was ready{child.said()}")
        if time.monotonic() > deadline:
            raise NodeError(f"{child.name} was not ready within {READY_TIMEOUT_S:.0f} s{child.said()}")
        time.sleep(0.02)


def start_bus_server(out: Path, realtime: bool = False) -> tuple[Child, list[str], str]:
    """The default bus: absim's bus server (``tools.run.bus_server``) on 127.0.0.1, on a free port it picks itself
    and writes to ``out/.bus_server.port`` once it listens (so no other process can take the port first);
    ``realtime``: under SCHED_FIFO like the nodes (where permitted), since it relays every frame of every tick."""
    port_file = out / ".bus_server.port"
    port_file.unlink(missing_ok=True)
    secret = bus_secret.write_secret(out / BUS_SECRET)  # a new one per run: only this run's nodes get in
    child = _spawn(
        "bus_server",
        [
            sys.executable,
            "-m",
            "tools.run.bus_server",
            "--port",
            "0",
            "--secret-file",
            str(secret),
            "--port-file",
            str(port_file),
            *(["--realtime-priority"] if realtime else []),
        ],
        out,
    )
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not port_file.exists():  # written atomically: once it exists it holds the whole port
        try:
            RUN_SIGNALS.check()
        except KeyboardInterrupt:
            child.stop()
            raise
        if child.proc.poll() is not None or time.monotonic() > deadline:
            child.stop()
            how = (
                _exit_text(child.proc.returncode)
                if child.proc.returncode is not None
                else f"not listening after {READY_TIMEOUT_S:.0f} s"
            )
            raise NodeError(f"the bus server did not start ({how}){child.said()}")
        time.sleep(0.02)
    url = f"ws://127.0.0.1:{int(port_file.read_text())}/"
    return child, ["-i", "absim", "-c", url, "--bus-kwargs", f"secret_file={secret}"], f"absim {url} (absim bus server)"


def run_processes(
    args: argparse.Namespace, out: Path, log: Path, extra: dict, node_argv: list[str], injector: bool = False
) -> None:
    """Run the nodes as processes; what happened to the ECU goes into ``extra``, and the bus's description, as
    soon as it is known (a failed run's summary names it too), into ``extra["bus"]``. ``injector``: the run has
    bus or process faults: the injector node (``tools.run.injector``) joins the bus too."""
    children: list[Child] = []
    bus_desc = describe(args)
    py = sys.executable
    scenario = ["--scenario", str(args.scenario)] if args.scenario else []
    firmware = ["--firmware", args.firmware] if args.firmware else []
    hang = ["--hang-at", repr(args.ecu_hang_at)] if args.ecu_hang_at is not None else []
    RUN_SIGNALS.poll()  # from here a signal is raised by the loops below (RUN_SIGNALS.check), never in a teardown
    node_argv = [*node_argv, *(a for spec in args.fault for a in ("--fault", spec))]
    try:
        if bus_given(args):
            bus, bus_desc = bus_argv(args), describe(args)
        else:
            server, bus, bus_desc = start_bus_server(out, realtime=args.mode == "realtime")
            children.append(server)
        extra["bus"] = bus_desc
        # the logger and the ECU start side by side; both must be on the bus before the simulator's first tick
        logger = _spawn(
            "logger",
            [
                py,
                "-m",
                "tools.run.canlog",
                "--log",
                str(log),
                "--ready-dir",
                str(out),
                *(["--realtime-priority"] if args.mode == "realtime" else []),
                *bus,
            ],
            out,
        )
        children.append(logger)
        kernel = ["--interpreted"] if args.interpreted else []
        ecu = _spawn(
            "ecu",
            [
                py,
                "-m",
                "ecu",
                *scenario,
                *firmware,
                *kernel,
                "--mode",
                args.mode,
                "--out",
                str(out),
                *hang,
                *node_argv,
                *bus,
            ],
            out,
        )
        children.append(ecu)
        # the simulator starts beside them, and waits for both before its first tick
        also = ["--start-after", str(out / ".injector.ready")] if injector else []
        sim = _spawn(
            "sim",
            [
                py,
                "-m",
                "vehicle_sim",
                *scenario,
                *kernel,
                "--mode",
                args.mode,
                "--out",
                str(out),
                "--start-after",
                str(out / ".logger.ready"),
                "--start-after",
                str(out / ".ecu.ready"),
                *also,
                *node_argv,
                *bus,
            ],
            out,
        )
        children.append(sim)
        if injector:  # the bus and process faults: it kills and stops processes by the pids it is given
            pids = [a for c in children for a in ("--pid", f"{c.name}={c.proc.pid}")]
            children.append(
                _spawn(
                    "injector",
                    [
                        py,
                        "-m",
                        "tools.run.injector",
                        *scenario,
                        "--out",
                        str(out),
                        *pids,
                        *(a for spec in args.fault for a in ("--fault", spec)),
                        *bus,
                    ],
                    out,
                )
            )
            _wait_ready(children[-1], out)
        _wait_ready(logger, out)
        _wait_ready(ecu, out)
        _wait_ready(sim, out)
        while sim.proc.poll() is None:
            RUN_SIGNALS.check()
            for c in children:
                if c is not sim and c is not ecu and c.proc.poll() is not None:
                    raise NodeError(f"{c.name} died ({_exit_text(c.proc.returncode)}) during the run{c.said()}")
            if ecu.proc.poll() is not None and "ecu_exit" not in extra:
                extra["ecu_exit"] = _exit_text(ecu.proc.returncode)
            time.sleep(0.02)
        if sim.proc.returncode != 0:
            raise NodeError(f"the simulator failed ({_exit_text(sim.proc.returncode)}){sim.said()}")
        if ecu.proc.poll() is not None and "ecu_exit" not in extra:
            extra["ecu_exit"] = _exit_text(ecu.proc.returncode)
        elif "ecu_exit" not in extra and (silent := _ecu_silent_from(out)) is not None:
            extra["ecu_hung_at_s"] = silent  # alive, but the simulator heard nothing from it at the end
    finally:
        RUN_SIGNALS.shield()
        # the injector first (it continues an ECU it stopped); the ECU and the simulator (if it still runs)
        # together, each waiting for its recorder to finish; then the logger (it takes the frames still queued),
        # the bus last
        for names in (("injector",), ("ecu", "sim"), ("logger",), ("bus_server",)):
            stop_together([c for c in children if c.name in names])
        wait_recorded(out)  # a killed node's recorder finishes its trace and .rrd on its own: before they are read
    if "ecu_exit" in extra:
        extra["ecu_died_at_s"] = _last_time(out / "ecu_trace.csv")  # the last tick it answered, its trace complete


def _exit_text(rc: int) -> str:
    return f"killed by signal {-rc}" if rc < 0 else f"exit status {rc}"


def _ecu_silent_from(out: Path) -> float | None:
    """When the ECU went silent for good [s], as the simulator's report says (``ecu_silent_from_s``), or None."""
    try:
        return json.loads((out / "sim.json").read_text()).get("ecu_silent_from_s")
    except (OSError, ValueError):
        return None


def _last_time(trace: Path) -> float | None:
    """The simulated time of a trace's last row (its first column) [s]."""
    try:
        last = trace.read_text().strip().splitlines()[-1]
        return float(last.split(",")[0])
    except (OSError, IndexError, ValueError):
        return None
