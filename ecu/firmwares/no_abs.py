"""No ABS: the driver's pressure passes through; the wheel may lock.

Source: the reference case of every ABS study, e.g. Savaresi & Tanelli, *Active Braking Control Systems
Design for Vehicles* (Springer, 2010), ch. 1 (the locked wheel's friction and lost steerability).
"""

from __future__ import annotations

from ecu.interface import I_DRIVER_PB, Firmware


def no_abs_step(st, inp, p, out) -> float:
    return inp[I_DRIVER_PB]


class NoAbs(Firmware):
    """The driver's demand as the command (the supervisor then passes it through as well)."""

    step = staticmethod(no_abs_step)
