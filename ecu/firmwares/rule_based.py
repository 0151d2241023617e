"""A rule-based ABS: the classic build / hold / dump cycle on wheel-deceleration and slip thresholds.

Source: the Bosch cycle as the Bosch Automotive Handbook ("Antilock braking system (ABS): control cycle")
describes it and as Savaresi & Tanelli, *Active Braking Control Systems Design for Vehicles* (2010), ch. 5 and
Pasillas-Lepine, "Hybrid modeling and limit cycle analysis for a class of five-phase anti-lock brake
algorithms", Vehicle System Dynamics 44(2), 2006, formalise it. It works from wheel speed alone: the wheel's
circumferential acceleration a_w = r omega' (filtered) and the slip against the vehicle speed reference
(``speed_reference``). The phases:

1. BUILD (fast): pressure rises at build_rate until a_w falls below -a (the wheel starts to run away) -> 2.
2. HOLD: the pressure is held; if the slip exceeds lambda1 -> 3; if the wheel stops decelerating
   (a_w > -a) before that -> 5.
3. DUMP: pressure falls at dump_rate while a_w < -a (the wheel still decelerates) -> 4.
4. HOLD (after dump): held while the wheel re-accelerates; if it does not (a_w < -a, or the slip above
   lambda1 and still growing) -> 3; above +A the pressure builds again fast (the wheel has spun up too far:
   1); when a_w falls below +a with the slip under lambda1 -> 5.
5. BUILD (slow): pressure rises at slow_rate, in steps, until a_w < -a again -> 3 (dump at once: the peak
   is known to be near).

The pressure never exceeds the driver's demand (the modulator can only take pressure away). Defaults are
tuned on the average-lumped plant's dry road (docs/firmware.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbc.base.slip import longitudinal_slip
from ecu.firmwares.speed_reference import speed_ref_start, speed_ref_step
from ecu.interface import I_DRIVER_PB, I_DT, I_OMEGA, Firmware

BUILD, HOLD, DUMP, HOLD_AFTER_DUMP, BUILD_SLOW = 1, 2, 3, 4, 5
STATE = ("phase", "pb", "omega_prev", "a_w", "v_ref", "a_ref", "v_anchor", "t_anchor", "below", "t")
S_PHASE, S_PB, S_OMEGA_PREV, S_A_W, S_REF = range(5)
SIGNALS = ("v_hat", "slip_hat", "a_w", "phase", "a_ref")
G_V, G_SLIP, G_A_W, G_PHASE, G_A_REF = range(len(SIGNALS))
(Q_R, Q_A, Q_A_PLUS, Q_A_BIG, Q_LAMBDA1, Q_BUILD, Q_SLOW, Q_DUMP, Q_TAU_A, Q_A_MIN, Q_A_MAX, Q_MARGIN, Q_A0) = range(13)


@dataclass(frozen=True)
class RuleBasedTuning:
    decel_threshold: float = 40.0  #: -a: wheel deceleration that starts hold / dump [m/s^2]
    accel_threshold: float = 10.0  #: +a: re-acceleration below which the slow build starts [m/s^2]
    accel_high: float = 60.0  #: +A: re-acceleration above which pressure builds fast again [m/s^2]
    slip_threshold: float = 0.2  #: lambda1: the slip that turns hold into dump [-]
    build_rate: float = 6.0e4  #: fast build [Pa/s]
    slow_rate: float = 1.0e4  #: slow build [Pa/s]
    dump_rate: float = 1.2e5  #: dump [Pa/s]
    tau_accel: float = 0.004  #: filter on the wheel's acceleration [s]
    ref_decel_min: float = 0.5  #: the speed reference's slope bounds [m/s^2] ...
    ref_decel_max: float = 12.0
    ref_margin: float = 1.0  #: ... and its margin over the measured deceleration [-]
    ref_decel_start: float = 9.0  #: the slope before the first measurement [m/s^2]


def rule_based_start(st, inp, p) -> None:
    q = p[0]
    st[S_PHASE], st[S_PB], st[S_OMEGA_PREV], st[S_A_W] = BUILD, 0.0, inp[I_OMEGA], 0.0
    speed_ref_start(st, S_REF, inp[I_OMEGA] * q[Q_R], q[Q_A0])


def rule_based_step(st, inp, p, out) -> float:
    q = p[0]
    dt, omega, driver = inp[I_DT], inp[I_OMEGA], inp[I_DRIVER_PB]
    r = q[Q_R]
    if dt > 0.0:
        raw = r * (omega - st[S_OMEGA_PREV]) / dt
        k = dt / (q[Q_TAU_A] + dt)
        st[S_A_W] += k * (raw - st[S_A_W])
    st[S_OMEGA_PREV] = omega
    v_ref = speed_ref_step(st, S_REF, omega * r, dt, q[Q_A_MIN], q[Q_A_MAX], q[Q_MARGIN])
    slip = longitudinal_slip(v_ref, omega * r - v_ref, 0.1)  # against the speed reference
    a_w, phase, pb = st[S_A_W], st[S_PHASE], st[S_PB]
    if phase == BUILD:
        if a_w < -q[Q_A]:
            phase = HOLD
    elif phase == HOLD:
        if slip > q[Q_LAMBDA1]:
            phase = DUMP
        elif a_w > -q[Q_A]:
            phase = BUILD_SLOW
    elif phase == DUMP:
        if a_w > -q[Q_A] and slip < q[Q_LAMBDA1] or a_w > q[Q_A_PLUS]:
            phase = HOLD_AFTER_DUMP
    elif phase == HOLD_AFTER_DUMP:
        if a_w < -q[Q_A] or slip > q[Q_LAMBDA1] and a_w < 0.0:
            phase = DUMP  # the wheel does not recover: dump further
        elif a_w > q[Q_A_BIG]:
            phase = BUILD
        elif a_w < q[Q_A_PLUS] and slip < q[Q_LAMBDA1]:
            phase = BUILD_SLOW
    elif phase == BUILD_SLOW:
        if a_w < -q[Q_A]:
            phase = DUMP
    if phase == BUILD:
        pb += q[Q_BUILD] * dt
    elif phase == BUILD_SLOW:
        pb += q[Q_SLOW] * dt
    elif phase == DUMP:
        pb -= q[Q_DUMP] * dt
    pb = min(max(pb, 0.0), driver)  # a modulator only takes pressure away from the master cylinder's
    st[S_PHASE], st[S_PB] = phase, pb
    out[G_V], out[G_SLIP], out[G_A_W], out[G_PHASE], out[G_A_REF] = v_ref, slip, a_w, phase, st[S_REF + 1]
    return pb


class RuleBasedAbs(Firmware):
    """The Bosch-style build / hold / dump ABS (module docstring), on wheel speed and a speed reference."""

    STATE = STATE
    SIGNALS = SIGNALS
    V_REF = "v_hat"
    Tuning = RuleBasedTuning
    start = staticmethod(rule_based_start)
    step = staticmethod(rule_based_step)

    def params(self) -> tuple:
        t = self.tuning
        return (
            np.array(
                [
                    self.calibration.model.r,
                    t.decel_threshold,
                    t.accel_threshold,
                    t.accel_high,
                    t.slip_threshold,
                    t.build_rate,
                    t.slow_rate,
                    t.dump_rate,
                    t.tau_accel,
                    t.ref_decel_min,
                    t.ref_decel_max,
                    t.ref_margin,
                    t.ref_decel_start,
                ]
            ),
        )
