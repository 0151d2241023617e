"""The sliding-mode brake controller, eqs 13 and 27-31 of the paper.

Discretization (docs/decisions.md). Eq 30 asks sigma' = -m1 sigma - m2 sgm(sigma)
(eq 31). Held for a 1 ms tick, the sigmoid's slope m2/delta = 5e3 1/s makes that law overshoot each tick
(1 - dt (m1 + m2/delta) = -4), so sigma chatters in a band of about dt m2 and Pb by about 50 Pa. The
command here meets the reaching law at the end of the tick instead: sigma+ solves
sigma+ = sigma - dt (m1 sigma+ + m2 sgm(sigma+)) (implicit Euler), and eq 30 is evaluated with
m1 sigma+ + m2 sgm(sigma+). As dt -> 0 this is eq 30; at any dt it settles on sigma = 0 without chatter.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from ecu.calibration import ControllerCalibration, ModelCalibration
from ecu.model import fbar_value, implicit_sigmoid_root
from ecu.vectors import indices, pack


class ControlOutput(NamedTuple):
    pb: float  #: brake pressure command after limits [Pa]
    pb_unlimited: float  #: eq 30 before the [0, pb_max] limits [Pa]
    sigma: float  #: switching function, eq 13 [m/s]


def sliding_surface(x2: float, x3: float, s_hat: float) -> float:
    """Eq 13: sigma = x3 + x2 s_hat [m/s]; sigma = 0 holds the slip -x3/x2 at s_hat."""
    return x3 + x2 * s_hat


#: The controller's flat parameter vector (``control_params``): the model terms of eq 30, the friction curve of
#: f(x3), then the tuning.
CONTROL_PARAMS = (
    "g",
    "q",
    "sigma1",
    "sigma12",
    "sigma0",
    "sigma_v",
    "sigma_w",
    "J",
    "r",
    "kb",
    "mu_c",
    "mu_s",
    "vs",
    "alpha",
    "m1",
    "m2",
    "delta",
    "pb_max",
    "tick",
)
C = indices(CONTROL_PARAMS)
#: the entries of ``CONTROL_PARAMS`` that are fields of the calibrations by the same name
_MODEL = ("g", "q", "sigma1", "sigma0", "sigma_v", "sigma_w", "J", "r", "kb", "mu_c", "mu_s", "vs", "alpha")
_TUNING = ("m1", "m2", "delta", "pb_max", "tick")


@functools.lru_cache(maxsize=64)  # calibrations are frozen: one vector each
def control_params(mc: ModelCalibration, cc: ControllerCalibration) -> np.ndarray:
    """The flat parameter vector ``control_law`` takes (``CONTROL_PARAMS``), read-only."""
    values = {n: getattr(mc, n) for n in _MODEL} | {n: getattr(cc, n) for n in _TUNING}
    p = pack(CONTROL_PARAMS, {**values, "sigma12": mc.sigma1 + mc.sigma2})
    p.setflags(write=False)
    return p


def control_at_load(p, fn: float):
    """The controller's vector ``p`` (``control_params``) for a wheel under the normal load fn [N]: a copy with q
    = g + fn r^2 / J (eq 12), the one entry that moves with the load."""
    out = p.copy()
    out[C.q] = p[C.g] + fn * p[C.r] * p[C.r] / p[C.J]
    return out


def control(
    x: tuple[float, float, float],
    theta: float,
    s_hat: float,
    ds_hat_dt: float,
    mc: ModelCalibration,
    cc: ControllerCalibration,
) -> ControlOutput:
    """Eq 30 at state x = (x1 [m], x2 [m/s], x3 [m/s]) and road condition theta [-].

    s_hat is the target slip [-] and ds_hat_dt its time derivative [1/s]. sgn is replaced by the sigmoid
    sigma / (|sigma| + delta) as in section 3, and the reaching law is met over the tick cc.tick (module
    docstring). The command is limited to [0, pb_max]: a brake can only push.
    """
    pb, pb_unlimited, sigma = control_law(
        float(x[0]), float(x[1]), float(x[2]), float(theta), float(s_hat), float(ds_hat_dt), control_params(mc, cc)
    )
    return ControlOutput(float(pb), float(pb_unlimited), float(sigma))


def control_law(x1: float, x2: float, x3: float, theta: float, s_hat: float, ds_hat_dt: float, p) -> tuple:
    """``control`` on plain floats and the flat parameter vector p (``control_params``), for the compiled
    tick: (pb [Pa] after its limits, eq 30 before them [Pa], sigma [m/s])."""
    g, q, s1, s12 = p[C.g], p[C.q], p[C.sigma1], p[C.sigma12]
    sigma0, sigma_v, sigma_w, J = p[C.sigma0], p[C.sigma_v], p[C.sigma_w], p[C.J]
    f = theta * fbar_value(x3, sigma0, p[C.mu_c], p[C.mu_s], p[C.vs], p[C.alpha])  # f(x3) = theta sigma0 |x3|/h(x3)
    phi1 = q * s1 * x1 * f - g * s1 * x1 * f * s_hat  # Phi1, section 3
    f1 = -q * sigma0 * x1 - x3 * q * s12 + sigma_v * g * x2 - sigma_w * (x2 + x3) / J
    f2 = g * (sigma0 * x1 + x3 * s12) - sigma_v * g * x2
    phi2 = f1 + x2 * ds_hat_dt + s_hat * f2  # Phi2, section 3
    sigma = sliding_surface(x2, x3, s_hat)
    # sigma at the end of the tick under the reaching law (eq 31, implicit Euler); sigma itself if tick = 0
    dt, m1, m2, delta = p[C.tick], p[C.m1], p[C.m2], p[C.delta]
    s_end = implicit_sigmoid_root(sigma / (1.0 + dt * m1), dt * m2 / (1.0 + dt * m1), delta)
    reach = m1 * s_end + m2 * s_end / (abs(s_end) + delta)
    pb = J / (p[C.r] * p[C.kb]) * (phi1 + phi2 + reach)  # eq 30
    return min(max(pb, 0.0), p[C.pb_max]), pb, sigma
