"""Proposition 1: the printed certificate is checked, not trusted; a synthesized one holds."""

import numpy as np
import pytest

from ecu.calibration import ModelCalibration
from tools.paper.proposition1 import (
    PAPER_Q0,
    PAPER_Q1,
    check_certificate,
    sliding_matrix,
    sliding_matrix_slope,
    synthesize,
    vertex_lmis_feasible,
)

MC = ModelCalibration()


@pytest.mark.parametrize("s", [0.05, 0.2, 0.4])
def test_sliding_matrix_is_eq_16_in_the_new_coordinates(s):
    """Independent: eq 16's linear part transformed by x2~ = x2 - sigma1 g x1 (the f term then drops out
    of the second row, which is why the transformation is made)."""
    g, s1, s2, sv = MC.g, MC.sigma1, MC.sigma2, MC.sigma_v
    eq16 = np.array([[0.0, -s], [g * MC.sigma0, -g * (s1 * s + s2 * s + sv)]])
    T = np.array([[1.0, 0.0], [-s1 * g, 1.0]])
    np.testing.assert_allclose(sliding_matrix(s, MC), T @ eq16 @ np.linalg.inv(T), rtol=1e-12)
    assert (T @ np.array([-1.0, -g * s1]))[1] == pytest.approx(0.0)
    e = 1e-6
    np.testing.assert_allclose(
        sliding_matrix_slope(MC), (sliding_matrix(s + e, MC) - sliding_matrix(s - e, MC)) / (2 * e), rtol=1e-6
    )


def test_printed_certificate_fails_by_a_hair_at_the_low_slip_corner():
    chk = check_certificate(PAPER_Q0, PAPER_Q1, MC)
    assert not chk.holds
    assert 0 < chk.worst_eig < 1e-3
    assert chk.worst_at == pytest.approx((0.05, -0.03))
    assert chk.min_q_eig > 0  # eq 23 holds; eq 22 does not
    assert not vertex_lmis_feasible(PAPER_Q0, PAPER_Q1, MC)
    # reading eq 17 (Q = Q0 + s Q1) instead of eq 21 fails badly
    assert check_certificate(PAPER_Q0, PAPER_Q1, MC, offset=0.0).worst_eig > 1.0


def test_check_is_not_vacuous():
    """The grid check accepts a certificate only where eq 22 holds pointwise."""
    Q0, Q1, _ = synthesize(MC)
    ok = check_certificate(Q0, Q1, MC)
    assert ok.holds and ok.worst_eig < 0
    assert not check_certificate(-Q0, Q1, MC).holds  # not positive definite
    assert not check_certificate(Q0, Q1, MC, rho=50.0).holds  # far faster s_hat than certified


def test_synthesized_certificate_holds_on_a_dense_grid_and_at_the_vertices():
    Q0, Q1, M1 = synthesize(MC)
    assert np.allclose(Q0, np.diag(np.diag(Q0))) and np.allclose(Q1, np.diag(np.diag(Q1)))  # the paper's structure
    fine = check_certificate(Q0, Q1, MC, n=3001)
    assert fine.holds
    assert vertex_lmis_feasible(Q0, Q1, MC)
    assert np.linalg.eigvalsh(M1).min() > 0
