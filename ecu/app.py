"""The ECU application: the codec's receive state, the supervisor and one firmware tick, as frames in
and frames out. No clock and no bus: the node (``ecu.node``) passes time in as integer ns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import can
import numpy as np

from dbc.codec import Codec, Decoded
from dbc.jit import is_cached, kernel, mark_cached
from dbc.messages import BrakeMode, FaultFlag, unwrap_tick
from ecu import firmware as fwm
from ecu.firmware import OUT, STATE, Firmware, ecu_tick
from ecu.plausibility import Plausibility

_BAD_CRC, _COUNTER_ERROR, _WRONG_LENGTH = int(FaultFlag.BAD_CRC), int(FaultFlag.COUNTER_ERROR), int(FaultFlag.WRONG_LENGTH)
_REJECTIONS = _BAD_CRC | _COUNTER_ERROR | _WRONG_LENGTH  #: reported per tick, not latched
_AUTH_FAILURES = int(FaultFlag.AUTH_FAILURES)  #: while the codec's authentication alarm holds
_IMPLAUSIBLE, _WHEEL_TIMEOUT = int(FaultFlag.WHEEL_SPEED_IMPLAUSIBLE), int(FaultFlag.WHEEL_SPEED_TIMEOUT)


class EcuTick(NamedTuple):
    """What one tick computed: the trace row and, where the node streams it, the telemetry."""

    t: float  #: simulated time of the tick this tick answers [s] (the ECU's own clock before the first)
    ecu_t: float  #: the ECU's own clock [s]: equal to t in lockstep, the wall clock in real time
    sim_tick: int  #: the simulator tick this tick answers (-1: none yet)
    omega: float  #: measured wheel speed [rad/s]
    z_hat: float
    v_hat: float
    x3_hat: float
    theta_hat: float
    theta_raw: float
    e_y: float
    nu: float
    nu_eq: float
    s_hat: float
    slip_hat: float
    sigma: float
    pb_control: float  #: eq 30 after its limits [Pa]
    pb_cmd: float  #: the command sent [Pa]
    mode: int
    faults: int


#: Where each EcuTick field comes from, by name: the firmware's state vector, its tick outputs (the last computed
#: ones, when a tick had no new sample) or the app (``_record``'s ``own``); resolved once, to indices.
_OWN = ("t", "ecu_t", "sim_tick", "omega", "pb_control", "pb_cmd", "mode", "faults")
_PLAN = tuple((0, STATE.index(f)) if f in STATE and f not in _OWN else (1, OUT.index(f)) if f in OUT and f not in _OWN
              else (2, _OWN.index(f)) for f in EcuTick._fields)


@dataclass
class EcuApp:
    """The ECU between frames. ``compiled`` runs the numba-compiled tick (the default), False the same
    source interpreted, for debugging."""

    fw: Firmware
    codec: Codec
    compiled: bool = True

    def __post_init__(self) -> None:
        self.state = self.fw.new_state()  #: the firmware's state vector (``ecu.firmware.STATE``)
        self._out = np.full(len(OUT), math.nan)  #: the last tick's outputs (``ecu.firmware.OUT``)
        self._tick = kernel(ecu_tick, self.compiled)
        pb_step = self.codec.db.get_message_by_name("BrakeCommand").get_signal_by_name("BrakePressureCmd").scale
        self._params = self.fw.params(pb_step=float(pb_step))
        self.fresh: Decoded | None = None  #: newest wheel-speed frame not yet used
        self.driver_pb = 0.0
        self.k = 0  #: ECU ticks run
        self.sim_tick = -1  #: unwrapped simulator tick of the last measurement used
        self.answer_tick = -1  #: unwrapped tick of the newest wheel-speed frame: BrakeCommand echoes it
        self.omega = math.nan  #: the last wheel speed used [rad/s]
        self.last: EcuTick | None = None
        self.events: list[tuple[float, str, str]] = []  #: (t [s], level, text): mode and fault changes
        self._reported = self.codec.totals()
        self.auth_alarm = False  #: AUTH_FAILURES: SecOC rejections at or above the codec's threshold
        self.plausibility = Plausibility()  #: the front-left wheel speed against front-right
        self._faults_seen = 0  #: FaultFlag bits seen since the last EcuDiagnostic
        self._every_status = self.codec.every("EcuStatus")
        self._every_diagnostic = self.codec.every("EcuDiagnostic")
        self.warm_up()  # compiled (or loaded from the cache) now: never inside a timed loop

    @property
    def tick_s(self) -> float:
        return self.fw.calibration.controller.tick

    @property
    def started(self) -> bool:
        """Whether the observer has powered up (from the first valid wheel speed)."""
        return self.state[fwm.S_STARTED] != 0.0

    @property
    def observer_state(self) -> tuple[float, ...]:
        """The observer's part of the state (estimates, filters, last sample), as a snapshot."""
        return tuple(float(v) for v in self.state[: fwm.S_PB])

    def warm_up(self) -> None:
        """Compile the tick (or load it from the cache) now, on a scratch state: never inside the timed loop."""
        self._tick(self.fw.new_state(), True, 90.0, 0.0, True, True, 0.0, *self._params, np.zeros(len(OUT)))
        if self.compiled:
            mark_cached(ecu_tick)

    @staticmethod
    def is_cached() -> bool:
        """Whether the compiled tick is in the on-disk cache already."""
        return is_cached(ecu_tick)

    def receive(self, msg: can.Message, t_ns: int) -> Decoded | None:
        """Take one received frame at t_ns [ns]; rejected frames are counted by the codec and ignored."""
        d = self.codec.decode(msg, t_ns)
        if d is None:
            return None
        if d.name == "WheelSpeedFront":
            self.fresh = d
        elif d.name == "DriverBrakeDemand":
            self.driver_pb = d.signals["DriverPressure"]
        return d

    def step(self, t_ns: int) -> list[can.Message]:
        """One ECU tick at t_ns [ns]: the frames to send, BrakeCommand last."""
        codec = self.codec
        codec.check_timeouts(t_ns)
        wheel_ok = bool(codec.is_valid("WheelSpeedFront", t_ns))
        driver_ok = bool(codec.is_valid("DriverBrakeDemand", t_ns))
        d, self.fresh = self.fresh, None
        omega, dt = 0.0, 0.0
        was = self.plausibility.implausible
        if d is not None and self.plausibility.update(d.signals["WheelSpeedFL"], d.signals["WheelSpeedFR"]) != was:
            self.events.append((t_ns / 1e9, "WARN" if not was else "INFO", "wheel speed FL implausible against FR"
                                if not was else "wheel speed FL plausible again"))
        implausible = self.plausibility.implausible
        wheel_fresh = wheel_ok
        wheel_ok = wheel_ok and not implausible  # an implausible sensor is not a valid wheel speed
        if d is not None:
            self.answer_tick = unwrap_tick(self.answer_tick, d.tick)
            omega = self.omega = float(d.signals["WheelSpeedFL"])  # recorded even when not valid yet
            if wheel_ok:
                dt = (self.answer_tick - self.sim_tick) * self.tick_s
                self.sim_tick = self.answer_tick
        out = self._out
        self._tick(self.state, d is not None, omega, dt, wheel_ok, driver_ok, float(self.driver_pb), *self._params, out)
        # mode and faults as plain ints on the tick's path (an IntFlag operation costs a microsecond)
        mode, faults, pb_cmd = int(out[fwm.O_MODE]), int(out[fwm.O_FAULTS]), float(out[fwm.O_PB_CMD])
        self._note_changes(t_ns, mode, faults)
        faults |= self._rejection_faults()
        if implausible:
            faults |= _IMPLAUSIBLE
            if wheel_fresh:  # the frames come: not a timeout
                faults &= ~_WHEEL_TIMEOUT
        if codec.auth_alarm(t_ns) != self.auth_alarm:
            self._note_auth(t_ns)
        if self.auth_alarm:
            faults |= _AUTH_FAILURES
        self._faults_seen |= faults
        self.last = self._record(t_ns, out[fwm.O_COMPUTED] != 0.0, pb_cmd, mode, faults)
        frames = []
        if self.k % self._every_status == 0:
            frames.append(self._status())
        if self.k % self._every_diagnostic == 0:
            frames.append(self._diagnostic())
        frames.append(codec.encode("BrakeCommand", {"BrakeMode": mode, "BrakePressureCmd": pb_cmd},
                                   tick=max(self.answer_tick, 0)))
        self.k += 1
        return frames

    def _note_changes(self, t_ns: int, mode: int, faults: int) -> None:
        prev = self.last
        if prev is None or prev.mode != mode:
            level = "WARN" if mode == BrakeMode.FAULT else "INFO"
            self.events.append((t_ns / 1e9, level, f"mode {BrakeMode(mode).name}"))
        if prev is not None and prev.faults & ~_REJECTIONS != faults:
            if faults:
                self.events.append((t_ns / 1e9, "WARN", f"fault {FaultFlag(faults)!s}"))
            else:
                self.events.append((t_ns / 1e9, "INFO", "faults cleared"))

    def _note_auth(self, t_ns: int) -> None:
        self.auth_alarm = not self.auth_alarm
        c = self.codec.counts()
        if self.auth_alarm:
            self.events.append((t_ns / 1e9, "ERROR", f"fault AUTH_FAILURES: frames failing authentication "
                                f"({c.auth} bad MAC, {c.freshness} stale freshness so far), ignored"))
        else:
            self.events.append((t_ns / 1e9, "INFO", "AUTH_FAILURES cleared"))

    def _rejection_faults(self) -> int:
        """Rejections since the last tick raise their fault bit for that tick (FaultFlag bits as an int)."""
        now = self.codec.totals()  # accepted, crc, counter, length, unknown_id, timeouts
        if now == self._reported:
            return 0
        f = 0
        if now[1] > self._reported[1]:
            f |= _BAD_CRC
        if now[2] > self._reported[2]:
            f |= _COUNTER_ERROR
        if now[3] > self._reported[3]:
            f |= _WRONG_LENGTH
        self._reported = now
        return f

    def _record(self, t_ns: int, computed: bool, pb_cmd: float, mode: int, faults: int) -> EcuTick:
        t = self.answer_tick * self.tick_s if self.answer_tick >= 0 and self.started else t_ns / 1e9
        if not self.started:
            return EcuTick._make([math.nan] * len(EcuTick._fields))._replace(
                t=t, ecu_t=t_ns / 1e9, sim_tick=self.answer_tick, pb_control=0.0, pb_cmd=pb_cmd, mode=int(mode),
                faults=int(faults))
        pb_control = float(self._out[fwm.O_PB_CONTROL]) if computed else 0.0
        sources = (self.state.tolist(), self._out.tolist(),
                   (t, t_ns / 1e9, self.answer_tick, self.omega, pb_control, pb_cmd, int(mode), int(faults)))
        return EcuTick._make([sources[src][i] for src, i in _PLAN])

    def _status(self) -> can.Message:
        p = self.last
        vals = {
            "VehicleSpeedEst": p.v_hat,
            "RoadConditionEst": p.theta_hat,
            "TargetSlip": p.s_hat,
            "SlipEst": p.slip_hat,
            "SlidingSurface": p.sigma,
        }
        vals = {k: (0.0 if not math.isfinite(v) else v) for k, v in vals.items()}
        return self.codec.encode("EcuStatus", vals, saturate=True)

    def _diagnostic(self) -> can.Message:
        c = self.codec.counts()
        flags, self._faults_seen = self._faults_seen, 0  # faults seen since the last report
        return self.codec.encode(
            "EcuDiagnostic",
            {
                "FaultFlags": int(flags),
                "RejectedCrc": c.crc,
                "RejectedCounter": c.counter,
                "RejectedLength": c.length,
                "RejectedUnknownId": c.unknown_id,
                "Timeouts": c.timeouts,
            },
            saturate=True,
        )
