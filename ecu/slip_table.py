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

from dbc.base.errors import ConfigError
from dbc.base.jit import bisect_right

DEFAULT_TABLE = "slip_table.json"


class SlipTarget(NamedTuple):
    s: float  #: optimal slip [-]
    ds_dv: float  #: d s_hat / d v [s/m]
    ds_dtheta: float  #: d s_hat / d theta [-]


def hermite_weights(grid, x: float) -> tuple:
    """Cell i (interval grid[i]..grid[i+1], clamped to the grid) of query x and the weights of nodes
    i-1..i+2 for the value (w0..w3) and for d/dx (d0..d3; all zero where x was clamped): the cubic Hermite
    basis with centred-difference node slopes (one-sided at the ends). Plain scalar code over a float64
    grid, so that the ECU's compiled tick runs it too. Returns (i, w0, w1, w2, w3, d0, d1, d2, d3)."""
    n = grid.shape[0]
    xc = min(max(x, grid[0]), grid[n - 1])
    i = min(max(bisect_right(grid, xc) - 1, 0), n - 2)
    h = grid[i + 1] - grid[i]
    t = (xc - grid[i]) / h
    t2, t3 = t * t, t * t * t
    h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2
    d00, d10, d01, d11 = 6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t
    # node slopes m_i = (y[hi] - y[lo]) / (grid[hi] - grid[lo]) in units of the cell, as weights on the nodes
    # (i-1, i, i+1, i+2): centred differences, one-sided at the grid's ends
    a0 = h / (grid[min(i + 1, n - 1)] - grid[max(i - 1, 0)])  # slope at node i
    a1 = h / (grid[min(i + 2, n - 1)] - grid[i])  # slope at node i+1
    m0_lo, m0_hi = (-a0, 0.0) if i > 0 else (0.0, -a0)  # weight of node i-1, or of node i at the left end
    m1_hi = a1 if i + 2 <= n - 1 else 0.0  # weight of node i+2, or of node i+1 at the right end
    m1_mid = 0.0 if i + 2 <= n - 1 else a1
    # value weights: h00 y_i + h10 m_i + h01 y_i+1 + h11 m_i+1 (m as node weights)
    w0 = h10 * m0_lo
    w1 = h00 + h10 * m0_hi - h11 * a1
    w2 = h01 + h10 * a0 + h11 * m1_mid
    w3 = h11 * m1_hi
    scale = 0.0 if xc != x else 1.0 / h
    d0 = scale * (d10 * m0_lo)
    d1 = scale * (d00 + d10 * m0_hi - d11 * a1)
    d2 = scale * (d01 + d10 * a0 + d11 * m1_mid)
    d3 = scale * (d11 * m1_hi)
    return i, w0, w1, w2, w3, d0, d1, d2, d3


def slip_lookup(v: float, theta: float, v_grid, theta_grid, padded) -> tuple:
    """s_hat(v, theta) and its gradient: (s [-], ds/dv [s/m], ds/dtheta [-]). ``padded`` is the table's values
    padded by one edge node on each side, so every cell has its 4 x 4 block (padded index i is node i-1)."""
    i, a0, a1, a2, a3, da0, da1, da2, da3 = hermite_weights(v_grid, v)
    j, b0, b1, b2, b3, db0, db1, db2, db3 = hermite_weights(theta_grid, theta)
    s = ds_dv = ds_dth = 0.0
    for r in range(4):
        wr = a0 if r == 0 else a1 if r == 1 else a2 if r == 2 else a3
        dr = da0 if r == 0 else da1 if r == 1 else da2 if r == 2 else da3
        row = padded[i + r]
        x = b0 * row[j] + b1 * row[j + 1] + b2 * row[j + 2] + b3 * row[j + 3]  # the row along theta
        s += wr * x
        ds_dv += dr * x
        ds_dth += wr * (db0 * row[j] + db1 * row[j + 1] + db2 * row[j + 2] + db3 * row[j + 3])
    return s, ds_dv, ds_dth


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
        padded = np.ascontiguousarray(np.pad(s, 1, mode="edge"))
        padded.setflags(write=False)
        object.__setattr__(self, "padded", padded)  #: ``slip_lookup``'s block layout [-]

    def __call__(self, v: float, theta: float) -> SlipTarget:
        """s_hat and its gradient at speed v [m/s] and road condition theta [-]."""
        s, ds_dv, ds_dth = slip_lookup(float(v), float(theta), self.v, self.theta, self.padded)
        return SlipTarget(float(s), float(ds_dv), float(ds_dth))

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
    def from_json(cls, text: str, origin: str = "<string>") -> SlipTable:
        try:
            d = json.loads(text)
            return cls(np.array(d["v_m_per_s"]), np.array(d["theta"]), np.array(d["s_hat"]))
        except (KeyError, TypeError, ValueError) as e:  # ConfigError is a ValueError too
            raise ConfigError(f"{origin}: not a slip table: {e}") from None

    @classmethod
    def load(cls, path: str | Path | None = None) -> SlipTable:
        """Load a table file; with no path, the one shipped with the firmware."""
        if path is None:
            text = resources.files("ecu").joinpath("data", DEFAULT_TABLE).read_text()
            return cls.from_json(text, f"ecu/data/{DEFAULT_TABLE}")
        return cls.from_json(Path(path).read_text(), str(path))
