"""The sliding-mode observer of section 4 (eqs 32-35) and the road estimate of eq 49.

Discretization (docs/decisions.md). With the sigmoid nu = k e_y/(|e_y| + delta) the
injection's slope at e_y = 0 is k/delta = 5e4, and through C D it gives the output-error channel a pole near -2e7 1/s:
forward Euler at 1 ms (or at any step a processor could afford) diverges within a few samples. Each substep here is
backward (implicit) Euler of the whole observer, eq 35: the linear part is a 3x3 solve, and the implicit injection
reduces to one scalar equation e + b nu(e) = a whose root has a closed form (``model.implicit_sigmoid_root``). Implicit
Euler is L-stable, so the step is chosen for accuracy only: the step function splits any dt into substeps of at most
``max_substep`` with the measurement interpolated linearly between samples, so the same function serves a 1 ms ECU tick
and a 20 ms production wheel-speed rate.

The substep loop (``observer_substeps``) and what it needs (``substep_matrices``, ``observer_rates``) are
plain scalar code over a flat parameter vector: the ECU runs them interpreted, and replay compiles the very
same functions with numba (``tools.replay.kernel``) to run a whole log in one call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ecu.calibration import ModelCalibration, ObserverCalibration
from ecu.model import fbar_value, implicit_sigmoid_root, linear_model, observer_gain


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


# Layout of the flat parameter vector (``ObserverDesign.p``): the matrices of eq 32-34 and the gain of eqs
# 40/41 row-major, then the observer's tuning and the friction model that eq 49 divides by.
P_A, P_B, P_C, P_D, P_GL = 0, 9, 12, 15, 18
P_K, P_DELTA, P_TAU_EQ, P_TAU_THETA, P_Z_GUARD, P_VR_GUARD, P_THETA_MIN, P_THETA_MAX, P_MAX_SUBSTEP = range(21, 30)
P_SIGMA0, P_MU_C, P_MU_S, P_VS, P_ALPHA = range(30, 35)
P_SIZE = 35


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
    p: np.ndarray = field(init=False)  #: the flat parameter vector (P_* layout)
    _p: tuple = field(init=False, repr=False, compare=False)
    _cache: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        A, B, C, D = linear_model(self.model)
        Gl = observer_gain(self.model, self.cal.gamma)
        for name, value in (("A", A), ("B", B), ("C", C), ("D", D), ("Gl", Gl)):
            object.__setattr__(self, name, value)
        c, mc = self.cal, self.model
        p = np.concatenate(
            [
                A.ravel(),
                B,
                C,
                D,
                Gl,
                [
                    c.k,
                    c.delta,
                    c.tau_eq,
                    c.tau_theta,
                    c.z_guard,
                    c.vr_guard,
                    c.theta_min,
                    c.theta_max,
                    c.max_substep,
                    mc.sigma0,
                    mc.mu_c,
                    mc.mu_s,
                    mc.vs,
                    mc.alpha,
                ],
            ]
        )
        assert p.size == P_SIZE
        p.setflags(write=False)
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "_p", tuple(p.tolist()))  # Python floats: indexing them is cheap in the ECU
        object.__setattr__(self, "_cache", {})

    def matrices(self, h: float) -> tuple:
        """``substep_matrices`` for step h [s], cached: a 1 ms tick always asks for the same h."""
        hit = self._cache.get(h)
        if hit is None:
            hit = substep_matrices(h, self._p)
            if len(self._cache) > 64:  # replay with jittery timestamps: keep the cache bounded
                self._cache.clear()
            self._cache[h] = hit
        return hit


def substep_count(dt: float, max_substep: float) -> int:
    """How many substeps of at most max_substep [s] make up dt [s] (at least one)."""
    return max(1, math.ceil(dt / max_substep - 1e-9))


def substep_matrices(h: float, p) -> tuple:
    """Implicit Euler of eq 35 with step h [s]: x+ = M x + (M B h) u + (M Gl h) y + (M D h) nu, with
    M = (I - h (A - Gl C))^-1 by its adjugate. Returns (M row-major, M B h, M Gl h, M D h, b = C M D h),
    19 floats."""
    a = [0.0] * 9
    for i in range(3):
        for j in range(3):
            a[3 * i + j] = (1.0 if i == j else 0.0) - h * (p[P_A + 3 * i + j] - p[P_GL + i] * p[P_C + j])
    c00 = a[4] * a[8] - a[5] * a[7]
    c01 = a[5] * a[6] - a[3] * a[8]
    c02 = a[3] * a[7] - a[4] * a[6]
    inv_det = 1.0 / (a[0] * c00 + a[1] * c01 + a[2] * c02)
    m = (
        c00 * inv_det,
        (a[2] * a[7] - a[1] * a[8]) * inv_det,
        (a[1] * a[5] - a[2] * a[4]) * inv_det,
        c01 * inv_det,
        (a[0] * a[8] - a[2] * a[6]) * inv_det,
        (a[2] * a[3] - a[0] * a[5]) * inv_det,
        c02 * inv_det,
        (a[1] * a[6] - a[0] * a[7]) * inv_det,
        (a[0] * a[4] - a[1] * a[3]) * inv_det,
    )
    mb0 = h * (m[0] * p[P_B] + m[1] * p[P_B + 1] + m[2] * p[P_B + 2])
    mb1 = h * (m[3] * p[P_B] + m[4] * p[P_B + 1] + m[5] * p[P_B + 2])
    mb2 = h * (m[6] * p[P_B] + m[7] * p[P_B + 1] + m[8] * p[P_B + 2])
    mg0 = h * (m[0] * p[P_GL] + m[1] * p[P_GL + 1] + m[2] * p[P_GL + 2])
    mg1 = h * (m[3] * p[P_GL] + m[4] * p[P_GL + 1] + m[5] * p[P_GL + 2])
    mg2 = h * (m[6] * p[P_GL] + m[7] * p[P_GL + 1] + m[8] * p[P_GL + 2])
    md0 = h * (m[0] * p[P_D] + m[1] * p[P_D + 1] + m[2] * p[P_D + 2])
    md1 = h * (m[3] * p[P_D] + m[4] * p[P_D + 1] + m[5] * p[P_D + 2])
    md2 = h * (m[6] * p[P_D] + m[7] * p[P_D + 1] + m[8] * p[P_D + 2])
    b = p[P_C] * md0 + p[P_C + 1] * md1 + p[P_C + 2] * md2
    return (m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], mb0, mb1, mb2, mg0, mg1, mg2, md0, md1, md2, b)


def observer_substeps(
    x0: float,
    x1: float,
    x2: float,
    nu_eq: float,
    th_raw: float,
    th: float,
    y_prev: float,
    y: float,
    u: float,
    n: int,
    h: float,
    m: tuple,
    p,
) -> tuple:
    """n substeps of h [s] of eq 35 (implicit Euler), the wheel speed ramping from y_prev to y [rad/s] under
    brake pressure u [Pa]; m from ``substep_matrices(h, p)``. Returns (x0, x1, x2, nu_eq, theta_raw,
    theta_hat, e_y, nu) at the end."""
    (m00, m01, m02, m10, m11, m12, m20, m21, m22, mb0, mb1, mb2, mg0, mg1, mg2, md0, md1, md2, b) = m
    k, delta = p[P_K], p[P_DELTA]
    c0, c1, c2 = p[P_C], p[P_C + 1], p[P_C + 2]
    z_guard, vr_guard, th_min, th_max = p[P_Z_GUARD], p[P_VR_GUARD], p[P_THETA_MIN], p[P_THETA_MAX]
    sigma0, mu_c, mu_s, vs, alpha = p[P_SIGMA0], p[P_MU_C], p[P_MU_S], p[P_VS], p[P_ALPHA]
    a_eq = h / (p[P_TAU_EQ] + h)
    a_th = h / (p[P_TAU_THETA] + h)
    bk = b * k
    e = nu = 0.0
    for i in range(1, n + 1):
        yi = y_prev + (y - y_prev) * (i / n)
        w0 = m00 * x0 + m01 * x1 + m02 * x2 + mb0 * u + mg0 * yi
        w1 = m10 * x0 + m11 * x1 + m12 * x2 + mb1 * u + mg1 * yi
        w2 = m20 * x0 + m21 * x1 + m22 * x2 + mb2 * u + mg2 * yi
        e = implicit_sigmoid_root(yi - (c0 * w0 + c1 * w1 + c2 * w2), bk, delta)
        nu = k * e / (abs(e) + delta)  # nu = k sgn(e_y), sigmoid (section 4)
        x0 = w0 + md0 * nu  # eq 35, implicit Euler
        x1 = w1 + md1 * nu
        x2 = w2 + md2 * nu
        nu_eq += a_eq * (nu - nu_eq)
        if abs(x0) > z_guard and abs(x2) > vr_guard:  # eq 49 is singular at x1 = 0 or x3 = 0
            th_raw = min(max(nu_eq / (fbar_value(x2, sigma0, mu_c, mu_s, vs, alpha) * x0), th_min), th_max)  # eq 49
        th += a_th * (th_raw - th)
    return x0, x1, x2, nu_eq, th_raw, th, e, nu


def observer_rates(x0: float, x1: float, x2: float, u: float, e: float, nu: float, p) -> tuple:
    """x_hat' of eq 35 at the end of a step: A x + B u + Gl e_y + D nu."""
    r0 = p[P_A] * x0 + p[P_A + 1] * x1 + p[P_A + 2] * x2 + p[P_B] * u + p[P_GL] * e + p[P_D] * nu
    r1 = p[P_A + 3] * x0 + p[P_A + 4] * x1 + p[P_A + 5] * x2 + p[P_B + 1] * u + p[P_GL + 1] * e + p[P_D + 1] * nu
    r2 = p[P_A + 6] * x0 + p[P_A + 7] * x1 + p[P_A + 8] * x2 + p[P_B + 2] * u + p[P_GL + 2] * e + p[P_D + 2] * nu
    return r0, r1, r2


def model_rates(x0: float, x1: float, x2: float, u: float, theta: float, p) -> tuple:
    """The firmware's nonlinear model, eq 32: x' = A x + B u + D x1 theta fbar(x3), on the flat parameter
    vector (P_* layout), for brake pressure u [Pa] and road condition theta [-]."""
    w = x0 * theta * fbar_value(x2, p[P_SIGMA0], p[P_MU_C], p[P_MU_S], p[P_VS], p[P_ALPHA])
    r0 = p[P_A] * x0 + p[P_A + 1] * x1 + p[P_A + 2] * x2 + p[P_B] * u + p[P_D] * w
    r1 = p[P_A + 3] * x0 + p[P_A + 4] * x1 + p[P_A + 5] * x2 + p[P_B + 1] * u + p[P_D + 1] * w
    r2 = p[P_A + 6] * x0 + p[P_A + 7] * x1 + p[P_A + 8] * x2 + p[P_B + 2] * u + p[P_D + 2] * w
    return r0, r1, r2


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
    p = design._p
    n = substep_count(dt, p[P_MAX_SUBSTEP])
    h = dt / n
    x = state.x_hat
    x0, x1, x2, nu_eq, th_raw, th, e, nu = observer_substeps(
        float(x[0]),
        float(x[1]),
        float(x[2]),
        state.nu_eq,
        state.theta_raw,
        state.theta_hat,
        state.y_prev,
        float(y),
        float(u),
        n,
        h,
        design.matrices(h),
        p,
    )
    dx = np.array(observer_rates(x0, x1, x2, u, e, nu, p))
    new = ObserverState(np.array((x0, x1, x2)), nu_eq, th_raw, th, float(y))
    return new, ObserverOutput(e, nu, dx, (th_raw - th) / p[P_TAU_THETA])
