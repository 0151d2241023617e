"""The theta profile: piecewise-linear knots."""

import pytest

from dbc.base.errors import ConfigError
from vehicle_sim.road import ThetaProfile


def test_constant_step_and_ramp():
    assert ThetaProfile.constant(2.5)(7.0) == 2.5
    p = ThetaProfile.parse("0:2.5,2:2.5,2.25:4")
    assert p(-1.0) == 2.5 and p(1.0) == 2.5 and p(10.0) == 4.0
    assert p(2.125) == pytest.approx(3.25)
    assert p.slope(2.1) == pytest.approx(6.0) and p.slope(1.0) == 0.0 and p.slope(3.0) == 0.0
    jump = ThetaProfile.parse("0:1,1:1,1:4")  # equal times: a jump
    assert jump(0.999) == 1.0 and jump(1.0) == 4.0
    assert str(p) == "0:2.5,2:2.5,2.25:4"


@pytest.mark.parametrize(
    "text,match",
    [
        ("", "at least one knot"),
        ("0:1,abc", "bad theta knot 'abc'"),
        ("0:1,1:2:3", "bad theta knot '1:2:3'"),
        ("1:1,0:2", "in time order"),
        ("0:0", "theta must be positive, got 0.0 at t = 0.0 s"),
        ("0:-1", "theta must be positive"),
    ],
)
def test_bad_profiles_are_rejected(text, match):
    with pytest.raises(ConfigError, match=match):
        ThetaProfile.parse(text)
