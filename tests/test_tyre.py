"""Stribeck curve (eq 7), the pseudo-static curve (eq 8.40 of Canudas-de-Wit 2003) and plant steady states."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from vehicle_sim.params import PlantParams, TyreParams
from vehicle_sim.plant import derivative
from vehicle_sim.tyre import plant_steady_mu, pseudo_static_mu, stribeck

P = TyreParams()


def test_stribeck_ends_and_shape():
    assert stribeck(0.0) == pytest.approx(P.mu_s)
    assert stribeck(1e6) == pytest.approx(P.mu_c, abs=1e-9)
    # eq 7 at |vr| = vs: mu_c + (mu_s - mu_c) e^-1, for either sign of vr
    assert stribeck(-P.vs) == pytest.approx(P.mu_c + (P.mu_s - P.mu_c) / math.e)
    assert stribeck(P.vs) == stribeck(-P.vs)
    vr = np.linspace(0, 40, 200)
    assert np.all(np.diff(stribeck(vr)) < 0)


def distributed_mu(s: float, v: float, theta: float) -> float:
    """Independent computation: the distributed LuGre model's steady state over the contact patch.

    |omega r| dz/dzeta = vr - sigma0 |vr| / g z, z(0) = 0, with g = h(vr)/theta, integrated numerically;
    mu is the patch average of sigma0 z plus sigma2 vr.
    """
    vr, wr = s * v, (1 - s) * v
    g = float(stribeck(vr)) / theta

    def rhs(zeta, y):
        z = y[0]
        return [(vr - P.sigma0 * abs(vr) / g * z) / wr, z]

    sol = solve_ivp(rhs, (0, P.L), [0.0, 0.0], method="LSODA", rtol=1e-11, atol=1e-14)
    return P.sigma0 * sol.y[1, -1] / P.L + P.sigma2 * vr


@pytest.mark.parametrize(
    "s,v,theta", [(0.05, 13.41, 1.0), (0.3, 13.41, 1.0), (0.15, 30.0, 2.5), (0.6, 45.0, 4.0), (0.9, 5.0, 1.5)]
)
def test_pseudo_static_matches_distributed_model(s, v, theta):
    assert pseudo_static_mu(s, v, theta) == pytest.approx(distributed_mu(s, v, theta), rel=1e-7)


def test_pseudo_static_limits_and_figure_1():
    assert pseudo_static_mu(0.0, 13.41, 1.0) == 0.0
    assert pseudo_static_mu(1.0, 13.41, 1.0) == pytest.approx(stribeck(13.41) + P.sigma2 * 13.41)
    s = np.linspace(0.001, 1, 5000)
    mu = pseudo_static_mu(s, 13.41, 1.0)
    # figure 1: a unique interior peak near mu = 1 on dry asphalt
    i = int(np.argmax(mu))
    assert 0.1 < s[i] < 0.5 and 1.0 < mu[i] < 1.1
    # figure 2: a larger theta lowers the whole curve
    assert np.all(pseudo_static_mu(s, 13.41, 4.0) < mu)


def test_lumped_plant_steady_state_is_monotone():
    s = np.linspace(0.001, 0.999, 500)
    mu = plant_steady_mu(s, 20.0, 1.0)
    assert_allclose(mu, stribeck(s * 20.0) + P.sigma2 * s * 20.0)
    assert np.all(np.diff(mu) < 0)  # no interior peak: the point docs/paper.md makes


def _steady_mu_from_plant(s: float, v: float, theta: float, plant: PlantParams) -> float:
    """Independent: the z that zeroes z' of the plant's own derivative at x3 = -s v (brentq)."""
    x3 = -s * v
    z = brentq(lambda z: derivative((z, v, x3, 0.0), 0.0, theta, plant)[0], -1.0, 0.0, xtol=1e-15)
    return -(P.sigma0 * z + P.sigma2 * x3)


@pytest.mark.parametrize("variant", ["lumped", "average"])
def test_steady_state_formula_matches_plant(variant):
    plant = PlantParams(variant=variant)
    for s, v, th in [(0.05, 13.41, 1.0), (0.3, 25.0, 2.5), (0.7, 8.0, 4.0)]:
        assert plant_steady_mu(s, v, th, kappa=plant.kappa_eff) == pytest.approx(
            _steady_mu_from_plant(s, v, th, plant), rel=1e-9
        )


def test_average_lumped_has_interior_peak_and_matches_small_slip_stiffness():
    plant = PlantParams(variant="average")
    s = np.linspace(1e-4, 0.999, 5000)
    for th in (1.0, 2.5, 4.0):
        mu = plant_steady_mu(s, 13.41, th, kappa=plant.kappa_eff)
        i = int(np.argmax(mu))
        assert 0.01 < s[i] < 0.9, "the average-lumped steady state peaks inside (0, 1)"
    # kappa = 2/L: the same slope d mu / d s at s = 0 as the distributed model (sigma0 L / 2 + sigma2 v)
    ds = 1e-6
    expected = P.sigma0 * P.L / 2 + P.sigma2 * 13.41
    slope_avg = plant_steady_mu(ds, 13.41, 1.0, kappa=plant.kappa_eff) / ds
    slope_dist = pseudo_static_mu(ds, 13.41, 1.0) / ds
    assert slope_avg == pytest.approx(expected, rel=1e-4)
    assert slope_dist == pytest.approx(expected, rel=1e-4)


def test_unknown_variant_is_rejected():
    with pytest.raises(ValueError, match="unknown LuGre variant 'distributed'"):
        PlantParams(variant="distributed")
