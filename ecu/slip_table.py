"""The optimal-slip table s_hat(v, theta) of figure 3: the firmware's calibration data.

Interpolated by tensor-product cubic Hermite splines whose node slopes are the grid's finite differences
(Catmull-Rom), so s_hat is C1 and its gradient, which eq 28 needs through ds_hat/dt, is continuous.

Decision: outside the grid (v below 5 or above 45 m/s, theta outside 1..4) the query is clamped to the
grid's edge, so s_hat stays a measured value and the clamped direction's derivative is zero.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dbc.errors import ConfigError

DEFAULT_TABLE = "slip_table.json"


class SlipTarget(NamedTuple):
    s: float  #: optimal slip [-]
    ds_dv: float  #: d s_hat / d v [s/m]
    ds_dtheta: float  #: d s_hat / d theta [-]


def _hermite_weights(grid: np.ndarray, x: float) -> tuple[int, np.ndarray, np.ndarray]:
    """Cell index i (interval grid[i]..grid[i+1]) and weights on nodes i-1..i+2 for value and d/dx."""
    n = len(grid)
    xc = min(max(x, grid[0]), grid[-1])
    clamped = xc != x
    i = int(np.searchsorted(grid, xc, side="right") - 1)
    i = min(max(i, 0), n - 2)
    h = grid[i + 1] - grid[i]
    t = (xc - grid[i]) / h
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    d00, d10, d01, d11 = 6 * t**2 - 6 * t, 3 * t**2 - 4 * t + 1, -6 * t**2 + 6 * t, 3 * t**2 - 2 * t
    # Node slopes m_i as weights on nodes (i-1, i, i+1, i+2): centred differences, one-sided at the ends.
    def slope_weights(j: int) -> np.ndarray:
        w = np.zeros(4)
        lo, hi = max(j - 1, 0), min(j + 1, n - 1)
        d = grid[hi] - grid[lo]
        w[hi - (i - 1)] += h / d
        w[lo - (i - 1)] -= h / d
        return w

    m0, m1 = slope_weights(i), slope_weights(i + 1)
    e0, e1 = np.array([0.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0, 0.0])
    wv = h00 * e0 + h10 * m0 + h01 * e1 + h11 * m1
    wd = 0.0 if clamped else 1.0
    wdx = wd * (d00 * e0 + d10 * m0 + d01 * e1 + d11 * m1) / h
    return i, wv, wdx


@dataclass(frozen=True)
class SlipTable:
    """s_hat on a grid: values[i, j] is the optimal slip at v[i] [m/s] and theta[j] [-]."""

    v: np.ndarray
    theta: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        v, th, s = (np.asarray(a, dtype=float) for a in (self.v, self.theta, self.values))
        if v.ndim != 1 or th.ndim != 1 or s.shape != (v.size, th.size):
            raise ConfigError(f"slip table shapes do not fit: v {v.shape}, theta {th.shape}, values {s.shape}")
        if v.size < 2 or th.size < 2 or np.any(np.diff(v) <= 0) or np.any(np.diff(th) <= 0):
            raise ConfigError("slip table grids must be strictly increasing with at least two points")
        if not np.all(np.isfinite(s)) or np.any(s <= 0) or np.any(s >= 1):
            raise ConfigError("slip table values must lie in (0, 1)")
        # Pad by one node each side so every cell has a 4 x 4 block; the pads are never weighted.
        object.__setattr__(self, "v", v)
        object.__setattr__(self, "theta", th)
        object.__setattr__(self, "values", s)
        object.__setattr__(self, "_padded", np.pad(s, 1, mode="edge"))

    def __call__(self, v: float, theta: float) -> SlipTarget:
        """s_hat and its gradient at speed v [m/s] and road condition theta [-]."""
        i, wv, wdv = _hermite_weights(self.v, float(v))
        j, wt, wdt = _hermite_weights(self.theta, float(theta))
        block = self._padded[i : i + 4, j : j + 4]  # padded index i is node i-1
        return SlipTarget(float(wv @ block @ wt), float(wdv @ block @ wt), float(wv @ block @ wdt))

    def to_json(self, source: str = "") -> str:
        return json.dumps(
            {
                "description": "optimal slip s_hat(v, theta): first interior maximum of the pseudo-static "
                "mu-slip curve (Canudas-de-Wit et al. 2003 eq 8.40)",
                "source": source,
                "v_m_per_s": self.v.tolist(),
                "theta": self.theta.tolist(),
                "s_hat": [[round(x, 8) for x in row] for row in self.values.tolist()],
            },
            indent=1,
        )

    @classmethod
    def from_json(cls, text: str, origin: str = "<string>") -> "SlipTable":
        try:
            d = json.loads(text)
            return cls(np.array(d["v_m_per_s"]), np.array(d["theta"]), np.array(d["s_hat"]))
        except (KeyError, TypeError, ValueError) as e:  # ConfigError is a ValueError too
            raise ConfigError(f"{origin}: not a slip table: {e}") from None

    @classmethod
    def load(cls, path: str | Path | None = None) -> "SlipTable":
        """Load a table file; with no path, the one shipped with the firmware."""
        if path is None:
            text = resources.files("ecu").joinpath("data", DEFAULT_TABLE).read_text()
            return cls.from_json(text, f"ecu/data/{DEFAULT_TABLE}")
        return cls.from_json(Path(path).read_text(), str(path))
