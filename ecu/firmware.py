"""One ECU tick: observer, optimal-slip target, sliding-mode controller and supervisor, as plain scalar code.

``ecu_tick`` is the whole tick the ECU runs (``ecu.app``), and ``firmware_tick`` its pure maths (one observer
step to the new wheel speed, the table's target, eq 30). Both are functions of floats and float64 arrays,
so one source serves two paths: numba compiles them (``dbc.jit``: the default in the ECU process, the
closed loop and the campaigns) and the interpreted path runs the very same code, for debugging. The state
lives in a float64 vector (``STATE``) that the tick updates in place; what the tick computed goes into
another (``OUT``). Both are declared once, here, by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
import numpy as np

from ecu.calibration import Calibration
from ecu.controller import ControlOutput, control_law, control_params
from ecu.observer import (P_MAX_SUBSTEP, P_TAU_THETA, ObserverDesign, observer_rates, observer_substeps, substep_count,
                          substep_matrices)
from ecu.slip_table import SlipTable, slip_lookup
from ecu.supervisor import ABS_ACTIVE, SupervisorLimits, supervise_code

#: The firmware's state vector: the observer's (eqs 35, 48, 49), the command in force, the last command sent,
#: and whether the observer has powered up.
STATE = ("z_hat", "v_hat", "x3_hat", "nu_eq", "theta_raw", "theta_hat", "y_prev", "pb", "pb_cmd", "started")
S_Z, S_V, S_X3, S_NU_EQ, S_THETA_RAW, S_THETA, S_Y_PREV, S_PB, S_PB_CMD, S_STARTED = range(len(STATE))

#: What a tick computed. The maths' part (e_y .. pb_unlimited) holds the last computed values when a tick
#: had no new wheel speed; ``computed`` says whether this one had.
OUT = ("e_y", "nu", "dv_hat", "dtheta_hat", "s_hat", "ds_hat_dt", "slip_hat", "sigma", "pb_control", "pb_unlimited",
       "mode", "faults", "pb_cmd", "computed")
(O_E_Y, O_NU, O_DV, O_DTHETA, O_S_HAT, O_DS_DT, O_SLIP_HAT, O_SIGMA, O_PB_CONTROL, O_PB_UNLIMITED, O_MODE, O_FAULTS,
 O_PB_CMD, O_COMPUTED) = range(len(OUT))

#: The supervisor's and the power-up's numbers, and the resolution the command goes out with (``Firmware.params``).
E_R, E_THETA_INIT, E_DRIVER_THRESHOLD, E_V_MIN, E_PB_STEP = range(5)


def power_up(st, omega: float, r: float, theta_init: float) -> None:
    """The observer's start, as the ECU powers up (or restarts a diverged observer): the rolling wheel,
    z = 0, no slip, theta_init; no command yet."""
    st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ] = 0.0, omega * r, 0.0, 0.0
    st[S_THETA_RAW], st[S_THETA], st[S_Y_PREV], st[S_PB] = theta_init, theta_init, omega, 0.0
    st[S_STARTED] = 1.0


def firmware_tick(st, omega: float, dt: float, p_obs, p_ctl, v_grid, theta_grid, padded, out) -> None:
    """The firmware's maths for one tick: advance the observer by dt [s] to the wheel speed omega [rad/s] under
    the command in force (eq 35 in implicit substeps, eqs 48-49), look up the optimal slip and its gradient
    (figure 3), and compute the next command (eq 30). dt = 0 (the first tick) runs the controller on the
    initial estimate. Updates ``st`` (``STATE``) and ``out`` (``OUT``'s maths part) in place."""
    n = substep_count(dt, p_obs[P_MAX_SUBSTEP])
    h = dt / n
    u = st[S_PB]
    x0, x1, x2, nu_eq, th_raw, th, e, nu = observer_substeps(
        st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ], st[S_THETA_RAW], st[S_THETA], st[S_Y_PREV], omega, u, n, h,
        substep_matrices(h, p_obs), p_obs)
    dv = observer_rates(x0, x1, x2, u, e, nu, p_obs)[1]
    dth = (th_raw - th) / p_obs[P_TAU_THETA]
    s, ds_dv, ds_dth = slip_lookup(x1, th, v_grid, theta_grid, padded)
    ds_dt = ds_dv * dv + ds_dth * dth  # chain rule for eq 28
    pb, pb_unlimited, sigma = control_law(x0, x1, x2, th, s, ds_dt, p_ctl)
    st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ], st[S_THETA_RAW], st[S_THETA], st[S_Y_PREV] = x0, x1, x2, nu_eq, th_raw, th, omega
    st[S_PB] = pb
    out[O_E_Y], out[O_NU], out[O_DV], out[O_DTHETA] = e, nu, dv, dth
    out[O_S_HAT], out[O_DS_DT], out[O_SLIP_HAT], out[O_SIGMA] = s, ds_dt, -x2 / x1 if x1 > 0.0 else 0.0, sigma
    out[O_PB_CONTROL], out[O_PB_UNLIMITED] = pb, pb_unlimited


def ecu_tick(st, have_sample: bool, omega: float, dt: float, wheel_ok: bool, driver_ok: bool, driver_pb: float,
             p_obs, p_ctl, p_ecu, v_grid, theta_grid, padded, out) -> None:
    """The ECU's whole tick: the firmware's maths on a new valid wheel speed omega [rad/s] (dt [s] since the one
    before; power-up on the first, or when the estimates are not finite), then the supervisor on the driver's
    demand driver_pb [Pa] and the receive state. In ABS_ACTIVE without a new sample (real-time jitter) the
    last command is held, under the demand. The command sent is also the observer's next input."""
    computed = have_sample and wheel_ok
    if computed:
        if st[S_STARTED] == 0.0 or not math.isfinite(st[S_Z] + st[S_V] + st[S_X3]):
            power_up(st, omega, p_ecu[E_R], p_ecu[E_THETA_INIT])
            dt = 0.0
        firmware_tick(st, omega, dt, p_obs, p_ctl, v_grid, theta_grid, padded, out)
    started = st[S_STARTED] != 0.0
    v_hat = st[S_V] if started else 0.0
    pb_control = out[O_PB_CONTROL] if computed else 0.0
    mode, pb, faults = supervise_code(wheel_ok, driver_ok, driver_pb, v_hat, pb_control, p_ecu[E_DRIVER_THRESHOLD],
                                      p_ecu[E_V_MIN])
    if not computed and mode == ABS_ACTIVE and math.isfinite(st[S_PB_CMD]):
        pb = min(st[S_PB_CMD], driver_pb)
    if p_ecu[E_PB_STEP] > 0.0:
        pb = quantize(pb, p_ecu[E_PB_STEP])  # the command as its frame carries it
    if started:
        st[S_PB] = pb  # the observer's input is what the wheel gets
    st[S_PB_CMD] = pb
    out[O_MODE], out[O_FAULTS], out[O_PB_CMD], out[O_COMPUTED] = mode, faults, pb, 1.0 if computed else 0.0


def quantize(value: float, step: float) -> float:
    """value [Pa] on a DBC signal's grid of resolution step (no offset), rounded half to even as cantools
    rounds a raw value: what a receiver decodes from the frame."""
    return np.rint(value / step) * step


@dataclass(frozen=True)
class Firmware:
    """The flashed firmware: calibration, slip table and what is derived from them once (the observer design,
    the flat parameter vectors the tick takes)."""

    calibration: Calibration = field(default_factory=Calibration)
    table: SlipTable = field(default_factory=SlipTable.load)
    limits: SupervisorLimits = field(default_factory=SupervisorLimits)
    design: ObserverDesign = field(init=False)
    p_ctl: np.ndarray = field(init=False, repr=False)  #: ``controller.control_params``

    def __post_init__(self) -> None:
        c = self.calibration
        object.__setattr__(self, "design", ObserverDesign(c.model, c.observer))
        object.__setattr__(self, "p_ctl", control_params(c.model, c.controller))

    def params(self, pb_step: float = 0.0) -> tuple:
        """The arguments ``ecu_tick`` takes after ``driver_pb``, up to ``out``; pb_step [Pa] is the resolution of
        the frame the command goes out in (0: not quantized)."""
        c, t = self.calibration, self.table
        p_ecu = np.array([c.model.r, c.observer.theta_init, self.limits.driver_threshold, self.limits.v_min, pb_step])
        p_ecu.setflags(write=False)
        return self.design.p, self.p_ctl, p_ecu, t.v, t.theta, t.padded

    def new_state(self) -> np.ndarray:
        """The state vector before power-up."""
        st = np.zeros(len(STATE))
        st[S_PB_CMD] = math.nan  # no command sent yet
        return st


def firmware_control(z: float, v: float, x3: float, theta: float, dv: float, dtheta: float,
                     fw: Firmware) -> tuple[ControlOutput, float, float, float]:
    """The controller's half of a tick on the observer's estimates x_hat = (z [m], v [m/s], x3 [m/s]),
    theta_hat and their rates dv [m/s^2] and dtheta [1/s]: (eq 30's command, target slip s_hat, its
    derivative [1/s], estimated slip). Replay's shadow mode calls it on replayed estimates."""
    t = fw.table
    s, ds_dv, ds_dth = slip_lookup(float(v), float(theta), t.v, t.theta, t.padded)
    ds_dt = ds_dv * dv + ds_dth * dtheta  # chain rule for eq 28
    pb, pb_unlimited, sigma = control_law(float(z), float(v), float(x3), float(theta), s, ds_dt, fw.p_ctl)
    slip_hat = -x3 / v if v > 0.0 else 0.0
    return ControlOutput(float(pb), float(pb_unlimited), float(sigma)), float(s), float(ds_dt), float(slip_hat)
