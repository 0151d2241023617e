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
7. The model test, once a stop (``probe_tick``). On the paper's lumped plant the steady friction falls with slip
   (its best slip 0.004-0.008) and the search alone loses: the bristles' loading at the start reads as a rising
   slope and drives it to ``s_max``. But there the ECU's model is the tyre, which the firmware can check: when the
   slip first reaches ``probe_reach`` of s*, a dither of its own (``probe_dither``, ``probe_frequency``) rides on
   the search's target (moved inside the range so that the clamp cannot cut it off; the search goes on), and over
   each whole period the friction's answer over the log slip's is the measured slope d mu / d ln s. Where it is
   within ``agree_low``..``agree_high`` of the model's steady slope at theta_hat (``ecu.model.steady_slope_value``)
   in every one of ``probe_periods`` periods, the target becomes the model's optimum, the lowest slip eq 49 sees
   (s* v_hat = ``model_vr``), with no periodic release (at that slip the wheel is the car's speed to within an
   anchor's error); at the first period that disagrees the search goes on as if the test had not run. The
   evidence and the figures: docs/decisions.md ("peak-seeking on the paper's lumped plant").
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from dbc.base.slip import longitudinal_slip
from ecu.actuator_model import actuator_params, actuator_size, modelled_pressure
from ecu.controller import control_law, control_params
from ecu.firmwares.edge_timing import E_SIZE, E, edge_record, edge_sample_time, edge_start, observe_between
from ecu.firmwares.observer_base import (
    OBSERVER_STATE,
    ObserverFirmware,
    observer_state,
    power_up,
    store_observer_state,
)
from ecu.interface import I_DT, I_OMEGA, I_PB_APPLIED, I_TICK
from ecu.model import MP, steady_slope_value
from ecu.observer import observer_rates, observer_stage, theta_rate
from ecu.slip_table import SlipTable, slip_lookup
from ecu.vectors import fields, indices, pack, parts

#: the observer's, the search's, the re-anchoring's (mode, time in it, the last anchor, the wheel's
#: acceleration and its largest in a release, the release period, the command and road before the release,
#: the last sample and the last new one), then the modulator model's pressure, position and delay line
#: (``actuator_model``)
STATE = (
    *OBSERVER_STATE,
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
    "probe",
    "t_probe",
    "n_period",
    "s_centre",
    "mu_low",
    "ls_low",
    "m_re",
    "m_im",
    "l_re",
    "l_im",
    "agreement",
    "pb_model",
    "delay_at",
)
S = indices(STATE)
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
    "probe",
    "agreement",
)
G = indices(SIGNALS)
#: The firmware's own numbers (``params()``): the ECU's radius [m], theta before eq 49 can run, g [m/s^2] and
#: sigma_v [s/m] for eq 10, the tone wheel's teeth and where its slice of the state starts, the model's sigma2 [s/m]
#: for its steady friction's slope (``ecu.model.steady_slope_value``) ...
OWN = ("r", "theta_init", "g", "sigma_v", "teeth", "edge_at", "sigma2")
#: ... then the ``PeakSeekingTuning`` fields the tick reads (m1, m2 and slow_gain are in eq 30's vectors)
TUNED = (
    "dither",
    "frequency",
    "tau_highpass",
    "tau_slope",
    "gain",
    "delta_min",
    "delta_max",
    "delta_start",
    "s_min",
    "s_max",
    "release_period",
    "release_growth",
    "release_tolerance",
    "release_min_speed",
    "release_accel_high",
    "release_accel_low",
    "release_max",
    "slow_tooth",
    "release_slip",
    "tau_accel",
    "reapply",
    "reentry",
    "settle",
    "scale_start",
    "wheel_ahead",
    "probe_reach",
    "probe_dither",
    "probe_frequency",
    "probe_periods",
    "agree_low",
    "agree_high",
    "probe_follow",
    "model_vr",
)
TUNING = (*OWN, *TUNED)
Q = indices(TUNING)
#: ``params()``: the observer's vector, eq 30's, ``TUNING``, the slip table's, the modulator model's
#: (``actuator_model``), and eq 30's with the gentler gains of a slow tooth
PARAMS = ("observer", "control", "tuning", "v_grid", "theta_grid", "padded", "actuator", "soft_control")
P_OBSERVER, P_CONTROL, P_TUNING, P_V_GRID, P_THETA_GRID, P_PADDED, P_ACTUATOR, P_SOFT_CONTROL = range(len(PARAMS))
#: the modes (the signal ``release_mode``): eq 30 on the searched slip, the wheel released, the slip brought back
HOLD, RELEASE, SETTLE = 0.0, 1.0, 2.0
#: the model test's phases (the signal ``probe``): the search running before the wheel first reaches its target,
#: the probe, the search after the probe found the model wrong, the model's optimum after it found it right
WAIT, PROBE, SEARCH, MODEL = 0.0, 1.0, 2.0, 3.0


@dataclasses.dataclass(frozen=True)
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
    probe_reach: float = 0.9  #: the slip first reaching this fraction of s* starts the model test [-] ...
    probe_dither: float = 0.1  #: ... a dither of this amplitude on log(s*) [-] ...
    probe_frequency: float = 24.0  #: ... at this frequency [Hz] ...
    probe_periods: float = 2.0  #: ... for this many whole periods (0: no test) [-]
    agree_low: float = 0.6  #: the model holds where each period's measured slope / the model's is within these [-]
    agree_high: float = 1.7
    probe_follow: float = 0.5  #: ... and the log slip's answer is at least this fraction of the dither [-]
    model_vr: float = 0.1  #: where the model holds, s* v_hat is this: its optimum as low as eq 49 sees [m/s]


def peak_seeking_start(st, inp, p) -> None:
    q = p[P_TUNING]
    power_up(st, inp[I_OMEGA], q[Q.r], q[Q.theta_init])
    st[S.t], st[S.delta], st[S.j_low], st[S.slope] = 0.0, q[Q.delta_start], 0.0, 0.0
    st[S.scale], st[S.release_mode], st[S.t_mode] = q[Q.scale_start], HOLD, 0.0
    st[S.v_anchor], st[S.t_anchor], st[S.a_w], st[S.a_w_max] = st[S.v_hat], 0.0, 0.0, 0.0
    st[S.period] = q[Q.release_period]
    st[S.y_raw], st[S.y_fresh], st[S.t_fresh] = inp[I_OMEGA], inp[I_OMEGA], 0.0
    for i in range(S.probe, st.shape[0]):  # the model test waits (WAIT = 0), the modulator model at rest
        st[i] = 0.0
    if q[Q.teeth] > 0.0:
        edge_start(st, int(q[Q.edge_at]))


def anchor(st, v_wheel: float, v_hat: float, t: float, q) -> None:
    """The wheel has re-joined the car: its speed v_wheel [m/s] is the car's. The drop in speed since the last
    anchor, against the drop the observer predicted, corrects the pressure scale; where the two agree, the next
    release comes later."""
    predicted = st[S.v_anchor] - v_hat
    actual = st[S.v_anchor] - v_wheel
    if predicted > 0.5 and actual > 0.0:
        ratio = min(max(actual / predicted, 0.5), 2.0)
        st[S.scale] = min(max(st[S.scale] * ratio, 0.4), 2.5)
        if abs(ratio - 1.0) < q[Q.release_tolerance]:
            st[S.period] *= q[Q.release_growth]
    st[S.v_anchor], st[S.t_anchor] = v_wheel, t


def probe_tick(st, mu: float, log_slip: float, t_seen: float, dt: float, v_hat: float, theta: float, p_obs, q) -> float:
    """One tick of the model test: the high-passed friction ``mu`` and log slip [-] correlated with the probe's
    dither at ``t_seen`` [s] after its start, over whole periods. A period's measured slope d mu / d ln s is the
    friction's answer over the slip's (both through the same high-pass, whose gain and phase cancel in the
    ratio, as does the wheel's lag behind the target); it must be within ``agree_low``..``agree_high`` of the
    model's (``steady_slope_value`` at the target's centre, v_hat [m/s] and theta_hat) with the slip's answer
    at least ``probe_follow`` of the dither, in every one of ``probe_periods`` periods. Returns the phase:
    PROBE while it runs, SEARCH at the first period that disagrees, MODEL after the last agrees."""
    if t_seen < 0.0:  # a tone wheel's sample from before the test
        return PROBE
    w_p = 2.0 * math.pi * q[Q.probe_frequency]
    period = 1.0 / q[Q.probe_frequency]
    k = math.floor(t_seen / period)
    if k > st[S.n_period]:  # a period is complete: judge it
        m_re, m_im, l_re, l_im = st[S.m_re], st[S.m_im], st[S.l_re], st[S.l_im]
        l2 = l_re * l_re + l_im * l_im
        measured = (m_re * l_re + m_im * l_im) / l2 if l2 > 0.0 else 0.0
        vr = st[S.s_centre] * v_hat
        model = steady_slope_value(
            vr, theta, p_obs[MP.mu_c], p_obs[MP.mu_s], p_obs[MP.vs], p_obs[MP.alpha], q[Q.sigma2]
        )
        ratio = measured / model if model < 0.0 else 0.0
        st[S.agreement] = ratio
        follows = 2.0 * math.sqrt(l2) / period >= q[Q.probe_follow] * q[Q.probe_dither]
        if not (follows and q[Q.agree_low] <= ratio <= q[Q.agree_high]):
            return SEARCH
        if st[S.n_period] + 1.0 >= q[Q.probe_periods]:
            return MODEL
        st[S.n_period] = k
        st[S.m_re] = st[S.m_im] = st[S.l_re] = st[S.l_im] = 0.0
    c, sn = math.cos(w_p * t_seen) * dt, math.sin(w_p * t_seen) * dt
    st[S.m_re] += mu * sn
    st[S.m_im] += mu * c
    st[S.l_re] += log_slip * sn
    st[S.l_im] += log_slip * c
    return PROBE


def peak_seeking_step(st, inp, p, out) -> float:
    p_obs, q = p[P_OBSERVER], p[P_TUNING]
    omega, dt = inp[I_OMEGA], inp[I_DT]
    r = q[Q.r]
    t = st[S.t] + dt
    a_w = st[S.a_w]
    fresh = dt > 0.0 and omega != st[S.y_raw]
    if fresh:  # a new sample (on a tone wheel, a new edge): the wheel's acceleration
        span = t - st[S.t_fresh]  # between new samples, not ticks, where a held sample would read as 0
        a_w += span / (q[Q.tau_accel] + span) * (r * (omega - st[S.y_fresh]) / span - a_w)
        st[S.y_fresh], st[S.t_fresh] = omega, t
    st[S.y_raw] = omega
    u = modelled_pressure(st, S.pb_model, inp[I_PB_APPLIED], p[P_ACTUATOR])  # what the wheel got over the last tick
    scale = st[S.scale]
    teeth, ie, tick = q[Q.teeth], int(q[Q.edge_at]), int(inp[I_TICK])
    if teeth > 0.0:  # the observer on the samples' own time line, its estimate carried to now (edge_timing)
        edge_record(st, ie, tick, u * scale)
        e = nu = 0.0
        if fresh:
            a, b = st[ie + E.t_sample], edge_sample_time(st, ie, omega, t, dt, teeth)
            if b > a:
                x0, x1, x2, nu_eq, th_raw, th, e, nu = observe_between(
                    *observer_state(st), omega, a, b, st, ie, tick, t, dt, p_obs
                )
                store_observer_state(st, x0, x1, x2, nu_eq, th_raw, th, omega)
                st[ie + E.t_sample] = b
        # the estimate at the last sample's time: a tooth's delay, consistent
        x0, x1, x2, nu_eq, th_raw, th, _ = observer_state(st)
        dv = observer_rates(x0, x1, x2, u * scale, 0.0, nu_eq, p_obs)[1]
        dth = theta_rate(th_raw, th, p_obs)
    else:
        x0, x1, x2, nu_eq, th_raw, th, e, nu, _, dv, _, dth = observer_stage(
            *observer_state(st), omega, u * scale, dt, p_obs
        )
    mode, t_mode = st[S.release_mode], st[S.t_mode] + dt
    v_wheel = r * omega
    running_away = x1 > 0.0 and -x2 > q[Q.release_slip] * x1  # the wheel past any target: release it now
    # where the model holds its slip is so low that the wheel is the car's speed to within the error of an anchor
    due = mode == HOLD and t - st[S.t_anchor] > st[S.period] and st[S.probe] != MODEL
    if mode != RELEASE and x1 > q[Q.release_min_speed] and (due or running_away):
        mode, t_mode, st[S.a_w_max], st[S.theta_hold] = RELEASE, 0.0, 0.0, th
    elif mode == RELEASE:
        st[S.a_w_max] = max(st[S.a_w_max], a_w)
        if st[S.a_w_max] > q[Q.release_accel_high] and a_w < q[Q.release_accel_low] or t_mode > q[Q.release_max]:
            anchor(st, v_wheel, x1, t, q)
            st[S.pb_hold] *= scale / st[S.scale]
            x1, x2, x0, nu_eq = v_wheel, 0.0, 0.0, 0.0  # the observer restarts from the rolling wheel ...
            th_raw = th = st[S.theta_hold]  # ... on the road it knew before the release
            scale = st[S.scale]
            mode, t_mode = SETTLE, 0.0
            if teeth > 0.0:
                store_observer_state(st, x0, x1, x2, 0.0, th, th, omega)
    if mode != RELEASE and x2 > q[Q.wheel_ahead]:  # a braked wheel is never faster than the car: it confirms the speed
        x1, x2 = x1 + x2, 0.0
        if teeth > 0.0 and st[S.x3_hat] > 0.0:
            st[S.v_hat], st[S.x3_hat] = st[S.v_hat] + st[S.x3_hat], 0.0
    # the friction the wheel gets (eq 10 for mu), high-passed and demodulated by the dither
    mu = -(dv + q[Q.sigma_v] * q[Q.g] * x1) / q[Q.g]
    slip_hat = longitudinal_slip(x1, x2, 0.0)  # eq 2
    log_slip = math.log(max(slip_hat, 1e-4))
    # the dither the friction answers: applied over the last tick, or on a tone wheel at the last sample's time
    t_seen = st[ie + E.t_sample] if teeth > 0.0 else st[S.t]
    phase = 2.0 * math.pi * q[Q.frequency] * t_seen
    probe = st[S.probe]
    if mode == HOLD:
        j_low = st[S.j_low] + dt / (q[Q.tau_highpass] + dt) * (mu - st[S.j_low]) if dt > 0.0 else mu
        if probe == MODEL:  # the model holds: its optimum is the target, nothing to search
            slope, delta = 0.0, st[S.delta]
        else:
            slope = st[S.slope] + dt / (q[Q.tau_slope] + dt) * ((mu - j_low) * math.sin(phase) - st[S.slope])
            delta = min(max(st[S.delta] + q[Q.gain] * slope * dt, q[Q.delta_min]), q[Q.delta_max])
        if probe == PROBE:  # the test's own high-passes, started where it started
            mu_low = st[S.mu_low] + dt / (q[Q.tau_highpass] + dt) * (mu - st[S.mu_low]) if dt > 0.0 else mu
            ls_low = st[S.ls_low] + dt / (q[Q.tau_highpass] + dt) * (log_slip - st[S.ls_low]) if dt > 0.0 else log_slip
            probe = probe_tick(st, mu - mu_low, log_slip - ls_low, t_seen - st[S.t_probe], dt, x1, th, p_obs, q)
        else:
            mu_low, ls_low = mu, log_slip
    else:  # the search holds still while the wheel is released and re-applied; a release ends the model test
        j_low, slope, delta, mu_low, ls_low = mu, 0.0, st[S.delta], mu, log_slip
        probe = SEARCH if probe == PROBE else probe
    d_delta = (delta - st[S.delta]) / dt if dt > 0.0 else 0.0
    # the target: the table's slip scaled by the search and the dither, and its derivative (eq 28)
    s_tab, ds_dv, ds_dth = slip_lookup(x1, th, p[P_V_GRID], p[P_THETA_GRID], p[P_PADDED])  # figure 3
    if probe == MODEL:  # the model's optimum: the lowest slip eq 49 still sees
        s, ds_dt = q[Q.model_vr] / max(x1, 1e-3), -q[Q.model_vr] * dv / max(x1, 1e-3) ** 2
        if s > q[Q.s_max]:
            s, ds_dt = q[Q.s_max], 0.0
    else:
        w = 2.0 * math.pi * q[Q.frequency]
        arg = delta + q[Q.dither] * math.sin(w * t)
        s = s_tab * math.exp(arg)
        ds_dt = math.exp(arg) * (ds_dv * dv + ds_dth * dth) + s * (d_delta + q[Q.dither] * w * math.cos(w * t))
        if s > q[Q.s_max] or s < q[Q.s_min]:
            s, ds_dt = min(max(s, q[Q.s_min]), q[Q.s_max]), 0.0
        if probe == PROBE:  # the search's target, moved inside the range by the probe's dither, which it carries
            a_p, w_p = q[Q.probe_dither], 2.0 * math.pi * q[Q.probe_frequency]
            c_lo, c_hi = q[Q.s_min] * math.exp(a_p), q[Q.s_max] * math.exp(-a_p)
            if s > c_hi or s < c_lo:
                s, ds_dt = min(max(s, c_lo), c_hi), 0.0
            st[S.s_centre] = s
            wave = math.exp(a_p * math.sin(w_p * (t - st[S.t_probe])))
            s, ds_dt = s * wave, wave * ds_dt + s * wave * a_p * w_p * math.cos(w_p * (t - st[S.t_probe]))
        elif probe == WAIT and mode == HOLD and q[Q.probe_periods] > 0.0 and slip_hat >= q[Q.probe_reach] * s:
            probe, st[S.t_probe], st[S.n_period] = PROBE, t, 0.0  # the wheel is there: the test starts next tick
            st[S.m_re] = st[S.m_im] = st[S.l_re] = st[S.l_im] = 0.0
    if mode == SETTLE and (slip_hat > q[Q.reentry] * s or t_mode > q[Q.settle]):
        mode, t_mode = HOLD, 0.0
    # eq 49 unfiltered: the road as it is now; on a slow tooth (a late estimate) the paper's gentler reaching
    slow = teeth > 0.0 and st[ie + E.width] > q[Q.slow_tooth]
    pb, _, sigma = control_law(x0, x1, x2, th_raw, s, ds_dt, p[P_SOFT_CONTROL] if slow else p[P_CONTROL])
    pb = pb / scale  # the command the plant needs for the pressure the observer's model wants
    if mode == RELEASE:
        pb = 0.0
    elif mode == SETTLE:
        pb = q[Q.reapply] * st[S.pb_hold]
    else:
        st[S.pb_hold] = pb
    if teeth <= 0.0:
        store_observer_state(st, x0, x1, x2, nu_eq, th_raw, th, omega)
    st[S.t], st[S.delta], st[S.j_low], st[S.slope] = t, delta, j_low, slope
    st[S.probe], st[S.mu_low], st[S.ls_low] = probe, mu_low, ls_low
    st[S.release_mode], st[S.t_mode], st[S.a_w] = mode, t_mode, a_w
    out[G.z_hat], out[G.v_hat], out[G.x3_hat], out[G.theta_hat], out[G.theta_raw] = x0, x1, x2, th, th_raw
    out[G.e_y], out[G.nu], out[G.nu_eq] = e, nu, nu_eq
    out[G.s_hat], out[G.slip_hat], out[G.sigma] = s, slip_hat, sigma
    out[G.mu_hat], out[G.delta], out[G.slope] = mu, delta, slope
    out[G.scale], out[G.release_mode], out[G.a_w] = scale, mode, a_w
    out[G.probe], out[G.agreement] = probe, st[S.agreement]
    return pb


class PeakSeekingSmc(ObserverFirmware):
    """The observer SMC with the target slip searched for the friction peak (module docstring)."""

    STATE = STATE
    SIGNALS = SIGNALS
    Tuning = PeakSeekingTuning
    start = staticmethod(peak_seeking_start)
    step = staticmethod(peak_seeking_step)

    def params(self) -> tuple:
        c, t, table = self.calibration, self.tuning, SlipTable.load()
        own = dict(
            r=c.model.r,
            theta_init=c.observer.theta_init,
            g=c.model.g,
            sigma_v=c.model.sigma_v,
            sigma2=c.model.sigma2,
            teeth=c.sensor.teeth,
            edge_at=self.edge_at(),
        )
        q = pack(TUNING, {**own, **fields(t, TUNED)})
        control = dataclasses.replace(c.controller, m1=t.m1, m2=t.m2)  # eq 30 with this firmware's reaching gains
        soft = dataclasses.replace(c.controller, m1=t.slow_gain, m2=t.slow_gain)  # ... and a slow tooth's
        return parts(
            PARAMS,
            dict(
                observer=self.design.p,
                control=control_params(c.model, control),
                tuning=q,
                v_grid=table.v,
                theta_grid=table.theta,
                padded=table.padded,
                actuator=actuator_params(c.actuator, c.controller.tick),
                soft_control=control_params(c.model, soft),
            ),
        )

    def edge_at(self) -> int:
        """Where the tone wheel's slice (``edge_timing``) starts in the state: after the modulator's."""
        c = self.calibration
        return len(STATE) - 2 + actuator_size(c.actuator, c.controller.tick)

    def new_state(self) -> np.ndarray:
        return np.zeros(self.edge_at() + (E_SIZE if self.calibration.sensor.teeth > 0 else 0))
