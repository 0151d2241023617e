"""Proposition 1: stability of the sliding motion (eqs 16-26), checked for the printed certificate
and for one synthesized here.

The sliding motion in coordinates (x1, x2 - sigma1 g x1) is x_r' = A(s_hat) x_r + [-1, 0]' x1 f (eq 18),
A(s_hat) = A0 + (s_hat - s0) A1 (eqs 19, 20). With V = x_r' Q(s_hat)^-1 x_r and Q = Q0 + (s_hat - s0) Q1
(eq 21), V decreases when (eq 22)

    A(s) Q(s) + Q(s) A(s)' - ds/dt Q1 < 0   for s in [s0, s1], |ds/dt| <= rho.

Eqs 23-26 are the multi-convexity relaxation (Gahinet et al. 1996) that turns eq 22 into LMIs at the
vertices (s, rho) in {s0, s1} x {-rho, rho}, with a slack M1. Eq 22 is also checked directly, by the
eigenvalues on a dense grid, which needs no solver and is the test of record.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ecu.calibration import ModelCalibration

S0, S1, RHO = 0.05, 0.4, 0.03  # the ranges the paper verifies (section 3)
PAPER_Q0 = np.diag([0.0081, 292.2088])
PAPER_Q1 = np.diag([0.1613, 0.0246])


def sliding_matrix(s: float, c: ModelCalibration = ModelCalibration()) -> np.ndarray:
    """A(s_hat) of eq 18."""
    g, s1, s2, sv = c.g, c.sigma1, c.sigma2, c.sigma_v
    return np.array(
        [
            [-g * s1 * s, -s],
            [g * c.sigma0 - g**2 * s1 * (s2 * s + sv), -(s2 * s + sv) * g],
        ]
    )


def sliding_matrix_slope(c: ModelCalibration = ModelCalibration()) -> np.ndarray:
    """A1 of eq 20: dA/ds_hat."""
    g, s1, s2 = c.g, c.sigma1, c.sigma2
    return np.array([[-g * s1, -1.0], [-(g**2) * s1 * s2, -s2 * g]])


class CertificateCheck(NamedTuple):
    holds: bool  #: eq 22 negative definite and Q(s) positive definite over the whole grid
    worst_eig: float  #: largest eigenvalue of the left side of eq 22 over the grid
    worst_at: tuple[float, float]  #: (s_hat, ds_hat/dt) where it occurs
    min_q_eig: float  #: smallest eigenvalue of Q(s) over the grid


def check_certificate(
    Q0: np.ndarray,
    Q1: np.ndarray,
    c: ModelCalibration = ModelCalibration(),
    s_range: tuple[float, float] = (S0, S1),
    rho: float = RHO,
    offset: float = S0,
    n: int = 701,
) -> CertificateCheck:
    """Evaluate eq 22 on a dense grid with Q(s) = Q0 + (s - offset) Q1.

    offset = s0 is eq 21; offset = 0 is the reading Q = Q0 + s Q1 of eq 17.
    """
    worst, at, qmin = -np.inf, (np.nan, np.nan), np.inf
    for s in np.linspace(s_range[0], s_range[1], n):
        A = sliding_matrix(s, c)
        Q = Q0 + (s - offset) * Q1
        qmin = min(qmin, float(np.linalg.eigvalsh(Q).min()))
        for rate in np.linspace(-rho, rho, 7):  # eq 22 is affine in ds/dt: the ends bound it
            lhs = A @ Q + Q @ A.T - rate * Q1
            e = float(np.linalg.eigvalsh(0.5 * (lhs + lhs.T)).max())
            if e > worst:
                worst, at = e, (float(s), float(rate))
    return CertificateCheck(bool(worst < 0.0 and qmin > 0.0), worst, at, qmin)


def vertex_lmis_feasible(Q0: np.ndarray, Q1: np.ndarray, c: ModelCalibration = ModelCalibration()) -> bool:
    """Whether some M1 > 0 satisfies eqs 24-26 for the given Q0, Q1 (eq 23 checked too)."""
    import cvxpy as cp

    M1 = cp.Variable((2, 2), symmetric=True)
    cons = _vertex_constraints(cp.Constant(Q0), cp.Constant(Q1), M1, c, eps=1e-9)
    prob = cp.Problem(cp.Minimize(0), cons)
    prob.solve(solver=cp.CLARABEL)
    return prob.status == cp.OPTIMAL


def _vertex_constraints(Q0, Q1, M1, c: ModelCalibration, eps: float):

    A1 = sliding_matrix_slope(c)
    cons = [M1 >> eps * np.eye(2), A1 @ Q1 + Q1 @ A1.T + M1 >> 0]  # eqs 26, 25
    for s in (S0, S1):
        A = sliding_matrix(s, c)
        Q = Q0 + (s - S0) * Q1
        cons.append(Q >> eps * np.eye(2))  # eq 23
        for rate in (-RHO, RHO):
            lhs = A @ Q + Q @ A.T - rate * Q1 + (s - S0) ** 2 * M1
            cons.append(0.5 * (lhs + lhs.T) << -eps * np.eye(2))  # eq 24
    return cons


def synthesize(c: ModelCalibration = ModelCalibration()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Find diagonal Q0, Q1 (the paper's structure) and M1 satisfying eqs 23-26 with margin.

    The states differ in scale by about 10^3 (x1 in mm, x2 in m/s), so the problem is solved in scaled
    coordinates x = T x_s, Q = T Q_s T (congruence keeps definiteness), and the margin of eqs 23-26 in
    those coordinates is maximized.
    """
    import cvxpy as cp

    T = np.diag([1.0 / 200.0, 1.0])  # z ~ 5e-3 m beside v ~ 1 m/s
    Ti = np.linalg.inv(T)
    q = cp.Variable(4)
    t = cp.Variable()  # the margin, maximized; Q0 is normalized so it cannot grow by scaling
    M1s = cp.Variable((2, 2), symmetric=True)
    Q0s, Q1s = cp.diag(q[:2]), cp.diag(q[2:])
    A1s = Ti @ sliding_matrix_slope(c) @ T
    cons = [q[:2] >= 1.0, q[:2] <= 10.0, t <= 1.0]
    cons += [M1s >> t * np.eye(2), A1s @ Q1s + Q1s @ A1s.T + M1s >> 0]  # eqs 26, 25
    for s in (S0, S1):
        As = Ti @ sliding_matrix(s, c) @ T
        Qs = Q0s + (s - S0) * Q1s
        cons.append(Qs >> t * np.eye(2))  # eq 23
        for rate in (-RHO, RHO):
            lhs = As @ Qs + Qs @ As.T - rate * Q1s + (s - S0) ** 2 * M1s
            cons.append(0.5 * (lhs + lhs.T) << -t * np.eye(2))  # eq 24
    prob = cp.Problem(cp.Maximize(t), cons)
    prob.solve(solver=cp.CLARABEL)
    if prob.status != cp.OPTIMAL or not t.value > 0:
        raise RuntimeError(f"no certificate found: solver status {prob.status}, margin {t.value}")
    Q0 = T @ np.diag(q.value[:2]) @ T
    Q1 = T @ np.diag(q.value[2:]) @ T
    M1 = T @ M1s.value @ T
    return Q0, Q1, M1


def analyse(c: ModelCalibration = ModelCalibration()) -> dict:
    """Everything ``absim paper`` reports about Proposition 1."""
    paper = check_certificate(PAPER_Q0, PAPER_Q1, c)
    paper_eq17 = check_certificate(PAPER_Q0, PAPER_Q1, c, offset=0.0)
    paper_claim = check_certificate(PAPER_Q0, PAPER_Q1, c, s_range=(0.1, 0.6), rho=0.1)
    Q0, Q1, M1 = synthesize(c)
    synth = check_certificate(Q0, Q1, c)
    return {
        "range": {"s_hat": [S0, S1], "ds_hat_dt_max": RHO},
        "paper_holds": paper.holds,
        "paper_worst_eig": paper.worst_eig,
        "paper_worst_at": {"s_hat": paper.worst_at[0], "ds_hat_dt": paper.worst_at[1]},
        "paper_min_q_eig": paper.min_q_eig,
        "paper_vertex_lmis_feasible": vertex_lmis_feasible(PAPER_Q0, PAPER_Q1, c),
        "paper_eq17_reading_holds": paper_eq17.holds,
        "paper_eq17_reading_worst_eig": paper_eq17.worst_eig,
        "paper_eq17_reading_worst_at": {"s_hat": paper_eq17.worst_at[0], "ds_hat_dt": paper_eq17.worst_at[1]},
        "paper_proposition_range_holds": paper_claim.holds,
        "paper_proposition_range_worst_eig": paper_claim.worst_eig,
        "paper_proposition_range_worst_at": {"s_hat": paper_claim.worst_at[0], "ds_hat_dt": paper_claim.worst_at[1]},
        "synth_Q0": Q0.tolist(),
        "synth_Q1": Q1.tolist(),
        "synth_M1": M1.tolist(),
        "synth_holds": synth.holds,
        "synth_worst_eig": synth.worst_eig,
        "synth_worst_at": {"s_hat": synth.worst_at[0], "ds_hat_dt": synth.worst_at[1]},
        "synth_vertex_lmis_feasible": vertex_lmis_feasible(Q0, Q1, c),
    }
