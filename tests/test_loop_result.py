"""The closed loop's result is built by name: each field from the column, or the firmware's signal, it names."""

import math

import numpy as np

from tools.loop.closed_loop import COLUMNS, STACKED, LoopResult


def test_each_field_takes_the_column_or_signal_of_its_name():
    signals = ("sigma", "v_hat", "e_y", "custom")
    rows = np.arange(3.0 * (len(COLUMNS) + len(signals))).reshape(3, -1)
    col = lambda name: rows[:, (COLUMNS + signals).index(name)]  # noqa: E731
    res = LoopResult.of(rows, signals)
    for name in ("t", "theta", "omega", "pb", "pb_applied", "sigma", "e_y"):
        np.testing.assert_array_equal(getattr(res, name), col(name))
    np.testing.assert_array_equal(res.x, np.column_stack([col(n) for n in STACKED["x"]]))
    assert res.x.shape == (3, 4) and res.x_hat.shape == (3, 3)
    np.testing.assert_array_equal(res.x_hat[:, 1], col("v_hat"))
    assert np.isnan(res.x_hat[:, [0, 2]]).all()  # the firmware has no z_hat, x3_hat
    assert all(math.isnan(v) for v in (*res.s_hat, *res.theta_hat, *res.nu_eq))
    assert set(res.signals) == set(signals)
    np.testing.assert_array_equal(res.signals["custom"], col("custom"))
