"""The simulator's tick as plain scalar code: the pressure the brake applies, its modulator, the plant over the
tick and the wheel-speed sensor at the tick's end.

``quarter_tick`` and ``car_tick`` are each model's one tick: the simulator runs it on the bus (``vehicle_sim.app``),
the closed loops in one process (``tools.loop.closed_loop``, ``tools.loop.car_loop``); ``dbc.base.jit`` compiles
it, and the interpreted path runs the same source. Two functions, not one that branches on the model, so that the
quarter car's node loads only the quarter car's compiled tree, not the car's.
Its state (``SIM_STATE``: the plant's, the sensor's, the actuator's), its inputs (``SIM_INPUTS``), its numbers
(``SIM_PARAMS``) and its results (``SIM_OUT``) are declared here, by name.

The plant is the paper's quarter car (``vehicle_sim.plant``) or the four-wheel car (``vehicle_sim.two_track``,
``SP_MODEL``): the same stages, the pressure applied, the modulator and the sensor per wheel, one wheel or four.
The car's tick also steers: the lane driver (``vehicle_sim.lane_driver``) decides the steering wheel's angle from
the state at the tick's start, held over the tick. Its state (``sim_state``): the car's (``two_track.STATE``), then
per wheel the true wheel speed at the last measurement, the sensors', the modulators', then the driver's.

Decisions (docs/decisions.md, "One simulator tick"): the brake applies the ECU's command held to
[0, driver's demand] while the ECU has the brake in ABS_ACTIVE, else the driver's demand; the sensor's noise is
one seeded sequence (``SensorParams.noise_samples``), sample k on the measurement of tick k, on the bus and in the
closed loop alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from dbc.base.jit import is_cached, kernel, mark_cached, per_tick
from vehicle_sim.actuator import A_ON, ActuatorParams, actuator_apply, actuator_state
from vehicle_sim.car_params import CV_A, CV_B, CV_RATIO, CV_TF, CV_TR, car_vector
from vehicle_sim.car_scenario import CarWorld
from vehicle_sim.lane_driver import driver_state, driver_step, driver_vector
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import N_STATES, initial_state, plant_advance, plant_params_of
from vehicle_sim.road import Profile, profile_slope, profile_value
from vehicle_sim.road_map import road_theta
from vehicle_sim.sensor import N_SENSOR, sensor_measure, sensor_state
from vehicle_sim.two_track import (
    N_STATES as N_CAR,
)
from vehicle_sim.two_track import (
    N_WHEEL_STATES,
    S_PSI,
    S_RW,
    S_VX,
    S_VY,
    S_X,
    S_Y,
    S_YAW_RATE,
    S_ZX,
    WS,
    car_advance,
    car_initial_state,
    newton_workspace,
    wheel_point,
)

#: The tick's state: the plant's (z [m], v [m/s], x3 [m/s], distance [m]; ``vehicle_sim.plant``), the true wheel
#: speed at the last measurement [rad/s] (the sensor integrates the angle over the tick with the mean of the two);
#: the sensor's state (``sensor_state``) from S_SENSOR, the actuator's (``actuator_state``) from S_ACTUATOR.
SIM_STATE = ("z", "v", "x3", "distance", "omega_before")
S_Z, S_V, S_X3, S_DISTANCE, S_OMEGA_BEFORE = range(len(SIM_STATE))
S_SENSOR = len(SIM_STATE)
S_ACTUATOR = S_SENSOR + N_SENSOR

#: The tick's inputs: the tick's time [s]; whether to integrate (0: the sensor's first measurement only, at t);
#: the ECU's command per wheel [Pa] (the quarter car's at SI_COMMAND); whether it is in force (1: a valid, recent
#: command in ABS_ACTIVE); the driver's demand [Pa] (inf: none, the paper's loops), the master cylinder's, on
#: every wheel; the sensor's noise on each wheel's measurement at the tick's end [rad/s] (the quarter car's at
#: SI_NOISE).
SIM_INPUTS = (
    "t",
    "advance",
    *(f"command_{w}" for w in ("fl", "fr", "rl", "rr")),
    "command_in_force",
    "driver",
    *(f"noise_{w}" for w in ("fl", "fr", "rl", "rr")),
)
SI_T, SI_ADVANCE, SI_COMMAND = 0, 1, 2
SI_COMMAND_IN_FORCE, SI_DRIVER, SI_NOISE = 6, 7, 8

#: What the tick gives: the pressure applied over the tick to each wheel [Pa], the wheel speed each sensor reports
#: at its end [rad/s] (the quarter car's first), the plant integrator's Newton iterations (-1: it did not converge,
#: the state is not to be used), the steering wheel's angle held over the tick [rad] (the car's).
SIM_OUT = (
    *(f"pb_applied_{w}" for w in ("fl", "fr", "rl", "rr")),
    *(f"omega_measured_{w}" for w in ("fl", "fr", "rl", "rr")),
    "newton_iterations",
    "sw",
)
SO_PB_APPLIED, SO_OMEGA_MEASURED, SO_NEWTON_ITERATIONS, SO_SW = 0, 4, 8, 9

#: The tick's scalar numbers (``SimParams.s``): the tick [s], the wheel's radius [m], the plant integrator's
#: largest step [s], the tone wheel's teeth (0: the speed itself); the plant (``MODEL_*``); the car's: where its
#: wheels' modulators and its driver's state begin in the tick's state and a modulator's length, whether the
#: driver steers (else the wheel is held at sw0 [rad]).
SIM_SCALARS = ("dt", "r", "max_step", "teeth", "model", "o_actuator", "n_actuator", "o_driver", "steer", "sw0")
SP_DT, SP_R, SP_MAX_STEP, SP_TEETH, SP_MODEL, SP_O_ACTUATOR, SP_N_ACTUATOR, SP_O_DRIVER, SP_STEER, SP_SW0 = range(
    len(SIM_SCALARS)
)
MODEL_QUARTER_CAR, MODEL_TWO_TRACK = 0.0, 1.0

#: The car's tick state: the car's (``two_track.STATE``), each wheel's true speed at the last measurement [rad/s],
#: each wheel's sensor state (N_SENSOR each); the modulators and the driver follow (``SP_O_ACTUATOR``, ``SP_O_DRIVER``).
C_OMEGA_BEFORE = N_CAR
C_SENSOR = C_OMEGA_BEFORE + 4


#: The tick's numbers (``sim_params``), vectors in a tuple: its scalars (``SIM_SCALARS``), the plant's
#: (``plant_params``), the actuator's (``actuator_state``) and the road's theta knots (times [s], values); the car's
#: vector (``car_vector``), its road map's compiled form (``RoadMap``), the lane and the driver's vector
#: (``lane_driver``), and the car integrator's workspace (``newton_workspace``: the one part that the tick
#: writes). The quarter car's tick carries empty ones. A plain tuple read by these indices, not a NamedTuple:
#: numba's dispatcher types a plain tuple on its fast path.
SIM_PARAMS = (
    "s",
    "pp",
    "pa",
    "th_times",
    "th_values",
    "cv",
    "edges",
    "starts",
    "xs",
    "values",
    "path",
    "dp",
    "mat",
    "piv",
    "key",
    "step",
)
P_S, P_PP, P_PA, P_TH_TIMES, P_TH_VALUES, P_CV, P_EDGES, P_STARTS, P_XS, P_VALUES, P_PATH, P_DP = range(12)
P_MAT, P_PIV, P_KEY, P_STEP = range(12, 16)  #: the workspace's four arrays
QUARTER_PARAMS = P_TH_VALUES + 1  #: the quarter car's are the first five: its tick reads no other
SimParams = tuple[np.ndarray, ...]  #: ``SIM_PARAMS``' vectors, in that order (the quarter car's first five alone)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def sim_params(
    plant: PlantParams,
    actuator: ActuatorParams,
    teeth: int,
    theta: Profile,
    dt: float,
    max_step: float,
    car: CarWorld | None = None,
) -> SimParams:
    """The tick's numbers (``SIM_PARAMS``) for a tick dt [s] and the plant's largest step max_step [s]: the quarter
    car ``plant`` on the road ``theta`` by time, or with ``car`` the four-wheel car on its road map (``plant`` and
    ``theta`` then unused)."""
    s = np.zeros(len(SIM_SCALARS))
    s[SP_DT], s[SP_R], s[SP_MAX_STEP], s[SP_TEETH] = dt, plant.vehicle.r, max_step, teeth
    act, pa = actuator_state(actuator, dt)
    _read_only(pa)
    named = {"s": s, "pp": plant_params_of(plant), "pa": pa, "th_times": theta.times, "th_values": theta.values}
    if car is None:
        # the quarter car's tick reads only the first QUARTER_PARAMS: each array more is one more to pass per call
        _read_only(s)
        return tuple(named[name] for name in SIM_PARAMS[:QUARTER_PARAMS])
    cp = car.car
    s[SP_R], s[SP_MODEL] = cp.wheel_radius, MODEL_TWO_TRACK
    s[SP_O_ACTUATOR], s[SP_N_ACTUATOR] = C_SENSOR + 4 * N_SENSOR, act.size
    s[SP_O_DRIVER] = C_SENSOR + 4 * N_SENSOR + 4 * act.size
    s[SP_STEER], s[SP_SW0] = float(car.steer), car.sw
    road = car.road
    named |= {"cv": car_vector(cp), "edges": road.edges, "starts": road.starts}
    named |= {"xs": road.xs, "values": road.values}
    named |= {"path": _read_only(car.lane.vector())}
    named |= {"dp": _read_only(driver_vector(car.driver, cp.steering_ratio, cp.wheelbase, dt))}
    named |= dict(zip(("mat", "piv", "key", "step"), newton_workspace()))
    _read_only(s)
    return tuple(named[name] for name in SIM_PARAMS)


def sim_state(v0: float, vr0: float, actuator: ActuatorParams, p: SimParams, car: CarWorld | None = None) -> np.ndarray:
    """The tick's state (``SIM_STATE``, then the sensor's and the actuator's; the car's: ``C_*``) at speed v0 [m/s]
    and relative velocity vr0 = v - r omega [m/s] (every wheel's), before the sensor's first measurement. The car
    starts at the lane's start on its heading, turning at its curvature, the driver holding the wheel at sw0."""
    dt = p[P_S][SP_DT]
    act = actuator_state(actuator, dt)[0]
    if car is None:
        x = initial_state(v0, vr0)
        st = np.concatenate([x, [0.0], sensor_state(), act])
        st[S_OMEGA_BEFORE] = (x[1] + x[2]) / p[P_S][SP_R]
        return st
    x = car_initial_state(v0, car.lane.psi0)
    x[S_X], x[S_Y] = car.lane.x0, car.lane.y0
    x[S_RW:N_WHEEL_STATES:WS] = v0 - vr0
    x[S_YAW_RATE] = v0 * car.lane.kappa
    omega = np.full(4, (v0 - vr0) / car.car.wheel_radius)
    driver = driver_state(car.driver, dt, car.sw)
    return np.concatenate([x, omega, np.tile(sensor_state(), 4), np.tile(act, 4), driver])


def sim_wheels(p: SimParams) -> int:
    """The wheels the tick's plant has: 1 (the quarter car) or 4."""
    return 4 if p[P_S][SP_MODEL] == MODEL_TWO_TRACK else 1


def applied_pressure(act, command: float, in_force: float, driver: float, dt: float, pa) -> float:
    """The pressure a wheel's brake applies over the tick [Pa]: the ECU's command held to [0, driver] while it is in
    force, else the driver's demand, through the modulator ``act`` (its state, updated) when it is on."""
    # the modulator only holds or releases what the driver's pedal builds: whatever a command asks for, the
    # pressure lies in [0, driver] (the ECU's own cap is the firmware's; this one is physics, for any sender)
    pb = min(max(command, 0.0), driver) if in_force != 0.0 else driver
    if pa[A_ON] != 0.0:
        pb = actuator_apply(act, pb, dt, pa)  # the modulator's pressure
    return pb


def measured_speed(sn, omega: float, before: float, advance: bool, dt: float, teeth: float, noise: float) -> float:
    """The wheel speed a sensor (state sn, updated) reports at the tick's end [rad/s] for the true speed omega there
    and before at its start, with its noise."""
    measured = omega
    if teeth > 0.0:  # the tone wheel turned over the tick at the mean of its speeds at both ends
        measured = sensor_measure(sn, 0.5 * (omega + before) if advance else omega, dt if advance else 0.0, teeth)
    return max(measured + noise, 0.0)


@per_tick
def quarter_tick(st, inp, p, out) -> None:
    """One tick of the quarter car from ``inp[SI_T]``: the pressure applied (the ECU's command held to [0, driver]
    while it is in force, else the driver's demand), through the actuator, the plant over the tick with it held
    (zero-order hold), then the sensor's measurement of the new state with its noise. With ``inp[SI_ADVANCE]``
    0, only the sensor's first measurement, of the state as it is. Updates ``st`` (``SIM_STATE``) and ``out``
    (``SIM_OUT``) in place."""
    s, pa = p[P_S], p[P_PA]
    dt = s[SP_DT]
    x = st[S_Z : S_Z + N_STATES]
    advance = inp[SI_ADVANCE] != 0.0
    pb, iters = 0.0, 0
    if advance:
        pb = applied_pressure(st[S_ACTUATOR:], inp[SI_COMMAND], inp[SI_COMMAND_IN_FORCE], inp[SI_DRIVER], dt, pa)
        iters = plant_advance(x, inp[SI_T], dt, pb, p[P_TH_TIMES], p[P_TH_VALUES], s[SP_MAX_STEP], p[P_PP])[1]
    omega = (x[1] + x[2]) / s[SP_R]  # the plant's true radius
    before = st[S_OMEGA_BEFORE]
    out[SO_OMEGA_MEASURED] = measured_speed(
        st[S_SENSOR:S_ACTUATOR], omega, before, advance, dt, s[SP_TEETH], inp[SI_NOISE]
    )
    st[S_OMEGA_BEFORE] = omega
    out[SO_PB_APPLIED] = pb
    out[SO_NEWTON_ITERATIONS] = iters


@per_tick
def car_tick(st, inp, p, out) -> None:
    """One tick of the four-wheel car, as ``quarter_tick`` is the quarter car's: each wheel's pressure through its
    modulator, the driver's steering from the state at the tick's start, the car over the tick, each wheel's sensor
    at its end."""
    s, pa = p[P_S], p[P_PA]
    dt = s[SP_DT]
    x = st[:N_CAR]
    advance = inp[SI_ADVANCE] != 0.0
    o_act, n_act = int(s[SP_O_ACTUATOR]), int(s[SP_N_ACTUATOR])
    iters = 0
    if advance:
        for w in range(4):
            a = st[o_act + w * n_act : o_act + (w + 1) * n_act]
            c = inp[SI_COMMAND + w]
            out[SO_PB_APPLIED + w] = applied_pressure(a, c, inp[SI_COMMAND_IN_FORCE], inp[SI_DRIVER], dt, pa)
        sw = s[SP_SW0]
        if s[SP_STEER] != 0.0:  # the driver acts on the state he sees at the tick's start
            v = math.sqrt(x[S_VX] ** 2 + x[S_VY] ** 2)
            dst = st[int(s[SP_O_DRIVER]) :]
            sw = driver_step(dst, x[S_X], x[S_Y], x[S_PSI], v, p[P_PATH], p[P_DP])
        out[SO_SW] = sw
        pb = out[SO_PB_APPLIED : SO_PB_APPLIED + 4]
        iters = car_advance(
            x,
            dt,
            pb,
            sw,
            p[P_EDGES],
            p[P_STARTS],
            p[P_XS],
            p[P_VALUES],
            s[SP_MAX_STEP],
            p[P_CV],
            p[P_MAT],
            p[P_PIV],
            p[P_KEY],
            p[P_STEP],
        )[1]
    else:
        out[SO_SW] = s[SP_SW0] if s[SP_STEER] == 0.0 else st[int(s[SP_O_DRIVER])]
    for w in range(4):
        omega = x[S_RW + WS * w] / s[SP_R]
        sn = st[C_SENSOR + w * N_SENSOR : C_SENSOR + (w + 1) * N_SENSOR]
        before = st[C_OMEGA_BEFORE + w]
        out[SO_OMEGA_MEASURED + w] = measured_speed(sn, omega, before, advance, dt, s[SP_TEETH], inp[SI_NOISE + w])
        st[C_OMEGA_BEFORE + w] = omega
    out[SO_NEWTON_ITERATIONS] = iters


def sim_truth(st, t: float, p) -> tuple:
    """What a firmware on true states sees of the quarter car at t [s]: (z [m], v [m/s], x3 [m/s], distance [m],
    theta, dtheta/dt [1/s])."""
    return (
        st[S_Z],
        st[S_V],
        st[S_X3],
        st[S_DISTANCE],
        profile_value(t, p[P_TH_TIMES], p[P_TH_VALUES]),
        profile_slope(t, p[P_TH_TIMES], p[P_TH_VALUES]),
    )


def wheel_truth(st, p, w: int) -> tuple:
    """What a firmware on true states sees of the car's wheel w: (its bristle zx [m], its centre's speed along the
    wheel v [m/s], r omega - v [m/s], theta under it), the front wheels turned by the steering wheel's angle the
    driver holds (``SP_O_DRIVER``) or the held one."""
    s, cv = p[P_S], p[P_CV]
    sw = s[SP_SW0] if s[SP_STEER] == 0.0 else st[int(s[SP_O_DRIVER])]
    px = cv[CV_A] if w < 2 else -cv[CV_B]
    py = 0.5 * (cv[CV_TF] if w < 2 else cv[CV_TR]) * (1.0 if w % 2 == 0 else -1.0)
    delta = sw / cv[CV_RATIO] if w < 2 else 0.0
    r = st[S_YAW_RATE]
    v = (st[S_VX] - r * py) * math.cos(delta) + (st[S_VY] + r * px) * math.sin(delta)
    wx, wy = wheel_point(st[S_X], st[S_Y], st[S_PSI], px, py)
    theta = road_theta(wx, wy, p[P_EDGES], p[P_STARTS], p[P_XS], p[P_VALUES])
    return st[S_ZX + WS * w], v, st[S_RW + WS * w] - v, theta


def reset_workspace(p: SimParams) -> None:
    """Forget what the car's integrator kept (``two_track.newton_workspace``): the next step starts afresh."""
    if len(p) > P_KEY:  # the quarter car has none
        p[P_KEY][:] = newton_workspace()[2]


def new_io() -> tuple[np.ndarray, np.ndarray]:
    """(inputs, outputs) of the tick: no command in force, no driver yet."""
    inp = np.zeros(len(SIM_INPUTS))
    inp[SI_DRIVER] = math.inf
    return inp, np.zeros(len(SIM_OUT))


def tick_of(p: SimParams) -> Callable:
    """The tick of the model ``p`` is for: ``car_tick`` or ``quarter_tick``. One function per model, so that a
    node or a loop loads (and numba compiles) only its own model's tree."""
    return car_tick if p[P_S][SP_MODEL] == MODEL_TWO_TRACK else quarter_tick


def sim_kernel(st: np.ndarray, p: SimParams, compile: bool = True) -> Callable:
    """The tick of ``p``'s model (``tick_of``) compiled (or loaded from the cache) or, for debugging, interpreted:
    the same source. Run once on a copy of the state ``st`` it will run on, so that it compiles now, never inside
    a timed loop."""
    fn = tick_of(p)
    tick = kernel(fn, compile)
    inp, out = new_io()
    inp[SI_DRIVER] = 0.0  # a finite pressure: the scratch run integrates
    scratch = st.copy()
    tick(scratch, inp, p, out)
    inp[SI_ADVANCE] = 1.0
    tick(scratch, inp, p, out)
    reset_workspace(p)  # the run starts from nothing the scratch run left, as the closed loop does
    if compile:
        mark_cached(fn)
    return tick


def tick_is_cached(car: bool) -> bool:
    """Whether the compiled tick of the car (else the quarter car) is in the on-disk cache already."""
    return is_cached(car_tick if car else quarter_tick)
