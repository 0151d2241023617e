"""The four-wheel car's physical limit: every wheel at its own friction peak under its own load, yaw left free.

The quarter car's limit (``tools.loop.limits``) in the plane. The car's wheels run where its lane's centre line
takes them; at each instant each wheel brakes with the tyre's steady-state peak friction mu*(v, theta_i)
(``limits.peak_table`` of the car's tyre) at the road under its contact patch (``vehicle_sim.road_map``: the front
axle meets a change one wheelbase before the rear), under its own normal load: the quasi-static loads of
``vehicle_sim.load_transfer`` at the limit's own deceleration, the longitudinal transfer solved with it. So

    m ax = -sum_i Fn_i(ax) mu*_i - sigma_v m g v       (eq 10 on four wheels)

**Yaw left free**, and the side forces too: on split-mu the four forces' yaw moment, which a real car must steer
against (and an ABS limit by its yaw-moment build-up), is not opposed, and in a turn no friction goes to the
cornering force, so that the limit bounds a car that keeps its lane and one that slides straight on alike (no car
that keeps a turning lane reaches it). On a uniform straight road it is the quarter car's limit with the car's tyre.
No wheel, no brake, no actuator: the wheels brake at their peak from the brake's application on (a pedal's ramp
and a modulator's lag are not counted: a looser bound where there are some). Integrated from the car's speed and
place along the lane at the brake's application (``brake_start``: where a stop is counted from; the car's own
state there, which its run before braking gives: a car coasting in a turn loses speed to its tyres' side slip)
until the speed falls below v_stop.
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
    s_fl, s_fr, s_rl, s_rr, cx, _, _ = load_gains(cv)
    static = (s_fl, s_fr, s_rl, s_rr)  # Fn_i = static_i + cx_i ax (load_transfer.load_gains' signs)
    per_ax = (cx, cx, -cx, -cx)
    mu = [
        peak_mu(v, world.road(x + px * cp - py * sp, y + px * sp + py * cp), table) for px, py in car.wheel_positions()
    ]
    # m ax = -sum (static_i + per_ax_i ax) mu_i - res v, solved for ax
    num = -sum(f * m for f, m in zip(static, mu, strict=True)) - car.sigma_v * car.mass * g * v
    den = car.mass + sum(c * m for c, m in zip(per_ax, mu, strict=True))
    return -num / den


def car_limit_distance(cfg: LoopConfig, v_start: float | None = None, s_start: float = 0.0) -> float:
    """The four-wheel limit's stopping distance [m] for the car's stop ``cfg`` describes (module docstring), braking
    from the speed v_start [m/s] (None: the scenario's v0) at s_start [m] along the lane."""
    world = cfg.car
    if world is None:
        raise ValueError("the four-wheel limit needs a car (LoopConfig.car)")
    table = peak_table(world.car.plant)

    def rhs(t, y):
        return [-car_deceleration(world, table, max(y[0], 0.0), y[1]), y[0]]

    def stopped(t, y):
        return y[0] - cfg.v_stop

    stopped.terminal = True
    v0 = cfg.v0 if v_start is None else v_start
    sol = solve_ivp(rhs, (0.0, cfg.t_end), [v0, s_start], max_step=0.01, rtol=1e-8, atol=1e-8, events=stopped)
    end = float(sol.y_events[0][0][1]) if sol.t_events[0].size else float(sol.y[1, -1])
    return end - s_start


def brake_start(drv: PressureProfile | None) -> float:
    """When the brake is applied [s]: the instant the driver's demand leaves 0 (the knot before its first one
    above 0; 0 if it starts above 0 or there is no driver)."""
    if drv is None:
        return 0.0
    on = np.flatnonzero(np.asarray(drv.values) > 0.0)
    return float(drv.times[on[0] - 1]) if on.size and on[0] > 0 else 0.0
