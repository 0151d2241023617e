"""Figures of merit of a braking run, from its time series (plain functions of arrays)."""

from __future__ import annotations

import numpy as np


def time_to_sliding(t: np.ndarray, sigma: np.ndarray, enter: float = 0.01, stay: float = 0.05) -> float | None:
    """First time [s] at which |sigma| < enter [m/s] and after which |sigma| stays below stay; None if never."""
    a = np.abs(np.asarray(sigma))
    above = np.nonzero(a >= stay)[0]
    start = above[-1] + 1 if above.size else 0
    inside = np.nonzero(a[start:] < enter)[0]
    return float(t[start + inside[0]]) if inside.size else None


def distance_at_speed(t: np.ndarray, v: np.ndarray, d: np.ndarray, v_end: float = 2.0) -> float | None:
    """Distance travelled [m] when the speed first falls to v_end [m/s] (linear interpolation); None if never."""
    below = np.nonzero(np.asarray(v) <= v_end)[0]
    if not below.size:
        return None
    i = int(below[0])
    if i == 0:
        return float(d[0])
    w = (v[i - 1] - v_end) / (v[i - 1] - v[i])
    return float(d[i - 1] + w * (d[i] - d[i - 1]))


def value_at(t: np.ndarray, y: np.ndarray, when: float) -> float:
    """y at time `when` [s] (linear interpolation, held at the ends)."""
    return float(np.interp(when, t, y))


def rms_after(t: np.ndarray, y: np.ndarray, after: float | None) -> float | None:
    """Root mean square of y over t >= after; None where after is None or nothing follows."""
    if after is None:
        return None
    m = np.asarray(t) >= after
    return float(np.sqrt(np.mean(np.square(y[m])))) if m.any() else None
