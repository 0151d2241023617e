"""The longitudinal slip (eq 2), the one formula the plant, the firmwares and the offline tools compute.

s = (v - r omega) / v = -x3 / v with x3 = r omega - v: 0 for a rolling wheel, 1 for a locked one. The paper
leaves it undefined at v = 0; absim's slip is 0 there (the vehicle stands: nothing slips), and below a speed
floor ``v_min`` where a firmware's speed reference is too small to divide by.
"""

from __future__ import annotations

import numpy as np


def longitudinal_slip(v: float, x3: float, v_min: float) -> float:
    """s = -x3 / v (eq 2) [-] at speed v [m/s] and x3 = r omega - v [m/s]; 0 where v <= v_min [m/s]. Plain
    scalar code that the compiled kernels call (``dbc.base.jit``)."""
    return -x3 / v if v > v_min else 0.0


def longitudinal_slip_array(v: np.ndarray, x3: np.ndarray) -> np.ndarray:
    """``longitudinal_slip`` with v_min = 0 over arrays of v [m/s] and x3 [m/s] (any shape) [-]."""
    v, x3 = np.asarray(v, dtype=float), np.asarray(x3, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(v > 0.0, -x3 / np.where(v > 0.0, v, 1.0), 0.0)
