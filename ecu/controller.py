"""The sliding-mode brake controller, eqs 13 and 27-31 of the paper.

Discretization (README, "Where the paper is wrong or silent"). Eq 30 asks sigma' = -m1 sigma - m2 sgm(sigma)
(eq 31). Held for a 1 ms tick, the sigmoid's slope m2/delta = 5e3 1/s makes that law overshoot each tick
(1 - dt (m1 + m2/delta) = -4), so sigma chatters in a band of about dt m2 and Pb by about 50 Pa. The
command here meets the reaching law at the end of the tick instead: sigma+ solves
sigma+ = sigma - dt (m1 sigma+ + m2 sgm(sigma+)) (implicit Euler), and eq 30 is evaluated with
m1 sigma+ + m2 sgm(sigma+). As dt -> 0 this is eq 30; at any dt it settles on sigma = 0 without chatter.
"""

from __future__ import annotations

from typing import NamedTuple

from ecu.calibration import ControllerCalibration, ModelCalibration
from ecu.model import fbar, implicit_sigmoid_root


class ControlOutput(NamedTuple):
    pb: float  #: brake pressure command after limits [Pa]
    pb_unlimited: float  #: eq 30 before the [0, pb_max] limits [Pa]
    sigma: float  #: switching function, eq 13 [m/s]


def sliding_surface(x2: float, x3: float, s_hat: float) -> float:
    """Eq 13: sigma = x3 + x2 s_hat [m/s]; sigma = 0 holds the slip -x3/x2 at s_hat."""
    return x3 + x2 * s_hat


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
    x1, x2, x3 = x
    g, q, s1, s12 = mc.g, mc.q, mc.sigma1, mc.sigma1 + mc.sigma2
    f = theta * fbar(x3, mc)  # f(x3) = theta sigma0 |x3| / h(x3), eq 8
    phi1 = q * s1 * x1 * f - g * s1 * x1 * f * s_hat  # Phi1, section 3
    f1 = -q * mc.sigma0 * x1 - x3 * q * s12 + mc.sigma_v * g * x2 - mc.sigma_w * (x2 + x3) / mc.J
    f2 = g * (mc.sigma0 * x1 + x3 * s12) - mc.sigma_v * g * x2
    phi2 = f1 + x2 * ds_hat_dt + s_hat * f2  # Phi2, section 3
    sigma = sliding_surface(x2, x3, s_hat)
    # sigma at the end of the tick under the reaching law (eq 31, implicit Euler); sigma itself if tick = 0
    dt = cc.tick
    s_end = implicit_sigmoid_root(sigma / (1.0 + dt * cc.m1), dt * cc.m2 / (1.0 + dt * cc.m1), cc.delta)
    reach = cc.m1 * s_end + cc.m2 * s_end / (abs(s_end) + cc.delta)
    pb = mc.J / (mc.r * mc.kb) * (phi1 + phi2 + reach)  # eq 30
    return ControlOutput(min(max(pb, 0.0), cc.pb_max), pb, sigma)
