"""The driver who holds the lane: a single-point preview path follower with a reaction time, steering through the
steering ratio.

The driver aims at the point a preview distance D = max(v T_p, D_min) ahead on the lane's centre line and asks for
the curvature that reaches it, kappa_cmd = kappa_path - 2 (e + T_d e') / D^2 with e = e_y + D sin e_psi the preview
point's offset (the pure-pursuit law for small errors, MacAdam's preview driver in its simplest form, with a lead
T_d on the error's rate that makes up for his delay), turns it into the front wheels' angle by the kinematic
(Ackermann) relation delta = L kappa_cmd and the steering wheel's by the steering ratio. What he does is what he
saw a reaction time ago (a delay line of ticks), and his arms follow the command with a first-order lag, no faster
than a human turns a steering wheel; the steering wheel angle is bounded. Plain scalar code that a compiled loop
calls (``dbc.base.jit``).

The lane (``Path``): a centre line from a point and heading, straight (curvature 0) or of constant radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbc.base.errors import ConfigError
from dbc.base.scenario_file import check_ranges


@dataclass(frozen=True)
class DriverParams:
    """The lane-holding driver; times in seconds."""

    preview_time: float = 0.6  #: T_p: how far ahead he looks, in time at the present speed [s]
    preview_min: float = 8.0  #: D_min: the nearest he looks, at low speed [m]
    #: T_d: how far he leads the preview point's error by its rate (the derivative of a PD on it) [s]
    lead_time: float = 0.4
    reaction_time: float = 0.15  #: from seeing to acting [s]
    arm_lag: float = 0.1  #: the first-order lag of the steering wheel behind the command [s]
    sw_max: float = 7.85  #: the largest steering wheel angle, 450 degrees either way [rad]
    #: the fastest he turns the steering wheel, 700 degrees a second: the top of the 400-700 deg/s a driver reaches
    #: in an emergency steer [rad/s]
    sw_rate_max: float = 12.2

    def __post_init__(self) -> None:
        check_ranges(
            self,
            positive=("preview_time", "preview_min", "sw_max", "sw_rate_max"),
            nonnegative=("lead_time", "reaction_time", "arm_lag"),
        )


@dataclass(frozen=True)
class Path:
    """The lane's centre line: from (x0, y0) [m] at heading psi0 [rad], signed curvature kappa [1/m] (> 0 turns
    left, 0 is straight)."""

    x0: float = 0.0
    y0: float = 0.0
    psi0: float = 0.0
    kappa: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x0", "y0", "psi0", "kappa"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"path.{name} must be a finite number, got {getattr(self, name)!r}")

    def vector(self) -> np.ndarray:
        """The flat form ``path_errors`` takes (PATH_* layout)."""
        return np.array([self.x0, self.y0, self.psi0, self.kappa])


PATH_X0, PATH_Y0, PATH_PSI0, PATH_KAPPA = range(4)
#: The driver's flat parameter vector (``driver_vector``)
DP_TP, DP_DMIN, DP_TD, DP_LAG, DP_SW_MAX, DP_RATIO, DP_WHEELBASE, DP_DT, DP_SW_RATE = range(9)
#: The driver's state: the steering wheel angle [rad], the delay line's write index, the preview error of the last
#: tick [m] (NaN before the first), then the delay line
D_SW, D_INDEX, D_ERROR, D_LINE = 0, 1, 2, 3


def driver_vector(p: DriverParams, steering_ratio: float, wheelbase: float, dt: float) -> np.ndarray:
    """The driver's parameters for a loop of tick dt [s] on a car of that steering ratio and wheelbase [m]; the arm's
    lag is kept as its exact discrete factor 1 - exp(-dt / lag)."""
    lag = 1.0 if p.arm_lag == 0.0 else -math.expm1(-dt / p.arm_lag)
    return np.array(
        [p.preview_time, p.preview_min, p.lead_time, lag, p.sw_max, steering_ratio, wheelbase, dt, p.sw_rate_max]
    )


def driver_state(p: DriverParams, dt: float, sw0: float = 0.0) -> np.ndarray:
    """The driver's state at the start, holding the steering wheel at sw0 [rad]: his delay line of
    round(reaction_time / dt) ticks holds sw0."""
    n = int(round(p.reaction_time / dt))
    st = np.full(D_LINE + n, sw0)
    st[D_INDEX], st[D_ERROR] = 0.0, math.nan
    return st


def path_errors(x: float, y: float, psi: float, path) -> tuple:
    """(e_y, e_psi, kappa): the lateral offset [m] of the point (x, y) from the centre line (positive to its left),
    the heading psi's error [rad] against the line's (wrapped to (-pi, pi]) and the line's curvature [1/m]."""
    x0, y0, p0, k = path[PATH_X0], path[PATH_Y0], path[PATH_PSI0], path[PATH_KAPPA]
    if k == 0.0:
        e_y = -(x - x0) * math.sin(p0) + (y - y0) * math.cos(p0)
        heading = p0
    else:
        rad = 1.0 / k  # signed: the centre lies to the left of the start for k > 0
        cx, cy = x0 - rad * math.sin(p0), y0 + rad * math.cos(p0)
        d = math.sqrt((x - cx) ** 2 + (y - cy) ** 2)
        e_y = (abs(rad) - d) if k > 0.0 else (d - abs(rad))
        heading = math.atan2(y - cy, x - cx) + (0.5 * math.pi if k > 0.0 else -0.5 * math.pi)
    e = psi - heading
    e_psi = math.atan2(math.sin(e), math.cos(e))  # wrapped
    return e_y, e_psi, k


def driver_step(st, x: float, y: float, psi: float, v: float, path, dp) -> float:
    """One tick of the driver at the car's centre of gravity (x, y) [m], heading psi [rad] and speed v [m/s] on the
    lane ``path`` (``Path.vector``): updates his state st (``driver_state``) and returns the steering wheel angle
    [rad] he holds over the tick (positive turns left)."""
    e_y, e_psi, k = path_errors(x, y, psi, path)
    d = max(v * dp[DP_TP], dp[DP_DMIN])
    e = e_y + d * math.sin(e_psi)  # how far the preview point lies off the line
    de = 0.0 if math.isnan(st[D_ERROR]) else (e - st[D_ERROR]) / dp[DP_DT]
    st[D_ERROR] = e
    k_cmd = k - 2.0 * (e + dp[DP_TD] * de) / (d * d)  # the curvature that reaches the preview point, led
    sw_cmd = dp[DP_RATIO] * math.atan(dp[DP_WHEELBASE] * k_cmd)  # kinematic front wheel angle, through the ratio
    n = len(st) - D_LINE
    if n > 0:  # what he acts on now is what he decided a reaction time ago
        i = D_LINE + int(st[D_INDEX])
        sw_cmd, st[i] = st[i], sw_cmd
        st[D_INDEX] = (st[D_INDEX] + 1.0) % n
    step = dp[DP_LAG] * (sw_cmd - st[D_SW])
    most = dp[DP_SW_RATE] * dp[DP_DT]  # his arms' fastest over the tick
    sw = st[D_SW] + min(max(step, -most), most)
    st[D_SW] = min(max(sw, -dp[DP_SW_MAX]), dp[DP_SW_MAX])
    return st[D_SW]
