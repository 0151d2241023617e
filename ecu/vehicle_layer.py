"""The vehicle layer a four-wheel ABS runs around its wheel controllers, once for every firmware: the vehicle-speed
reference from the four wheel speeds, select-low on the rear axle, and the yaw-moment build-up limiter on split-mu.

Plain scalar code (``dbc.base.jit`` compiles it into the four-wheel tick, ``ecu.firmware4``); each part is on or
off by calibration (``ecu.calibration.VehicleCalibration``).

- Reference. A braked wheel runs at or below the car's speed, so the fastest of the four bounds the car's speed
  from below; between the moments a wheel confirms it the reference falls at the adaptive slope of
  ``ecu.firmwares.speed_reference`` (Bosch Automotive Handbook, "Antilock braking system: the reference speed";
  Savaresi & Tanelli, *Active Braking Control Systems Design for Vehicles*, 2010, sec. 2.4). It also rises no
  faster than ``a_rise``: a car under braking does not speed up, a spike on one sensor must not lift it. In a
  turn the outer wheels run faster than the centre of gravity, by the yaw rate times half the track: the
  reference reads high there by as much (recorded as its error against the true speed where that is known).
- Select-low on the rear axle. Both rear wheels get the lower of their two commands: the rear wheel on the
  higher friction gives up some braking so that the rear axle keeps its lateral grip and adds no yaw moment
  (Bosch Automotive Handbook, "Antilock braking system: control of the rear wheels"; Burckhardt,
  *Fahrwerktechnik: Radschlupf-Regelsysteme*, 1993).
- Yaw-moment build-up limiter (Bosch's "Giermomentaufbauverzoegerung", GMA). On split-mu the front wheel on the
  low friction comes into control first; if the other front wheel's pressure followed the driver's at once, the
  difference of the braking forces would yaw the car faster than a driver can steer against it. So from the tick a
  front wheel comes into control (its firmware takes pressure away from the driver's demand), the front wheels'
  commands may differ by ``yaw_free`` at once and by ``yaw_rate`` more each second: the yaw moment of the front
  brakes builds up at a bounded rate, the delayed build-up on the high-mu wheel that the Bosch Automotive Handbook
  describes. The bound is on the difference to the other wheel's command, not on the wheel's own rise:
  once the allowance has grown past the high-mu wheel's own lock pressure that wheel is in its own ABS control and
  the limiter no longer binds, however often its firmware dumps and builds again; until then the high-mu wheel
  follows the low-mu wheel's dumps, as a GMA modulates it. The numbers are pressures of the car's own brake (as a
  real ECU's bar/s, calibrated per car; docs/car.md derives the default car's). It never raises a command: a
  firmware that dumps still dumps.
- Load estimate. Under braking the load moves to the front axle, by m d h / L at a deceleration d (Gillespie's
  axle loads, as the car's: docs/car.md); a wheel flashed with its static load alone reads the front tyre's
  extra force as a road of more friction and the rear's missing force as less. Each wheel's load is estimated
  from the reference's fall, lagged by the body's pitch (``load_decel_step``, ``wheel_load``), and given to its
  firmware as ``I_LOAD``. The lateral transfer is not estimated: the ECU has no lateral accelerometer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ecu.calibration import VehicleCalibration
from ecu.firmwares.speed_reference import REFERENCE, R, speed_ref_start, speed_ref_step
from ecu.vectors import indices, pack

#: The vehicle layer's numbers (``vehicle_params``), by name: each part on (1) or off (0); the reference's slope
#: bounds [m/s^2], its margin [-], its rise bound and its slope at the start [m/s^2]; the yaw limiter's front
#: pressure difference allowed at once [Pa] and its growth [Pa/s]; the load estimate's switch and its pitch lag
#: [s]; the four wheels' radii [m], static loads [N] and load gained per m/s^2 of deceleration [kg] (the ECU's
#: calibration), each from VP.r_fl, VP.fn_fl, VP.dfn_fl in ``WHEELS``' order.
VEHICLE_PARAMS = (
    "reference",
    "select_low_rear",
    "yaw_limiter",
    "a_min",
    "a_max",
    "margin",
    "a_rise",
    "a_start",
    "yaw_free",
    "yaw_rate",
    "load_estimate",
    "pitch_lag",
    "r_fl",
    "r_fr",
    "r_rl",
    "r_rr",
    "fn_fl",
    "fn_fr",
    "fn_rl",
    "fn_rr",
    "dfn_fl",
    "dfn_fr",
    "dfn_rl",
    "dfn_rr",
)
VP = indices(VEHICLE_PARAMS)

#: The wheels, in the order of every four-wheel vector and row: front left, front right, rear left, rear right.
WHEELS = ("fl", "fr", "rl", "rr")
W_FL, W_FR, W_RL, W_RR = range(len(WHEELS))

#: The reference's state, a slice laid out as ``speed_reference.REFERENCE`` from an offset in a vector.
REFERENCE_SIZE = len(REFERENCE)


def fastest_wheel(omega, p_veh) -> float:
    """The fastest wheel's speed over the ground r omega [m/s], from the four wheel speeds omega [rad/s]."""
    v = 0.0
    for w in range(4):
        v = max(v, omega[w] * p_veh[VP.r_fl + w])
    return v


def reference_start(st, i: int, omega, p_veh) -> float:
    """Start the reference (the slice of ``st`` from i) at the fastest wheel: the rolling car's speed [m/s]."""
    v = fastest_wheel(omega, p_veh)
    speed_ref_start(st, i, v, p_veh[VP.a_start])
    return v


def reference_step(st, i: int, omega, dt: float, p_veh) -> float:
    """Advance the reference by dt [s] to the four wheel speeds omega [rad/s]: the new v_ref [m/s]. The fastest
    wheel, bounded to rise at most a_rise over dt, is the wheel that confirms the speed."""
    v_wheel = min(fastest_wheel(omega, p_veh), st[i + R.v_ref] + p_veh[VP.a_rise] * dt)
    return speed_ref_step(st, i, v_wheel, dt, p_veh[VP.a_min], p_veh[VP.a_max], p_veh[VP.margin])


def select_low(cmd_left: float, cmd_right: float) -> float:
    """The rear axle's one command [Pa]: the lower of its two wheels' commands."""
    return min(cmd_left, cmd_right)


def in_control(pb_control: float, driver_pb: float) -> bool:
    """Whether a wheel's firmware is in control: it takes pressure away from the driver's demand [Pa]."""
    return pb_control < driver_pb


def yaw_allowance(allow: float, fl_in_control: bool, fr_in_control: bool, dt: float, p_veh) -> float:
    """The front pressure difference the yaw limiter allows this tick [Pa], from last tick's ``allow`` (NaN: none
    yet): yaw_free on the tick a front wheel first comes into control, then yaw_rate more each dt [s]; NaN again
    while neither front wheel is in control (the next split starts afresh)."""
    if not (fl_in_control or fr_in_control):
        return math.nan
    if math.isnan(allow):
        return p_veh[VP.yaw_free]
    return allow + p_veh[VP.yaw_rate] * dt


def yaw_limit(cmd: float, other_cmd: float, other_in_control: bool, allow: float) -> float:
    """A front wheel's command [Pa] under the yaw-moment build-up limiter: while the other front wheel is in control,
    no more than ``allow`` [Pa] above the other's command (other_cmd [Pa]); otherwise cmd as it is. The bound is on
    the difference: two wheels that build together (a uniform road) build freely, and a high-mu wheel whose firmware
    filled it at once follows the low-mu wheel's dumps until the allowance has grown."""
    if other_in_control:
        return min(cmd, other_cmd + allow)
    return cmd


def vehicle_layer(cmd, control, driver_pb: float, dt: float, p_veh, st, i: int, low_flags, yaw_flags) -> None:
    """Select-low on the rear axle and the yaw limiter on the front axle, on the four commands ``cmd`` [Pa] in
    place (each where the calibration turns it on). control: the firmware's four commands [Pa] (which wheels are
    in control, against the driver's demand driver_pb [Pa]); st[i]: the limiter's allowance (``yaw_allowance``),
    carried from tick to tick of dt [s]; low_flags, yaw_flags: (4,) flags it sets, per wheel, whether select-low or
    the yaw limiter changed the command (1) or not (0)."""
    for w in range(4):
        low_flags[w], yaw_flags[w] = 0.0, 0.0
    if p_veh[VP.select_low_rear] != 0.0:
        low = select_low(cmd[W_RL], cmd[W_RR])
        for w in (W_RL, W_RR):
            if cmd[w] != low:
                cmd[w], low_flags[w] = low, 1.0
    if p_veh[VP.yaw_limiter] != 0.0:
        fl_ctl, fr_ctl = in_control(control[W_FL], driver_pb), in_control(control[W_FR], driver_pb)
        allow = yaw_allowance(st[i], fl_ctl, fr_ctl, dt, p_veh)
        st[i] = allow
        fl = yaw_limit(cmd[W_FL], cmd[W_FR], fr_ctl, allow)
        fr = yaw_limit(cmd[W_FR], cmd[W_FL], fl_ctl, allow)
        if fl != cmd[W_FL]:
            cmd[W_FL], yaw_flags[W_FL] = fl, 1.0
        if fr != cmd[W_FR]:
            cmd[W_FR], yaw_flags[W_FR] = fr, 1.0


#: the least load the estimate gives a wheel, as a fraction of its static load [-]: a rear wheel's load that the
#: estimate would take to 0 (a deceleration past what the car's tyres give) still has a model
LOAD_FLOOR = 0.1


def load_decel_step(decel: float, v_prev: float, v_ref: float, dt: float, p_veh) -> float:
    """The deceleration the loads follow [m/s^2] after dt [s] (none: ``decel`` as it is), from its last value
    ``decel``: the speed reference's fall from v_prev to v_ref [m/s] over dt, within [0, a_max], through the
    body's pitch lag (first order, implicit Euler; the car's loads follow its acceleration so, docs/car.md). Not
    the reference's slope a_ref: that is measured only when a wheel re-joins the reference, and stays at its
    start value while the fastest wheel never leaves it (a lightly braked rear wheel on ice)."""
    if dt <= 0.0:
        return decel
    fall = min(max((v_prev - v_ref) / dt, 0.0), p_veh[VP.a_max])
    return decel + dt / (p_veh[VP.pitch_lag] + dt) * (fall - decel)


def wheel_load(w: int, decel: float, p_veh) -> float:
    """Wheel w's normal load [N] at the deceleration ``decel`` [m/s^2] (``load_decel_step``): its static load plus
    its share of the transfer, m d h / (2 L) onto each front wheel and off each rear one, never below
    ``LOAD_FLOOR`` of the static load; 0 (the firmware's flashed load) where the estimate is off."""
    if p_veh[VP.load_estimate] == 0.0:
        return 0.0
    static = p_veh[VP.fn_fl + w]
    return max(static + p_veh[VP.dfn_fl + w] * decel, LOAD_FLOOR * static)


def reference_error(v_ref: float, v_true: float) -> float:
    """The reference's error v_ref - v_true [m/s]; NaN where the true speed is not known (a bus)."""
    return v_ref - v_true if math.isfinite(v_true) else math.nan


def vehicle_params(
    cal: VehicleCalibration,
    radii: Sequence[float],
    loads: Sequence[float] = (0.0,) * 4,
    transfers: Sequence[float] = (0.0,) * 4,
) -> np.ndarray:
    """The vehicle layer's numbers (``VEHICLE_PARAMS``, read-only) from its calibration and the four wheels' radii
    [m], static loads [N] and load transfers [kg per m/s^2] in ``WHEELS``' order."""
    named = {name: float(getattr(cal, name)) for name in VEHICLE_PARAMS[: VP.r_fl]}
    for key, values in (("r", radii), ("fn", loads), ("dfn", transfers)):
        named.update({f"{key}_{w}": float(v) for w, v in zip(WHEELS, values, strict=True)})
    p = pack(VEHICLE_PARAMS, named)
    p.setflags(write=False)
    return p
