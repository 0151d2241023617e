"""The four-wheel ECU's tick around any four-wheel firmware (``ecu.interface.Firmware4``, ``ecu.four_wheel``): the
vehicle layer's speed reference, the firmware's step, select-low and the yaw limiter, the supervisor, as plain
scalar code.

``ecu_tick4`` is the whole tick a car's ECU runs, on a bus (``ecu.app``) and in the two-track closed loop. It calls
the firmware by two bare names, ``fw4_start`` and ``fw4_step``, that ``dbc.base.jit`` binds (``FirmwareKernel4``;
through ``PerWheel`` also ``fw_start`` and ``fw_step``, to the single-wheel firmware's functions). The quarter car
runs ``ecu.firmware.ecu_tick``, untouched.

Order of one tick (docs/decisions.md, "The vehicle layer"): the reference first, so that a firmware may read it;
the firmware; select-low and the yaw limiter on its commands; then the supervisor on each wheel, with one mode
for the car (the worst wheel's fault is the car's: a car's ABS falls back to plain braking on all four).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ecu.firmware import (
    E_DRIVER_THRESHOLD,
    E_PB_STEP,
    E_SUPERVISE,
    E_V_MIN,
    E_V_REF,
    FirmwareKernel,
    quantize,
)
from ecu.firmwares.speed_reference import R
from ecu.four_wheel import PerWheel
from ecu.interface import I_DRIVER_PB, I_DT, I_LOAD, I_OMEGA, I_PB_APPLIED, INPUTS, VEHICLE, V
from ecu.supervisor import (
    ABS_ACTIVE,
    CLAMP_HIGH,
    CLAMP_LOW,
    CLAMP_NONE,
    FAULT,
    WHEEL_FRESH,
    hold_in,
    supervise_code,
)
from ecu.vectors import indices, size
from ecu.vehicle_layer import (
    REFERENCE_SIZE,
    VP,
    WHEELS,
    fastest_wheel,
    load_decel_step,
    reference_error,
    reference_start,
    reference_step,
    vehicle_layer,
    vehicle_params,
    wheel_load,
)

#: The tick's own state: whether the firmware has started, the ticks and wheels whose command the supervisor
#: clamped up to 0 and down to the driver's demand (``ecu.supervisor.hold_in``), the last commands sent [Pa] (four,
#: in ``WHEELS``' order), the reference's state, the yaw limiter's allowance and the deceleration the load estimate
#: follows [m/s^2] (``ecu.vehicle_layer``). ``ES4`` is its index table.
ECU_STATE4 = ("started", "clamped_low", "clamped_high", "pb_cmd", "reference", "yaw_allow", "load_decel")
ES4_SIZES = {"pb_cmd": len(WHEELS), "reference": REFERENCE_SIZE}
ES4 = indices(ECU_STATE4, ES4_SIZES)

#: What the tick decided per wheel, a row each (``wo[WO.<name>]``, a column per wheel): the command sent [Pa], before
#: the frame's quantization, the firmware's own (0 on a tick that computed nothing), the command in force as the
#: firmware got it, and whether select-low or the yaw limiter changed it (0/1).
WHEEL_OUT = ("pb_cmd", "pb_limited", "pb_control", "pb_applied", "select_low", "yaw_limited")
WO = indices(WHEEL_OUT)

#: What the tick decided for the car: the mode, the faults, whether it computed, whether a wheel's command was
#: clamped (``ecu.supervisor.CLAMP_*``, the first wheel's that was), the speed reference [m/s] and its error
#: against the true speed [m/s] (NaN on a bus). ``EO4`` is its index table.
ECU_OUT4 = ("mode", "faults", "computed", "clamped", "v_ref", "v_ref_error")
EO4 = indices(ECU_OUT4)


def fw4_start(st, inp, veh, p) -> None:
    """The four-wheel firmware's ``start4``, bound by ``dbc.base.jit`` (``FirmwareKernel4``)."""
    raise NotImplementedError("ecu_tick4 runs through FirmwareKernel4, which binds the firmware")


def fw4_step(st, inp, veh, p, sig, cmd) -> None:
    """The four-wheel firmware's ``step4``, bound by ``dbc.base.jit`` (``FirmwareKernel4``)."""
    raise NotImplementedError("ecu_tick4 runs through FirmwareKernel4, which binds the firmware")


def speed_for_supervisor(inp, veh, sig, p_ecu, p_veh) -> float:
    """The car's speed the supervisor checks against v_min [m/s]: the vehicle layer's reference, or without it the
    fastest wheel's own estimate (the firmware's V.v_ref signal), or the fastest wheel's r omega."""
    if p_veh[VP.reference] != 0.0:
        return veh[V.v_ref]
    v_ref = int(p_ecu[E_V_REF])
    if v_ref < 0:
        return fastest_wheel(inp[:, I_OMEGA], p_veh)
    v = -math.inf
    for w in range(4):
        v = max(v, sig[w, v_ref])
    return v


def ecu_tick4(
    st, es, inp, veh, have_sample: bool, wheel: int, driver_ok: bool, app_faults: int, p_ecu, p_veh, p, sig, wo, eo
) -> None:
    """The four-wheel ECU's tick: on new fresh wheel speeds the reference and the firmware's step (its start first,
    on the first samples: then dt = 0 and no command in force; a four-wheel firmware restarts what diverges itself,
    ``PerWheel`` the wheel whose state is not finite), the vehicle layer on its four commands, then the supervisor
    (``ecu.supervisor.supervise_code``) on each wheel's command, with the wheel speeds' state (``wheel``:
    ``WHEEL_*`` bits, for all four), the driver's demand and the app's fault bits, and one mode for the car: any
    wheel's fault is the car's. In ABS_ACTIVE without a new sample each wheel's last command is held, under the
    demand. ``inp`` (a row per wheel, ``ecu.interface.INPUTS``) and ``veh[V.v_true]`` are filled by the caller but
    for the commands in force, the last ones sent. Updates ``st``, ``es`` (``ECU_STATE4``), ``veh``, ``sig``,
    ``wo`` (``WHEEL_OUT``) and ``eo`` (``ECU_OUT4``) in place."""
    computed = have_sample and wheel == WHEEL_FRESH
    for w in range(4):
        sent = es[ES4.pb_cmd + w]
        inp[w, I_PB_APPLIED] = sent if math.isfinite(sent) else 0.0
        wo[WO.pb_control, w] = 0.0
    driver_pb = inp[0, I_DRIVER_PB]
    if computed:
        omega = inp[:, I_OMEGA]
        dt = inp[0, I_DT]
        v_prev = es[ES4.reference + R.v_ref]
        if es[ES4.started] == 0.0:
            for w in range(4):
                inp[w, I_DT], inp[w, I_PB_APPLIED] = 0.0, 0.0
            dt = 0.0
            veh[V.v_ref] = reference_start(es, ES4.reference, omega, p_veh)
            fw4_start(st, inp, veh, p)
            es[ES4.started] = 1.0
        else:
            veh[V.v_ref] = reference_step(es, ES4.reference, omega, dt, p_veh)
        veh[V.a_ref] = es[ES4.reference + R.a_ref]
        es[ES4.load_decel] = load_decel_step(es[ES4.load_decel], v_prev, veh[V.v_ref], dt, p_veh)
        for w in range(4):
            inp[w, I_LOAD] = wheel_load(w, es[ES4.load_decel], p_veh)
        fw4_step(st, inp, veh, p, sig, wo[WO.pb_control])
        for w in range(4):
            wo[WO.pb_limited, w] = wo[WO.pb_control, w]
            wo[WO.pb_applied, w] = inp[w, I_PB_APPLIED]
        vehicle_layer(
            wo[WO.pb_limited], wo[WO.pb_control], driver_pb, dt, p_veh, es, ES4.yaw_allow,
            wo[WO.select_low], wo[WO.yaw_limited],
        )  # fmt: skip
    started = es[ES4.started] != 0.0
    v_hat = speed_for_supervisor(inp, veh, sig, p_ecu, p_veh) if started else 0.0
    mode, faults, clamped_any = ABS_ACTIVE, app_faults, CLAMP_NONE
    for w in range(4):
        # the command in force: the firmware's new one (after the vehicle layer), else the last one sent (none: 0)
        sent = es[ES4.pb_cmd + w]
        pb_in_force = wo[WO.pb_limited, w] if computed else (sent if math.isfinite(sent) else 0.0)
        if p_ecu[E_SUPERVISE] != 0.0:
            mode_w, pb, faults_w, clamped = supervise_code(
                wheel, driver_ok, driver_pb, v_hat, pb_in_force, p_ecu[E_DRIVER_THRESHOLD], p_ecu[E_V_MIN], app_faults
            )
            faults |= faults_w
            if w == 0 or mode_w == FAULT:
                mode = mode_w
        else:
            pb, clamped = hold_in(pb_in_force, math.inf)
        if clamped == CLAMP_LOW:
            es[ES4.clamped_low] += 1.0
        elif clamped == CLAMP_HIGH:
            es[ES4.clamped_high] += 1.0
        if clamped_any == CLAMP_NONE:
            clamped_any = clamped
        wo[WO.pb_cmd, w] = pb
    for w in range(4):
        pb = driver_pb if mode == FAULT else wo[WO.pb_cmd, w]  # one wheel's fault is the car's: plain braking
        wo[WO.pb_limited, w] = pb
        if p_ecu[E_PB_STEP] > 0.0:
            pb = quantize(pb, p_ecu[E_PB_STEP])  # the command as its frame carries it
        wo[WO.pb_cmd, w] = pb
        es[ES4.pb_cmd + w] = pb  # the firmware's next command in force is what the wheel gets
    eo[EO4.mode], eo[EO4.faults], eo[EO4.computed] = mode, faults, 1.0 if computed else 0.0
    eo[EO4.clamped] = clamped_any
    eo[EO4.v_ref] = veh[V.v_ref] if started else math.nan
    eo[EO4.v_ref_error] = reference_error(veh[V.v_ref], veh[V.v_true]) if started else math.nan


class Tick4Arrays(NamedTuple):
    """The arrays a four-wheel tick updates (``ecu_tick4``'s arguments of the same names)."""

    st: np.ndarray  #: the firmware's state, a row per wheel
    es: np.ndarray  #: the tick's own (``ECU_STATE4``)
    inp: np.ndarray  #: the inputs, a row per wheel (``ecu.interface.INPUTS``)
    veh: np.ndarray  #: the vehicle's entries (``ecu.interface.VEHICLE``)
    sig: np.ndarray  #: the firmware's signals, a row per wheel
    wo: np.ndarray  #: the tick's results per wheel (``WHEEL_OUT``, a column per wheel)
    eo: np.ndarray  #: the tick's results for the car (``ECU_OUT4``)


@dataclass
class FirmwareKernel4(FirmwareKernel):
    """A four-wheel firmware (``ecu.interface.Firmware4``) bound into the four-wheel tick, as ``FirmwareKernel`` binds
    a quarter car's: the tick (compiled or not), the arrays it takes (``new_state``), fresh state; ``p_veh`` the
    vehicle layer's numbers."""

    p_veh: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        cals = self.fw.calibrations
        self.p_veh = vehicle_params(
            self.fw.vehicle, [c.model.r for c in cals], [c.model.Fn for c in cals], [c.load_transfer for c in cals]
        )

    @property
    def bind(self) -> dict[str, Callable]:
        fw = self.fw
        bound = {"fw4_start": type(fw).start4, "fw4_step": type(fw).step4}
        if isinstance(fw, PerWheel):
            bound.update(fw_start=fw.single.start, fw_step=fw.single.step)
        return bound

    def new_state(self) -> Tick4Arrays:
        """The tick's arrays before power-up."""
        es = np.zeros(size(ECU_STATE4, ES4_SIZES))
        es[ES4.pb_cmd : ES4.pb_cmd + 4] = math.nan  # no command sent yet
        es[ES4.yaw_allow] = math.nan  # no split yet
        veh = np.full(len(VEHICLE), math.nan)
        return Tick4Arrays(
            st=np.ascontiguousarray(self.fw.new_state()),
            es=es,
            inp=np.zeros((4, len(INPUTS))),
            veh=veh,
            sig=np.full((4, max(len(self.fw.SIGNALS), 1)), math.nan),
            wo=np.zeros((len(WHEEL_OUT), 4)),
            eo=np.zeros(len(ECU_OUT4)),
        )
