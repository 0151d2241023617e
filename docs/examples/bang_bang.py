"""A user's firmware: dump while the wheel decelerates harder than a car can, build otherwise."""

import numpy as np

from ecu.interface import I_DRIVER_PB, I_DT, I_OMEGA, Firmware

R, DECEL_MAX, RATE = 0, 1, 2  # the parameter vector p[0], built by params() from the calibration


def start(st, inp, p):
    st[0], st[1] = inp[I_OMEGA], 0.0  # the last wheel speed [rad/s], the command [Pa]


def step(st, inp, p, out):
    q, dt = p[0], inp[I_DT]
    decel = q[R] * (st[0] - inp[I_OMEGA]) / dt if dt > 0.0 else 0.0  # the wheel's [m/s^2]
    st[0] = inp[I_OMEGA]
    if decel > q[DECEL_MAX]:
        st[1] = max(st[1] - 3.0 * q[RATE] * dt, 0.0)  # dump
    else:
        st[1] = min(st[1] + q[RATE] * dt, inp[I_DRIVER_PB])  # build, never above the driver's demand
    out[0] = decel
    return st[1]


class BangBang(Firmware):
    STATE = ("omega_prev", "pb")
    SIGNALS = ("wheel_decel",)
    start = staticmethod(start)
    step = staticmethod(step)

    def params(self):
        return (np.array([self.calibration.model.r, 25.0, 40000.0]),)
