"""The quarter-car with the LuGre tyre: eqs 8, 10 and 12, integrated with an L-stable implicit method.

State x = [x1, x2, x3, d] = [z [m], v [m/s], r omega - v [m/s], distance travelled [m]].
x3 is negative while braking and the slip is s = -x3 / x2.

Decision (README, "Where the paper is wrong or silent"): eq 4 as printed, J w' = r Fx - sigma_w w - kb Pb,
contradicts eq 12. With Fx signed (negative while braking) the ground force spins the wheel up, so
J w' = -r Fx - sigma_w w - kb Pb; that is what eq 12 (q = g + Fn r^2/J) says, and what is integrated here.

Decision: the brake is a friction brake. It can hold a wheel at omega = 0 but never turn it backwards, so
at omega <= 0 a net torque that would spin the wheel backwards is taken up by the locked brake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from dbc.errors import SimulationError
from vehicle_sim.params import PlantParams

N_STATES = 4


def derivative(
    x: np.ndarray | list[float], pb: float, theta: float, p: PlantParams, locked: bool | None = None
) -> list[float]:
    """dx/dt of the plant for brake pressure pb [Pa] and road condition theta [-].

    Returns [z', v', x3', d'] in SI units. locked says whether the brake holds the wheel at omega = 0;
    None decides it from the state. The integrator fixes it for a whole step, so that Newton's method
    never sees the switch.
    """
    tp, vp = p.tyre, p.vehicle
    z, v, x3 = float(x[0]), float(x[1]), float(x[2])
    a = abs(x3)  # |vr|: vr = -x3
    h = tp.mu_c + (tp.mu_s - tp.mu_c) * math.exp(-((a / tp.vs) ** tp.alpha))  # eq 7
    f = theta * tp.sigma0 * a / h  # f(x3) of eq 8
    dz = x3 - f * z  # eq 8
    if p.variant == "average":
        dz -= p.kappa_eff * abs(v + x3) * z  # average-lumped LuGre: -kappa |omega r| z
    mu = tp.sigma0 * z + tp.sigma1 * dz + tp.sigma2 * x3  # Fx / Fn, eq 6 driven by x3
    dv = vp.g * mu - vp.sigma_v * vp.g * v  # eq 10 (eq 5 with Fn = m g / 4)
    # r omega' from J omega' = -r Fx - sigma_w omega - kb Pb (eq 4 corrected, see module docstring)
    drw = -(vp.Fn * vp.r**2 / vp.J) * mu - (vp.sigma_w / vp.J) * (v + x3) - (vp.r * vp.kb / vp.J) * pb
    if locked is None:
        locked = v + x3 <= 0.0 and drw < 0.0
    if locked:
        drw = 0.0  # locked wheel: the brake holds it, never reverses it
    return [dz, dv, drw - dv, v]  # x3' = r omega' - v' (eq 12)


def slip(x: np.ndarray) -> np.ndarray:
    """Longitudinal slip s = -x3 / x2 (eq 2) [-]; 0 where the vehicle stands."""
    x = np.asarray(x, dtype=float)
    v = x[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(v > 0.0, -x[..., 2] / np.where(v > 0.0, v, 1.0), 0.0)


def initial_state(v0: float, vr0: float = 0.0, z0: float = 0.0) -> np.ndarray:
    """Plant state for speed v0 [m/s], relative velocity vr0 = v - r omega [m/s] and bristle state z0 [m]."""
    return np.array([z0, v0, -vr0, 0.0])


class StepStats(NamedTuple):
    substeps: int
    newton_iterations: int


# L-stable, stiffly accurate two-stage SDIRK of order 2 (Alexander 1977).
_GAMMA = 1.0 - math.sqrt(2.0) / 2.0
# Newton convergence is judged per state in these absolute units (z, v, x3, d).
_NEWTON_TOL = np.array([1e-10, 1e-8, 1e-8, 1e-8])


@dataclass
class Plant:
    """The plant integrator: advances the state over one control interval with pb held (zero-order hold).

    max_step : the largest internal step [s]. The z dynamics have time constants under 1 ms at large
    slip; the method is L-stable, so the step is set by accuracy, not stability (see tests).
    """

    params: PlantParams
    max_step: float = 2.5e-4

    def advance(
        self, x: np.ndarray, t: float, dt: float, pb: float, theta: Callable[[float], float]
    ) -> tuple[np.ndarray, StepStats]:
        """Integrate from t to t + dt [s] with brake pressure pb [Pa] held and theta(t) the road."""
        n = max(1, math.ceil(dt / self.max_step - 1e-9))
        h = dt / n
        x = np.array(x, dtype=float)
        iters = 0
        newton = None  # (locked, iteration matrix), kept over the substeps of one interval
        for i in range(n):
            x, k, newton = self._sdirk_step(x, t + i * h, h, pb, theta, newton)
            iters += k
        return x, StepStats(n, iters)

    def _sdirk_step(self, x, t, h, pb, theta, newton):
        # The wheel is locked for the whole step if it stands and the brake out-torques the ground.
        locked = x[1] + x[2] <= 1e-12 and _wheel_accel(x, pb, theta(t), self.params) <= 0.0
        if newton is None or newton[0] != locked:
            # simplified Newton: one Jacobian per control interval is enough (it only sets the speed of
            # convergence, never the answer, which the tolerance on the update fixes)
            jac = self._jacobian(x, pb, theta(t + h), locked)
            newton = (locked, np.linalg.inv(np.eye(N_STATES) - h * _GAMMA * jac))
        inv = newton[1]
        # stage 1 at t + gamma h
        y1, k1_iters = self._solve_stage(x, x, h, pb, theta(t + _GAMMA * h), inv, locked)
        k1 = (y1 - x) / (h * _GAMMA)
        # stage 2 at t + h; stiffly accurate, so the stage value is the new state
        y2, k2_iters = self._solve_stage(x + h * (1.0 - _GAMMA) * k1, y1, h, pb, theta(t + h), inv, locked)
        if y2[1] + y2[2] < 0.0:
            y2[2] = -y2[1]  # the wheel locked during the step: it stops at omega = 0
        return y2, k1_iters + k2_iters, newton

    def _solve_stage(self, base, guess, h, pb, th, inv, locked):
        """Simplified Newton on Y = base + h gamma f(Y)."""
        y = np.array(guess, dtype=float)
        for it in range(1, 30):
            res = y - base - h * _GAMMA * np.asarray(derivative(y, pb, th, self.params, locked))
            dy = inv @ res
            y -= dy
            if np.all(np.abs(dy) <= _NEWTON_TOL):
                return y, it
        raise SimulationError(f"plant integrator did not converge at state {y} (pb {pb} Pa, theta {th})")

    def _jacobian(self, x, pb, th, locked):
        """Forward-difference Jacobian; exactness only affects Newton's speed, never the result."""
        p = self.params
        f0 = np.asarray(derivative(x, pb, th, p, locked))
        jac = np.zeros((N_STATES, N_STATES))
        for j in range(3):  # d' = v does not depend on d
            e = 1e-7 * max(1.0, abs(x[j])) if j else 1e-9
            if j == 2:
                e = -e  # difference towards braking: |x3| has its kink at 0
            xp = np.array(x, dtype=float)
            xp[j] += e
            jac[:, j] = (np.asarray(derivative(xp, pb, th, p, locked)) - f0) / e
        return jac


def _wheel_accel(x, pb: float, theta: float, p: PlantParams) -> float:
    """r omega' [m/s^2] with the brake free to act: negative means the brake would reverse the wheel."""
    d = derivative(x, pb, theta, p, locked=False)
    return d[2] + d[1]
