"""The ECU application: the codec's receive state, the supervisor and one firmware tick, as frames in
and frames out. No clock and no bus: the node (``ecu.node``) passes time in as integer ns.
"""

from __future__ import annotations

import functools
import math
from collections import namedtuple
from dataclasses import dataclass

import can

from dbc.codec import Codec, Decoded
from dbc.messages import BrakeMode, FaultFlag, unwrap_tick
from ecu import firmware as ek
from ecu.firmware import ES_STARTED, FirmwareKernel, ecu_tick
from ecu.interface import I_DRIVER_PB, I_DT, I_OMEGA, I_TICK, Firmware
from ecu.plausibility import Plausibility

_BAD_CRC, _COUNTER_ERROR, _WRONG_LENGTH = (
    int(FaultFlag.BAD_CRC),
    int(FaultFlag.COUNTER_ERROR),
    int(FaultFlag.WRONG_LENGTH),
)
_REJECTIONS = _BAD_CRC | _COUNTER_ERROR | _WRONG_LENGTH  #: reported per tick, not latched
_AUTH_FAILURES = int(FaultFlag.AUTH_FAILURES)  #: while the codec's authentication alarm holds
_IMPLAUSIBLE, _WHEEL_TIMEOUT = int(FaultFlag.WHEEL_SPEED_IMPLAUSIBLE), int(FaultFlag.WHEEL_SPEED_TIMEOUT)

_new = tuple.__new__


def tick_row(record: type, *, t, ecu_t, sim_tick, omega, signals, pb_control, pb_cmd, mode, faults) -> tuple:
    """One tick's ``record`` (``tick_record``), built by name; its signature is the record's declaration.

    t: simulated time of the tick this tick answers [s] (the ECU's own clock before the first); ecu_t: the
    ECU's own clock [s] (t in lockstep, the wall clock in real time); sim_tick: the simulator tick it answers
    (-1: none yet); omega: measured wheel speed [rad/s]; signals: the firmware's, in its ``SIGNALS``' order;
    pb_control: the firmware's command (0 on a tick without a new sample) [Pa]; pb_cmd: the command sent [Pa];
    mode (``BrakeMode``), faults (``FaultFlag`` bits) as ints. ``signals`` must hold one value per signal of
    the record: the tuple is made directly (namedtuple's ``_make`` would check, at a call's cost per tick)."""
    return _new(record, (t, ecu_t, sim_tick, omega, *signals, pb_control, pb_cmd, mode, faults))


_NAMED = tick_row.__code__.co_varnames[1 : 1 + tick_row.__code__.co_kwonlyargcount]
#: A tick's record around the firmware's signals, as ``tick_row`` names them: before them ...
HEAD = _NAMED[: _NAMED.index("signals")]
#: ... and after them
TAIL = _NAMED[_NAMED.index("signals") + 1 :]

#: EcuStatus's signals and the firmware signal each carries (0 where the firmware has none)
STATUS = {
    "VehicleSpeedEst": "v_hat",
    "RoadConditionEst": "theta_hat",
    "TargetSlip": "s_hat",
    "SlipEst": "slip_hat",
    "SlidingSurface": "sigma",
}


@functools.cache
def tick_record(signals: tuple[str, ...]) -> type:
    """The record of one tick of a firmware with these signals: ``HEAD``, the signals, ``TAIL``."""
    return namedtuple("EcuTick", (*HEAD, *signals, *TAIL))


@dataclass
class EcuApp:
    """The ECU between frames, running any firmware (``ecu.interface``). ``compiled`` runs the tick compiled
    with the firmware bound into it (the default), False the same source interpreted, for debugging."""

    fw: Firmware
    codec: Codec
    compiled: bool = True

    def __post_init__(self) -> None:
        pb_step = self.codec.db.get_message_by_name("BrakeCommand").get_signal_by_name("BrakePressureCmd").scale
        self.kernel = FirmwareKernel(self.fw, self.compiled, pb_step=float(pb_step))
        self._tick = self.kernel.of(ecu_tick)
        #: the firmware's state vector (its ``STATE``), the tick's own (``ecu.firmware.ECU_STATE``), the inputs,
        #: the firmware's signals (the last computed ones, when a tick had no new sample), the tick's results
        self.state, self._es, self._inp, self._sig, self._eo = self.kernel.new_state()
        self.Record = tick_record(self.fw.SIGNALS)
        self._n_signals = len(self.fw.SIGNALS)
        self._no_signals = (math.nan,) * self._n_signals  #: before the firmware has started
        self._status_of = {msg: self.Record._fields.index(sig) for msg, sig in STATUS.items() if sig in self.fw.SIGNALS}
        self.fresh: Decoded | None = None  #: newest wheel-speed frame not yet used
        self.driver_pb = 0.0
        self.k = 0  #: ECU ticks run
        self.sim_tick = -1  #: unwrapped simulator tick of the last measurement used
        self.answer_tick = -1  #: unwrapped tick of the newest wheel-speed frame: BrakeCommand echoes it
        self.omega = math.nan  #: the last wheel speed used [rad/s]
        self.last = None  #: the last tick's record (``tick_record``)
        self.events: list[tuple[float, str, str]] = []  #: (t [s], level, text): mode and fault changes
        self._reported = self.codec.totals()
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
        """Whether the firmware has started (from the first valid wheel speed)."""
        return self._es[ES_STARTED] != 0.0

    @property
    def firmware_state(self) -> tuple[float, ...]:
        """The firmware's state, as a snapshot."""
        return tuple(float(v) for v in self.state)

    def warm_up(self) -> None:
        """Compile the tick (or load it from the cache) now, on a scratch state: never inside the timed loop."""
        st, es, inp, sig, eo = self.kernel.new_state()
        inp[I_OMEGA] = 90.0
        self._tick(st, es, inp, True, True, True, self.kernel.p_ecu, self.kernel.p, sig, eo)
        self.kernel.mark_cached(ecu_tick)

    def is_cached(self) -> bool:
        """Whether the compiled tick of this firmware is in the on-disk cache already."""
        return self.kernel.is_cached(ecu_tick)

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
            self.events.append(
                (
                    t_ns / 1e9,
                    "WARN" if not was else "INFO",
                    "wheel speed FL implausible against FR" if not was else "wheel speed FL plausible again",
                )
            )
        implausible = self.plausibility.implausible
        wheel_fresh = wheel_ok
        wheel_ok = wheel_ok and not implausible  # an implausible sensor is not a valid wheel speed
        if d is not None:
            self.answer_tick = unwrap_tick(self.answer_tick, d.tick)
            omega = self.omega = float(d.signals["WheelSpeedFL"])  # recorded even when not valid yet
            if wheel_ok:
                dt = (self.answer_tick - self.sim_tick) * self.tick_s
                self.sim_tick = self.answer_tick
        inp, eo = self._inp, self._eo
        inp[I_TICK], inp[I_DT], inp[I_OMEGA], inp[I_DRIVER_PB] = self.k, dt, omega, float(self.driver_pb)
        self._tick(
            self.state,
            self._es,
            inp,
            d is not None,
            wheel_ok,
            driver_ok,
            self.kernel.p_ecu,
            self.kernel.p,
            self._sig,
            eo,
        )
        # mode and faults as plain ints on the tick's path (an IntFlag operation costs a microsecond)
        out = eo.tolist()  # the results as floats at once (numpy's scalars cost more, each)
        mode, faults, pb_cmd = int(out[ek.EO_MODE]), int(out[ek.EO_FAULTS]), out[ek.EO_PB_CMD]
        self._note_changes(t_ns, mode, faults)
        faults |= self._rejection_faults()
        if implausible:
            faults |= _IMPLAUSIBLE
            if wheel_fresh:  # the frames come: not a timeout
                faults &= ~_WHEEL_TIMEOUT
        if (event := codec.auth_event(t_ns)) is not None:
            self.events.append((t_ns / 1e9, *event))
        if codec.auth_raised:
            faults |= _AUTH_FAILURES
        self._faults_seen |= faults
        self.last = self._record(t_ns, out[ek.EO_PB_CONTROL], pb_cmd, mode, faults)
        frames = []
        if self.k % self._every_status == 0:
            frames.append(self._status())
        if self.k % self._every_diagnostic == 0:
            frames.append(self._diagnostic())
        frames.append(
            codec.encode("BrakeCommand", {"BrakeMode": mode, "BrakePressureCmd": pb_cmd}, tick=max(self.answer_tick, 0))
        )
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

    def _record(self, t_ns: int, pb_control: float, pb_cmd: float, mode: int, faults: int):
        started = self.started
        t = self.answer_tick * self.tick_s if self.answer_tick >= 0 and started else t_ns / 1e9
        return tick_row(
            self.Record,
            t=t,
            ecu_t=t_ns / 1e9,
            sim_tick=self.answer_tick,
            omega=self.omega if started else math.nan,
            signals=self._sig.tolist()[: self._n_signals] if started else self._no_signals,
            pb_control=pb_control if started else 0.0,
            pb_cmd=pb_cmd,
            mode=int(mode),
            faults=int(faults),
        )

    def _status(self) -> can.Message:
        p = self.last
        vals = {msg: p[i] for msg, i in self._status_of.items()}
        vals = {msg: (vals.get(msg, 0.0) if math.isfinite(vals.get(msg, 0.0)) else 0.0) for msg in STATUS}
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
