"""Is the table's slip optimal for the simulated plant? Stopping distance under ideal slip control.

Ideal slip control holds x3 = -s v exactly (the sliding motion of eqs 14-15, for either LuGre variant),
so z and v follow from eq 8 (plus -kappa |omega r| z for the average-lumped plant) and eq 10 alone, and
the distance to slow from v0 to v_end depends only on the slip schedule s(v). This compares the table's
schedule s_hat(v, theta) with the best constant slip, per plant and road.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

from ecu.slip_table import SlipTable
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import derivative


def stopping_distance(
    slip_of_v: Callable[[float], float], theta: float, plant: PlantParams, v0: float = 30.0, v_end: float = 2.0
) -> float:
    """Distance [m] to slow from v0 to v_end [m/s] with the slip held at slip_of_v(v) [-] on road theta."""

    def rhs(t, y):
        z, v, d = y
        x3 = -slip_of_v(v) * v
        dz, dv, _, _ = derivative((z, v, x3, d), 0.0, theta, plant)
        return [dz, dv, v]

    def reached(t, y):
        return y[1] - v_end

    reached.terminal = True
    sol = solve_ivp(
        rhs, (0.0, 200.0), [0.0, v0, 0.0], method="Radau", rtol=1e-9, atol=[1e-12, 1e-9, 1e-9], events=reached
    )
    if not sol.t_events[0].size:
        raise RuntimeError(f"the vehicle did not slow to {v_end} m/s within 200 s at theta {theta}")
    return float(sol.y_events[0][0][2])


def best_constant_slip(theta: float, plant: PlantParams, **kw) -> tuple[float, float]:
    """(slip, distance [m]) of the constant slip in [2e-4, 0.8] that stops shortest."""
    grid = np.geomspace(2e-4, 0.8, 30)
    d = [stopping_distance(lambda v, s=s: s, theta, plant, **kw) for s in grid]
    i = int(np.argmin(d))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = minimize_scalar(
        lambda s: stopping_distance(lambda v: s, theta, plant, **kw),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-4},
    )
    if res.fun < d[i]:
        return float(res.x), float(res.fun)
    return float(grid[i]), float(d[i])


def study(table: SlipTable, thetas=(1.0, 2.5, 4.0), base: PlantParams = PlantParams()) -> dict:
    """Per plant variant and road: distance at the table's slip and at the best constant slip."""
    out = {}
    for variant in ("lumped", "average"):
        plant = replace(base, variant=variant)
        rows = {}
        for th in thetas:
            d_table = stopping_distance(lambda v, th=th: table(v, th).s, th, plant)
            s_best, d_best = best_constant_slip(th, plant)
            rows[f"{th:g}"] = {
                "table_slip_at_13.41": table(13.41, th).s,
                "stop_distance_table_m": d_table,
                "best_constant_slip": s_best,
                "stop_distance_best_m": d_best,
                "table_excess_pct": 100.0 * (d_table - d_best) / d_best,
            }
        out[variant] = {"kappa_per_m": plant.kappa_eff, "roads": rows}
    return out
