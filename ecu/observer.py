"""The sliding-mode observer of section 4 (eqs 32-35) and the road estimate of eq 49.

Discretization (README, "Where the paper is wrong or silent"). With the sigmoid nu = k e_y/(|e_y| + delta)
the injection's slope at e_y = 0 is k/delta = 5e4, and through C D it gives the output-error channel a
pole near -2e7 1/s: forward Euler at 1 ms (or at any step a processor could afford) diverges within a few
samples. Each substep here is backward (implicit) Euler of the whole observer, eq 35: the linear part is a
3x3 solve, and the implicit injection reduces to one scalar equation e + b nu(e) = a whose root has a closed
form (``model.implicit_sigmoid_root``). Implicit Euler is L-stable, so the step is chosen for accuracy only: the step function splits any dt
into substeps of at most ``max_substep`` with the measurement interpolated linearly between samples, so
the same function serves a 1 ms ECU tick and a 20 ms production wheel-speed rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ecu.calibration import ModelCalibration, ObserverCalibration
from ecu.model import fbar, implicit_sigmoid_root, linear_model, observer_gain


class ObserverState(NamedTuple):
    x_hat: np.ndarray  #: (3,) estimates of [z [m], v [m/s], r omega - v [m/s]]
    nu_eq: float  #: low-pass part of the injection, eq 48: -> f(x3) x1 [m/s]
    theta_raw: float  #: eq 49 before the 0.02 s filter [-]
    theta_hat: float  #: filtered road estimate [-]
    y_prev: float  #: last measured wheel speed [rad/s]


class ObserverOutput(NamedTuple):
    e_y: float  #: output error omega - omega_hat [rad/s]
    nu: float  #: injection k sgn(e_y), sigmoid [m/s]
    dx_hat: np.ndarray  #: (3,) x_hat' at the end of the step, for ds_hat/dt
    dtheta_hat: float  #: theta_hat' [1/s]


@dataclass(frozen=True)
class ObserverDesign:
    """The observer's matrices, computed once from the calibration (gains by eqs 40/41)."""

    model: ModelCalibration
    cal: ObserverCalibration
    A: np.ndarray = field(init=False)
    B: np.ndarray = field(init=False)
    C: np.ndarray = field(init=False)
    D: np.ndarray = field(init=False)
    Gl: np.ndarray = field(init=False)
    _cache: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        A, B, C, D = linear_model(self.model)
        for name, value in (("A", A), ("B", B), ("C", C), ("D", D), ("Gl", observer_gain(self.model, self.cal.gamma))):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_cache", {})

    def substep_matrices(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(M, M B h, M Gl h, M D h) and b = h C M D for implicit Euler with step h [s]."""
        key = round(h, 15)
        hit = self._cache.get(key)
        if hit is None:
            M = np.linalg.inv(np.eye(3) - h * (self.A - np.outer(self.Gl, self.C)))
            MD = h * (M @ self.D)
            hit = (M, h * (M @ self.B), h * (M @ self.Gl), MD, float(self.C @ MD))
            if len(self._cache) > 64:  # replay with jittery timestamps: keep the cache bounded
                self._cache.clear()
            self._cache[key] = hit
        return hit


def observer_init(design: ObserverDesign, x_hat0: tuple[float, float, float], y0: float | None = None) -> ObserverState:
    """Initial observer state: estimates x_hat0 and the calibration's theta_init."""
    x = np.array(x_hat0, dtype=float)
    if y0 is None:
        y0 = float(design.C @ x)
    th = design.cal.theta_init
    return ObserverState(x, 0.0, th, th, float(y0))


def observer_step(
    state: ObserverState, y: float, u: float, dt: float, design: ObserverDesign
) -> tuple[ObserverState, ObserverOutput]:
    """Advance the observer by dt [s] to the wheel-speed sample y [rad/s], with brake pressure u [Pa] applied
    over the interval. Returns the new state and the step's outputs."""
    cal, mc = design.cal, design.model
    n = max(1, math.ceil(dt / cal.max_substep - 1e-9))
    h = dt / n
    M, MBh, MGh, MDh, b = design.substep_matrices(h)
    x = state.x_hat
    nu_eq, th_raw, th = state.nu_eq, state.theta_raw, state.theta_hat
    a_eq = h / (cal.tau_eq + h)
    a_th = h / (cal.tau_theta + h)
    e = nu = 0.0
    for i in range(1, n + 1):
        yi = state.y_prev + (y - state.y_prev) * (i / n)
        w = M @ x + MBh * u + MGh * yi
        e = implicit_sigmoid_root(yi - float(design.C @ w), b * cal.k, cal.delta)
        nu = cal.k * e / (abs(e) + cal.delta)  # nu = k sgn(e_y), sigmoid (section 4)
        x = w + MDh * nu  # eq 35, implicit Euler
        nu_eq += a_eq * (nu - nu_eq)
        if abs(x[0]) > cal.z_guard and abs(x[2]) > cal.vr_guard:  # eq 49 is singular at x1 = 0 or x3 = 0
            th_raw = min(max(nu_eq / (fbar(x[2], mc) * x[0]), cal.theta_min), cal.theta_max)  # eq 49, fbar
        th += a_th * (th_raw - th)
    dx = design.A @ x + design.B * u + design.Gl * e + design.D * nu
    new = ObserverState(x, nu_eq, th_raw, th, float(y))
    return new, ObserverOutput(e, nu, dx, (th_raw - th) / cal.tau_theta)
