"""``absim run``'s nodes as processes: the bus server (unless python-can's flags name a bus), the logger, the ECU,
the simulator and, with bus or process faults, the injector; started in order, watched until the simulator ends,
and stopped in order however the run ends (``NodeProcesses``)."""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from dbc.base.errors import NodeError
from dbc.node import secret_file
from dbc.node.bus import bus_argv, bus_given, describe
from dbc.node.lifeline import PARENT_ENV, held_fds
from dbc.node.recorder.handle import wait_recorded
from dbc.node.runtime import open_fresh
from dbc.node.startup import Stages
from tools.run.folder import BUS_SECRET
from tools.run.outcome import EcuEnd
from tools.run.signals import RUN_SIGNALS

READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0
#: the order of the teardown: the injector first (it continues an ECU it stopped); the ECU and the simulator (if
#: it still runs) together, each waiting for its recorder to finish; then the logger (it takes the frames still
#: queued), the bus last
STOP_ORDER = (("injector",), ("ecu", "sim"), ("logger",), ("bus_server",))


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


def spawn(name: str, argv: list[str], out: Path, fds: tuple[int, ...] = ()) -> Child:
    """Start ``argv`` as node ``name``, its output in ``out/<name>.out``, with the descriptors ``fds`` besides
    the run folder's lock."""
    path = out / f"{name}.out"
    with open_fresh(path) as f:
        # a session of its own: Ctrl-C reaches the run, which stops the nodes in order. No preexec_fn (this
        # process has threads: a fork's copy can block on a lock held at the fork): the child ties itself to
        # this process (dbc.node.lifeline) and inherits the run folder's lock.
        proc = subprocess.Popen(
            argv,
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            pass_fds=(*held_fds(), *fds),
            env={**os.environ, PARENT_ENV: str(os.getpid())},
        )
    return Child(name, proc, path)


def wait_ready(child: Child, out: Path, beside: tuple[Child, ...] = ()) -> None:
    """Until ``child`` writes ``out/.<name>.ready``; NodeError if it, or one of the children it needs
    (``beside``: the bus server), ends first, or if it takes over READY_TIMEOUT_S."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not (out / f".{child.name}.ready").exists():
        RUN_SIGNALS.check()
        for c in (child, *beside):
            if c.proc.poll() is not None:
                raise NodeError(f"{c.name} {exit_text(c.proc.returncode)} before {child.name} was ready{c.said()}")
        if time.monotonic() > deadline:
            raise NodeError(f"{child.name} was not ready within {READY_TIMEOUT_S:.0f} s{child.said()}")
        time.sleep(0.02)


def start_bus_server(out: Path, realtime: bool = False) -> tuple[Child, list[str], str]:
    """The default bus: absim's bus server (``tools.run.bus_server``) on a socket this process binds to 127.0.0.1
    on a free port and hands it listening (so no other process can take the port, and the nodes can be started
    at once: their connections wait in the socket's backlog while the server starts); it writes
    ``out/.bus_server.port`` once it serves. ``realtime``: under SCHED_FIFO like the nodes (where permitted),
    since it relays every frame of every tick. Returns the server, python-can's flags for its clients and the
    bus's description."""
    (out / ".bus_server.port").unlink(missing_ok=True)
    secret = secret_file.write_secret(out / BUS_SECRET)  # a new one per run: only this run's nodes get in
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(64)
        port = listener.getsockname()[1]
        argv = [sys.executable, "-m", "tools.run.bus_server", "--listen-fd", str(listener.fileno())]
        argv += ["--secret-file", str(secret), "--port-file", str(out / ".bus_server.port")]
        child = spawn("bus_server", [*argv, *(["--realtime-priority"] if realtime else [])], out, (listener.fileno(),))
    url = f"ws://127.0.0.1:{port}/"
    return child, ["-i", "absim", "-c", url, "--bus-kwargs", f"secret_file={secret}"], f"absim {url} (absim bus server)"


class NodeProcesses:
    """The run's nodes as processes of their own (``run``). ``bus`` and ``ecu`` say what is known so far, for the
    summary of a run however it ends: the bus's description once it is known, and what became of the ECU."""

    def __init__(
        self,
        args: argparse.Namespace,
        out: Path,
        log: Path,
        node_argv: list[str],
        injector: bool = False,
        stages: Stages | None = None,
    ) -> None:
        """``args``: absim run's; ``node_argv``: what the ECU and the simulator are also given; ``injector``: the run
        has bus or process faults, so the injector node (``tools.run.injector``) joins the bus too; ``stages``: the
        command's, where the teardown's are marked (``tools.run.timeline``)."""
        self.args, self.out, self.log, self.injector = args, out, log, injector
        self.stages = stages or Stages()
        self.node_argv = [*node_argv, *self._fault_flags()]
        self.bus = describe(args) if bus_given(args) else "absim bus server (not started)"
        self.ecu = EcuEnd()
        self.children: list[Child] = []

    def run(self) -> EcuEnd:
        """Start the nodes, watch them until the simulator ends and stop them all, in order, however it ends.
        NodeError where the bus, the logger, the injector or the simulator fails; the ECU may die or hang, and
        the run goes on. Returns what became of the ECU."""
        RUN_SIGNALS.poll()  # from here a signal is raised by the loops (RUN_SIGNALS.check), never in a teardown
        try:
            ecu, sim = self._start(self._bus())
            self._watch(ecu, sim)
        finally:
            self._stop()
        if self.ecu.exit is not None:  # the last tick it answered, its trace complete
            self.ecu = replace(self.ecu, died_at_s=_last_time(self.out / "ecu_trace.csv"))
        return self.ecu

    def _bus(self) -> list[str]:
        """python-can's flags for the nodes: those given, else those of a bus server of the run's own."""
        if bus_given(self.args):
            return bus_argv(self.args)
        server, flags, self.bus = start_bus_server(self.out, realtime=self.args.mode == "realtime")
        self.children.append(server)
        return flags

    def _start(self, bus: list[str]) -> tuple[Child, Child]:
        """The logger and the ECU side by side, the simulator beside them (it waits for both, and for the
        injector, before its first tick), then the injector; returns (ECU, simulator) once all are ready."""
        logger = self._spawn("logger", self._logger_argv(bus))
        ecu = self._spawn("ecu", self._ecu_argv(bus))
        sim = self._spawn("sim", self._sim_argv(bus))
        if self.injector:  # it kills and stops processes by the pids it is given
            wait_ready(self._spawn("injector", self._injector_argv(bus)), self.out)
        server = tuple(c for c in self.children if c.name == "bus_server")
        for child in (logger, ecu, sim):
            wait_ready(child, self.out, server)
        return ecu, sim

    def _watch(self, ecu: Child, sim: Child) -> None:
        """Until the simulator ends: NodeError as soon as any node but the ECU dies; the ECU's death or silence
        goes into ``self.ecu``."""
        while sim.proc.poll() is None:
            RUN_SIGNALS.check()
            for c in self.children:
                if c is not sim and c is not ecu and c.proc.poll() is not None:
                    raise NodeError(f"{c.name} died ({exit_text(c.proc.returncode)}) during the run{c.said()}")
            self._note_ecu_exit(ecu)
            time.sleep(0.02)
        self.stages.mark("sim_ended")
        if sim.proc.returncode != 0:
            raise NodeError(f"the simulator failed ({exit_text(sim.proc.returncode)}){sim.said()}")
        self._note_ecu_exit(ecu)
        if self.ecu.exit is None and (silent := _ecu_silent_from(self.out)) is not None:
            self.ecu = EcuEnd(hung_at_s=silent)  # alive, but the simulator heard nothing from it at the end

    def _note_ecu_exit(self, ecu: Child) -> None:
        if self.ecu.exit is None and ecu.proc.poll() is not None:
            self.ecu = EcuEnd(exit=exit_text(ecu.proc.returncode))

    def _stop(self) -> None:
        """Every node stopped in ``STOP_ORDER``, then each recorder of a killed node finished (its trace and
        .rrd complete) before anything reads them."""
        RUN_SIGNALS.shield()
        for names in STOP_ORDER:
            if group := [c for c in self.children if c.name in names]:
                stop_together(group)
                self.stages.mark(f"{'_'.join(c.name for c in group)}_stopped")
        wait_recorded(self.out)
        self.stages.mark("recorders_closed")

    def _spawn(self, name: str, argv: list[str]) -> Child:
        child = spawn(name, argv, self.out)
        self.children.append(child)
        return child

    def _fault_flags(self) -> list[str]:
        return [a for spec in self.args.fault for a in ("--fault", spec)]

    def _scenario_flags(self) -> list[str]:
        return ["--scenario", str(self.args.scenario)] if self.args.scenario else []

    def _realtime_flags(self) -> list[str]:
        return ["--realtime-priority"] if self.args.mode == "realtime" else []

    def _kernel_flags(self) -> list[str]:
        return ["--interpreted"] if self.args.interpreted else []

    def _logger_argv(self, bus: list[str]) -> list[str]:
        return [
            sys.executable,
            "-m",
            "tools.run.canlog",
            "--log",
            str(self.log),
            "--ready-dir",
            str(self.out),
            *self._realtime_flags(),
            *bus,
        ]

    def _ecu_argv(self, bus: list[str]) -> list[str]:
        a = self.args
        return [
            sys.executable,
            "-m",
            "ecu",
            *self._scenario_flags(),
            *(["--firmware", a.firmware] if a.firmware else []),
            *self._kernel_flags(),
            "--mode",
            a.mode,
            "--out",
            str(self.out),
            *(["--hang-at", repr(a.ecu_hang_at)] if a.ecu_hang_at is not None else []),
            *(["--diag", str(a.diag)] if getattr(a, "diag", None) is not None else []),
            *(["--nvm", str(a.nvm)] if getattr(a, "nvm", None) is not None else []),
            *self.node_argv,
            *bus,
        ]

    def _sim_argv(self, bus: list[str]) -> list[str]:
        waits = [".logger.ready", ".ecu.ready", *([".injector.ready"] if self.injector else [])]
        return [
            sys.executable,
            "-m",
            "vehicle_sim",
            *self._scenario_flags(),
            *self._kernel_flags(),
            "--mode",
            self.args.mode,
            "--out",
            str(self.out),
            *(a for name in waits for a in ("--start-after", str(self.out / name))),
            *self.node_argv,
            *bus,
        ]

    def _injector_argv(self, bus: list[str]) -> list[str]:
        pids = [a for c in self.children for a in ("--pid", f"{c.name}={c.proc.pid}")]
        return [
            sys.executable,
            "-m",
            "tools.run.injector",
            *self._scenario_flags(),
            "--out",
            str(self.out),
            *pids,
            *self._fault_flags(),
            *bus,
        ]


def exit_text(rc: int) -> str:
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
