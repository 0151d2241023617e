"""A careless user's firmware (tests/test_supervisor.py), bang-bang on the wheel's deceleration: while the wheel
decelerates harder than DECEL it commands DUMP + DUMP_SHARE x the driver's demand, else BUILD_SHARE x the demand
[Pa]. Two of them, one step: ``Negative`` dumps by asking for -1e5 Pa, ``Greedy`` builds by asking for 3 x the
driver's demand. A file of the checkout, not one each test writes: numba's cache is keyed by the source file's path,
so the ECU's tick and the closed loop bound to this step compile once, not in every test run."""

import numpy as np

from ecu.interface import I_DRIVER_PB, I_DT, I_OMEGA, Firmware

R, DECEL, DUMP, DUMP_SHARE, BUILD_SHARE = range(5)


def start(st, inp, p):
    st[0] = inp[I_OMEGA]


def step(st, inp, p, out):
    q, dt = p[0], inp[I_DT]
    decel = q[R] * (st[0] - inp[I_OMEGA]) / dt if dt > 0.0 else 0.0
    st[0] = inp[I_OMEGA]
    out[0] = decel
    if decel > q[DECEL]:
        return q[DUMP] + q[DUMP_SHARE] * inp[I_DRIVER_PB]
    return q[BUILD_SHARE] * inp[I_DRIVER_PB]


class Careless(Firmware):
    STATE = ("omega_prev",)
    SIGNALS = ("wheel_decel",)
    start = staticmethod(start)
    step = staticmethod(step)
    DUMP, DUMP_SHARE, BUILD_SHARE = 0.0, 0.0, 1.0  #: [Pa], [-], [-]

    def params(self):
        return (np.array([self.calibration.model.r, 25.0, self.DUMP, self.DUMP_SHARE, self.BUILD_SHARE]),)


class Negative(Careless):
    """It dumps by asking for -1e5 Pa: the codec cannot encode it, so the ECU died of it before the clamp."""

    DUMP, DUMP_SHARE, BUILD_SHARE = -1e5, 0.0, 1.0


class Greedy(Careless):
    """It builds by asking for three times the driver's demand."""

    DUMP, DUMP_SHARE, BUILD_SHARE = 0.0, 0.2, 3.0
