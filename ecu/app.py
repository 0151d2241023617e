"""The ECU application: the codec's receive state, the supervisor and one firmware tick, as frames in
and frames out. No clock and no bus: the node (``ecu.node``) passes time in as integer ns.
"""

from __future__ import annotations

import functools
import math
import struct
from collections import namedtuple
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from dbc.base.jit import per_tick
from dbc.codec import Codec, Decoded
from dbc.messages import BrakeMode, FaultFlag, unwrap_tick
from dbc.node.record_layout import P_T, P_TICK, P_WALL, PREFIX, block_row, closes_block
from ecu.firmware import (
    EO_CLAMPED,
    EO_FAULTS,
    EO_MODE,
    EO_PB_CMD,
    EO_PB_CONTROL,
    ES_CLAMPED_HIGH,
    ES_CLAMPED_LOW,
    ES_STARTED,
    FirmwareKernel,
    ecu_tick,
)
from ecu.interface import I_DRIVER_PB, I_DT, I_OMEGA, I_TICK, Firmware
from ecu.plausibility import Plausibility
from ecu.supervisor import CLAMP_HIGH, CLAMP_LOW, CLAMP_NAMES, WHEEL_FRESH, WHEEL_IMPLAUSIBLE, WHEEL_STALE

_BAD_CRC, _COUNTER_ERROR, _WRONG_LENGTH = (
    int(FaultFlag.BAD_CRC),
    int(FaultFlag.COUNTER_ERROR),
    int(FaultFlag.WRONG_LENGTH),
)
_REJECTIONS = _BAD_CRC | _COUNTER_ERROR | _WRONG_LENGTH  #: reported per tick, not latched
_AUTH_FAILURES = int(FaultFlag.AUTH_FAILURES)  #: while the codec's authentication alarm holds

_new = tuple.__new__

#: A tick's record (``tick_record``; ``EcuApp.last``), around the firmware's signals (in its ``SIGNALS``' order).
#: Before them: t, the simulated time of the tick this tick answers [s] (the ECU's own clock before the first);
#: ecu_t, the ECU's own clock [s] (t in lockstep, the wall clock in real time); sim_tick, the simulator tick it
#: answers (-1: none yet); omega, the measured wheel speed [rad/s].
HEAD = ("t", "ecu_t", "sim_tick", "omega")
#: After them: pb_control, the firmware's command (0 on a tick without a new sample) [Pa]; pb_cmd, the command
#: sent [Pa]; mode (``BrakeMode``) and faults (``FaultFlag`` bits) as ints; late_ms, how late the tick started
#: [ms] (real time; 0 in lockstep).
TAIL = ("pb_control", "pb_cmd", "mode", "faults", "late_ms")
#: Where ``ecu_tick_row`` writes each field of the record: HEAD's from the start, TAIL's from the end
R_T, R_ECU_T, R_SIM_TICK, R_OMEGA = range(len(HEAD))
R_SIGNALS = len(HEAD)
N_TAIL = len(TAIL)
R_PB_CONTROL, R_PB_CMD, R_MODE, R_FAULTS, R_LATE_MS = range(-N_TAIL, 0)

#: What the tick's record takes besides the tick's own results (``ecu_tick_row``), by name (``RI_*``): the
#: tick's time [ns], the newest wheel-speed frame's tick (unwrapped; -1: none yet), the tick [s], the wheel
#: speed last used [rad/s], how late the tick started [ms], the wall clock for the record's prefix [ns after the
#: recorder's base; 0 in lockstep].
ROW_IN = ("t_ns", "answer_tick", "tick_s", "omega", "late_ms", "wall_ns")
RI_T_NS, RI_ANSWER_TICK, RI_TICK_S, RI_OMEGA, RI_LATE_MS, RI_WALL_NS = range(len(ROW_IN))
#: The records the app keeps for its node to take (``EcuApp.records``), in blocks of BLOCK ticks
#: (``dbc.node.record_layout``): a node takes them a block at a time (or sooner, with an event to place), one copy
#: for all, and its recorder samples the bus health with each block (the ECU node's ``health_every``). A
#: hand-over costs the tick as much as several ticks' records, so it is rare (``benchmarks/bench_telemetry.py``):
#: the ECU's .rrd has its bus health every BLOCK ticks; its trace has each tick's rejections in ``faults``.
BLOCK = 50
#: ``k % BLOCK`` once the record of tick k - 1 has closed its block (``record_layout.closes_block``), worked out
#: once: the check runs every tick
_CLOSED = next(j + 1 for j in range(BLOCK) if closes_block(j, BLOCK)) % BLOCK


@per_tick
def ecu_tick_row(
    st, es, inp, have_sample: bool, wheel: int, driver_ok: bool, app_faults: int, p_ecu, p, sig, eo, ri, row, rows
) -> int:
    """``ecu_tick``, then the tick's record into the float64 vector ``row`` (HEAD's fields, the firmware's
    signals, TAIL's) from ``ri`` (``ROW_IN``), and into row ``block_row(k, BLOCK)`` of ``rows`` as a recorder
    takes a record (``dbc.node.record_layout``: the prefix, then the fields): written in the compiled tick, so
    that recording it costs its node no Python per tick. Before the firmware has started the record has no
    wheel speed, signals or command of its own (NaN, NaN, 0) and its time is the ECU's clock. Returns whether
    the supervisor clamped the command (``ecu.supervisor.CLAMP_*``)."""
    ecu_tick(st, es, inp, have_sample, wheel, driver_ok, app_faults, p_ecu, p, sig, eo)
    started = es[ES_STARTED] != 0.0
    answer = ri[RI_ANSWER_TICK]
    ecu_t = ri[RI_T_NS] / 1e9
    row[R_T] = answer * ri[RI_TICK_S] if answer >= 0.0 and started else ecu_t
    row[R_ECU_T] = ecu_t
    row[R_SIM_TICK] = answer
    row[R_OMEGA] = ri[RI_OMEGA] if started else math.nan
    n = row.shape[0]
    for i in range(n - R_SIGNALS - N_TAIL):
        row[R_SIGNALS + i] = sig[i] if started else math.nan
    row[n + R_PB_CONTROL] = eo[EO_PB_CONTROL] if started else 0.0
    row[n + R_PB_CMD] = eo[EO_PB_CMD]
    row[n + R_MODE] = eo[EO_MODE]
    row[n + R_FAULTS] = eo[EO_FAULTS]
    row[n + R_LATE_MS] = ri[RI_LATE_MS]
    rec = rows[block_row(int(inp[I_TICK]), BLOCK)]
    rec[P_T], rec[P_TICK], rec[P_WALL] = row[R_T], answer, ri[RI_WALL_NS]
    for i in range(n):
        rec[PREFIX + i] = row[i]
    return int(eo[EO_CLAMPED])


_INPUTS = struct.Struct("=4d")  #: inp's I_TICK, I_DT, I_OMEGA, I_DRIVER_PB, in one store (not four setitems)
_ROW_IN = struct.Struct(f"={len(ROW_IN)}d")  #: ROW_IN, in one store
assert (I_TICK, I_DT, I_OMEGA, I_DRIVER_PB) == (0, 1, 2, 3)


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
        self._flash()
        #: the last tick's record as the compiled tick wrote it (``ecu_tick_row``; what a node records) and its
        #: inputs besides the tick's (``ROW_IN``)
        self.row = np.full(len(self.Record._fields), math.nan)
        #: the records of the last ticks as a node records them (``ecu_tick_row``): tick k's in row
        #: block_row(k, BLOCK)
        self.records = np.full((BLOCK, PREFIX + len(self.Record._fields)), math.nan)
        self._ri = np.zeros(len(ROW_IN))
        self._ri[RI_TICK_S] = self.tick_s
        self._pack_row_in = _ROW_IN.pack_into
        self._values: list | None = None  #: ``row`` as floats, once a tick has run
        self._take: Callable[[np.ndarray], None] | None = None  #: where the records go (``record_to``)
        self._taken = 0  #: the ticks whose records ``take`` has
        self._seen = 0  #: the events there were then
        self._status_of = {msg: self.Record._fields.index(col) for msg, col in self._status_columns().items()}
        self.fresh: Decoded | None = None  #: newest wheel-speed frame not yet used
        self.signals: dict[str, dict[str, float]] = {}  #: each message's newest accepted values (diagnostics)
        self.driver_pb = 0.0
        self.k = 0  #: ECU ticks run
        self.sim_tick = -1  #: unwrapped simulator tick of the last measurement used
        self.answer_tick = -1  #: unwrapped tick of the newest wheel-speed frame: BrakeCommand echoes it
        self.omega = math.nan  #: the last wheel speed used [rad/s]
        self.mode, self.faults = -1, 0  #: the last tick's mode and faults (``BrakeMode``, ``FaultFlag`` bits)
        self.events: list[tuple[float, str, str]] = []  #: (t [s], level, text): mode and fault changes
        self._reported = self.codec.totals()
        self.plausibility = Plausibility()  #: the front-left wheel speed against front-right
        self._faults_seen = 0  #: FaultFlag bits seen since the last EcuDiagnostic
        self._clamps_said = 0  #: the kinds of clamp (``ecu.supervisor.CLAMP_*``) an event has told of
        self._every_status = self.codec.every("EcuStatus")
        self._every_diagnostic = self.codec.every("EcuDiagnostic")
        self.warm_up()  # compiled (or loaded from the cache) now: never inside a timed loop

    def _flash(self) -> None:
        """The vehicle's part of the app: its firmware bound into its tick, the tick's arrays and its record."""
        pb_step = self.codec.db.get_message_by_name("BrakeCommand").get_signal_by_name("BrakePressureCmd").scale
        self.kernel = FirmwareKernel(self.fw, self.compiled, pb_step=float(pb_step))
        self._tick = self.kernel.of(ecu_tick_row)
        #: the firmware's state vector (its ``STATE``), the tick's own (``ecu.firmware.ECU_STATE``), the inputs,
        #: the firmware's signals (the last computed ones, when a tick had no new sample), the tick's results
        self.state, self._es, self._inp, self._sig, self._eo = self.kernel.new_state()
        self.Record = tick_record(self.fw.SIGNALS)
        self._pack_inputs = _INPUTS.pack_into

    def _status_columns(self) -> dict[str, str]:
        """EcuStatus's signals and the record's column each carries (those the firmware has)."""
        return {msg: sig for msg, sig in STATUS.items() if sig in self.fw.SIGNALS}

    @property
    def columns(self) -> tuple[str, ...]:
        """The record's columns, ecu_trace.csv's."""
        return self.Record._fields

    @property
    def entities(self) -> dict[str, str]:
        """The Rerun entities /ecu/<name>, each an expression over the record's columns (computed by the
        recorder): the measured wheel speed, the firmware's signals and its further entities, the commands, mode
        and faults."""
        return {"omega_meas": "omega", **{s: s for s in self.fw.SIGNALS}, **self.fw.ENTITIES, **{s: s for s in TAIL}}

    @property
    def tick_s(self) -> float:
        return self.fw.calibration.controller.tick

    @property
    def firmware_state(self) -> tuple[float, ...]:
        """The firmware's state, as a snapshot."""
        return tuple(float(v) for v in self.state)

    @property
    def last(self):
        """The last tick's record (``tick_record``; None before the first tick), made from ``row``."""
        v = self._values
        if v is None:
            return None
        return _new(
            self.Record,
            (*v[:R_SIM_TICK], int(v[R_SIM_TICK]), *v[R_SIM_TICK + 1 : R_MODE], self.mode, self.faults, v[R_LATE_MS]),
        )

    def warm_up(self) -> None:
        """Compile the tick (or load it from the cache) now, on a scratch state: never inside the timed loop."""
        st, es, inp, sig, eo = self.kernel.new_state()
        inp[I_OMEGA] = 90.0
        row, ri, rows = self.row.copy(), self._ri.copy(), self.records.copy()
        p_ecu, p = self.kernel.p_ecu, self.kernel.p
        self._tick(st, es, inp, True, WHEEL_FRESH, True, 0, p_ecu, p, sig, eo, ri, row, rows)
        self.kernel.mark_cached(ecu_tick_row)

    def is_cached(self) -> bool:
        """Whether the compiled tick of this firmware is in the on-disk cache already."""
        return self.kernel.is_cached(ecu_tick_row)

    def receive(self, msg: can.Message, t_ns: int) -> Decoded | None:
        """Take one received frame at t_ns [ns]; rejected frames are counted by the codec and ignored."""
        d = self.codec.decode(msg, t_ns)
        if d is None:
            return None
        self.signals[d.name] = d.signals
        if d.name == "WheelSpeedFront":
            self.fresh = d
        elif d.name == "DriverBrakeDemand":
            self.driver_pb = d.signals["DriverPressure"]
        return d

    def step(self, t_ns: int, late_ms: float = 0.0, wall_ns: int = 0) -> list[can.Message]:
        """One ECU tick at t_ns [ns], late_ms [ms] after its time (real time: for the record): the frames to
        send, BrakeCommand last. The tick's record is then in ``row`` (and ``last``) and in ``records``, with
        wall_ns (the recorder's wall clock, real time) in its prefix."""
        codec = self.codec
        driver_ok, reported, auth = self._begin(t_ns)
        wheel = WHEEL_FRESH if codec.is_valid("WheelSpeedFront", t_ns) else WHEEL_STALE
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
        if self.plausibility.implausible:
            wheel |= WHEEL_IMPLAUSIBLE
        if d is not None:
            self.answer_tick = unwrap_tick(self.answer_tick, d.tick)
            omega = self.omega = float(d.signals["WheelSpeedFL"])  # recorded even when not valid yet
            if wheel == WHEEL_FRESH:
                dt = (self.answer_tick - self.sim_tick) * self.tick_s
                self.sim_tick = self.answer_tick
        self._pack_inputs(self._inp, 0, self.k, dt, omega, float(self.driver_pb))  # I_TICK .. I_DRIVER_PB
        self._pack_row_in(
            self._ri,
            0,
            t_ns,
            self.answer_tick,
            self.tick_s,
            self.omega,
            late_ms,
            wall_ns,
        )
        clamped = self._tick(
            self.state,
            self._es,
            self._inp,
            d is not None,
            wheel,
            driver_ok,
            reported,
            self.kernel.p_ecu,
            self.kernel.p,
            self._sig,
            self._eo,
            self._ri,
            self.row,
            self.records,
        )
        v = self._values = self.row.tolist()  # the record as floats at once (numpy's scalars cost more, each)
        command = codec.encode(
            "BrakeCommand",
            {"BrakeMode": int(v[R_MODE]), "BrakePressureCmd": v[R_PB_CMD]},
            tick=max(self.answer_tick, 0),
        )
        return self._end(t_ns, int(v[R_MODE]), int(v[R_FAULTS]), clamped, auth, command)

    def _begin(self, t_ns: int) -> tuple[bool, int, tuple[str, str] | None]:
        """A tick's start, whatever its vehicle: the receive timeouts; whether the driver's demand is valid, the
        bits the app reports beside the supervisor's decision (ints on the tick's path, not IntFlags: cheaper) and
        the authentication event to tell, if any."""
        codec = self.codec
        codec.check_timeouts(t_ns)
        driver_ok = bool(codec.is_valid("DriverBrakeDemand", t_ns))
        reported = self._rejection_faults()
        auth = codec.auth_event(t_ns)
        if codec.auth_raised:
            reported |= _AUTH_FAILURES
        return driver_ok, reported, auth

    def _end(self, t_ns: int, mode: int, faults: int, clamped: int, auth, command: can.Message) -> list[can.Message]:
        """A tick's end, whatever its vehicle: its events, the frames to send (the command last) and, once a block
        is written or an event is to be placed at its tick, the records out."""
        self._note_changes(t_ns, mode, faults)
        if clamped & ~self._clamps_said:
            self._note_clamp(t_ns, clamped)
        self.mode, self.faults = mode, faults
        if auth is not None:
            self.events.append((t_ns / 1e9, *auth))
        self._faults_seen |= faults
        frames = []
        if self.k % self._every_status == 0:
            frames.append(self._status())
        if self.k % self._every_diagnostic == 0:
            frames.append(self._diagnostic())
        frames.append(command)
        self.k = k = self.k + 1
        # the block's last row written, or an event to place at its tick: the records out
        if self._take is not None and (k % BLOCK == _CLOSED or len(self.events) != self._seen):
            self.hand_over()
        return frames

    def in_abs_control(self, t_ns: int) -> bool:
        """Whether the ABS is in control of a wheel (``CarEcuApp``'s): a quarter car's four wheel speeds are its one
        wheel's, and never differ for it."""
        return False

    def restart(self) -> None:
        """A hard reset (UDS ECUReset): the firmware's state and the tick's as at power-up, the plausibility
        check anew. The codec's counters and SecOC freshness go on, as an ECU keeps them across a reset (else
        its receivers would take its next frames for replays)."""
        for now, fresh in zip((self.state, self._es, self._inp, self._sig, self._eo), self.kernel.new_state()):
            now[:] = fresh
        self.plausibility = Plausibility()
        self.fresh, self.omega = None, math.nan

    def record_to(self, take: Callable[[np.ndarray], None] | None) -> None:
        """From now on, hand the ticks' records (``records``: what a recorder's ``tick_rows`` takes) to ``take``
        in pieces: every BLOCK ticks, sooner when the tick had an event to place at its tick; the rest with
        ``hand_over``. None: keep them (the last BLOCK ticks') to itself."""
        self._take, self._taken, self._seen = take, self.k, len(self.events)

    def hand_over(self) -> None:
        """The records of the ticks since the last hand-over to ``take`` (``record_to``), in one piece: they never
        wrap in between, as each block is handed over once its last row is written."""
        k = self.k
        if self._take is not None and k > self._taken:
            self._take(self.records[block_row(self._taken, BLOCK) : block_row(k - 1, BLOCK) + 1])
            self._taken, self._seen = k, len(self.events)

    @property
    def clamped(self) -> dict[str, int]:
        """The ticks whose command the supervisor clamped (``ecu.supervisor.hold_in``), by bound."""
        counted = {CLAMP_LOW: self._es[ES_CLAMPED_LOW], CLAMP_HIGH: self._es[ES_CLAMPED_HIGH]}
        return {name: int(counted[c]) for c, name in CLAMP_NAMES.items()}

    def _note_clamp(self, t_ns: int, clamped: int) -> None:
        """An event for the first tick whose command was clamped to each bound; the later ones are counted."""
        self._clamps_said |= clamped
        cmd, demand = self._eo[EO_PB_CONTROL], self.driver_pb
        if clamped == CLAMP_LOW:
            text = f"firmware commanded {cmd:.0f} Pa, below 0: held at 0 (each such tick counted: commands_clamped)"
            self.events.append((t_ns / 1e9, "WARN", text))
        elif clamped == CLAMP_HIGH:
            text = f"command above the driver's demand of {demand:.0f} Pa: held to it (counted: commands_clamped)"
            self.events.append((t_ns / 1e9, "INFO", text))

    def _note_changes(self, t_ns: int, mode: int, faults: int) -> None:
        """Events for a change of mode or of the faults that hold (not the rejections, reported per tick)."""
        if mode != self.mode:
            level = "WARN" if mode == BrakeMode.FAULT else "INFO"
            self.events.append((t_ns / 1e9, level, f"mode {BrakeMode(mode).name}"))
        held = faults & ~_REJECTIONS
        if self.k and held != self.faults & ~_REJECTIONS:
            if held:
                self.events.append((t_ns / 1e9, "WARN", f"fault {FaultFlag(held).name}"))
            else:
                self.events.append((t_ns / 1e9, "INFO", "faults cleared"))

    def _rejection_faults(self) -> int:
        """Rejections since the last tick raise their fault bit for that tick (FaultFlag bits as an int)."""
        now, was = self.codec.totals(), self._reported  # RxCounts, read by name
        if now == was:
            return 0
        f = 0
        if now.crc > was.crc:
            f |= _BAD_CRC
        if now.counter > was.counter:
            f |= _COUNTER_ERROR
        if now.length > was.length:
            f |= _WRONG_LENGTH
        self._reported = now
        return f

    def _status(self) -> can.Message:
        v = self._values
        vals = {msg: v[i] for msg, i in self._status_of.items()}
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
