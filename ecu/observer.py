"""The sliding-mode observer of section 4 (eqs 32-35) and the road estimate of eq 49.

Discretization (docs/decisions.md). With the sigmoid nu = k e_y/(|e_y| + delta) the
injection's slope at e_y = 0 is k/delta = 5e4, and through C D it gives the output-error channel a pole near -2e7 1/s:
forward Euler at 1 ms (or at any step a processor could afford) diverges within a few samples. Each substep here is
backward (implicit) Euler of the whole observer, eq 35: the linear part is a 3x3 solve, and the implicit injection
reduces to one scalar equation e + b nu(e) = a whose root has a closed form (``model.implicit_sigmoid_root``). Implicit
Euler is L-stable, so the step is chosen for accuracy only: the step function splits any dt into substeps of at most
``max_substep`` with the measurement interpolated linearly between samples, so the same function serves a 1 ms ECU tick
and a 20 ms production wheel-speed rate.

The step (``observer_stage``: the substep count, ``substep_matrices``, then ``observer_substeps``, eq 35's substeps
and the rates) is plain
scalar code over a flat parameter vector, and the one every caller runs: the firmwares inside the ECU's compiled
tick, replay over a whole log in one compiled call (``tools.replay.kernel``), ``observer_step`` interpreted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ecu.calibration import ModelCalibration, ObserverCalibration
from ecu.model import (
    MODEL_PARAMS,
    MODEL_SIZES,
    fbar_value,
    implicit_sigmoid_root,
    linear_model,
    model_values,
    observer_gain,
    observer_gain_parts,
)
from ecu.vectors import indices, pack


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


#: The flat parameter vector (``ObserverDesign.p``): the model's (eqs 32-34 and the friction that eq 49 divides
#: by, ``ecu.model.MODEL_PARAMS``), then the gain of eqs 40/41 and the observer's tuning; then what moves with the
#: wheel's normal load (``at_load``): the load the rest is for [N], the slopes of A[2, 0], A[2, 2] and D[2] in it
#: [1/(N s) ...] and the gain's parts (``ecu.model.observer_gain_parts``).
OBSERVER_TUNING = ("k", "delta", "tau_eq", "tau_theta", "z_guard", "vr_guard", "theta_min", "theta_max", "max_substep")
OBSERVER_LOAD = ("fn", "da20", "da22", "dd2", "gl0", "gl1", "gl2")
OBSERVER_PARAMS = (*MODEL_PARAMS, "gl", *OBSERVER_TUNING, *OBSERVER_LOAD)
OBSERVER_SIZES = {**MODEL_SIZES, "gl": 3, "gl0": 3, "gl1": 3, "gl2": 3}
P = indices(OBSERVER_PARAMS, OBSERVER_SIZES)
NO_MATRICES = (-1.0,) + (math.nan,) * 19  #: the substep matrices of an h no step has (nothing kept yet)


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
    p: np.ndarray = field(init=False)  #: the flat parameter vector (``OBSERVER_PARAMS``)
    _p: tuple = field(init=False, repr=False, compare=False)
    _last: list = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        A, B, C, D = linear_model(self.model)
        Gl = observer_gain(self.model, self.cal.gamma)
        for name, value in (("A", A), ("B", B), ("C", C), ("D", D), ("Gl", Gl)):
            object.__setattr__(self, name, value)
        tuning = {n: getattr(self.cal, n) for n in OBSERVER_TUNING}
        m = self.model
        dq = m.r**2 / m.J  # q = g + Fn r^2 / J (eq 12) per newton of load
        G0, G1, G2 = observer_gain_parts(m, self.cal.gamma)
        load = dict(
            fn=m.Fn, da20=-dq * m.sigma0, da22=-dq * (m.sigma1 + m.sigma2), dd2=dq * m.sigma1, gl0=G0, gl1=G1, gl2=G2
        )
        p = pack(OBSERVER_PARAMS, {**model_values(m), "gl": Gl, **tuning, **load}, OBSERVER_SIZES)
        p.setflags(write=False)
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "_p", tuple(p.tolist()))  # Python floats: indexing them is cheap in the ECU
        object.__setattr__(self, "_last", [NO_MATRICES])  # the matrices of the last step (a steady rate reuses them)


def at_load(p, fn: float):
    """The observer's parameter vector ``p`` for a wheel under the normal load fn [N] instead of the one it was
    flashed for: a copy with the entries that move with the load (q of eq 12 in A's and D's last rows, the gain of
    eqs 40/41) for fn. The load of a car's wheel under load transfer (``ecu.vehicle_layer.wheel_load``)."""
    out = p.copy()
    d = fn - p[P.fn]
    out[P.a + 6] = p[P.a + 6] + p[P.da20] * d
    out[P.a + 8] = p[P.a + 8] + p[P.da22] * d
    out[P.d + 2] = p[P.d + 2] + p[P.dd2] * d
    for i in range(3):
        out[P.gl + i] = p[P.gl0 + i] + p[P.gl1 + i] / fn + p[P.gl2 + i] * fn
    out[P.fn] = fn
    return out


def substep_count(dt: float, max_substep: float) -> int:
    """How many substeps of at most max_substep [s] make up dt [s] (at least one)."""
    return max(1, math.ceil(dt / max_substep - 1e-9))


def substep_matrices(h: float, p) -> tuple:
    """Implicit Euler of eq 35 with step h [s]: x+ = M x + (M B h) u + (M Gl h) y + (M D h) nu, with
    M = (I - h (A - Gl C))^-1 by its adjugate. Returns (h, M row-major, M B h, M Gl h, M D h, b = C M D h),
    20 floats."""
    a = [0.0] * 9
    for i in range(3):
        for j in range(3):
            a[3 * i + j] = (1.0 if i == j else 0.0) - h * (p[P.a + 3 * i + j] - p[P.gl + i] * p[P.c + j])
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
    mb0 = h * (m[0] * p[P.b] + m[1] * p[P.b + 1] + m[2] * p[P.b + 2])
    mb1 = h * (m[3] * p[P.b] + m[4] * p[P.b + 1] + m[5] * p[P.b + 2])
    mb2 = h * (m[6] * p[P.b] + m[7] * p[P.b + 1] + m[8] * p[P.b + 2])
    mg0 = h * (m[0] * p[P.gl] + m[1] * p[P.gl + 1] + m[2] * p[P.gl + 2])
    mg1 = h * (m[3] * p[P.gl] + m[4] * p[P.gl + 1] + m[5] * p[P.gl + 2])
    mg2 = h * (m[6] * p[P.gl] + m[7] * p[P.gl + 1] + m[8] * p[P.gl + 2])
    md0 = h * (m[0] * p[P.d] + m[1] * p[P.d + 1] + m[2] * p[P.d + 2])
    md1 = h * (m[3] * p[P.d] + m[4] * p[P.d + 1] + m[5] * p[P.d + 2])
    md2 = h * (m[6] * p[P.d] + m[7] * p[P.d + 1] + m[8] * p[P.d + 2])
    b = p[P.c] * md0 + p[P.c + 1] * md1 + p[P.c + 2] * md2
    return (h, m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], mb0, mb1, mb2, mg0, mg1, mg2, md0, md1, md2, b)


def observer_rates(x0: float, x1: float, x2: float, u: float, e: float, nu: float, p) -> tuple:
    """x_hat' of eq 35: A x + B u + Gl e_y + D nu."""
    r0 = p[P.a] * x0 + p[P.a + 1] * x1 + p[P.a + 2] * x2 + p[P.b] * u + p[P.gl] * e + p[P.d] * nu
    r1 = p[P.a + 3] * x0 + p[P.a + 4] * x1 + p[P.a + 5] * x2 + p[P.b + 1] * u + p[P.gl + 1] * e + p[P.d + 1] * nu
    r2 = p[P.a + 6] * x0 + p[P.a + 7] * x1 + p[P.a + 8] * x2 + p[P.b + 2] * u + p[P.gl + 2] * e + p[P.d + 2] * nu
    return r0, r1, r2


def theta_rate(th_raw: float, th: float, p) -> float:
    """theta_hat' [1/s]: the filter on eq 49's estimate."""
    return (th_raw - th) / p[P.tau_theta]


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
    m: tuple,
    p,
) -> tuple:
    """The observer over n substeps of eq 35 (implicit Euler; m: ``substep_matrices`` of the substep), the wheel
    speed ramping from y_prev to the sample y [rad/s] under brake pressure u [Pa], and eqs 48-49. Returns (x0, x1,
    x2, nu_eq, theta_raw, theta_hat, e_y, nu, x_hat' (3 floats), theta_hat') at the end."""
    (h, m00, m01, m02, m10, m11, m12, m20, m21, m22, mb0, mb1, mb2, mg0, mg1, mg2, md0, md1, md2, b) = m
    k, delta = p[P.k], p[P.delta]
    c0, c1, c2 = p[P.c], p[P.c + 1], p[P.c + 2]
    z_guard, vr_guard, th_min, th_max = p[P.z_guard], p[P.vr_guard], p[P.theta_min], p[P.theta_max]
    sigma0, mu_c, mu_s, vs, alpha = p[P.sigma0], p[P.mu_c], p[P.mu_s], p[P.vs], p[P.alpha]
    a_eq = h / (p[P.tau_eq] + h)
    a_th = h / (p[P.tau_theta] + h)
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
        nu_eq += a_eq * (nu - nu_eq)  # eq 48: the equivalent injection, low-passed
        if abs(x0) > z_guard and abs(x2) > vr_guard:  # eq 49 is singular at x1 = 0 or x3 = 0
            th_raw = min(max(nu_eq / (fbar_value(x2, sigma0, mu_c, mu_s, vs, alpha) * x0), th_min), th_max)  # eq 49
        th += a_th * (th_raw - th)
    r0, r1, r2 = observer_rates(x0, x1, x2, u, e, nu, p)
    return x0, x1, x2, nu_eq, th_raw, th, e, nu, r0, r1, r2, theta_rate(th_raw, th, p)


def observer_stage(x0, x1, x2, nu_eq, th_raw, th, y_prev, y, u, dt, p) -> tuple:
    """The observer's whole step, the firmwares' (and edge timing's): from the state (x0, x1, x2, nu_eq,
    th_raw, th: ``observer_substeps``' floats) advance by dt [s] from the wheel speed y_prev to the sample y
    [rad/s] under brake pressure u [Pa], in n substeps of at most ``max_substep``: the tuple of
    ``observer_substeps``. Replay's kernel and ``observer_step`` run ``observer_substeps`` too, keeping
    the substep matrices from step to step where the rate is steady."""
    n = substep_count(dt, p[P.max_substep])
    return observer_substeps(x0, x1, x2, nu_eq, th_raw, th, y_prev, y, u, n, substep_matrices(dt / n, p), p)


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
    x = state.x_hat
    n = substep_count(dt, design._p[P.max_substep])
    if dt / n != design._last[0][0]:  # a steady rate asks for the same substep matrices every time
        design._last[0] = substep_matrices(dt / n, design._p)
    x0, x1, x2, nu_eq, th_raw, th, e, nu, r0, r1, r2, dth = observer_substeps(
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
        design._last[0],
        design._p,
    )
    new = ObserverState(np.array((x0, x1, x2)), nu_eq, th_raw, th, float(y))
    return new, ObserverOutput(e, nu, np.array((r0, r1, r2)), dth)
