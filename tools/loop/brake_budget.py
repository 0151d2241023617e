"""What a brake behind a hydraulic modulator can have done by time t: the bound ``tools.limits`` adds to the
physical limit on plants with an actuator.

The wheel's torque balance (eq 12 with eq 4 corrected, ``vehicle_sim.plant``), r F = J omega' + sigma_w omega
+ kb Pb, with F the tyre's braking force, integrated from the start of the stop, and the car's, (m/4) v' =
-F - (m/4) sigma_v g v (eq 10), give for every controller

    (m/4 + J/r^2) (v0 - v(t)) <= (kb/r) int_0^t Pb + (sigma_w/r) int_0^t omega + (m/4) sigma_v g int_0^t v

using only r omega(t) <= v(t) (a braked wheel is not faster than the car; it starts rolling, omega(0) = v0/r):
the brake must take the wheel's momentum down with the car's. Every applied pressure Pb(t) is at most
P_max(t), the modulator's output for the largest command the ECU may send (the driver's demand, which the
supervisor never exceeds): the modulator (dead time, first-order lag, rate limits, ``vehicle_sim.actuator``) is
monotone in its commands, so no command sequence under that one gets more pressure out of it at any time.
With omega <= v0/r and v <= v0 in the integrals, the car's speed is bounded below by a function of time alone,

    v_budget(t) = v0 - [(kb/r) int_0^t P_max + (sigma_w v0/r^2 + (m/4) sigma_v g v0) t] / (m/4 + J/r^2),

which ``tools.limits`` imposes on the limit's stop as a floor (with the friction peak's bound on v').
Without an actuator P_max is the whole demand from t = 0 and the floor falls at about 29 m/s^2 with the
driver's 5000 Pa: it never binds, so the limit there is the friction peak's alone.
"""

from __future__ import annotations

import math

import numpy as np

from vehicle_sim.actuator import ActuatorParams, actuator_apply, actuator_state
from vehicle_sim.params import VehicleParams
from vehicle_sim.road import PressureProfile


def max_pressure(
    actuator: ActuatorParams, demand: PressureProfile | None, pb_max: float, dt: float, t_end: float
) -> np.ndarray:
    """P_max per ECU tick dt [s] up to t_end [s]: the pressure [Pa] the modulator applies over tick k when it is
    always sent the largest command allowed, the driver's demand so far (its running maximum: the ECU holds the
    last demand it sampled) or pb_max [Pa] without a driver."""
    n = int(math.ceil(t_end / dt)) + 1
    state, pa = actuator_state(actuator, dt)
    out = np.empty(n)
    top = 0.0
    for k in range(n):
        top = max(top, demand(k * dt) if demand is not None else pb_max)
        out[k] = actuator_apply(state, top, dt, pa) if pa[0] != 0.0 else top
    return out


def speed_floor(vehicle: VehicleParams, v0: float, p_max: np.ndarray, dt: float) -> np.ndarray:
    """v_budget at the ticks k dt [m/s] (module docstring), for the plant's own vehicle parameters."""
    m4 = vehicle.m / 4.0
    inertia = m4 + vehicle.J / vehicle.r**2
    impulse = vehicle.kb / vehicle.r * np.concatenate([[0.0], np.cumsum(p_max[:-1]) * dt])  # P_max held per tick
    t = np.arange(p_max.size) * dt
    drag = (vehicle.sigma_w * v0 / vehicle.r**2 + m4 * vehicle.sigma_v * vehicle.g * v0) * t
    return v0 - (impulse + drag) / inertia
