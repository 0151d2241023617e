"""The paper's firmware: the sliding-mode observer (section 4, eqs 35-49), the optimal-slip table (figure 3)
and the sliding-mode controller (eq 30) on the estimates.

Source: Patel, Edwards & Spurgeon, "Optimal braking and estimation of tyre friction in automotive vehicles
using sliding modes", IJSS 38(11), 2007, section 4 (figures 6-8).
"""

from __future__ import annotations

from dataclasses import dataclass

from dbc.base.slip import longitudinal_slip
from ecu.calibration import Calibration
from ecu.controller import control_at_load, control_law, control_params
from ecu.firmwares.observer_base import (
    OBSERVER_STATE,
    ObserverFirmware,
    observer_state,
    power_up,
    store_observer_state,
)
from ecu.interface import I_DT, I_LOAD, I_OMEGA, I_PB_APPLIED
from ecu.observer import P, at_load, observer_stage
from ecu.slip_table import SlipTable, slip_lookup
from ecu.supervisor import SupervisorLimits
from ecu.vectors import indices, pack, parts

#: The observer's state (eqs 35, 48, 49) and the last sample: nothing else.
STATE = OBSERVER_STATE
S = indices(STATE)
#: What a tick records.
SIGNALS = ("z_hat", "v_hat", "x3_hat", "theta_hat", "theta_raw", "e_y", "nu", "nu_eq", "s_hat", "slip_hat", "sigma")
G = indices(SIGNALS)
#: The firmware's own numbers: the radius [m], theta before eq 49 can run, and an initial estimate to start from
#: instead of the rolling wheel (flag, z [m], v [m/s], x3 [m/s]; the paper's figures start from one).
TUNING = ("r", "theta_init", "x0", "x0_z", "x0_v", "x0_x3")
Q = indices(TUNING)
#: ``params()``: the observer's vector, the controller's, ``TUNING``, the slip table's grids and values.
PARAMS = ("observer", "control", "tuning", "v_grid", "theta_grid", "padded")
P_OBSERVER, P_CONTROL, P_TUNING, P_V_GRID, P_THETA_GRID, P_PADDED = range(len(PARAMS))


def observer_smc_start(st, inp, p) -> None:
    q = p[P_TUNING]
    power_up(st, inp[I_OMEGA], q[Q.r], q[Q.theta_init])
    if q[Q.x0] != 0.0:
        st[S.z_hat], st[S.v_hat], st[S.x3_hat] = q[Q.x0_z], q[Q.x0_v], q[Q.x0_x3]


def observer_smc_step(st, inp, p, out) -> float:
    """Advance the observer by dt [s] to the wheel speed omega [rad/s] under the command in force (eq 35 in
    implicit substeps, eqs 48-49), look up the optimal slip and its gradient (figure 3), and compute the next
    command (eq 30). dt = 0 (the first tick) runs the controller on the initial estimate. On a car the observer
    and eq 30 are for the wheel's load as the vehicle layer estimates it (``I_LOAD``), where that is not the one
    flashed (docs/decisions.md, "The wheel's load on a car")."""
    fn, p_obs = inp[I_LOAD], p[P_OBSERVER]
    if fn > 0.0 and fn != p_obs[P.fn]:
        return observer_smc_tick(st, inp, p, at_load(p_obs, fn), control_at_load(p[P_CONTROL], fn), out)
    return observer_smc_tick(st, inp, p, p_obs, p[P_CONTROL], out)


def observer_smc_tick(st, inp, p, p_obs, p_ctl, out) -> float:
    """``observer_smc_step`` with the observer's vector p_obs and the controller's p_ctl."""
    omega, u = inp[I_OMEGA], inp[I_PB_APPLIED]
    x0, x1, x2, nu_eq, th_raw, th, e, nu, _, dv, _, dth = observer_stage(
        *observer_state(st), omega, u, inp[I_DT], p_obs
    )
    s, ds_dv, ds_dth = slip_lookup(x1, th, p[P_V_GRID], p[P_THETA_GRID], p[P_PADDED])  # figure 3 at (v_hat, theta_hat)
    ds_dt = ds_dv * dv + ds_dth * dth  # chain rule for eq 28
    pb, pb_unlimited, sigma = control_law(x0, x1, x2, th, s, ds_dt, p_ctl)
    store_observer_state(st, x0, x1, x2, nu_eq, th_raw, th, omega)
    out[G.z_hat], out[G.v_hat], out[G.x3_hat], out[G.theta_hat], out[G.theta_raw] = x0, x1, x2, th, th_raw
    out[G.e_y], out[G.nu], out[G.nu_eq] = e, nu, nu_eq
    out[G.s_hat], out[G.slip_hat], out[G.sigma] = s, longitudinal_slip(x1, x2, 0.0), sigma
    return pb


#: The initial estimate of the paper's figures 6-8 (section 4): z = 0, v = 30.1 m/s, r omega - v = -0.1 m/s, off the
#: plant's true start (30 m/s, rolling) by 0.1 m/s in v and in vr.
PAPER_INITIAL_ESTIMATE = (0.0, 30.1, -0.1)


@dataclass(frozen=True)
class ObserverSmcTuning:
    #: (z [m], v [m/s], x3 [m/s]) the observer starts from instead of the rolling wheel (the paper's figures)
    initial_estimate: tuple[float, float, float] | None = None


class ObserverSmc(ObserverFirmware):
    """The paper's observer-based sliding-mode ABS (section 4): the ECU sees only wheel speed."""

    STATE = STATE
    SIGNALS = SIGNALS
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
        self.p_ctl = control_params(self.calibration.model, self.calibration.controller)

    def params(self) -> tuple:
        c, t, x0 = self.calibration, self.table, self.tuning.initial_estimate
        z, v, x3 = x0 or (0.0, 0.0, 0.0)
        start = dict(x0=0.0 if x0 is None else 1.0, x0_z=z, x0_v=v, x0_x3=x3)
        q = pack(TUNING, dict(r=c.model.r, theta_init=c.observer.theta_init, **start))
        return parts(
            PARAMS,
            dict(observer=self.design.p, control=self.p_ctl, tuning=q, v_grid=t.v, theta_grid=t.theta, padded=t.padded),
        )
