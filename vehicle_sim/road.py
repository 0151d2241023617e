"""The road condition theta(t) as piecewise-linear knots: constant roads, steps and ramps.

theta = 1 is dry, 2.5 wet and 4 icy (section 2 of the paper).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

from dbc.errors import ConfigError


@dataclass(frozen=True)
class ThetaProfile:
    """theta(t) through knots (t_i, theta_i), held constant before the first and after the last.

    A step is two knots close in time; exactly equal times make a jump (theta takes the later value).
    """

    knots: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        if not self.knots:
            raise ConfigError("a theta profile needs at least one knot")
        times = [t for t, _ in self.knots]
        if any(b < a for a, b in zip(times, times[1:])):
            raise ConfigError(f"theta knots must be in time order: {self.knots}")
        for t, th in self.knots:
            if not th > 0.0:
                raise ConfigError(f"theta must be positive, got {th} at t = {t} s")

    @classmethod
    def constant(cls, theta: float) -> "ThetaProfile":
        return cls(((0.0, float(theta)),))

    @classmethod
    def parse(cls, text: str) -> "ThetaProfile":
        """Parse ``"t0:theta0,t1:theta1,..."`` (seconds:theta), e.g. ``"0:2.5,2:2.5,2.25:4"``."""
        knots = []
        for item in text.split(","):
            item = item.strip()
            if not item:
                continue
            try:
                t, th = item.split(":")
                knots.append((float(t), float(th)))
            except ValueError:
                raise ConfigError(f"bad theta knot {item!r} in {text!r}: expected time:theta, e.g. 2.25:4") from None
        return cls(tuple(knots))

    def _segment(self, t: float) -> int:
        return bisect.bisect_right([k[0] for k in self.knots], t)

    def __call__(self, t: float) -> float:
        """theta at time t [s]."""
        i = self._segment(t)
        if i == 0:
            return self.knots[0][1]
        if i == len(self.knots):
            return self.knots[-1][1]
        (t0, a), (t1, b) = self.knots[i - 1], self.knots[i]
        return a + (b - a) * (t - t0) / (t1 - t0)

    def slope(self, t: float) -> float:
        """d theta / dt at time t [1/s] (0 outside the knots and on flat segments)."""
        i = self._segment(t)
        if i == 0 or i == len(self.knots):
            return 0.0
        (t0, a), (t1, b) = self.knots[i - 1], self.knots[i]
        return (b - a) / (t1 - t0)

    def breakpoints(self) -> list[float]:
        """Knot times: the plant integrator steps onto them so a kink is never inside a step."""
        return [t for t, _ in self.knots]

    def __str__(self) -> str:
        return ",".join(f"{t:g}:{th:g}" for t, th in self.knots)
