"""What the simulator records of the four-wheel car each tick (``CarTick``) and sums up at the end (``CarRecord``).

The record is the state at the tick's start, as the quarter car's ``SimTick`` is; the wheels' normal loads are the
loads the car carries (``load_transfer.wheel_loads`` of the lagged accelerations), each wheel's theta the road
under its contact patch and its slip the longitudinal slip in the wheel's own axes (eq 2 with the wheel centre's
speed along the wheel). The record and the stop's figures come from one compiled call per tick
(``car_record_row``), as the tick itself: a record of 34 values in Python cost the simulator's tick several times
the tick (benchmarks/bench_car_bus.py).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dbc.base.jit import is_cached, kernel, mark_cached, per_tick
from dbc.base.slip import longitudinal_slip
from vehicle_sim import tick as tk
from vehicle_sim import two_track as tt
from vehicle_sim.car_params import CV_A, CV_B, CV_R, CV_RATIO, CV_TF, CV_TR, WHEELS, CarParams, car_vector
from vehicle_sim.lane_driver import path_errors
from vehicle_sim.load_transfer import wheel_loads
from vehicle_sim.road_map import road_theta
from vehicle_sim.two_track import wheel_point

#: a wheel is locked when it turns slower than this [rad/s] while the car moves (summary's lock times)
LOCK_OMEGA = 0.1
#: the first part of a stop whose largest steering wheel angle the summary reports apart [s] (a driver's reflex)
FIRST_S = 2.0

#: each wheel's series in the record: its true speed [rad/s], slip [-], road theta [-], normal load [N] and the
#: pressure applied over the tick [Pa]
WHEEL_SERIES = ("omega", "slip", "theta", "fn", "pb_applied")
_PER_WHEEL = tuple(f"{s}_{w}" for s in WHEEL_SERIES for w in WHEELS)

CarTick = NamedTuple(
    "CarTick",
    [
        ("t", float),  # simulated time [s]
        ("tick", int),
        ("v", float),  # the body's forward speed vx [m/s]
        ("vy", float),  # its lateral speed, left [m/s]
        ("yaw_rate", float),  # [rad/s], left
        ("x", float),  # the centre of gravity along the road [m]
        ("y", float),  # ... across it, left [m]
        ("psi", float),  # heading [rad]
        ("distance", float),  # travelled [m]
        ("e_y", float),  # the lateral deviation from the lane's centre line, left [m]
        ("sw", float),  # the steering wheel's angle held over the tick [rad]
        ("driver_pb", float),  # the driver's demand [Pa]
        ("source", int),  # BrakeSource: ECU or DRIVER_FALLBACK
        ("accel", float),  # the body's forward acceleration [m/s^2]
        *((name, float) for name in _PER_WHEEL),
    ],
)
CarTick.__doc__ = "The four-wheel car's record of one tick (``vehicle_sim.car_record``)."

#: The Rerun entities /sim/<name>, each an expression over the trace's columns: every field its own, but for the
#: timeline and the source (shown as pb_source, as the quarter car's)
CAR_SIGNALS = {
    **{f: f for f in CarTick._fields if f not in ("t", "tick", "source")},
    "pb_source": "source",
}


def wheel_position(w: int, cv) -> tuple:
    """Wheel w's (x, y) in body axes from the centre of gravity [m] (``CarParams.wheel_positions``) from the car's
    vector cv (``car_vector``)."""
    px = cv[CV_A] if w < 2 else -cv[CV_B]
    half = (cv[CV_TF] if w < 2 else cv[CV_TR]) / 2.0
    return px, (half if w % 2 == 0 else -half)


def wheel_slip(x, w: int, delta: float, cv) -> float:
    """Wheel w's longitudinal slip (eq 2) in its own axes at the car's state x, the front wheels turned by delta
    [rad]: its centre's speed along the wheel against its r omega."""
    px, py = wheel_position(w, cv)
    d = delta if w < 2 else 0.0
    r = x[tt.S_YAW_RATE]
    v_w = (x[tt.S_VX] - r * py) * math.cos(d) + (x[tt.S_VY] + r * px) * math.sin(d)
    return longitudinal_slip(v_w, x[tt.S_RW + tt.WS * w] - v_w, 0.0)


def wheel_slips(x: np.ndarray, delta: float, car: CarParams) -> list[float]:
    """Each wheel's longitudinal slip (``wheel_slip``) at the car's state x, front wheels turned by delta [rad]."""
    cv = car_vector(car)
    return [wheel_slip(x, w, delta, cv) for w in range(4)]


N_RECORD = len(CarTick._fields)
_R = {name: i for i, name in enumerate(CarTick._fields)}
R_T, R_TICK, R_E_Y, R_SW, R_DRIVER, R_SOURCE, R_ACCEL = (
    _R[n] for n in ("t", "tick", "e_y", "sw", "driver_pb", "source", "accel")
)
R_OMEGA, R_SLIP, R_THETA, R_FN, R_PB = (_R[f"{s}_fl"] for s in WHEEL_SERIES)  #: each the first of four

#: ``CarStats``' figures, in a vector the compiled record updates each tick: each wheel's time locked [s] and peak
#: slip, the largest lateral deviation [m], the peak yaw rate [rad/s], the largest steering wheel angle in the
#: first ``FIRST_S`` and over the stop [rad]
STATS = ("lock_s_fl", "lock_s_fr", "lock_s_rl", "lock_s_rr", "peak_slip_fl", "peak_slip_fr", "peak_slip_rl",
         "peak_slip_rr", "lateral_deviation_m", "peak_yaw_rate", "sw_first_s", "sw_max")  # fmt: skip
T_LOCK, T_PEAK_SLIP, T_LATERAL, T_YAW, T_SW_FIRST, T_SW_MAX = 0, 4, 8, 9, 10, 11


#: the state's index of each of the record's body fields, v to distance
_BODY = (tt.S_VX, tt.S_VY, tt.S_YAW_RATE, tt.S_X, tt.S_Y, tt.S_PSI, tt.S_DISTANCE)


@per_tick
def car_record_row(row, stats, k: int, source: int, x, x_next, inp, out, p) -> None:
    """The record of tick k (``CarTick``'s fields, in order, into ``row``) from the state x at its start and
    x_next at its end, the tick's inputs and outputs (``vehicle_sim.tick``: the time, the driver's demand, the
    steering wheel and the pressures held over it) and its numbers p (``tick.SIM_PARAMS``); and the stop's
    figures in ``stats`` (``STATS``) updated with it. Compiled, the car's record costs its tick no Python per value."""
    cv, dt = p[tk.P_CV], p[tk.P_S][tk.SP_DT]
    t, sw = inp[tk.SI_T], out[tk.SO_SW]
    vx, yaw_rate = x[tt.S_VX], x[tt.S_YAW_RATE]
    row[R_T], row[R_TICK] = t, k
    for i in range(R_TICK + 1, R_E_Y):  # v, vy, yaw_rate, x, y, psi, distance: the body's state as it is
        row[i] = x[_BODY[i - R_TICK - 1]]
    e_y = path_errors(x[tt.S_X], x[tt.S_Y], x[tt.S_PSI], p[tk.P_PATH])[0]
    row[R_E_Y], row[R_SW], row[R_DRIVER], row[R_SOURCE] = e_y, sw, inp[tk.SI_DRIVER], source
    row[R_ACCEL] = (x_next[tt.S_VX] - vx) / dt
    loads = wheel_loads(x[tt.S_AX_LOAD], x[tt.S_AY_LOAD], cv)
    delta = sw / cv[CV_RATIO]
    for w in range(4):
        px, py = wheel_position(w, cv)
        wx, wy = wheel_point(x[tt.S_X], x[tt.S_Y], x[tt.S_PSI], px, py)
        omega = x[tt.S_RW + tt.WS * w] / cv[CV_R]
        slip = wheel_slip(x, w, delta, cv)
        row[R_OMEGA + w], row[R_SLIP + w] = omega, slip
        row[R_THETA + w] = road_theta(wx, wy, p[tk.P_EDGES], p[tk.P_STARTS], p[tk.P_XS], p[tk.P_VALUES])
        row[R_FN + w], row[R_PB + w] = loads[w], out[tk.SO_PB_APPLIED + w]
        if omega < LOCK_OMEGA and vx > 0.0:
            stats[T_LOCK + w] += dt
        if slip > stats[T_PEAK_SLIP + w]:
            stats[T_PEAK_SLIP + w] = slip
    stats[T_LATERAL] = max(stats[T_LATERAL], abs(e_y))
    stats[T_YAW] = max(stats[T_YAW], abs(yaw_rate))
    stats[T_SW_MAX] = max(stats[T_SW_MAX], abs(sw))
    if t < FIRST_S:
        stats[T_SW_FIRST] = stats[T_SW_MAX]


class CarRecord:
    """The four-wheel car's record each tick (``record``: ``car_record_row``, compiled unless ``compiled`` is
    False) and its stop's figures for the summary (``summary``). The kernel runs once on copies of the tick's
    state x, inputs, outputs and numbers p, so that it is compiled (or loaded from the cache) now, never in a
    tick."""

    def __init__(self, compiled: bool, x: np.ndarray, inp: np.ndarray, out: np.ndarray, p) -> None:
        self.row = np.zeros(N_RECORD)
        self.stats = np.zeros(len(STATS))
        self._kernel = kernel(car_record_row, compiled)
        self._kernel(self.row.copy(), self.stats.copy(), 0, 0, x.copy(), x.copy(), inp.copy(), out.copy(), p)
        if compiled:
            mark_cached(car_record_row)

    @staticmethod
    def is_cached() -> bool:
        """Whether the compiled record is in the on-disk cache already."""
        return is_cached(car_record_row)

    def record(self, k: int, source: int, x: np.ndarray, x_next: np.ndarray, inp, out, p) -> CarTick:
        """Tick k's record (``car_record_row``), the stop's figures updated."""
        self._kernel(self.row, self.stats, k, source, x, x_next, inp, out, p)
        values = self.row.tolist()
        values[R_TICK], values[R_SOURCE] = k, source
        return CarTick._make(values)

    def summary(self) -> dict:
        """The figures by name, for summary.json."""
        v = self.stats.tolist()
        return {
            "wheels": {
                w: {"lock_time_s": round(v[T_LOCK + i], 9), "peak_slip": v[T_PEAK_SLIP + i]}
                for i, w in enumerate(WHEELS)
            },
            "lateral_deviation_m": v[T_LATERAL],
            "peak_yaw_rate_rad_s": v[T_YAW],
            "steering_wheel_max_first_2s_rad": v[T_SW_FIRST],
            "steering_wheel_max_rad": v[T_SW_MAX],
        }


#: the body's outline drawn around the wheels [m]: overhangs ahead of the front axle and behind the rear, the width
OVERHANG_FRONT, OVERHANG_REAR, BODY_WIDTH = 0.95, 0.95, 1.85


def car_geometry(world) -> dict:
    """What the top view draws of a scenario's ``CarWorld``, for sim.json: the outline [m] (centred on the centre
    of gravity along the car), the wheels' places, the steering ratio, the road's strips and the lane."""
    car = world.car
    front, rear = car.cog_to_front + OVERHANG_FRONT, car.cog_to_rear + OVERHANG_REAR
    return {
        "length": 2.0 * max(front, rear),
        "width": BODY_WIDTH,
        "wheels": [list(p) for p in car.wheel_positions()],
        "steering_ratio": car.steering_ratio,
        "strips": [
            {"y_from": s.y_from, "y_to": s.y_to, "knots": [list(k) for k in s.theta.knots]} for s in world.road.strips
        ],
        "lane": dict(zip(("x0", "y0", "psi0", "kappa"), world.lane.vector().tolist())),
    }
