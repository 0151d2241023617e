"""The firmware's model: Stribeck curve, the friction nonlinearity and the linear part of eq 32.

x = [x1, x2, x3] = [z [m], v [m/s], r omega - v [m/s]]; u = Pb [Pa]; y = omega [rad/s].
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from dbc.base.errors import ConfigError
from ecu.calibration import ModelCalibration
from ecu.vectors import indices, pack


def stribeck(vr: float, c: ModelCalibration) -> float:
    """Eq 7, h(vr) = mu_c + (mu_s - mu_c) exp(-|vr/vs|^alpha) [-] for vr [m/s]."""
    return stribeck_value(vr, c.mu_c, c.mu_s, c.vs, c.alpha)


def fbar(x3: float, c: ModelCalibration) -> float:
    """f(x3) of eq 8 without theta: sigma0 |x3| / h(x3) [1/s]; f = theta fbar."""
    return fbar_value(x3, c.sigma0, c.mu_c, c.mu_s, c.vs, c.alpha)


# The two above on plain floats: the observer's substep loop calls these, interpreted in the ECU and
# compiled by numba in replay (``tools.replay.kernel``), so they take no calibration object.
def stribeck_value(vr: float, mu_c: float, mu_s: float, vs: float, alpha: float) -> float:
    """Eq 7 on plain floats [-]."""
    a = abs(vr) / vs
    # the paper's alpha = 0.5 as a square root: exact, and cheaper than pow (replay: docs/figures/replay.md)
    return mu_c + (mu_s - mu_c) * math.exp(-(math.sqrt(a) if alpha == 0.5 else a**alpha))


def fbar_value(x3: float, sigma0: float, mu_c: float, mu_s: float, vs: float, alpha: float) -> float:
    """sigma0 |x3| / h(x3) on plain floats [1/s]."""
    return sigma0 * abs(x3) / stribeck_value(x3, mu_c, mu_s, vs, alpha)


def steady_slope_value(
    vr: float, theta: float, mu_c: float, mu_s: float, vs: float, alpha: float, sigma2: float
) -> float:
    """The slope d mu_ss / d ln|vr| [-] of the model's steady friction at relative speed vr [m/s] on road theta:
    eq 3 with z' = 0 gives mu_ss = h(vr)/theta + sigma2 |vr| (eq 7's h), so the slope is
    |vr| h'(|vr|)/theta + sigma2 |vr|, with |vr| h' = -(mu_s - mu_c) alpha a^alpha exp(-a^alpha), a = |vr|/vs. At
    constant speed ln|vr| = ln s + ln v, so it is d mu_ss / d ln s too; negative wherever the Stribeck fall
    outweighs the viscous term (everywhere on the paper's tyre)."""
    a = abs(vr) / vs
    aa = math.sqrt(a) if alpha == 0.5 else a**alpha
    return -(mu_s - mu_c) * alpha * aa * math.exp(-aa) / theta + sigma2 * abs(vr)


class LinearModel(NamedTuple):
    """Eq 32-34: x' = A x + B u + D x1 f(x3), y = C x."""

    A: np.ndarray  #: (3, 3)
    B: np.ndarray  #: (3,)
    C: np.ndarray  #: (3,)
    D: np.ndarray  #: (3,)


def linear_model(c: ModelCalibration) -> LinearModel:
    """The matrices of eqs 33 and 34 (their minus signs restored from eqs 8, 10 and 12)."""
    g, q, s12, J = c.g, c.q, c.sigma1 + c.sigma2, c.J
    A = np.array(
        [
            [0.0, 0.0, 1.0],
            [g * c.sigma0, -g * c.sigma_v, g * s12],
            [-q * c.sigma0, g * c.sigma_v - c.sigma_w / J, -q * s12 - c.sigma_w / J],
        ]
    )
    B = np.array([0.0, 0.0, -c.r * c.kb / J])
    C = np.array([0.0, 1.0 / c.r, 1.0 / c.r])  # eq 34: y = (x2 + x3)/r = omega
    D = np.array([-1.0, -g * c.sigma1, q * c.sigma1])
    return LinearModel(A, B, C, D)


def observer_gain(c: ModelCalibration, gamma: float) -> np.ndarray:
    """The linear injection gain Gl = col(g1, g2, g3) of eqs 40/41, for the negative scalar gamma.

    Built in the coordinates (e1, e2, e_y) of eqs 37-39, where the disturbance enters through
    Dbar = col(Dbar1, Dbar2); L = Dbar1 / Dbar2, Gbar = [A11 L + A12 - L gamma; A22 + A21 L - gamma],
    then mapped back: g1 = gbar1, g2 = gbar2, g3 = r gbar3 - gbar2.
    """
    if not gamma < 0.0:
        raise ConfigError(f"the observer's gamma must be negative (eq 40), got {gamma}")
    g, r, J, Fn, s12 = c.g, c.r, c.J, c.Fn, c.sigma1 + c.sigma2
    A11 = np.array([[0.0, -1.0], [g * c.sigma0, -g * (c.sigma_v + s12)]])  # eq 37
    A12 = np.array([r, g * s12 * r])
    A21 = np.array([-Fn * r * c.sigma0 / J, Fn * r * s12 / J])
    A22 = -Fn * r**2 * s12 / J - c.sigma_w / J
    D1 = np.array([-1.0, -g * c.sigma1])  # eq 38
    D2 = Fn * r * c.sigma1 / J
    L = D1 / D2
    top = A11 @ L + A12 - L * gamma
    bottom = A22 + A21 @ L - gamma
    return np.array([top[0], top[1], r * bottom - top[1]])


def observer_gain_parts(c: ModelCalibration, gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``observer_gain`` as a function of the normal load Fn: Gl(Fn) = G0 + G1 / Fn + G2 Fn, returned as (G0, G1,
    G2). In eqs 37-41 Fn enters A21, A22 and D2 linearly, so L = D1 / D2 goes as 1 / Fn, A21 L not at all and A22
    linearly: a car's ECU moves the gain with the wheel's load under load transfer without solving eqs 40/41
    afresh."""
    if not gamma < 0.0:
        raise ConfigError(f"the observer's gamma must be negative (eq 40), got {gamma}")
    g, r, J, s12 = c.g, c.r, c.J, c.sigma1 + c.sigma2
    A11 = np.array([[0.0, -1.0], [g * c.sigma0, -g * (c.sigma_v + s12)]])  # eq 37
    A12 = np.array([r, g * s12 * r])
    a21 = np.array([-r * c.sigma0 / J, r * s12 / J])  # A21 / Fn
    L1 = np.array([-1.0, -g * c.sigma1]) * J / (r * c.sigma1)  # L Fn (eq 38: D1 / D2)
    top1 = A11 @ L1 - L1 * gamma  # the part of "top" in 1 / Fn; A12 the rest
    bottom0 = -c.sigma_w / J + a21 @ L1 - gamma  # the part of "bottom" without Fn; -r^2 s12 / J Fn the rest
    G0 = np.array([A12[0], A12[1], r * bottom0 - A12[1]])
    G1 = np.array([top1[0], top1[1], -top1[1]])
    G2 = np.array([0.0, 0.0, -(r**3) * s12 / J])
    return G0, G1, G2


def sliding_poles(c: ModelCalibration) -> np.ndarray:
    """Eigenvalues of the observer's reduced-order sliding motion, eq 47: -sigma0/sigma1 and -sigma_v g."""
    return np.array([-c.sigma0 / c.sigma1, -c.sigma_v * c.g])


#: The model's flat parameter vector (``model_params``): the matrices of eqs 32-34, A row-major, and the friction
#: curve of f(x3). The observer's vector (``ecu.observer``) starts with it, so ``model_rates`` reads either.
MODEL_PARAMS = ("a", "b", "c", "d", "sigma0", "mu_c", "mu_s", "vs", "alpha")
MODEL_SIZES = {"a": 9, "b": 3, "c": 3, "d": 3}
MP = indices(MODEL_PARAMS, MODEL_SIZES)


def model_values(c: ModelCalibration) -> dict:
    """The entries of ``model_params`` by name."""
    A, B, C, D = linear_model(c)
    return dict(a=A, b=B, c=C, d=D, sigma0=c.sigma0, mu_c=c.mu_c, mu_s=c.mu_s, vs=c.vs, alpha=c.alpha)


@functools.lru_cache(maxsize=16)  # calibrations are frozen: one vector each
def model_params(c: ModelCalibration) -> np.ndarray:
    """The flat parameter vector ``model_rates`` takes (``MODEL_PARAMS``), read-only."""
    p = pack(MODEL_PARAMS, model_values(c), MODEL_SIZES)
    p.setflags(write=False)
    return p


def model_rates(x0: float, x1: float, x2: float, u: float, theta: float, p) -> tuple:
    """The firmware's nonlinear model, eq 32: x' = A x + B u + D x1 theta fbar(x3), on a flat parameter
    vector that starts with ``MODEL_PARAMS``, for brake pressure u [Pa] and road condition theta [-]."""
    w = x0 * theta * fbar_value(x2, p[MP.sigma0], p[MP.mu_c], p[MP.mu_s], p[MP.vs], p[MP.alpha])
    r0 = p[MP.a] * x0 + p[MP.a + 1] * x1 + p[MP.a + 2] * x2 + p[MP.b] * u + p[MP.d] * w
    r1 = p[MP.a + 3] * x0 + p[MP.a + 4] * x1 + p[MP.a + 5] * x2 + p[MP.b + 1] * u + p[MP.d + 1] * w
    r2 = p[MP.a + 6] * x0 + p[MP.a + 7] * x1 + p[MP.a + 8] * x2 + p[MP.b + 2] * u + p[MP.d + 2] * w
    return r0, r1, r2


def state_derivative(x: tuple[float, float, float], u: float, theta: float, c: ModelCalibration) -> np.ndarray:
    """The firmware's full nonlinear model, eq 32: x' = A x + B u + D x1 theta fbar(x3), for u = Pb [Pa]."""
    return np.array(model_rates(float(x[0]), float(x[1]), float(x[2]), float(u), float(theta), model_params(c)))


def implicit_sigmoid_root(a: float, gain: float, delta: float) -> float:
    """The root e of e + gain e / (|e| + delta) = a, for gain >= 0 and delta > 0.

    This is implicit Euler of a sigmoid injection (observer) or reaching law (controller): the left side
    is strictly increasing in e, so the root is unique; on each side of 0 it solves a quadratic.
    """
    sign = 1.0 if a >= 0.0 else -1.0
    a = abs(a)
    beta = delta + gain - a
    root = math.sqrt(beta * beta + 4.0 * a * delta)
    e = 2.0 * a * delta / (beta + root) if beta > 0.0 else 0.5 * (root - beta)  # the stable form of each branch
    return sign * e
