"""The four-wheel car in the plane: a two-track model with a 2-D LuGre tyre per wheel, load transfer lagged by pitch
and roll, and steered front wheels, integrated with the quarter car's L-stable SDIRK2 (``vehicle_sim.plant``).

State (``STATE``): body velocities vx (forward), vy (left) [m/s] and the yaw rate [rad/s]; each wheel's r omega
[m/s]; each tyre's bristle states zx, zy [m]; the accelerations the loads follow [m/s^2]; the pose X, Y [m], heading
psi [rad] and the distance travelled [m].
Body axes: x forward, y left, z up; the world's X runs along the road (``vehicle_sim.road_map``).

Equations (docs/car.md): Newton-Euler of the body in its rotating axes (Rajamani, *Vehicle Dynamics and Control*,
the double-track model), m (vx' - r vy) = sum Fx + Rx, m (vy' + r vx) = sum Fy + Ry, Iz r' = sum (x_i Fy_i - y_i
Fx_i), with R = -sigma_v m g (vx, vy) (eq 5's F_av along the velocity); each wheel's J omega' = -r Fx_w - sigma_w
omega - kb Pb (eq 4 with the sign of ``vehicle_sim.plant``); the tyres of ``vehicle_sim.tyre_2d``; the normal
loads of ``vehicle_sim.load_transfer``. The front wheels turn by the steering wheel's angle over the steering ratio,
both by the same angle (no Ackermann geometry). A wheel's brake holds it at omega = 0 and never reverses it, as the
quarter car's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbc.base.errors import SimulationError
from dbc.base.jit import is_cached, kernel, mark_cached, per_tick
from vehicle_sim.car_params import (
    CV_A,
    CV_B,
    CV_G,
    CV_IZ,
    CV_J,
    CV_KB_F,
    CV_KB_R,
    CV_M,
    CV_R,
    CV_RATIO,
    CV_SIGMA_V,
    CV_SIGMA_W,
    CV_TF,
    CV_TR,
    CarParams,
    car_vector,
)
from vehicle_sim.dense_lu import lu_factor, lu_solve
from vehicle_sim.load_transfer import load_lag_rates, wheel_loads
from vehicle_sim.plant import GAMMA, NEWTON_MAX, StepStats
from vehicle_sim.road_map import RoadMap, road_theta
from vehicle_sim.tyre_2d import lugre_2d

STATE = (
    *(f"{s}_{w}" for w in ("fl", "fr", "rl", "rr") for s in ("rw", "zx", "zy")),
    "vx",
    "vy",
    "yaw_rate",
    "ax_load",
    "ay_load",
    "x",
    "y",
    "psi",
    "distance",
)
#: Each wheel's r omega, zx and zy, wheel i's at S_RW + WS i (and so on), in ``WHEELS`` order: the wheels' states
#: come first, a block of WS per wheel, so that the Newton matrix is block-diagonal but for its border (``dense_lu``).
S_RW, S_ZX, S_ZY, WS = 0, 1, 2, 3
N_WHEEL_STATES = 4 * WS
S_VX, S_VY, S_YAW_RATE = 12, 13, 14
S_AX_LOAD, S_AY_LOAD = 15, 16  #: the accelerations the loads follow, lagged (``vehicle_sim.load_transfer``)
S_X, S_Y, S_PSI, S_DISTANCE = 17, 18, 19, 20
N_STATES = len(STATE)
#: The states Newton's method solves for; the pose follows from them (nothing of the dynamics depends on the pose
#: but theta, which each stage samples ahead as the plant's stages sample theta(t)).
N_CORE = S_X
#: What ``car_rates`` reports besides the rates: the normal loads and the centre of gravity's accelerations.
AUX = ("fn_fl", "fn_fr", "fn_rl", "fn_rr", "ax", "ay")
A_FN, A_AX, A_AY = 0, 4, 5
N_AUX = len(AUX)
# Newton's convergence per state, in these absolute units: velocities and accelerations [m/s, rad/s, m/s^2] and
# bristles [m].
TOL_V, TOL_Z = 1e-8, 1e-10


def _tyre(x, i: int, px: float, py: float, c: float, s: float, theta: float, cv, dx) -> tuple:
    """Wheel i at (px, py) in body axes, turned by the angle of cosine c and sine s: writes its bristle rates into
    dx and returns (mu_x in the wheel's axes, the force per unit load in body axes x, y) [-]."""
    vxi = x[S_VX] - x[S_YAW_RATE] * py  # the wheel centre's velocity in body axes
    vyi = x[S_VY] + x[S_YAW_RATE] * px
    vxw = vxi * c + vyi * s  # ... in the wheel's axes
    vyw = vyi * c - vxi * s
    rw = x[S_RW + WS * i]
    dzx, dzy, mux, muy = lugre_2d(x[S_ZX + WS * i], x[S_ZY + WS * i], rw - vxw, -vyw, rw, theta, cv)
    dx[S_ZX + WS * i] = dzx
    dx[S_ZY + WS * i] = dzy
    return mux, mux * c - muy * s, mux * s + muy * c


def car_rates(x, pb, c: float, s: float, theta, cv, locked: int, dx, aux) -> None:
    """dx/dt of the car's core states (``STATE`` up to ``N_CORE``, SI units) into dx, and the loads and accelerations
    (``AUX``) into aux, for the state x, brake pressures pb (4,) [Pa], the front wheel angle's cosine c and sine s
    (held over a call of ``car_advance``, so taken once there), each wheel's road condition theta (4,) and the car
    vector cv (``car_vector``). Bit i of locked holds wheel i at omega = 0 (the integrator fixes it for a whole step,
    so that Newton's method never sees the switch). Not the pose's rates: the integrator gives the pose exactly from
    the core states (``solve_stage``), so Newton's iterations leave them out."""
    vx, vy, r = x[S_VX], x[S_VY], x[S_YAW_RATE]
    a, b, tf, tr = cv[CV_A], cv[CV_B], 0.5 * cv[CV_TF], 0.5 * cv[CV_TR]
    m0, ux0, uy0 = _tyre(x, 0, a, tf, c, s, theta[0], cv, dx)
    m1, ux1, uy1 = _tyre(x, 1, a, -tf, c, s, theta[1], cv, dx)
    m2, ux2, uy2 = _tyre(x, 2, -b, tr, 1.0, 0.0, theta[2], cv, dx)
    m3, ux3, uy3 = _tyre(x, 3, -b, -tr, 1.0, 0.0, theta[3], cv, dx)
    f0, f1, f2, f3 = wheel_loads(x[S_AX_LOAD], x[S_AY_LOAD], cv)
    m, res = cv[CV_M], cv[CV_SIGMA_V] * cv[CV_M] * cv[CV_G]  # eq 5's F_av per unit speed, along the velocity
    ax = (f0 * ux0 + f1 * ux1 + f2 * ux2 + f3 * ux3 - res * vx) / m
    ay = (f0 * uy0 + f1 * uy1 + f2 * uy2 + f3 * uy3 - res * vy) / m
    dx[S_AX_LOAD], dx[S_AY_LOAD] = load_lag_rates(ax, ay, x[S_AX_LOAD], x[S_AY_LOAD], cv)
    dx[S_VX] = ax + r * vy  # m (vx' - r vy) = sum Fx + Rx
    dx[S_VY] = ay - r * vx
    mz = a * (f0 * uy0 + f1 * uy1) - b * (f2 * uy2 + f3 * uy3) - tf * (f0 * ux0 - f1 * ux1) - tr * (f2 * ux2 - f3 * ux3)
    dx[S_YAW_RATE] = mz / cv[CV_IZ]
    # r omega' from J omega' = -r Fx_w - sigma_w omega - kb Pb (eq 4 as the plant corrects it)
    k_load, k_w, k_f, k_r = cv[CV_R] ** 2 / cv[CV_J], cv[CV_SIGMA_W] / cv[CV_J], cv[CV_KB_F], cv[CV_KB_R]
    k_pb = cv[CV_R] / cv[CV_J]
    for i, fn, mu, kb in ((0, f0, m0, k_f), (1, f1, m1, k_f), (2, f2, m2, k_r), (3, f3, m3, k_r)):
        if locked >> i & 1:
            dx[S_RW + WS * i] = 0.0  # the brake holds the wheel, never reverses it
        else:
            dx[S_RW + WS * i] = -k_load * fn * mu - k_w * x[S_RW + WS * i] - k_pb * kb * pb[i]
    aux[A_FN], aux[A_FN + 1], aux[A_FN + 2], aux[A_FN + 3] = f0, f1, f2, f3
    aux[A_AX], aux[A_AY] = ax, ay


def wheel_point(x: float, y: float, psi: float, px: float, py: float) -> tuple:
    """The world's (X, Y) [m] of the body's point (px, py) [m] with the centre of gravity at (x, y), heading psi."""
    cp, sp = math.cos(psi), math.sin(psi)
    return x + px * cp - py * sp, y + px * sp + py * cp


def wheel_thetas(x, tau: float, cv, edges, starts, xs, values, theta) -> None:
    """Each wheel's road condition into theta (4,), where its contact patch will be tau [s] ahead of the state x,
    the pose carried forward at its present rate."""
    vx, vy, psi = x[S_VX], x[S_VY], x[S_PSI]
    cp, sp = math.cos(psi), math.sin(psi)
    cx, cy = x[S_X] + tau * (vx * cp - vy * sp), x[S_Y] + tau * (vx * sp + vy * cp)
    psi += tau * x[S_YAW_RATE]
    a, b, tf, tr = cv[CV_A], cv[CV_B], 0.5 * cv[CV_TF], 0.5 * cv[CV_TR]
    for i, px, py in ((0, a, tf), (1, a, -tf), (2, -b, tr), (3, -b, -tr)):
        wx, wy = wheel_point(cx, cy, psi, px, py)
        theta[i] = road_theta(wx, wy, edges, starts, xs, values)


def lock_mask(x, pb, c: float, s: float, theta, cv, dx, aux) -> int:
    """The wheels the brake holds over the next step: standing (r omega <= 0) with the brake out-torquing the ground
    (c, s: the front wheel angle's cosine and sine)."""
    car_rates(x, pb, c, s, theta, cv, 0, dx, aux)
    mask = 0
    for i in range(4):
        if x[S_RW + WS * i] <= 1e-12 and dx[S_RW + WS * i] <= 0.0:
            mask |= 1 << i
    return mask


def newton_matrix(x, pb, c: float, s: float, theta, cv, locked: int, hg: float, mat, piv, f0, f1, y, aux) -> bool:
    """Factor the simplified Newton matrix I - hg J of the core states into mat, piv (``lu_factor``: no wheel's
    states touch another's, so it is block-diagonal but for the body's border), J the
    forward-difference Jacobian at x (its exactness only sets Newton's speed, never the answer). False if singular."""
    car_rates(x, pb, c, s, theta, cv, locked, f0, aux)
    for k in range(N_STATES):
        y[k] = x[k]
    for j in range(N_CORE):
        if j >= N_WHEEL_STATES:
            e = 1e-7 * max(1.0, abs(x[j]))
        elif j % WS == S_RW:
            e = -1e-7 * max(1.0, abs(x[j]))  # towards braking: |w| has its kink at 0
        else:
            e = 1e-9
        y[j] = x[j] + e
        car_rates(y, pb, c, s, theta, cv, locked, f1, aux)
        y[j] = x[j]
        for i in range(N_CORE):
            mat[i, j] = (1.0 if i == j else 0.0) - hg * (f1[i] - f0[i]) / e
    return lu_factor(mat, piv, 4, WS)


def solve_stage(base, y, pb, c: float, s: float, theta, cv, locked: int, hg: float, mat, piv, f, r, aux) -> int:
    """Simplified Newton on the stage equation Y = base + hg f(Y) from the guess y (overwritten with Y): the core
    states iterate, the pose then follows exactly (it feeds nothing back). Returns the iterations, -1 if it did not
    converge."""
    for it in range(1, NEWTON_MAX):
        car_rates(y, pb, c, s, theta, cv, locked, f, aux)
        for k in range(N_CORE):
            r[k] = y[k] - base[k] - hg * f[k]
        lu_solve(mat, piv, r, 4, WS)
        done = True
        for k in range(N_CORE):
            y[k] -= r[k]
            tol = TOL_Z if k < N_WHEEL_STATES and k % WS != S_RW else TOL_V
            if not abs(r[k]) <= tol:  # NaN too: a diverged iteration
                done = False
        if done:
            vx, vy = y[S_VX], y[S_VY]
            y[S_PSI] = base[S_PSI] + hg * y[S_YAW_RATE]
            cp, sp = math.cos(y[S_PSI]), math.sin(y[S_PSI])
            y[S_X] = base[S_X] + hg * (vx * cp - vy * sp)
            y[S_Y] = base[S_Y] + hg * (vx * sp + vy * cp)
            y[S_DISTANCE] = base[S_DISTANCE] + hg * math.sqrt(vx * vx + vy * vy)
            return it
    return -1


#: The Newton matrix's key (``newton_workspace``): the locks and the wheels' thetas it was taken at, its hg, whether
#: it must be taken anew (a stage converged slowly), and the length of the last step [s] (0: none yet), whose change
#: of the state the next step's first guess carries on.
K_LOCKED, K_THETA, K_HG, K_STALE, K_STEP = 0, 1, 5, 6, 7
N_KEY = 8
NEWTON_SLOW = 3  #: a stage that needs more iterations than this has the matrix taken anew for the next substep
#: The largest substep [s]: twice the quarter car's, as accurate for the car (halving it moves a stop's distance by
#: less than 1e-5 of it, a test), at half the cost.
MAX_STEP = 5e-4
MAX_HALVINGS = 4  #: a substep that Newton cannot take with a fresh matrix is taken in halves, down to 1/16


def newton_workspace() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(matrix, pivots, key, step): what ``car_advance`` keeps from one call to the next: the factored Newton
    matrix, which serves while the locks and the roads under the wheels stay and Newton converges fast, and the last
    step's change of the state, which starts the next step's iteration; nothing yet."""
    key = np.full(N_KEY, -1.0)
    key[K_STEP] = 0.0
    return np.zeros((N_CORE, N_CORE)), np.zeros(N_CORE, dtype=np.int64), key, np.zeros(N_STATES)


def matrix_stale(locked: int, theta, hg: float, key) -> bool:
    """Whether the Newton matrix of ``key`` does not serve a stage with these locks, wheels' thetas and hg: another
    lock, another step, slow convergence, or a wheel's road condition more than 5 % off (a wheel onto ice or off it
    changes its force fourfold, and the other road's matrix would not converge)."""
    if key[K_STALE] != 0.0 or key[K_LOCKED] != locked or key[K_HG] != hg:
        return True
    for w in range(4):
        if abs(theta[w] - key[K_THETA + w]) > 0.05 * key[K_THETA + w]:
            return True
    return False


@per_tick
def car_advance(
    x, dt: float, pb, sw: float, edges, starts, xs, values, max_step: float, cv, mat, piv, key, step
) -> tuple:  # noqa: E501
    """Integrate the car's state x (``STATE``; updated in place) over dt [s] with the brake pressures pb (4,) [Pa]
    and the steering wheel angle sw [rad] held, on the road map's compiled form (edges, starts, xs, values:
    ``RoadMap``), in substeps of at most max_step [s] of the quarter car's SDIRK2; mat, piv, key, step what it
    keeps between calls (``newton_workspace``). A substep that Newton's method cannot take is taken in halves
    (``MAX_HALVINGS``). Returns (steps taken, Newton iterations); iterations = -1 if Newton failed even so, with x
    left where the failed step began."""
    n = max(1, math.ceil(dt / max_step - 1e-9))
    h = dt / n
    delta = sw / cv[CV_RATIO]
    c, s = math.cos(delta), math.sin(delta)
    f, f1, r, y1, y2, base = (
        np.empty(N_STATES),
        np.empty(N_STATES),
        np.empty(N_STATES),
        np.empty(N_STATES),
        np.empty(N_STATES),
        np.empty(N_STATES),
    )
    aux, th0, th1, th2 = np.empty(N_AUX), np.empty(4), np.empty(4), np.empty(4)
    iters = pieces = 0
    i = 0
    level = done = 0  # substep i is being taken in 2^level pieces, of which done are
    fresh = False  # whether the matrix was taken at this piece's start
    while i < n:
        hp = h / (1 << level)  # a power of two: exact
        hg = hp * GAMMA
        wheel_thetas(x, GAMMA * hp, cv, edges, starts, xs, values, th1)  # stage 1 at t + gamma h
        wheel_thetas(x, hp, cv, edges, starts, xs, values, th2)  # stage 2 at t + h
        locked = 0
        for w in range(4):
            if x[S_RW + WS * w] <= 1e-12:  # a wheel stands: does the brake hold it?
                wheel_thetas(x, 0.0, cv, edges, starts, xs, values, th0)
                locked = lock_mask(x, pb, c, s, th0, cv, f, aux)
                break
        it1 = it2 = -1
        for stage in range(2):
            th = th1 if stage == 0 else th2
            if matrix_stale(locked, th, hg, key):
                if not newton_matrix(x, pb, c, s, th, cv, locked, hg, mat, piv, f, f1, y1, aux):
                    key[K_LOCKED] = -1.0
                    return pieces, -1
                key[K_LOCKED], key[K_HG], key[K_STALE] = locked, hg, 0.0
                for w in range(4):
                    key[K_THETA + w] = th[w]
                fresh = True
            if stage == 0:
                for k in range(N_STATES):
                    y1[k] = x[k] + GAMMA * step[k] if key[K_STEP] == hp else x[k]  # the last step's change, on
                it1 = solve_stage(x, y1, pb, c, s, th, cv, locked, hg, mat, piv, f, r, aux)
                if it1 < 0:
                    break
                c2 = hp * (1.0 - GAMMA)
                for k in range(N_STATES):
                    base[k] = x[k] + c2 * (y1[k] - x[k]) / hg
                    y2[k] = x[k] + (y1[k] - x[k]) / GAMMA  # the guess: stage 1's rate over the whole step
            else:  # stiffly accurate: the stage value is the new state
                it2 = solve_stage(base, y2, pb, c, s, th, cv, locked, hg, mat, piv, f, r, aux)
        if it1 < 0 or it2 < 0:
            key[K_STALE] = 1.0
            if fresh:  # a fresh matrix failed too (a wheel braked past zero within the step): halve the step
                if level == MAX_HALVINGS:
                    return pieces, -1
                level += 1
                done *= 2
            continue  # the kept matrix no longer served (a spinning car): take it anew, once
        if it1 > NEWTON_SLOW or it2 > NEWTON_SLOW:
            key[K_STALE] = 1.0
        iters += it1 + it2
        for k in range(N_STATES):
            step[k] = y2[k] - x[k]
            x[k] = y2[k]
        key[K_STEP] = hp
        for w in range(4):
            if x[S_RW + WS * w] < 0.0:
                x[S_RW + WS * w] = 0.0  # the wheel locked during the step: it stops at omega = 0
        fresh = False
        pieces += 1
        done += 1
        if done == 1 << level:
            i, level, done = i + 1, 0, 0
    return pieces, iters


def car_observe(x, pb, sw: float, edges, starts, xs, values, cv, aux, theta) -> None:
    """The loads and accelerations (``AUX``) into aux and each wheel's road condition into theta (4,) at the state x,
    for a record."""
    dx = np.empty(N_STATES)
    wheel_thetas(x, 0.0, cv, edges, starts, xs, values, theta)
    delta = sw / cv[CV_RATIO]
    car_rates(x, pb, math.cos(delta), math.sin(delta), theta, cv, 0, dx, aux)


def car_initial_state(v0: float, psi0: float = 0.0) -> np.ndarray:
    """The car rolling straight at v0 [m/s] with heading psi0 [rad] at the origin, its bristles relaxed."""
    x = np.zeros(N_STATES)
    x[S_VX] = v0
    x[S_RW:N_WHEEL_STATES:WS] = v0
    x[S_PSI] = psi0
    return x


@dataclass
class TwoTrack:
    """The car's integrator: advances its state over one control interval, pressures and steering held.

    max_step : the largest internal step [s]: the method is L-stable, so the step is set by accuracy, not by the
    bristles' stiffness (``MAX_STEP``). compiled : run ``car_advance`` compiled by numba (the default) or
    interpreted, for debugging: the same source and the same bits either way.
    """

    car: CarParams
    max_step: float = MAX_STEP
    compiled: bool = True

    def __post_init__(self) -> None:
        self.cv = car_vector(self.car)
        self.newton = newton_workspace()
        self._advance = kernel(car_advance, self.compiled)
        self._observe = kernel(car_observe, self.compiled)
        road = RoadMap.uniform(1.0)
        self.advance(car_initial_state(20.0), 1e-3, np.zeros(4), 0.0, road)  # compiled (or loaded) now
        self.observe(car_initial_state(20.0), np.zeros(4), 0.0, road)
        if self.compiled:
            mark_cached(car_advance)

    @staticmethod
    def is_cached() -> bool:
        """Whether the compiled step is in the on-disk cache already."""
        return is_cached(car_advance)

    def advance(
        self, x: np.ndarray, dt: float, pb: np.ndarray, sw: float, road: RoadMap
    ) -> tuple[np.ndarray, StepStats]:
        """The state dt [s] on, with the wheels' pressures pb (4,) [Pa] and the steering wheel angle sw [rad] held."""
        y = np.array(x, dtype=float)
        p = np.asarray(pb, dtype=float)
        n, iters = self._advance(
            y,
            float(dt),
            p,
            float(sw),
            road.edges,
            road.starts,
            road.xs,
            road.values,
            float(self.max_step),
            self.cv,
            *self.newton,
        )
        if iters < 0:
            raise SimulationError(f"two-track integrator did not converge at state {y} (pb {p} Pa, sw {sw} rad)")
        return y, StepStats(n, iters)

    def observe(self, x: np.ndarray, pb: np.ndarray, sw: float, road: RoadMap) -> tuple[np.ndarray, np.ndarray]:
        """(aux, theta): the loads and accelerations (``AUX``) and the wheels' road conditions at the state x."""
        aux, theta = np.empty(N_AUX), np.empty(4)
        p = np.asarray(pb, dtype=float)
        self._observe(
            np.asarray(x, dtype=float), p, float(sw), road.edges, road.starts, road.xs, road.values, self.cv, aux, theta
        )
        return aux, theta
