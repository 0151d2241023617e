"""The four-wheel car's physical limit: every wheel at its own friction peak under its own load, yaw left free.

The quarter car's limit (``tools.loop.limits``) in the plane. The car runs along its lane's centre line; at each
instant each wheel brakes with the tyre's steady-state peak friction mu*(v, theta_i) (``limits.peak_table`` of the
car's tyre) at the road under its contact patch (``vehicle_sim.road_map``: the front axle meets a change one
wheelbase before the rear), under its own normal load: the quasi-static loads of ``vehicle_sim.load_transfer`` at
the limit's own accelerations, the longitudinal transfer solved with the deceleration it gives. So

    m ax = -sum_i Fn_i(ax, ay) mu_x,i - sigma_v m g v       (eq 10 on four wheels)

with ay = v^2 kappa the lane's lateral acceleration and mu_x,i = sqrt(mu*_i^2 - (ay / g)^2) what each wheel's
friction circle leaves for braking, the side force shared as the loads are. **Yaw left free**: on split-mu the four
forces' yaw moment, which a real car must steer against (and an ABS limit by its yaw-moment build-up), is not
opposed, so no car reaches this limit there; on a uniform straight road it is the quarter car's limit with the car's
tyre. No wheel, no brake, no actuator: the wheels brake at their peak whenever the driver's demand is above 0 (the
car coasts before, under the resistance alone), and a modulator's lag is not counted (a looser bound where there is
one). Integrated from v0 until the speed falls below v_stop.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from tools.loop.closed_loop import LoopConfig
from tools.loop.limits import peak_mu, peak_table
from vehicle_sim.car_params import car_vector
from vehicle_sim.car_scenario import CarWorld
from vehicle_sim.lane_driver import Path
from vehicle_sim.load_transfer import load_gains
from vehicle_sim.road import PressureProfile


def lane_pose(lane: Path, s: float) -> tuple[float, float, float]:
    """(X, Y [m], heading [rad]) of the point s [m] along the lane's centre line."""
    if lane.kappa == 0.0:
        return lane.x0 + s * math.cos(lane.psi0), lane.y0 + s * math.sin(lane.psi0), lane.psi0
    psi = lane.psi0 + lane.kappa * s
    return (
        lane.x0 + (math.sin(psi) - math.sin(lane.psi0)) / lane.kappa,
        lane.y0 - (math.cos(psi) - math.cos(lane.psi0)) / lane.kappa,
        psi,
    )


def car_deceleration(world: CarWorld, table: np.ndarray, v: float, s: float) -> float:
    """The limit's deceleration [m/s^2] (> 0) at speed v [m/s] and s [m] along the lane, braking (module
    docstring)."""
    car, cv = world.car, car_vector(world.car)
    g = car.g
    x, y, psi = lane_pose(world.lane, s)
    cp, sp = math.cos(psi), math.sin(psi)
    ay = v * v * world.lane.kappa
    s_fl, s_fr, s_rl, s_rr, cx, cy_f, cy_r = load_gains(cv)
    # Fn_i = static_i + cx_i ax + cy_i ay (load_transfer.load_gains' signs)
    static = (s_fl - cy_f * ay, s_fr + cy_f * ay, s_rl - cy_r * ay, s_rr + cy_r * ay)
    per_ax = (cx, cx, -cx, -cx)
    mu = []
    for px, py in car.wheel_positions():
        theta = world.road(x + px * cp - py * sp, y + px * sp + py * cp)
        peak = peak_mu(v, theta, table)
        mu.append(math.sqrt(max(peak * peak - (ay / g) ** 2, 0.0)))
    # m ax = -sum (static_i + per_ax_i ax) mu_i - res v, solved for ax
    num = -sum(f * m for f, m in zip(static, mu, strict=True)) - car.sigma_v * car.mass * g * v
    den = car.mass + sum(c * m for c, m in zip(per_ax, mu, strict=True))
    return -num / den


def car_limit_distance(cfg: LoopConfig) -> float:
    """The four-wheel limit's stopping distance [m] for the car's stop ``cfg`` describes (module docstring), counted
    from the driver's first demand above 0 (as the car's scoreboard counts its stops)."""
    world = cfg.car
    if world is None:
        raise ValueError("the four-wheel limit needs a car (LoopConfig.car)")
    table = peak_table(world.car.plant)
    drv = cfg.driver or PressureProfile.constant(1.0)  # no driver: the brake is on throughout
    resistance = world.car.sigma_v * world.car.g

    def rhs(t, y):
        v = max(y[0], 0.0)
        braking = drv(t) > 0.0
        return [-car_deceleration(world, table, v, y[1]) if braking else -resistance * v, v]

    def stopped(t, y):
        return y[0] - cfg.v_stop

    stopped.terminal = True
    t_brake = brake_start(drv)
    sol = solve_ivp(
        rhs, (0.0, cfg.t_end), [cfg.v0, 0.0], max_step=0.01, rtol=1e-8, atol=1e-8, events=stopped, dense_output=True
    )
    end = float(sol.y_events[0][0][1]) if sol.t_events[0].size else float(sol.y[1, -1])
    return end - float(sol.sol(t_brake)[1])


def brake_start(drv: PressureProfile) -> float:
    """The time of the driver's first knot above 0 [s] (0 if none): where a car's stop is counted from, as the
    regulation's runs count it (``tools.regulation.runs``)."""
    on = np.flatnonzero(np.asarray(drv.values) > 0.0)
    return float(drv.times[on[0]]) if on.size else 0.0
