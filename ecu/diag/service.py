"""The ECU node's diagnostics: the UDS server, its fault memory and its NVM file beside a running ``EcuApp``.

Two threads touch it, each in its own part:

* the tick's thread calls ``at_tick`` after each tick: every ``monitor.EVERY`` ticks it samples the monitors
  into the fault memory (simulated time) and publishes the live values the server reads; it applies what the
  server asked of the ECU (a reset, a calibration write) there, at a tick boundary, never within a tick;
* the ISO-TP link's thread (``transport``) answers requests with ``server.respond`` and ``server.poll`` on
  the wall clock (``time.monotonic_ns``: the tester's timeouts are on it, and a lockstep run's simulated time
  stops with its simulator), clears the fault memory, and writes the NVM file when the memory changed.

The fault memory is an immutable value (``dtc.FaultMemory``) swapped under a lock; the live values a dict
swapped whole: the link's thread reads a consistent one without ever holding up the tick.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

from dbc.diagnostics import diagnostic_ids
from ecu.diag import dtc, monitor, nvm, server
from ecu.diag.dids import LIVE
from ecu.diag.script import ScriptRequest
from ecu.diag.server import EcuView, Reset, ServerState, Write
from ecu.diag.transport import IsoTpLink
from ecu.firmware import E_DRIVER_THRESHOLD, E_V_MIN

VIN = "ABSIM000000000001"  #: the vehicle's identification number as the ECU reports it (F190)
_P_ECU = {"driver_threshold": E_DRIVER_THRESHOLD, "v_min": E_V_MIN}  #: the writable DIDs in the tick's numbers
NVM_EVERY_NS = 100_000_000  #: the NVM file is written this often [ns] when only counters changed
_HEX = 24  #: bytes of a request or response an event shows


def _software_version() -> str:
    try:
        return metadata.version("absim")
    except metadata.PackageNotFoundError:
        return "unknown"


class Diagnostics:
    """UDS for ``app`` (an ``ecu.app.EcuApp``), with its fault memory in the NVM file ``nvm_path`` (None: in
    memory only). ``warn(text)``: where a corrupt NVM file is reported. ``clock``: the server's clock [ns].
    ``script``: requests answered at their simulated times (``script``), by a server state of their own."""

    def __init__(
        self,
        app,
        nvm_path: Path | None,
        warn: Callable[[str], None] = lambda text: print(f"ecu: warning: {text}", file=sys.stderr),
        clock: Callable[[], int] = time.monotonic_ns,
        script: tuple[ScriptRequest, ...] = (),
    ) -> None:
        self.app, self.nvm_path, self.clock = app, nvm_path, clock
        stored = nvm.load(nvm_path, warn) if nvm_path is not None else nvm.fresh()
        self.secret = stored.secret
        self._lock = threading.Lock()  #: the fault memory's
        self.memory = dtc.new_cycle(stored.memory)  # this start is an operation cycle
        self._written: dtc.FaultMemory | None = None
        self._written_ns = 0
        self.state = ServerState()
        self._actions: deque = deque()  #: what the server asked of the ECU, for the next tick boundary
        self._monitor = monitor.Monitor()
        self._overrun = False
        self._period_ms = app.tick_s * 1e3
        cal = app.fw.calibration
        self.ident = {
            "vin": VIN,
            "software_version": _software_version(),
            "calibration_id": f"{zlib.crc32(f'{app.fw.name} {cal!r}'.encode()):08X}",
        }
        self.live: dict[str, float] = {d.key: math.nan for d in LIVE}
        self.checks: dict[str, bool] = {}
        self.mode = -1
        self.calibration = {key: float(app.kernel.p_ecu[i]) for key, i in _P_ECU.items()}
        self.link: IsoTpLink | None = None
        self.resets = 0
        self._script = deque(script)
        self._script_state = ServerState()  #: the script's own tester, on simulated time
        self.script_log: list[dict] = []  #: each script request and its answer
        self.save()

    # --- the tick's thread -------------------------------------------------------------------------------------

    def at_tick(self, t_ns: int, late_ms: float, realtime: bool) -> None:
        """After each tick at t_ns [ns] (its simulated time in lockstep), late_ms [ms] late: the actions due,
        and every monitor.EVERY ticks a sample of the monitors."""
        if late_ms >= self._period_ms:
            self._overrun = True
        if self._actions:
            self._apply(t_ns)
        if self._script or self._script_state.pending is not None:
            self._run_script(t_ns)
        if self.app.k % monitor.EVERY:
            return
        app, codec = self.app, self.app.codec
        valid = {m: codec.is_valid(m, t_ns) for m in ("WheelSpeedFront", "WheelSpeedRear", "DriverBrakeDemand")}
        wheels = monitor.wheel_speeds(app.signals)
        overrun, self._overrun = (self._overrun if realtime else None), False
        t_s = t_ns / 1e9
        in_control = app.in_abs_control(t_ns)
        results = self._monitor.sample(valid, wheels, app.faults, codec.auth_raised, overrun, t_s, in_control)
        live = {f"wheel_{w}": v for w, v in wheels.items()}
        live.update(
            monitor.live_signals(app.last),
            faults=float(app.faults),
            mode=float(app.mode) if app.mode >= 0 else math.nan,
        )
        self.live, self.mode = live, app.mode
        self.checks = {
            "wheel_front": valid["WheelSpeedFront"],
            "wheel_rear": valid["WheelSpeedRear"],
            "driver_demand": valid["DriverBrakeDemand"],
            "wheel_plausible": results["wheel_fl_implausible"] is False,
            "authentic": not codec.auth_raised,
        }
        if self.state.dtc_setting:
            with self._lock:
                self.memory = dtc.report(self.memory, results, self._freeze, t_s)

    def _run_script(self, t_ns: int) -> None:
        """The script's requests due at t_ns [ns, simulated] and a pending answer, each recorded; what they ask of
        the ECU done now (this is a tick boundary)."""
        if self._script_state.pending is not None:
            reply = server.poll(self._script_state, t_ns, self.view())
            self._script_state = reply.state
            if reply.response is not None:
                self._script_answer(t_ns, None, reply.response)
        while self._script and t_ns >= round(self._script[0].at_s * 1e9) and self._script_state.pending is None:
            req = self._script.popleft()
            reply = server.respond(req.data, self._script_state, t_ns, self.view(), req.functional)
            self._script_state = reply.state
            self._take(reply, t_ns)
            self._script_answer(t_ns, req, reply.response)
            if self._actions:
                self._apply(t_ns)

    def _script_answer(self, t_ns: int, req: ScriptRequest | None, response: bytes | None) -> None:
        if req is not None:
            how = "functional" if req.functional else "physical"
            self._event(t_ns, "INFO", f"UDS script request ({how}) at {req.at_s:g} s: {_hex(req.data)}")
        if response is not None:
            self._event(t_ns, _level(response), f"UDS script response {_hex(response)}")
        self.script_log.append(
            {
                "at_s": None if req is None else req.at_s,
                "t_s": t_ns / 1e9,
                "request": None if req is None else req.data.hex(" ").upper(),
                "response": None if response is None else response.hex(" ").upper(),
            }
        )

    def _freeze(self) -> tuple[bytes, ...]:
        return tuple(d.encode(self.live[d.key]) for d in LIVE)

    def _apply(self, t_ns: int) -> None:
        while self._actions:
            action = self._actions.popleft()
            if isinstance(action, Reset):
                self.app.restart()
                self._monitor = monitor.Monitor()
                with self._lock:
                    self.memory = dtc.new_cycle(self.memory)  # a reset begins an operation cycle
                self.resets += 1
                self._event(t_ns, "WARN", f"ECU reset by UDS ECUReset (0x{action.kind:02X}): the firmware restarts")
            elif isinstance(action, Write):
                p = self.app.kernel.p_ecu.copy()
                p[_P_ECU[action.key]] = action.value
                p.setflags(write=False)  # as the kernel's own: the compiled tick takes the same array type
                self.app.kernel.p_ecu = p
                self.calibration = {**self.calibration, action.key: action.value}
                self._event(t_ns, "INFO", f"calibration {action.key} = {action.value:g} written by UDS")

    def _event(self, t_ns: int, level: str, text: str) -> None:
        self.app.events.append((t_ns / 1e9, level, text))  # the node's recorder places it at the next tick

    # --- the link's thread -------------------------------------------------------------------------------------

    def view(self) -> EcuView:
        return EcuView(
            live=self.live,
            ident=self.ident,
            calibration=self.calibration,
            mode=self.mode,
            checks=self.checks,
            memory=self.memory,
            secret=self.secret,
        )

    def handle(self, request: bytes, functional: bool = False) -> bytes | None:
        """Answer one request (the link's thread), recording both as events."""
        t_ns = self.clock()
        reply = server.respond(request, self.state, t_ns, self.view(), functional)
        self._take(reply, t_ns)
        how = "functional" if functional else "physical"
        self._event(self._sim_ns(), "INFO", f"UDS request ({how}) {_hex(request)}")
        if reply.response is not None:
            self._event(self._sim_ns(), _level(reply.response), f"UDS response {_hex(reply.response)}")
        return reply.response

    def tick(self) -> bytes | None:
        """What time brings (the link's thread, every few ms): the S3 timeout, a pending answer, the NVM file."""
        t_ns = self.clock()
        before = self.state.session
        reply = server.poll(self.state, t_ns, self.view())
        self.state = reply.state
        if before != self.state.session:
            self._event(self._sim_ns(), "INFO", "UDS session timed out (S3): default session")
        if reply.response is not None:
            self._event(self._sim_ns(), _level(reply.response), f"UDS response {_hex(reply.response)}")
        memory = self.memory
        if memory is not self._written and (
            _statuses(memory) != _statuses(self._written) or t_ns - self._written_ns >= NVM_EVERY_NS
        ):
            self.save()  # a status that changed at once (a confirmation must survive a kill), counters at times
        return reply.response

    def _take(self, reply: server.Reply, t_ns: int) -> None:
        self.state = reply.state
        for action in reply.actions:
            if isinstance(action, server.Clear):
                with self._lock:
                    self.memory = dtc.clear(self.memory, action.group)
                self.save()
            else:
                self._actions.append(action)

    def _sim_ns(self) -> int:
        return max(self.app.answer_tick, 0) * round(self.app.tick_s * 1e9)

    def save(self) -> None:
        """Write the NVM file now (atomically), if there is one."""
        memory = self.memory
        if self.nvm_path is not None:
            nvm.save(self.nvm_path, nvm.Nvm(memory, self.secret))
        self._written, self._written_ns = memory, self.clock()

    # --- the node --------------------------------------------------------------------------------------------

    def start(self, bus) -> IsoTpLink:
        """Serve on ``bus`` (the node's own) from a thread of the link's; returns the link, whose ``feed`` takes
        the diagnostic frames the node receives (``ids``)."""
        ids = diagnostic_ids()
        self.link = IsoTpLink(bus, ids.request, ids.functional, ids.response, self.handle, self.tick)
        self.link.start()
        return self.link

    def stop(self) -> None:
        if self.link is not None:
            self.link.stop()
        self.save()

    def summary(self) -> dict:
        """For the node's report: the DTCs stored (``nvm.stored``), the resets, the NVM file, ISO-TP's trouble."""
        link = self.link
        return {
            "dtcs": nvm.stored(self.memory),
            "resets": self.resets,
            "nvm": str(self.nvm_path) if self.nvm_path else None,
            "isotp_errors": link.errors if link else 0,
            "frames_dropped": link.dropped if link else 0,
            "script": self.script_log,
        }


def _statuses(memory: dtc.FaultMemory | None) -> tuple:
    return () if memory is None else tuple(r.status for r in memory.records.values())


def _hex(data: bytes) -> str:
    text = bytes(data[:_HEX]).hex(" ").upper()
    return text + (" ..." if len(data) > _HEX else "")


def _level(response: bytes) -> str:
    return "WARN" if response[:1] == b"\x7f" and response[2:3] != b"\x78" else "INFO"
