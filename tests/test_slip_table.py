"""The optimal-slip table (figure 3): generation, shipped calibration and interpolation."""

import json

import numpy as np
import pytest

from dbc.base.errors import ConfigError
from ecu.slip_table import SlipTable
from tools.paper.make_slip_table import THETA_GRID, V_GRID, build_table, first_peak_slip
from vehicle_sim.tyre import pseudo_static_mu

TABLE = SlipTable.load()


def brute_force_first_peak(v: float, theta: float) -> float:
    """Independent: the first local maximum on a 200,000-point slip grid."""
    s = np.linspace(1e-5, 1.0, 200_000)
    mu = pseudo_static_mu(s, v, theta)
    i = np.nonzero((mu[1:-1] > mu[:-2]) & (mu[1:-1] >= mu[2:]))[0][0] + 1
    return float(s[i])


def test_shipped_table_is_what_the_generator_makes():
    """The calibration data in ecu/data is not stale: regenerating it gives the same numbers."""
    fresh = build_table()
    np.testing.assert_array_equal(TABLE.v, V_GRID)
    np.testing.assert_array_equal(TABLE.theta, THETA_GRID)
    np.testing.assert_allclose(TABLE.values, fresh.values, atol=1e-8)


@pytest.mark.parametrize("v,theta", [(5.0, 1.0), (13.41, 1.0), (13.41, 2.5), (13.41, 4.0), (30.0, 2.0), (45.0, 4.0)])
def test_first_peak_matches_brute_force(v, theta):
    assert first_peak_slip(v, theta) == pytest.approx(brute_force_first_peak(v, theta), abs=2e-5)


def test_first_interior_peak_not_the_locked_wheel():
    """At high speed on ice the curve rises again towards s = 1: the table keeps the first peak."""
    s = np.linspace(0.001, 1.0, 2000)
    mu = pseudo_static_mu(s, 45.0, 4.0)
    assert s[np.argmax(mu)] == 1.0  # the global maximum is the locked wheel ...
    assert TABLE(45.0, 4.0).s < 0.2  # ... the table's is the interior one


def test_interpolation_between_nodes_is_close_to_the_model():
    rng = np.random.default_rng(1)
    for v, th in zip(rng.uniform(5, 45, 25), rng.uniform(1, 4, 25)):
        assert TABLE(v, th).s == pytest.approx(first_peak_slip(v, th), abs=2e-3)
    for th, expected in ((1.0, 0.3225), (2.5, 0.1695), (4.0, 0.1231)):
        assert TABLE(13.41, th).s == pytest.approx(expected, abs=1e-3)


def test_gradient_is_the_derivative_of_the_interpolant_and_continuous():
    e = 1e-6
    for v, th in [(13.41, 1.3), (20.0, 2.0), (7.5, 3.7), (30.0, 2.5)]:  # (30, 2.5) is a grid node
        tgt = TABLE(v, th)
        assert tgt.ds_dv == pytest.approx((TABLE(v + e, th).s - TABLE(v - e, th).s) / (2 * e), abs=1e-6)
        assert tgt.ds_dtheta == pytest.approx((TABLE(v, th + e).s - TABLE(v, th - e).s) / (2 * e), abs=1e-6)
    # C1 across a cell boundary (v = 20 is a node)
    left, right = TABLE(20.0 - 1e-9, 2.05), TABLE(20.0 + 1e-9, 2.05)
    assert left.s == pytest.approx(right.s, abs=1e-8)
    assert left.ds_dv == pytest.approx(right.ds_dv, abs=1e-6)
    # slip falls as the road gets worse (figure 3)
    assert TABLE(20.0, 2.0).ds_dtheta < 0


def test_outside_the_grid_is_clamped():
    assert TABLE(2.0, 1.0).s == TABLE(5.0, 1.0).s and TABLE(2.0, 1.0).ds_dv == 0.0
    assert TABLE(60.0, 5.0).s == TABLE(45.0, 4.0).s and TABLE(60.0, 5.0).ds_dtheta == 0.0
    assert TABLE(-3.0, 0.2).s == TABLE(5.0, 1.0).s


@pytest.mark.parametrize(
    "doc,match",
    [
        ("not json", "not a slip table"),
        ({"v_m_per_s": [1, 2], "theta": [1, 2]}, "not a slip table: 's_hat'"),
        ({"v_m_per_s": [1, 2], "theta": [1, 2], "s_hat": [[0.1, 0.2]]}, "shapes do not fit"),
        ({"v_m_per_s": [2, 1], "theta": [1, 2], "s_hat": [[0.1, 0.2], [0.1, 0.2]]}, "strictly increasing"),
        ({"v_m_per_s": [1, 2], "theta": [1, 2], "s_hat": [[0.1, 1.2], [0.1, 0.2]]}, r"values must lie in \(0, 1\)"),
    ],
)
def test_bad_table_files_name_the_file(tmp_path, doc, match):
    path = tmp_path / "table.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(ConfigError, match=match) as info:
        SlipTable.load(path)
    assert str(path) in str(info.value)


def test_slip_table_command_writes_a_loadable_table(tmp_path):
    from tools.cli.main import main

    out = tmp_path / "t.json"
    assert main(["slip-table", "--out", str(out)]) == 0
    np.testing.assert_allclose(SlipTable.load(out).values, TABLE.values, atol=1e-8)
