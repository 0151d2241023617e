"""A firmware that crashes its worker where the car starts at 30-40 m/s (an out-of-bounds write in compiled code) and
never returns where it starts faster; below 30 m/s it passes the driver's pressure on (tests/test_campaign_crash.py).
A file of the checkout, not one each test writes: numba's cache is keyed by the source file's path, so the compile
of ``ecu_tick`` bound to it is paid once, not in every test's probe and workers."""

import numpy as np

from ecu.interface import I_DRIVER_PB, I_OMEGA, Firmware


def start(st, inp, p):
    st[0] = 0.0


def step(st, inp, p, out):
    q = p[0]
    v = inp[I_OMEGA] * q[0]
    if 30.0 < v < 40.0:
        for i in range(1, 100_000_000):
            q[i * 1_000_000] = 1.0
    while v > 40.0:
        st[0] += 1.0
    return inp[I_DRIVER_PB]


class Crash(Firmware):
    STATE = ("spins",)
    SIGNALS = ()
    start = staticmethod(start)
    step = staticmethod(step)

    def params(self):
        return (np.array([self.calibration.model.r]),)
