"""The paper's firmware: the sliding-mode observer (section 4, eqs 35-49), the optimal-slip table (figure 3)
and the sliding-mode controller (eq 30) on the estimates.

Source: Patel, Edwards & Spurgeon, "Optimal braking and estimation of tyre friction in automotive vehicles
using sliding modes", IJSS 38(11), 2007, section 4 (figures 6-8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbc.base.slip import longitudinal_slip
from ecu.calibration import Calibration
from ecu.controller import control_law, control_params
from ecu.interface import I_DT, I_OMEGA, I_PB_APPLIED, Firmware
from ecu.observer import (
    P_MAX_SUBSTEP,
    P_TAU_THETA,
    ObserverDesign,
    observer_rates,
    observer_substeps,
    substep_count,
    substep_matrices,
)
from ecu.slip_table import SlipTable, slip_lookup
from ecu.supervisor import SupervisorLimits

#: The observer's state (eqs 35, 48, 49) and the last sample.
STATE = ("z_hat", "v_hat", "x3_hat", "nu_eq", "theta_raw", "theta_hat", "y_prev")
S_Z, S_V, S_X3, S_NU_EQ, S_THETA_RAW, S_THETA, S_Y_PREV = range(len(STATE))
#: What a tick records.
SIGNALS = ("z_hat", "v_hat", "x3_hat", "theta_hat", "theta_raw", "e_y", "nu", "nu_eq", "s_hat", "slip_hat", "sigma")
(G_Z, G_V, G_X3, G_THETA, G_THETA_RAW, G_E_Y, G_NU, G_NU_EQ, G_S_HAT, G_SLIP_HAT, G_SIGMA) = range(len(SIGNALS))
#: ``params()[2]``: the firmware's radius, theta before eq 49 can run, and an initial estimate to start from
#: instead of the rolling wheel (flag, z [m], v [m/s], x3 [m/s]; the paper's figures start from one).
Q_R, Q_THETA_INIT, Q_X0, Q_X0_Z, Q_X0_V, Q_X0_X3 = range(6)


def power_up(st, omega: float, r: float, theta_init: float) -> None:
    """The observer's start, as the ECU powers up (or restarts a diverged observer): the rolling wheel,
    z = 0, no slip, theta_init."""
    st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ] = 0.0, omega * r, 0.0, 0.0
    st[S_THETA_RAW], st[S_THETA], st[S_Y_PREV] = theta_init, theta_init, omega


def observer_smc_start(st, inp, p) -> None:
    q = p[2]
    power_up(st, inp[I_OMEGA], q[Q_R], q[Q_THETA_INIT])
    if q[Q_X0] != 0.0:
        st[S_Z], st[S_V], st[S_X3] = q[Q_X0_Z], q[Q_X0_V], q[Q_X0_X3]


def observer_smc_step(st, inp, p, out) -> float:
    """Advance the observer by dt [s] to the wheel speed omega [rad/s] under the command in force (eq 35 in
    implicit substeps, eqs 48-49), look up the optimal slip and its gradient (figure 3), and compute the next
    command (eq 30). dt = 0 (the first tick) runs the controller on the initial estimate."""
    p_obs, p_ctl, v_grid, theta_grid, padded = p[0], p[1], p[3], p[4], p[5]
    omega, dt, u = inp[I_OMEGA], inp[I_DT], inp[I_PB_APPLIED]
    n = substep_count(dt, p_obs[P_MAX_SUBSTEP])
    h = dt / n
    x0, x1, x2, nu_eq, th_raw, th, e, nu = observer_substeps(
        st[S_Z],
        st[S_V],
        st[S_X3],
        st[S_NU_EQ],
        st[S_THETA_RAW],
        st[S_THETA],
        st[S_Y_PREV],
        omega,
        u,
        n,
        h,
        substep_matrices(h, p_obs),
        p_obs,
    )
    dv = observer_rates(x0, x1, x2, u, e, nu, p_obs)[1]
    dth = (th_raw - th) / p_obs[P_TAU_THETA]
    s, ds_dv, ds_dth = slip_lookup(x1, th, v_grid, theta_grid, padded)
    ds_dt = ds_dv * dv + ds_dth * dth  # chain rule for eq 28
    pb, pb_unlimited, sigma = control_law(x0, x1, x2, th, s, ds_dt, p_ctl)
    st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ], st[S_THETA_RAW], st[S_THETA], st[S_Y_PREV] = (
        x0,
        x1,
        x2,
        nu_eq,
        th_raw,
        th,
        omega,
    )
    out[G_Z], out[G_V], out[G_X3], out[G_THETA], out[G_THETA_RAW] = x0, x1, x2, th, th_raw
    out[G_E_Y], out[G_NU], out[G_NU_EQ] = e, nu, nu_eq
    out[G_S_HAT], out[G_SLIP_HAT], out[G_SIGMA] = s, longitudinal_slip(x1, x2, 0.0), sigma
    return pb


#: The initial estimate of the paper's figures 6-8 (section 4): z = 0, v = 30.1 m/s, r omega - v = -0.1 m/s, off the
#: plant's true start (30 m/s, rolling) by 0.1 m/s in v and in vr.
PAPER_INITIAL_ESTIMATE = (0.0, 30.1, -0.1)


@dataclass(frozen=True)
class ObserverSmcTuning:
    #: (z [m], v [m/s], x3 [m/s]) the observer starts from instead of the rolling wheel (the paper's figures)
    initial_estimate: tuple[float, float, float] | None = None


class ObserverSmc(Firmware):
    """The paper's observer-based sliding-mode ABS (section 4): the ECU sees only wheel speed."""

    STATE = STATE
    SIGNALS = SIGNALS
    V_REF = "v_hat"
    ENTITIES = {"vr_hat": "-x3_hat"}
    Tuning = ObserverSmcTuning
    start = staticmethod(observer_smc_start)
    step = staticmethod(observer_smc_step)

    def __init__(
        self,
        calibration: Calibration | None = None,
        limits: SupervisorLimits | None = None,
        tuning: ObserverSmcTuning | None = None,
        table: SlipTable | None = None,
    ) -> None:
        super().__init__(calibration, limits, tuning)
        self.table = table or SlipTable.load()
        c = self.calibration
        self.design = ObserverDesign(c.model, c.observer)  #: eqs 40/41, computed once
        self.p_ctl = control_params(c.model, c.controller)

    def params(self) -> tuple:
        c, t, x0 = self.calibration, self.table, self.tuning.initial_estimate
        q = np.array([c.model.r, c.observer.theta_init, 0.0 if x0 is None else 1.0, *(x0 or (0.0, 0.0, 0.0))])
        return self.design.p, self.p_ctl, q, t.v, t.theta, t.padded
