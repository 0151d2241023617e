"""A fixed-target slip controller: PI on the slip against the wheel-speed speed reference, target 0.2.

Source: the target slip and the structure of MATLAB/Simulink's ABS demo, ``sldemo_absbrake`` ("Modeling an
Anti-Lock Braking System": desired relative slip 0.2, the brake pressure driven by the slip error), here with
a PI law (as in Savaresi & Tanelli, *Active Braking Control Systems Design for Vehicles*, 2010, ch. 4, the
linear slip controllers) and anti-windup by clamping the integral. The slip is computed against the same
speed reference as the rule-based ABS (``speed_reference``): the firmware never sees the true speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbc.base.slip import longitudinal_slip
from ecu.firmwares.speed_reference import speed_ref_start, speed_ref_step
from ecu.interface import I_DRIVER_PB, I_DT, I_OMEGA, Firmware

STATE = ("integral", "v_ref", "a_ref", "v_anchor", "t_anchor", "below", "t")
S_I, S_REF = 0, 1
SIGNALS = ("v_hat", "slip_hat", "s_hat")
G_V, G_SLIP, G_TARGET = range(len(SIGNALS))
Q_R, Q_TARGET, Q_KP, Q_KI, Q_A_MIN, Q_A_MAX, Q_MARGIN, Q_A0 = range(8)


@dataclass(frozen=True)
class SlipPiTuning:
    target: float = 0.2  #: desired slip [-] (sldemo_absbrake)
    kp: float = 2.0e4  #: proportional gain [Pa per unit slip]
    ki: float = 4.0e5  #: integral gain [Pa/s per unit slip]
    ref_decel_min: float = 0.5  #: the speed reference's slope bounds [m/s^2] and margin (``speed_reference``)
    ref_decel_max: float = 12.0
    ref_margin: float = 1.0
    ref_decel_start: float = 9.0


def slip_pi_start(st, inp, p) -> None:
    q = p[0]
    st[S_I] = 0.0
    speed_ref_start(st, S_REF, inp[I_OMEGA] * q[Q_R], q[Q_A0])


def slip_pi_step(st, inp, p, out) -> float:
    q = p[0]
    dt, omega, driver = inp[I_DT], inp[I_OMEGA], inp[I_DRIVER_PB]
    v_ref = speed_ref_step(st, S_REF, omega * q[Q_R], dt, q[Q_A_MIN], q[Q_A_MAX], q[Q_MARGIN])
    slip = longitudinal_slip(v_ref, omega * q[Q_R] - v_ref, 0.1)  # against the speed reference
    e = q[Q_TARGET] - slip  # more pressure, more slip
    integral = st[S_I] + q[Q_KI] * e * dt
    integral = min(max(integral, 0.0), driver)  # anti-windup: the integral stays within what can be applied
    st[S_I] = integral
    pb = min(max(q[Q_KP] * e + integral, 0.0), driver)
    out[G_V], out[G_SLIP], out[G_TARGET] = v_ref, slip, q[Q_TARGET]
    return pb


class SlipPi(Firmware):
    """PI on the slip at a fixed target of 0.2 (module docstring)."""

    STATE = STATE
    SIGNALS = SIGNALS
    V_REF = "v_hat"
    Tuning = SlipPiTuning
    start = staticmethod(slip_pi_start)
    step = staticmethod(slip_pi_step)

    def params(self) -> tuple:
        t = self.tuning
        return (
            np.array(
                [
                    self.calibration.model.r,
                    t.target,
                    t.kp,
                    t.ki,
                    t.ref_decel_min,
                    t.ref_decel_max,
                    t.ref_margin,
                    t.ref_decel_start,
                ]
            ),
        )
