"""The ECU application: the codec's receive state, the supervisor and one firmware tick, as frames in
and frames out. No clock and no bus: the node (``ecu.node``) passes time in as integer ns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import can

from dbc.codec import Codec, Decoded
from dbc.messages import BrakeMode, FaultFlag, unwrap_tick
from ecu.firmware import Firmware, FirmwareState, firmware_step
from ecu.supervisor import SupervisorLimits, supervise

_REJECTIONS = FaultFlag.BAD_CRC | FaultFlag.COUNTER_ERROR | FaultFlag.WRONG_LENGTH  #: reported per tick, not latched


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


@dataclass
class EcuApp:
    fw: Firmware
    codec: Codec
    limits: SupervisorLimits = SupervisorLimits()

    def __post_init__(self) -> None:
        self.state: FirmwareState | None = None
        self.fresh: Decoded | None = None  #: newest wheel-speed frame not yet used
        self.driver_pb = 0.0
        self.k = 0  #: ECU ticks run
        self.sim_tick = -1  #: unwrapped simulator tick of the last measurement used
        self.answer_tick = -1  #: unwrapped tick of the newest wheel-speed frame: BrakeCommand echoes it
        self.last: EcuTick | None = None
        self.events: list[tuple[float, str, str]] = []  #: (t [s], level, text): mode and fault changes
        self._reported = self.codec.counts()
        self._faults_seen = FaultFlag.NONE

    @property
    def tick_s(self) -> float:
        return self.fw.calibration.controller.tick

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
        wheel_ok = codec.is_valid("WheelSpeedFront", t_ns)
        driver_ok = codec.is_valid("DriverBrakeDemand", t_ns)
        res = None
        d, self.fresh = self.fresh, None
        if d is not None:
            self.answer_tick = unwrap_tick(self.answer_tick, d.tick)
        if d is not None and wheel_ok:
            omega = d.signals["WheelSpeedFL"]
            tick = self.answer_tick
            if self.state is None or not math.isfinite(self.state.observer.x_hat.sum()):
                # power-up (or a diverged observer): start from the rolling wheel, z = 0, no slip
                self.state = self.fw.init((0.0, omega * self.fw.calibration.model.r, 0.0), omega)
                dt = 0.0
            else:
                dt = (tick - self.sim_tick) * self.tick_s
            self.sim_tick = tick
            self.state, res = firmware_step(self.state, omega, dt, self.fw)
        v_hat = float(self.state.observer.x_hat[1]) if self.state is not None else 0.0
        pb_control = res.control.pb if res is not None else 0.0
        dec = supervise(wheel_ok, driver_ok, self.driver_pb, v_hat, pb_control, self.limits)
        if res is None and dec.mode == BrakeMode.ABS_ACTIVE and self.last is not None:
            # valid but no new sample this tick (real-time jitter): hold the last command, under the demand
            pb_cmd = min(self.last.pb_cmd, self.driver_pb)
        else:
            pb_cmd = dec.pb
        if self.state is not None:
            self.state = self.state._replace(pb=pb_cmd)  # the observer's input is what the wheel gets
        faults = dec.faults | self._rejection_faults()
        self._note_changes(t_ns, dec.mode, dec.faults)
        self._faults_seen |= faults
        self.last = self._record(t_ns, d, res, pb_control, pb_cmd, dec.mode, faults)
        frames = []
        if self.k % self.codec.every("EcuStatus") == 0:
            frames.append(self._status())
        if self.k % self.codec.every("EcuDiagnostic") == 0:
            frames.append(self._diagnostic())
        frames.append(
            codec.encode("BrakeCommand", {"BrakeMode": int(dec.mode), "BrakePressureCmd": pb_cmd}, tick=max(self.answer_tick, 0))
        )
        self.k += 1
        return frames

    def _note_changes(self, t_ns: int, mode: BrakeMode, faults: FaultFlag) -> None:
        prev = self.last
        if prev is None or prev.mode != mode:
            level = "WARN" if mode == BrakeMode.FAULT else "INFO"
            self.events.append((t_ns / 1e9, level, f"mode {mode.name}"))
        if prev is not None and FaultFlag(prev.faults) & ~_REJECTIONS != faults:
            if faults:
                self.events.append((t_ns / 1e9, "WARN", f"fault {faults!s}"))
            else:
                self.events.append((t_ns / 1e9, "INFO", "faults cleared"))

    def _rejection_faults(self) -> FaultFlag:
        """Rejections since the last tick raise their fault bit for that tick."""
        now = self.codec.counts()
        f = FaultFlag.NONE
        if now.crc > self._reported.crc:
            f |= FaultFlag.BAD_CRC
        if now.counter > self._reported.counter:
            f |= FaultFlag.COUNTER_ERROR
        if now.length > self._reported.length:
            f |= FaultFlag.WRONG_LENGTH
        self._reported = now
        return f

    def _record(self, t_ns, d, res, pb_control, pb_cmd, mode, faults) -> EcuTick:
        nan = float("nan")
        if self.state is None:
            return EcuTick(t_ns / 1e9, t_ns / 1e9, self.answer_tick, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, 0.0, pb_cmd, int(mode), int(faults))
        o = self.state.observer
        x = o.x_hat
        omega = d.signals["WheelSpeedFL"] if d is not None else (self.last.omega if self.last else nan)
        if res is not None:
            e_y, nu, s_hat, slip_hat, sigma = res.observer.e_y, res.observer.nu, res.s_hat, res.slip_hat, res.control.sigma
        else:
            p = self.last
            e_y, nu, s_hat, slip_hat, sigma = (p.e_y, p.nu, p.s_hat, p.slip_hat, p.sigma) if p else (nan,) * 5
        t = self.answer_tick * self.tick_s if self.answer_tick >= 0 else t_ns / 1e9
        return EcuTick(
            t, t_ns / 1e9, self.answer_tick, omega, float(x[0]), float(x[1]), float(x[2]), float(o.theta_hat), float(o.theta_raw),
            e_y, nu, float(o.nu_eq), s_hat, slip_hat, sigma, pb_control, pb_cmd, int(mode), int(faults),
        )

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
        flags, self._faults_seen = self._faults_seen, FaultFlag.NONE  # faults seen since the last report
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
