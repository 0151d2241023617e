"""The ECU's observer over a whole log in one compiled call.

The loop is the ECU's tick for one wheel-speed sample (``ecu.app.EcuApp.step``): power up from the rolling
wheel on the first sample (and after a gap), then the firmware's own observer substeps. ``dbc.base.jit``
compiles it with every function it calls compiled from the firmware's source (no copy of an equation),
cached on disk; numba is imported on the first ``run_observer``, not on import. Unlike the ECU's tick it
fuses multiply-adds (``fma``): 1.6 times the throughput, for results that differ by rounding alone.
"""

from __future__ import annotations

import numpy as np

from dbc.base.jit import compiled
from ecu.firmwares.observer_smc import STATE, power_up  # the observer's state between calls, and its start
from ecu.observer import (
    P_MAX_SUBSTEP,
    P_TAU_THETA,
    ObserverDesign,
    observer_rates,
    observer_substeps,
    substep_count,
    substep_matrices,
)

#: columns of ``run_observer``'s result, per sample
COLUMNS = ("z_hat", "v_hat", "x3_hat", "nu_eq", "theta_raw", "theta_hat", "e_y", "nu", "dv_hat", "dtheta_hat")


def _loop(dt, y, u, restart, p, r, theta_init, state, out):
    """The ECU's tick per sample over a chunk; ``dbc.base.jit.compiled`` compiles it with its calls bound to the
    compiled twins of the ``ecu.observer`` functions it names."""
    max_substep, tau_theta = p[P_MAX_SUBSTEP], p[P_TAU_THETA]
    x0, x1, x2, nu_eq, th_raw, th, y_prev = state[0], state[1], state[2], state[3], state[4], state[5], state[6]
    h_last = -1.0
    m = substep_matrices(0.0, p)
    for k in range(y.shape[0]):
        step = dt[k]
        if restart[k]:
            power_up(state, y[k], r, theta_init)  # as the ECU does; then a tick of dt = 0
            x0, x1, x2, nu_eq, th_raw, th, y_prev = state[0], state[1], state[2], state[3], state[4], state[5], state[6]
            step = 0.0
        n = substep_count(step, max_substep)
        h = step / n
        if h != h_last:  # a steady sample rate asks for the same matrices every time
            m = substep_matrices(h, p)
            h_last = h
        x0, x1, x2, nu_eq, th_raw, th, e, nu = observer_substeps(
            x0, x1, x2, nu_eq, th_raw, th, y_prev, y[k], u[k], n, h, m, p
        )
        y_prev = y[k]
        out[0, k], out[1, k], out[2, k] = x0, x1, x2
        out[3, k], out[4, k], out[5, k] = nu_eq, th_raw, th
        out[6, k], out[7, k] = e, nu
        out[8, k] = observer_rates(x0, x1, x2, u[k], e, nu, p)[1]
        out[9, k] = (th_raw - th) / tau_theta
    state[0], state[1], state[2], state[3], state[4], state[5], state[6] = x0, x1, x2, nu_eq, th_raw, th, y_prev


def run_observer(
    dt: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    restart: np.ndarray,
    design: ObserverDesign,
    state: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The observer at every wheel-speed sample, as the ECU's tick runs it: dt [s] since the sample before
    (ignored where restart), y [rad/s], u [Pa] the brake pressure held over that interval, restart (bool)
    where the observer powers up again. ``state`` (``STATE``) carries on from an earlier call; without it the
    first sample powers up. Returns ((len(COLUMNS), N) float64: one contiguous row per column, as the
    outputs take them; the state after the last sample)."""
    n = y.shape[0]
    out = np.empty((len(COLUMNS), n))
    restart = np.array(restart, dtype=np.bool_)
    if state is None:
        state = np.zeros(len(STATE))
        if n:
            restart[0] = True
    else:
        state = np.array(state, dtype=np.float64)
    if n:
        compiled(_loop, fma=True)(
            np.ascontiguousarray(dt, dtype=np.float64),
            np.ascontiguousarray(y, dtype=np.float64),
            np.ascontiguousarray(u, dtype=np.float64),
            restart,
            np.ascontiguousarray(design.p),
            float(design.model.r),
            float(design.cal.theta_init),
            state,
            out,
        )
    return out, state
