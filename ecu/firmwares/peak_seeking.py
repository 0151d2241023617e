"""absim's own ABS: the paper's observer and sliding-mode controller, with the target slip found by extremum
seeking on the friction the observer measures, and reaching gains that keep it sliding through a change of
road.

Sources: the sliding-mode observer and controller of Patel, Edwards & Spurgeon (IJSS 38(11), 2007, sections
3-4); extremum seeking as in Krstic & Wang, "Stability of extremum seeking feedback for general nonlinear
dynamic systems", Automatica 36(4), 2000, and for ABS Dincmen, Guvenc & Acarman, "Extremum-seeking control
of ABS braking in road vehicles with lateral force improvement", IEEE TCST 22(1), 2014 (the friction peak
searched by a dither on the slip, the measured deceleration demodulated).

How it works, each tick:
1. The observer (eqs 35-49) advances to the wheel speed, as in the paper's firmware.
2. The friction the wheel gets, J = -(v_hat' + sigma_v g v_hat) / g (eq 10 solved for mu, with the observer's
   v_hat', which the wheel's torque balance drives), is the quantity to maximise.
3. The target slip is s* = s_table(v_hat, theta_hat) exp(delta + a sin(w t)): the table's slip (figure 3)
   as a prior that follows the road as theta_hat does, scaled by a factor the search moves. J is high-passed,
   multiplied by the dither sin(w t) and low-passed: that is the slope dJ/d(log s) times a/2; delta climbs it,
   delta' = k * slope. s* stays within [s_min, s_max], below 0.5 where a wheel counts as locking.
4. Eq 30 tracks s* with its derivative (eq 28: the table's rate, the search's and the dither's), with reaching
   gains m1, m2 that outweigh the error theta_hat's lag puts into the model term (the paper's m2 = 10 does
   not: its loop leaves the surface on a fast dry-to-icy change and the wheel nearly locks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ecu.actuator_model import actuator_params, actuator_size, modelled_pressure
from ecu.calibration import Calibration, ControllerCalibration
from ecu.controller import control_law, control_params
from ecu.firmwares.observer_smc import observer_smc_start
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

#: the observer's, the search's, then the modulator model's pressure, position and delay line (``actuator_model``)
STATE = (
    "z_hat",
    "v_hat",
    "x3_hat",
    "nu_eq",
    "theta_raw",
    "theta_hat",
    "y_prev",
    "t",
    "delta",
    "j_low",
    "slope",
    "pb_model",
    "delay_at",
)
S_Z, S_V, S_X3, S_NU_EQ, S_THETA_RAW, S_THETA, S_Y_PREV, S_T, S_DELTA, S_J_LOW, S_SLOPE, S_ACT = range(len(STATE) - 1)
SIGNALS = (
    "z_hat",
    "v_hat",
    "x3_hat",
    "theta_hat",
    "theta_raw",
    "e_y",
    "nu",
    "nu_eq",
    "s_hat",
    "slip_hat",
    "sigma",
    "mu_hat",
    "delta",
    "slope",
)
(G_Z, G_V, G_X3, G_THETA, G_THETA_RAW, G_E_Y, G_NU, G_NU_EQ, G_S_HAT, G_SLIP_HAT, G_SIGMA, G_MU, G_DELTA, G_SLOPE) = (
    range(len(SIGNALS))
)
(
    Q_R,
    Q_THETA_INIT,
    Q_X0,
    Q_A,
    Q_W,
    Q_TAU_HP,
    Q_TAU_SLOPE,
    Q_GAIN,
    Q_DELTA_MIN,
    Q_DELTA_MAX,
    Q_S_MIN,
    Q_S_MAX,
    Q_G,
    Q_SIGMA_V,
    Q_DELTA0,
) = range(15)


@dataclass(frozen=True)
class PeakSeekingTuning:
    m1: float = 30.0  #: linear reaching gain [1/s]
    m2: float = 30.0  #: switching gain [m/s^2]
    dither: float = 0.06  #: amplitude of the dither on log(s*) [-]
    frequency: float = 12.0  #: the dither's frequency [Hz]
    tau_highpass: float = 0.04  #: the high-pass on J [s]
    tau_slope: float = 0.08  #: the low-pass on the demodulated slope [s]
    gain: float = 60.0  #: delta' per unit slope [1/s]
    delta_min: float = -0.7  #: the search's range of log(s* / s_table) [-]
    delta_max: float = 0.9
    delta_start: float = 0.3  #: where the search starts [-]
    s_min: float = 0.03  #: the target's range [-]
    s_max: float = 0.42


def peak_seeking_start(st, inp, p) -> None:
    observer_smc_start(st, inp, p)
    q = p[2]
    st[S_T], st[S_DELTA], st[S_J_LOW], st[S_SLOPE] = 0.0, q[Q_DELTA0], 0.0, 0.0
    for i in range(S_ACT, st.shape[0]):
        st[i] = 0.0


def peak_seeking_step(st, inp, p, out) -> float:
    p_obs, p_ctl, q, v_grid, theta_grid, padded, m = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    omega, dt = inp[I_OMEGA], inp[I_DT]
    u = modelled_pressure(st, S_ACT, inp[I_PB_APPLIED], m)  # what the wheel got over the last tick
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
    # the friction the wheel gets (eq 10 for mu), high-passed and demodulated by the dither
    mu = -(dv + q[Q_SIGMA_V] * q[Q_G] * x1) / q[Q_G]
    t = st[S_T] + dt
    phase = 2.0 * math.pi * q[Q_W] * st[S_T]  # the dither applied over the last tick
    j_low = st[S_J_LOW] + dt / (q[Q_TAU_HP] + dt) * (mu - st[S_J_LOW]) if dt > 0.0 else mu
    slope = st[S_SLOPE] + dt / (q[Q_TAU_SLOPE] + dt) * ((mu - j_low) * math.sin(phase) - st[S_SLOPE])
    delta = min(max(st[S_DELTA] + q[Q_GAIN] * slope * dt, q[Q_DELTA_MIN]), q[Q_DELTA_MAX])
    d_delta = (delta - st[S_DELTA]) / dt if dt > 0.0 else 0.0
    # the target: the table's slip scaled by the search and the dither, and its derivative (eq 28)
    s_tab, ds_dv, ds_dth = slip_lookup(x1, th, v_grid, theta_grid, padded)
    w = 2.0 * math.pi * q[Q_W]
    arg = delta + q[Q_A] * math.sin(w * t)
    s = s_tab * math.exp(arg)
    ds_dt = math.exp(arg) * (ds_dv * dv + ds_dth * dth) + s * (d_delta + q[Q_A] * w * math.cos(w * t))
    if s > q[Q_S_MAX] or s < q[Q_S_MIN]:
        s, ds_dt = min(max(s, q[Q_S_MIN]), q[Q_S_MAX]), 0.0
    pb, _, sigma = control_law(x0, x1, x2, th_raw, s, ds_dt, p_ctl)  # eq 49 unfiltered: the road as it is now
    st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ], st[S_THETA_RAW], st[S_THETA], st[S_Y_PREV] = (
        x0,
        x1,
        x2,
        nu_eq,
        th_raw,
        th,
        omega,
    )
    st[S_T], st[S_DELTA], st[S_J_LOW], st[S_SLOPE] = t, delta, j_low, slope
    out[G_Z], out[G_V], out[G_X3], out[G_THETA], out[G_THETA_RAW] = x0, x1, x2, th, th_raw
    out[G_E_Y], out[G_NU], out[G_NU_EQ] = e, nu, nu_eq
    out[G_S_HAT], out[G_SLIP_HAT], out[G_SIGMA] = s, -x2 / x1 if x1 > 0.0 else 0.0, sigma
    out[G_MU], out[G_DELTA], out[G_SLOPE] = mu, delta, slope
    return pb


class PeakSeekingSmc(Firmware):
    """The observer SMC with the target slip searched for the friction peak (module docstring)."""

    STATE = STATE
    SIGNALS = SIGNALS
    V_REF = "v_hat"
    ENTITIES = {"vr_hat": "-x3_hat"}
    Tuning = PeakSeekingTuning
    start = staticmethod(peak_seeking_start)
    step = staticmethod(peak_seeking_step)

    def __init__(
        self,
        calibration: Calibration | None = None,
        limits: SupervisorLimits | None = None,
        tuning: PeakSeekingTuning | None = None,
    ) -> None:
        super().__init__(calibration, limits, tuning)
        c, t = self.calibration, self.tuning
        self.design = ObserverDesign(c.model, c.observer)
        cc = ControllerCalibration(
            m1=t.m1, m2=t.m2, delta=c.controller.delta, pb_max=c.controller.pb_max, tick=c.controller.tick
        )
        self.p_ctl = control_params(c.model, cc)

    def params(self) -> tuple:
        c, t, table = self.calibration, self.tuning, SlipTable.load()
        q = np.array(
            [
                c.model.r,
                c.observer.theta_init,
                0.0,
                t.dither,
                t.frequency,
                t.tau_highpass,
                t.tau_slope,
                t.gain,
                t.delta_min,
                t.delta_max,
                t.s_min,
                t.s_max,
                c.model.g,
                c.model.sigma_v,
                t.delta_start,
            ]
        )
        return (
            self.design.p,
            self.p_ctl,
            q,
            table.v,
            table.theta,
            table.padded,
            actuator_params(c.actuator, c.controller.tick),
        )

    def new_state(self) -> np.ndarray:
        c = self.calibration
        return np.zeros(len(STATE) - 2 + actuator_size(c.actuator, c.controller.tick))
