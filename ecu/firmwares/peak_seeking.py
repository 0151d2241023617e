"""absim's own ABS: the paper's observer and sliding-mode controller, with the target slip found by extremum
seeking on the friction the observer measures, reaching gains that keep it sliding through a change of road,
and brief releases of the wheel that re-anchor the speed estimate and learn the brake's true gain.

Sources: the sliding-mode observer and controller of Patel, Edwards & Spurgeon (IJSS 38(11), 2007, sections
3-4); extremum seeking as in Krstic & Wang, "Stability of extremum seeking feedback for general nonlinear
dynamic systems", Automatica 36(4), 2000, and for ABS Dincmen, Guvenc & Acarman, "Extremum-seeking control
of ABS braking in road vehicles with lateral force improvement", IEEE TCST 22(1), 2014 (the friction peak
searched by a dither on the slip, the measured deceleration demodulated); the release that lets the wheel
spin back up to the car's speed is the one every production ABS cycle has (Bosch Automotive Handbook,
"Antilock braking system: the reference speed"; Savaresi & Tanelli, *Active Braking Control Systems Design
for Vehicles*, 2010, sec. 2.4).

How it works, each tick:
1. The observer (eqs 35-49) advances to the wheel speed, as in the paper's firmware, driven by the pressure
   the wheel got (through the ECU's model of its modulator, ``[ecu.actuator]``) times a *scale* the releases
   learn (1 at power-up). A braked wheel is never faster than the car: where the observer's wheel runs ahead
   of its v_hat, v_hat is moved up to it.
2. The friction the wheel gets, J = -(v_hat' + sigma_v g v_hat) / g (eq 10 solved for mu, with the observer's
   v_hat', which the wheel's torque balance drives), is the quantity to maximise.
3. The target slip is s* = s_table(v_hat, theta_hat) exp(delta + a sin(w t)): the table's slip (figure 3)
   as a prior that follows the road as theta_hat does, scaled by a factor the search moves. J is high-passed,
   multiplied by the dither sin(w t) and low-passed: that is the slope dJ/d(log s) times a/2; delta climbs it,
   delta' = k * slope. s* stays within [s_min, s_max], below 0.5 where a wheel counts as locking.
4. Eq 30 tracks s* with its derivative (eq 28: the table's rate, the search's and the dither's), with reaching
   gains m1, m2 that outweigh the error theta_hat's lag puts into the model term (the paper's m2 = 10 does
   not: its loop leaves the surface on a fast dry-to-icy change and the wheel nearly locks). Its command is
   divided by the scale: the pressure the plant needs for the one the observer's model wants.
5. Re-anchoring. With one wheel speed the observer's v_hat drifts where the ECU's kb or mass is off (the
   torque balance gives it a friction, so a deceleration, off by as much) and nothing shows it while the slip
   is held. So every ``release_period`` (above ``release_min_speed``) the firmware RELEASEs: the command is 0
   until the wheel, having spun up (its acceleration between samples above ``release_accel_high``), stops
   accelerating (below ``release_accel_low``): it rolls with the car, and r omega is the car's speed. That
   *anchor* restarts the observer (v_hat = r omega, no slip, z = 0, the road it knew before the release) and
   compares the speed lost since the last anchor (the first is the rolling wheel at power-up) with what the
   observer predicted: their ratio multiplies the scale. Then SETTLE: the pressure before the release (times
   ``reapply``) brings the slip back to ``reentry`` of s*, where eq 30 takes over again. The search holds still
   through both. An anchor that confirms the model (within ``release_tolerance``) makes the next release come
   ``release_growth`` times later: on a well-calibrated ECU one release per stop. A slip estimate above
   ``release_slip`` releases at once.
6. A tone wheel (``[ecu.sensor] teeth``): each new sample is dated where it was the wheel's speed and the
   observer runs on the samples' own time line under the pressures applied then (``edge_timing``), its
   estimate a tooth old but consistent (the paper's loop reads the sensor's delay as friction and locks); the
   dither demodulated is the one applied at the sample's time, and where the last tooth took longer than
   ``slow_tooth`` eq 30 reaches with the paper's gentler gains (``slow_gain``): the delay grows as the wheel
   slows while the slip's dynamics quicken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbc.base.slip import longitudinal_slip
from ecu.actuator_model import actuator_params, actuator_size, modelled_pressure
from ecu.calibration import Calibration, ControllerCalibration
from ecu.controller import control_law, control_params
from ecu.firmwares.edge_timing import (
    E_SIZE,
    E_T_SAMPLE,
    E_WIDTH,
    edge_record,
    edge_sample_time,
    edge_start,
    observe_between,
)
from ecu.firmwares.observer_smc import observer_smc_start
from ecu.interface import I_DT, I_OMEGA, I_PB_APPLIED, I_TICK, Firmware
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

#: the observer's, the search's, the re-anchoring's (mode, time in it, the last anchor, the wheel's
#: acceleration and its largest in a release, the release period, the command and road before the release,
#: the last sample and the last new one), then the modulator model's pressure, position and delay line
#: (``actuator_model``)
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
    "scale",
    "release_mode",
    "t_mode",
    "v_anchor",
    "t_anchor",
    "a_w",
    "a_w_max",
    "period",
    "pb_hold",
    "theta_hold",
    "y_raw",
    "y_fresh",
    "t_fresh",
    "pb_model",
    "delay_at",
)
(
    S_Z,
    S_V,
    S_X3,
    S_NU_EQ,
    S_THETA_RAW,
    S_THETA,
    S_Y_PREV,
    S_T,
    S_DELTA,
    S_J_LOW,
    S_SLOPE,
    S_SCALE,
    S_MODE,
    S_T_MODE,
    S_V_ANCHOR,
    S_T_ANCHOR,
    S_A_W,
    S_A_W_MAX,
    S_PERIOD,
    S_PB_HOLD,
    S_THETA_HOLD,
    S_Y_RAW,
    S_Y_FRESH,
    S_T_FRESH,
    S_ACT,
) = range(len(STATE) - 1)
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
    "scale",
    "release_mode",
    "a_w",
)
(
    G_Z,
    G_V,
    G_X3,
    G_THETA,
    G_THETA_RAW,
    G_E_Y,
    G_NU,
    G_NU_EQ,
    G_S_HAT,
    G_SLIP_HAT,
    G_SIGMA,
    G_MU,
    G_DELTA,
    G_SLOPE,
    G_SCALE,
    G_MODE,
    G_A_W,
) = range(len(SIGNALS))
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
    Q_PERIOD,
    Q_V_RELEASE,
    Q_A_HIGH,
    Q_A_LOW,
    Q_T_REL_MAX,
    Q_SETTLE,
    Q_TAU_AW,
    Q_SCALE0,
    Q_GROWTH,
    Q_TOL,
    Q_REAPPLY,
    Q_REENTRY,
    Q_AHEAD,
    Q_TEETH,
    Q_EDGE_AT,
    Q_GUARD,
    Q_SLOW_TOOTH,
) = range(32)
#: the modes (the signal ``release_mode``): eq 30 on the searched slip, the wheel released, the slip brought back
HOLD, RELEASE, SETTLE = 0.0, 1.0, 2.0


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
    release_period: float = 2.0  #: time from an anchor to the next release [s] (inf: never release)
    release_growth: float = 3.0  #: the period grows by this factor after an anchor that confirms the model ...
    release_tolerance: float = 0.03  #: ... to within this fraction of the speed lost [-]
    release_min_speed: float = 4.0  #: no release below this v_hat [m/s]
    release_accel_high: float = 20.0  #: the wheel's spin-up that shows the release took [m/s^2] ...
    release_accel_low: float = 3.0  #: ... and the acceleration under which it rolls with the car again [m/s^2]
    release_max: float = 0.3  #: the longest release [s]
    slow_tooth: float = 0.004  #: on a tone wheel, a tooth slower than this [s] (a sample as late) ...
    slow_gain: float = 10.0  #: ... makes eq 30's reaching gains m1 = m2 this (the paper's) [1/s, m/s^2]
    release_slip: float = 0.5  #: a slip estimate above this releases the wheel at once [-]
    tau_accel: float = 0.004  #: the filter on the wheel's acceleration [s]
    reapply: float = 2.0  #: after a release, the pressure before it times this ... [-]
    reentry: float = 0.8  #: ... until the slip is back at this fraction of s* ...
    settle: float = 0.1  #: ... or for at most this long [s]
    scale_start: float = 1.0  #: the pressure scale at power-up [-]
    wheel_ahead: float = 0.1  #: the observer's wheel ahead of v_hat by more than this moves v_hat up [m/s]


def peak_seeking_start(st, inp, p) -> None:
    observer_smc_start(st, inp, p)
    q = p[2]
    st[S_T], st[S_DELTA], st[S_J_LOW], st[S_SLOPE] = 0.0, q[Q_DELTA0], 0.0, 0.0
    st[S_SCALE], st[S_MODE], st[S_T_MODE] = q[Q_SCALE0], HOLD, 0.0
    st[S_V_ANCHOR], st[S_T_ANCHOR], st[S_A_W], st[S_A_W_MAX], st[S_PERIOD] = st[S_V], 0.0, 0.0, 0.0, q[Q_PERIOD]
    st[S_Y_RAW], st[S_Y_FRESH], st[S_T_FRESH] = inp[I_OMEGA], inp[I_OMEGA], 0.0
    for i in range(S_ACT, st.shape[0]):
        st[i] = 0.0
    if q[Q_TEETH] > 0.0:
        edge_start(st, int(q[Q_EDGE_AT]))


def anchor(st, v_wheel: float, v_hat: float, t: float, q) -> None:
    """The wheel has re-joined the car: its speed v_wheel [m/s] is the car's. The drop in speed since the last
    anchor, against the drop the observer predicted, corrects the pressure scale; where the two agree, the next
    release comes later."""
    predicted = st[S_V_ANCHOR] - v_hat
    actual = st[S_V_ANCHOR] - v_wheel
    if predicted > 0.5 and actual > 0.0:
        ratio = min(max(actual / predicted, 0.5), 2.0)
        st[S_SCALE] = min(max(st[S_SCALE] * ratio, 0.4), 2.5)
        if abs(ratio - 1.0) < q[Q_TOL]:
            st[S_PERIOD] *= q[Q_GROWTH]
    st[S_V_ANCHOR], st[S_T_ANCHOR] = v_wheel, t


def peak_seeking_step(st, inp, p, out) -> float:
    p_obs, p_ctl, q, v_grid, theta_grid, padded, m = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    omega, dt = inp[I_OMEGA], inp[I_DT]
    r = q[Q_R]
    t = st[S_T] + dt
    a_w = st[S_A_W]
    fresh = dt > 0.0 and omega != st[S_Y_RAW]
    if fresh:  # a new sample (on a tone wheel, a new edge): the wheel's acceleration
        span = t - st[S_T_FRESH]  # between new samples, not ticks, where a held sample would read as 0
        a_w += span / (q[Q_TAU_AW] + span) * (r * (omega - st[S_Y_FRESH]) / span - a_w)
        st[S_Y_FRESH], st[S_T_FRESH] = omega, t
    st[S_Y_RAW] = omega
    u = modelled_pressure(st, S_ACT, inp[I_PB_APPLIED], m)  # what the wheel got over the last tick
    scale = st[S_SCALE]
    teeth, ie, tick = q[Q_TEETH], int(q[Q_EDGE_AT]), int(inp[I_TICK])
    if teeth > 0.0:  # the observer on the samples' own time line, its estimate carried to now (edge_timing)
        edge_record(st, ie, tick, u * scale)
        e = nu = 0.0
        if fresh:
            a, b = st[ie + E_T_SAMPLE], edge_sample_time(st, ie, omega, t, dt, teeth)
            if b > a:
                st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ], st[S_THETA_RAW], st[S_THETA], e, nu = observe_between(
                    st[S_Z],
                    st[S_V],
                    st[S_X3],
                    st[S_NU_EQ],
                    st[S_THETA_RAW],
                    st[S_THETA],
                    st[S_Y_PREV],
                    omega,
                    a,
                    b,
                    st,
                    ie,
                    tick,
                    t,
                    dt,
                    p_obs,
                )
                st[S_Y_PREV], st[ie + E_T_SAMPLE] = omega, b
        nu_eq, th_raw, th = st[S_NU_EQ], st[S_THETA_RAW], st[S_THETA]
        x0, x1, x2 = st[S_Z], st[S_V], st[S_X3]  # the estimate at the last sample's time: a tooth's delay, consistent
        dv = observer_rates(x0, x1, x2, u * scale, 0.0, nu_eq, p_obs)[1]
    else:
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
            u * scale,
            n,
            h,
            substep_matrices(h, p_obs),
            p_obs,
        )
        dv = observer_rates(x0, x1, x2, u * scale, e, nu, p_obs)[1]
    dth = (th_raw - th) / p_obs[P_TAU_THETA]
    mode, t_mode = st[S_MODE], st[S_T_MODE] + dt
    v_wheel = r * omega
    running_away = x1 > 0.0 and -x2 > q[Q_GUARD] * x1  # the wheel past any target: release it now
    if mode != RELEASE and x1 > q[Q_V_RELEASE] and (mode == HOLD and t - st[S_T_ANCHOR] > st[S_PERIOD] or running_away):
        mode, t_mode, st[S_A_W_MAX], st[S_THETA_HOLD] = RELEASE, 0.0, 0.0, th
    elif mode == RELEASE:
        st[S_A_W_MAX] = max(st[S_A_W_MAX], a_w)
        if st[S_A_W_MAX] > q[Q_A_HIGH] and a_w < q[Q_A_LOW] or t_mode > q[Q_T_REL_MAX]:
            anchor(st, v_wheel, x1, t, q)
            st[S_PB_HOLD] *= scale / st[S_SCALE]
            x1, x2, x0, nu_eq = v_wheel, 0.0, 0.0, 0.0  # the observer restarts from the rolling wheel ...
            th_raw = th = st[S_THETA_HOLD]  # ... on the road it knew before the release
            scale = st[S_SCALE]
            mode, t_mode = SETTLE, 0.0
            if teeth > 0.0:
                st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ], st[S_THETA_RAW], st[S_THETA] = x0, x1, x2, 0.0, th, th
                st[S_Y_PREV] = omega
    if mode != RELEASE and x2 > q[Q_AHEAD]:  # a braked wheel is never faster than the car: it confirms the speed
        x1, x2 = x1 + x2, 0.0
        if teeth > 0.0 and st[S_X3] > 0.0:
            st[S_V], st[S_X3] = st[S_V] + st[S_X3], 0.0
    # the friction the wheel gets (eq 10 for mu), high-passed and demodulated by the dither
    mu = -(dv + q[Q_SIGMA_V] * q[Q_G] * x1) / q[Q_G]
    # the dither the friction answers: applied over the last tick, or on a tone wheel at the last sample's time
    phase = 2.0 * math.pi * q[Q_W] * (st[ie + E_T_SAMPLE] if teeth > 0.0 else st[S_T])
    if mode == HOLD:
        j_low = st[S_J_LOW] + dt / (q[Q_TAU_HP] + dt) * (mu - st[S_J_LOW]) if dt > 0.0 else mu
        slope = st[S_SLOPE] + dt / (q[Q_TAU_SLOPE] + dt) * ((mu - j_low) * math.sin(phase) - st[S_SLOPE])
        delta = min(max(st[S_DELTA] + q[Q_GAIN] * slope * dt, q[Q_DELTA_MIN]), q[Q_DELTA_MAX])
    else:  # the search holds still while the wheel is released and re-applied
        j_low, slope, delta = mu, 0.0, st[S_DELTA]
    d_delta = (delta - st[S_DELTA]) / dt if dt > 0.0 else 0.0
    # the target: the table's slip scaled by the search and the dither, and its derivative (eq 28)
    s_tab, ds_dv, ds_dth = slip_lookup(x1, th, v_grid, theta_grid, padded)
    w = 2.0 * math.pi * q[Q_W]
    arg = delta + q[Q_A] * math.sin(w * t)
    s = s_tab * math.exp(arg)
    ds_dt = math.exp(arg) * (ds_dv * dv + ds_dth * dth) + s * (d_delta + q[Q_A] * w * math.cos(w * t))
    if s > q[Q_S_MAX] or s < q[Q_S_MIN]:
        s, ds_dt = min(max(s, q[Q_S_MIN]), q[Q_S_MAX]), 0.0
    slip_hat = longitudinal_slip(x1, x2, 0.0)  # eq 2
    if mode == SETTLE and (slip_hat > q[Q_REENTRY] * s or t_mode > q[Q_SETTLE]):
        mode, t_mode = HOLD, 0.0
    # eq 49 unfiltered: the road as it is now; on a slow tooth (a late estimate) the paper's gentler reaching
    slow = teeth > 0.0 and st[ie + E_WIDTH] > q[Q_SLOW_TOOTH]
    pb, _, sigma = control_law(x0, x1, x2, th_raw, s, ds_dt, p[7] if slow else p_ctl)
    pb = pb / scale  # the command the plant needs for the pressure the observer's model wants
    if mode == RELEASE:
        pb = 0.0
    elif mode == SETTLE:
        pb = q[Q_REAPPLY] * st[S_PB_HOLD]
    else:
        st[S_PB_HOLD] = pb
    if teeth <= 0.0:
        st[S_Z], st[S_V], st[S_X3], st[S_NU_EQ], st[S_THETA_RAW], st[S_THETA] = x0, x1, x2, nu_eq, th_raw, th
        st[S_Y_PREV] = omega
    st[S_T], st[S_DELTA], st[S_J_LOW], st[S_SLOPE] = t, delta, j_low, slope
    st[S_MODE], st[S_T_MODE], st[S_A_W] = mode, t_mode, a_w
    out[G_Z], out[G_V], out[G_X3], out[G_THETA], out[G_THETA_RAW] = x0, x1, x2, th, th_raw
    out[G_E_Y], out[G_NU], out[G_NU_EQ] = e, nu, nu_eq
    out[G_S_HAT], out[G_SLIP_HAT], out[G_SIGMA] = s, slip_hat, sigma
    out[G_MU], out[G_DELTA], out[G_SLOPE] = mu, delta, slope
    out[G_SCALE], out[G_MODE], out[G_A_W] = scale, mode, a_w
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
        self.p_soft = control_params(
            c.model,
            ControllerCalibration(
                m1=t.slow_gain,
                m2=t.slow_gain,
                delta=c.controller.delta,
                pb_max=c.controller.pb_max,
                tick=c.controller.tick,
            ),
        )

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
                t.release_period,
                t.release_min_speed,
                t.release_accel_high,
                t.release_accel_low,
                t.release_max,
                t.settle,
                t.tau_accel,
                t.scale_start,
                t.release_growth,
                t.release_tolerance,
                t.reapply,
                t.reentry,
                t.wheel_ahead,
                c.sensor.teeth,
                self.edge_at(),
                t.release_slip,
                t.slow_tooth,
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
            self.p_soft,
        )

    def edge_at(self) -> int:
        """Where the tone wheel's slice (``edge_timing``) starts in the state: after the modulator's."""
        c = self.calibration
        return len(STATE) - 2 + actuator_size(c.actuator, c.controller.tick)

    def new_state(self) -> np.ndarray:
        return np.zeros(self.edge_at() + (E_SIZE if self.calibration.sensor.teeth > 0 else 0))
