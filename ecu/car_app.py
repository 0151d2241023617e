"""A four-wheel car's ECU application: ``ecu.app.EcuApp`` with the four-wheel tick (``ecu.firmware4``) between its
frames. It ticks on WheelSpeedFront with the WheelSpeedRear of the same Tick and answers with WheelBrakeCommand,
the four pressures in one frame (docs/can-contract.md).

Plausibility on a car: each axle's left wheel against its right (``ecu.plausibility``), only on the samples where
neither of the two is in control (its firmware asked for less than the driver's demand within the last
``PlausibilityLimits.control_hold_s``): on split-mu and in a turn the wheels of an axle differ for real, and the
check must not take the brake from the ABS in exactly the stops it is for (docs/decisions.md, "Four wheels").
"""

from __future__ import annotations

import functools
import math
from collections import namedtuple
from dataclasses import dataclass

import can

from dbc.base.jit import per_tick
from dbc.codec import Decoded
from dbc.messages import WHEEL_PRESSURES, unwrap_tick
from dbc.node.record_layout import P_T, P_TICK, P_WALL, PREFIX, block_row
from ecu.app import BLOCK, RI_ANSWER_TICK, RI_LATE_MS, RI_T_NS, RI_TICK_S, RI_WALL_NS, STATUS, EcuApp
from ecu.firmware4 import EO4, ES4, WO, FirmwareKernel4, ecu_tick4
from ecu.interface import I_DRIVER_PB, I_DT, I_OMEGA, I_TICK, Firmware4, V
from ecu.plausibility import Plausibility
from ecu.supervisor import CLAMP_HIGH, CLAMP_LOW, CLAMP_NAMES, WHEEL_FRESH, WHEEL_IMPLAUSIBLE, WHEEL_STALE
from ecu.vehicle_layer import WHEELS

#: A car tick's record around the firmware's signals of each wheel (``<signal>_<wheel>``, wheel by wheel): before
#: them t, ecu_t and sim_tick as the quarter car's (``ecu.app.HEAD``), the four measured wheel speeds [rad/s], the
#: speed reference [m/s]; after them the four firmware commands and the four commands sent [Pa], and mode, faults
#: and late_ms as the quarter car's.
HEAD4 = ("t", "ecu_t", "sim_tick", *(f"omega_{w}" for w in WHEELS), "v_ref")
TAIL4 = (*(f"pb_control_{w}" for w in WHEELS), *(f"pb_cmd_{w}" for w in WHEELS), "mode", "faults", "late_ms")
R4_T, R4_ECU_T, R4_SIM_TICK, R4_OMEGA = range(4)  # R4_OMEGA: four entries
R4_V_REF = HEAD4.index("v_ref")
R4_SIGNALS = len(HEAD4)
N4_TAIL = len(TAIL4)
R4_PB_CONTROL, R4_PB_CMD = -N4_TAIL, -N4_TAIL + 4  # four entries each, from the end
R4_MODE, R4_FAULTS, R4_LATE_MS = range(-3, 0)


@functools.cache
def car_tick_record(signals: tuple[str, ...]) -> type:
    """The record of one tick of a car's firmware with these signals per wheel."""
    return namedtuple("CarEcuTick", (*HEAD4, *(f"{s}_{w}" for w in WHEELS for s in signals), *TAIL4))


@per_tick
def car_tick_row(
    st, es, inp, veh, have_sample: bool, wheel: int, driver_ok: bool, app_faults: int, p_ecu, p_veh, p, sig, wo, eo,
    ri, row, rows,
) -> int:  # fmt: skip
    """``ecu_tick4``, then the tick's record into ``row`` (``car_tick_record``'s fields) from ``ri``
    (``ecu.app.ROW_IN``; its omega unused: the four are ``inp``'s) and into row ``block_row(k, BLOCK)`` of
    ``rows`` as a recorder takes it, as ``ecu.app.ecu_tick_row`` does for the quarter car. Returns whether a wheel's
    command was clamped (``ecu.supervisor.CLAMP_*``)."""
    ecu_tick4(st, es, inp, veh, have_sample, wheel, driver_ok, app_faults, p_ecu, p_veh, p, sig, wo, eo)
    started = es[ES4.started] != 0.0
    answer = ri[RI_ANSWER_TICK]
    ecu_t = ri[RI_T_NS] / 1e9
    row[R4_T] = answer * ri[RI_TICK_S] if answer >= 0.0 and started else ecu_t
    row[R4_ECU_T] = ecu_t
    row[R4_SIM_TICK] = answer
    n = row.shape[0]
    n_sig = (n - R4_SIGNALS - N4_TAIL) // 4
    for w in range(4):
        row[R4_OMEGA + w] = inp[w, I_OMEGA] if started else math.nan
        for i in range(n_sig):
            row[R4_SIGNALS + w * n_sig + i] = sig[w, i] if started else math.nan
        row[n + R4_PB_CONTROL + w] = wo[WO.pb_control, w] if started else 0.0
        row[n + R4_PB_CMD + w] = wo[WO.pb_cmd, w]
    row[R4_V_REF] = eo[EO4.v_ref]
    row[n + R4_MODE] = eo[EO4.mode]
    row[n + R4_FAULTS] = eo[EO4.faults]
    row[n + R4_LATE_MS] = ri[RI_LATE_MS]
    rec = rows[block_row(int(inp[0, I_TICK]), BLOCK)]
    rec[P_T], rec[P_TICK], rec[P_WALL] = row[R4_T], answer, ri[RI_WALL_NS]
    for i in range(n):
        rec[PREFIX + i] = row[i]
    return int(eo[EO4.clamped])


@dataclass
class CarEcuApp(EcuApp):
    """A car's ECU between frames, running any four-wheel firmware (``ecu.interface.Firmware4``, or a single-wheel
    one on each wheel through ``ecu.four_wheel.PerWheel``)."""

    fw: Firmware4

    def _flash(self) -> None:
        scale = self.codec.db.get_message_by_name("WheelBrakeCommand").get_signal_by_name(WHEEL_PRESSURES[0]).scale
        self.kernel = FirmwareKernel4(self.fw, self.compiled, pb_step=float(scale))
        self._tick = self.kernel.of(car_tick_row)
        self.arrays = self.kernel.new_state()  #: the four-wheel tick's arrays (``ecu.firmware4.Tick4Arrays``)
        self.state, self._es, self._eo = self.arrays.st, self.arrays.es, self.arrays.eo
        self.Record = car_tick_record(self.fw.SIGNALS)
        self.rear: Decoded | None = None  #: the newest WheelSpeedRear
        self._new_checks()

    def _status_columns(self) -> dict[str, str]:
        columns = {msg: f"{sig}_fl" for msg, sig in STATUS.items() if sig in self.fw.SIGNALS}
        return {**columns, "VehicleSpeedEst": "v_ref"}

    @property
    def entities(self) -> dict[str, str]:
        """The Rerun entities /ecu/<name>: the speed reference, and per wheel (/ecu/<wheel>/...) its measured
        speed, the firmware's signals, the firmware's command and the command sent; mode and faults."""
        per_wheel = {}
        for w in WHEELS:
            per_wheel[f"{w}/omega_meas"] = f"omega_{w}"
            per_wheel.update({f"{w}/{s}": f"{s}_{w}" for s in self.fw.SIGNALS})
            per_wheel.update({f"{w}/{c}": f"{c}_{w}" for c in ("pb_control", "pb_cmd")})
        return {"v_ref": "v_ref", **per_wheel, "mode": "mode", "faults": "faults", "late_ms": "late_ms"}

    @property
    def firmware_state(self) -> tuple[float, ...]:
        return tuple(float(v) for v in self.state.ravel())

    @property
    def last(self):
        v = self._values
        if v is None:
            return None
        return self.Record(
            *v[:R4_SIM_TICK], int(v[R4_SIM_TICK]), *v[R4_SIM_TICK + 1 : R4_MODE], self.mode, self.faults, v[R4_LATE_MS]
        )

    def warm_up(self) -> None:
        a = self.kernel.new_state()
        a.inp[:, I_OMEGA] = 90.0
        row, ri, rows = self.row.copy(), self._ri.copy(), self.records.copy()
        k = self.kernel
        self._tick(
            a.st,
            a.es,
            a.inp,
            a.veh,
            True,
            WHEEL_FRESH,
            True,
            0,
            k.p_ecu,
            k.p_veh,
            k.p,
            a.sig,
            a.wo,
            a.eo,
            ri,
            row,
            rows,
        )
        k.mark_cached(car_tick_row)

    def is_cached(self) -> bool:
        return self.kernel.is_cached(car_tick_row)

    def receive(self, msg: can.Message, t_ns: int) -> Decoded | None:
        d = super().receive(msg, t_ns)
        if d is not None and d.name == "WheelSpeedRear":
            self.rear = d
        return d

    def step(self, t_ns: int, late_ms: float = 0.0, wall_ns: int = 0) -> list[can.Message]:
        """One ECU tick at t_ns [ns] (``EcuApp.step``): the frames to send, WheelBrakeCommand last."""
        codec, a = self.codec, self.arrays
        driver_ok, reported, auth = self._begin(t_ns)
        fresh = codec.is_valid("WheelSpeedFront", t_ns) and codec.is_valid("WheelSpeedRear", t_ns)
        wheel = WHEEL_FRESH if fresh else WHEEL_STALE
        d, self.fresh = self.fresh, None
        dt = 0.0
        if d is not None:
            self.answer_tick = unwrap_tick(self.answer_tick, d.tick)
            rear = self.rear
            if rear is None or rear.tick != d.tick:  # the rear wheels of another tick: no sample of the car
                wheel |= WHEEL_STALE
            omegas = (d.signals["WheelSpeedFL"], d.signals["WheelSpeedFR"])
            omegas += (rear.signals["WheelSpeedRL"], rear.signals["WheelSpeedRR"]) if rear is not None else (0.0, 0.0)
            a.inp[:, I_OMEGA] = omegas  # recorded even when not valid yet
            if self._implausible(t_ns, omegas):
                wheel |= WHEEL_IMPLAUSIBLE
            if wheel == WHEEL_FRESH:
                dt = (self.answer_tick - self.sim_tick) * self.tick_s
                self.sim_tick = self.answer_tick
        a.inp[:, I_TICK], a.inp[:, I_DT], a.inp[:, I_DRIVER_PB] = self.k, dt, float(self.driver_pb)
        a.veh[V.v_true] = math.nan  # no frame carries it
        self._pack_row_in(self._ri, 0, t_ns, self.answer_tick, self.tick_s, math.nan, late_ms, wall_ns)
        k = self.kernel
        clamped = self._tick(
            a.st, a.es, a.inp, a.veh, d is not None, wheel, driver_ok, reported, k.p_ecu, k.p_veh, k.p, a.sig, a.wo,
            a.eo, self._ri, self.row, self.records,
        )  # fmt: skip
        v = self._values = self.row.tolist()
        n = len(v)
        pressures = {name: v[n + R4_PB_CMD + w] for w, name in enumerate(WHEEL_PRESSURES)}
        mode = int(v[R4_MODE])
        command = codec.encode("WheelBrakeCommand", {"BrakeMode": mode, **pressures}, tick=max(self.answer_tick, 0))
        return self._end(t_ns, mode, int(v[R4_FAULTS]), clamped, auth, command)

    def restart(self) -> None:
        """A hard reset (``EcuApp.restart``): the four-wheel tick's arrays as at power-up, each axle's check anew."""
        for now, fresh in zip(self.arrays, self.kernel.new_state(), strict=True):
            now[...] = fresh
        self._new_checks()
        self.fresh, self.rear, self.omega = None, None, math.nan

    def _new_checks(self) -> None:
        self.axles = (Plausibility(), Plausibility())  #: each axle's left wheel against its right
        self.in_control_ns = [-math.inf] * 4  #: [ns] when each wheel's firmware last asked for less than the driver

    def _implausible(self, t_ns: int, omegas: tuple[float, float, float, float]) -> bool:
        """Each axle's check on this sample where neither of its wheels is in control (a firmware command below
        the driver's demand within the hold, the last tick's included); whether one of them holds the fault after
        it. The hold: a controller's command crosses the demand for a tick now and then (the observer SMC's on a
        wheel it just released), and such ticks are no return to the driver's brake."""
        wo, driver = self.arrays.wo, self.driver_pb
        for w in range(4):
            if wo[WO.pb_control, w] < driver:
                self.in_control_ns[w] = t_ns
        for axle, (left, right) in enumerate(((0, 1), (2, 3))):
            check = self.axles[axle]
            hold_ns = check.limits.control_hold_s * 1e9
            if t_ns - max(self.in_control_ns[left], self.in_control_ns[right]) <= hold_ns:
                check.skip()  # in control: the wheels differ for real
                continue
            was = check.implausible
            if check.update(omegas[left], omegas[right]) != was:
                name = ("front", "rear")[axle]
                text = f"{name} wheel speeds implausible left against right" if not was else f"{name} plausible again"
                self.events.append((t_ns / 1e9, "WARN" if not was else "INFO", text))
        return any(c.implausible for c in self.axles)

    def in_abs_control(self, t_ns: int) -> bool:
        """Whether a wheel's firmware asked for less than the driver's demand within the plausibility checks' hold
        before t_ns [ns]: the wheels differ for real, and no wheel-against-wheel test reads them
        (``ecu.diag.monitor``)."""
        hold_ns = self.axles[0].limits.control_hold_s * 1e9
        return t_ns - max(self.in_control_ns) <= hold_ns

    @property
    def clamped(self) -> dict[str, int]:
        counted = {CLAMP_LOW: self._es[ES4.clamped_low], CLAMP_HIGH: self._es[ES4.clamped_high]}
        return {name: int(counted[c]) for c, name in CLAMP_NAMES.items()}

    def _note_clamp(self, t_ns: int, clamped: int) -> None:
        self._clamps_said |= clamped
        if clamped == CLAMP_LOW:
            text = "a wheel's firmware command below 0: held at 0 (each such tick counted: commands_clamped)"
            self.events.append((t_ns / 1e9, "WARN", text))
        elif clamped == CLAMP_HIGH:
            text = f"a wheel's command above the driver's demand of {self.driver_pb:.0f} Pa: held to it (counted)"
            self.events.append((t_ns / 1e9, "INFO", text))
