"""The sliding-mode observer (eqs 32-49): gains, discretization, convergence and the road estimate."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ecu.calibration import Calibration, ModelCalibration, ObserverCalibration
from ecu.model import linear_model, observer_gain, sliding_poles
from ecu.observer import ObserverDesign, observer_init, observer_step
from tools.loop.closed_loop import LoopConfig, paper_controller, run_loop
from vehicle_sim.road import ThetaProfile

MC = ModelCalibration()
OC = ObserverCalibration()
DESIGN = ObserverDesign(MC, OC)


def test_gamma_minus_one_gives_the_published_gains():
    g = observer_gain(MC, -1.0)
    np.testing.assert_allclose(g, [0.3392, -2.5786, 46.4196], atol=5e-5)


@pytest.mark.parametrize("gamma", [-1.0, -0.3, -7.0])
def test_gain_places_the_error_poles(gamma):
    """Independent of eqs 40/41: A - Gl C has the sliding poles of eq 47 and gamma."""
    A, _, C, _ = linear_model(MC)
    eig = np.sort(np.linalg.eigvals(A - np.outer(observer_gain(MC, gamma), C)).real)
    np.testing.assert_allclose(eig, np.sort([*sliding_poles(MC), gamma]), rtol=1e-9)
    np.testing.assert_allclose(sliding_poles(MC), [-MC.sigma0 / MC.sigma1, -MC.sigma_v * MC.g])


def test_positive_gamma_is_rejected():
    with pytest.raises(ValueError, match="gamma must be negative"):
        observer_gain(MC, 1.0)


def forward_euler(x, y, u, dt):
    """The naive discretization of eq 35: x + dt (A x + B u + Gl e_y + D k sgm(e_y))."""
    A, B, C, D = linear_model(MC)
    e = y - C @ x
    nu = OC.k * e / (abs(e) + OC.delta)
    return x + dt * (A @ x + B * u + DESIGN.Gl * e + D * nu), e


def test_forward_euler_at_1ms_diverges_and_the_implicit_step_does_not(observer_run_dry):
    r = observer_run_dry  # wheel speed and brake pressure of a real braking run, 1 ms apart
    x = np.array([0.0, 30.1, -0.1])  # the paper's observer start, 0.1 m/s off
    errs = []
    for k in range(1, 1001):
        x, e = forward_euler(x, r.omega[k], r.pb[k - 1], 1e-3)
        errs.append(abs(e))
    # the injection's step k dt C D (18 rad/s) overshoots at once, and the error chatters for good
    assert errs[0] < 0.5 and max(errs[1:8]) > 10.0 and max(errs[-100:]) > 10.0
    st = observer_init(DESIGN, (0.0, 30.1, -0.1), r.omega[0])
    for k in range(1, 1001):
        st, out = observer_step(st, r.omega[k], r.pb[k - 1], 1e-3, DESIGN)
        assert abs(out.e_y) < 0.5
    assert abs(st.x_hat[1] - r.x[1000, 1]) < 0.12


def test_implicit_step_matches_continuous_time(observer_run_dry):
    """The 1 ms observer against eq 35 in continuous time (scipy Radau), on the same wheel speed and Pb."""
    r = observer_run_dry
    n = 300  # 0.3 s from the start, the hardest part (the observer converging)
    t, y, pb = r.t[:n], r.omega[:n], r.pb[:n]
    A, B, C, D = linear_model(MC)

    def rhs(tt, s):
        x, nu_eq = s[:3], s[3]
        k = min(int(np.ceil(tt / 1e-3 - 1e-9)), n - 1)
        yy = np.interp(tt, t, y)
        e = yy - C @ x
        nu = OC.k * e / (abs(e) + OC.delta)
        dx = A @ x + B * pb[max(k - 1, 0)] + DESIGN.Gl * e + D * nu
        return [*dx, (nu - nu_eq) / OC.tau_eq]

    ref = solve_ivp(
        rhs, (0, t[-1]), [0.0, 30.1, -0.1, 0.0], method="Radau", rtol=1e-8, atol=1e-10, t_eval=t[[100, 200, n - 1]]
    )
    st = observer_init(DESIGN, (0.0, 30.1, -0.1), y[0])
    got = []
    for k in range(1, n):
        st, _ = observer_step(st, y[k], pb[k - 1], 1e-3, DESIGN)
        if k in (100, 200, n - 1):
            got.append([*st.x_hat, st.nu_eq])
    got = np.array(got)
    want = ref.y.T
    np.testing.assert_allclose(got[:, 0], want[:, 0], atol=2e-6)  # z [m]
    np.testing.assert_allclose(got[:, 1], want[:, 1], atol=2e-3)  # v [m/s]
    np.testing.assert_allclose(got[:, 2], want[:, 2], atol=2e-3)  # x3 [m/s]
    np.testing.assert_allclose(got[:, 3], want[:, 3], rtol=2e-2)  # nu_eq


def test_estimates_converge_as_the_paper_says(observer_run_dry):
    r = observer_run_dry
    late = r.t >= 0.5
    assert np.abs(r.x[late, 0] - r.x_hat[late, 0]).max() < 1e-5  # friction state: quickly zero (figure 7)
    assert np.abs(r.e_y[r.t >= 1.0]).max() < 0.05  # figure 8
    # the velocity error decays slowly, at the sliding pole -sigma_v g = -0.049 1/s (eq 47)
    ev = r.x[:, 1] - r.x_hat[:, 1]
    i, j = np.searchsorted(r.t, [0.5, 2.0])
    assert -0.12 < ev[i] < -0.08
    assert ev[j] / ev[i] == pytest.approx(np.exp(-MC.sigma_v * MC.g * (r.t[j] - r.t[i])), rel=0.05)


@pytest.mark.parametrize("theta", [1.0, 2.5, 4.0])
def test_theta_estimate_finds_the_road(theta):
    cfg = LoopConfig(
        mode="observer",
        t_end=1.0,
        theta=ThetaProfile.constant(theta),
        calibration=Calibration(controller=paper_controller("observer")),
    )
    r = run_loop(cfg)
    late = r.t >= 0.5
    assert np.abs(r.theta_hat[late] - theta).max() / theta < 0.03


def test_eq_49_is_guarded_where_it_is_singular():
    """At power-up x1_hat = 0 and x3_hat = 0: theta_hat holds the calibration value, no division by zero."""
    st = observer_init(DESIGN, (0.0, 30.0, 0.0))
    st, out = observer_step(st, 30.0 / MC.r, 0.0, 1e-3, DESIGN)
    assert st.theta_raw == OC.theta_init and st.theta_hat == OC.theta_init
    assert np.all(np.isfinite(st.x_hat)) and np.isfinite(out.nu)


def test_production_wheel_speed_rate(observer_run_dry):
    """Wheel speed every 20 ms (a production ECU's rate): the same estimates as at 1 ms."""
    r = observer_run_dry
    every = 20
    st = observer_init(DESIGN, (0.0, 30.1, -0.1), r.omega[0])
    for k in range(every, len(r.t), every):
        u = float(np.mean(r.pb[k - every : k]))  # the torque applied over the interval
        st, _ = observer_step(st, r.omega[k], u, every * 1e-3, DESIGN)
    assert st.theta_hat == pytest.approx(r.theta_hat[k], rel=0.02)
    assert st.x_hat[1] == pytest.approx(r.x_hat[k, 1], abs=0.02)
