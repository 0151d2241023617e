"""The brake's hydraulic modulator between the ECU's command and the wheel's pressure (optional).

The paper commands Pb directly. A real ABS drives inlet and outlet valves that take time to switch and a
pump and accumulator that limit how fast pressure rises and falls (Bosch Automotive Handbook, "Antilock
braking system"; Savaresi & Tanelli, *Active Braking Control Systems Design for Vehicles*, 2010, ch. 2:
a dead time of a few ms, a first-order lag of 5-20 ms, build and dump rate limits). Per tick dt:

    command delayed by dead_time (whole ticks) -> first-order lag tau (exact over the tick) -> rate limits

and the result is held over the tick (zero-order hold, as the ECU's command is without it). With every key
at its default (no dead time, no lag, no rate limit) the actuator is off and the plant gets the command as
it is: the paper's results stay bit for bit.

    [actuator]  dead_time = 0.0 (s), tau = 0.0 (s), build_rate = inf (Pa/s), dump_rate = inf (Pa/s)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbc.base.scenario_file import check_ranges, check_rates


@dataclass(frozen=True)
class ActuatorParams:
    dead_time: float = 0.0  #: valve switching delay [s]
    tau: float = 0.0  #: first-order lag of the pressure [s]
    build_rate: float = math.inf  #: the fastest pressure rise [Pa/s]
    dump_rate: float = math.inf  #: the fastest pressure fall [Pa/s]

    def __post_init__(self) -> None:
        check_ranges(self, nonnegative=("dead_time", "tau"))
        check_rates(self, ("build_rate", "dump_rate"))

    @property
    def enabled(self) -> bool:
        return self.dead_time > 0 or self.tau > 0 or math.isfinite(self.build_rate) or math.isfinite(self.dump_rate)


#: The actuator's parameter vector (``actuator_state``): on, delay in ticks, the lag's factor exp(-dt/tau), the
#: largest rise and fall per tick [Pa].
A_ON, A_DELAY, A_DECAY, A_BUILD, A_DUMP = range(5)


def actuator_state(params: ActuatorParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(state, parameter vector) of the actuator for a tick dt [s]. The state is the pressure [Pa], the
    position in the delay line, then the delay line of commands."""
    delay = int(round(params.dead_time / dt))
    pa = np.array(
        [
            1.0 if params.enabled else 0.0,
            delay,
            math.exp(-dt / params.tau) if params.tau > 0 else 0.0,
            params.build_rate * dt,
            params.dump_rate * dt,
        ]
    )
    return np.zeros(2 + delay + 1), pa


def actuator_apply(a, command: float, dt: float, pa) -> float:
    """The pressure [Pa] over the coming tick for the ECU's command [Pa]: the state ``a`` updated in place."""
    delay = int(pa[A_DELAY])
    if delay > 0:
        i = int(a[1])
        a[2 + i] = command
        i = (i + 1) % (delay + 1)
        a[1] = i
        command = a[2 + i]  # the command of delay ticks ago (0 before the first)
    target = command + (a[0] - command) * pa[A_DECAY]  # first order, exact over the tick
    change = min(max(target - a[0], -pa[A_DUMP]), pa[A_BUILD])
    a[0] = a[0] + change
    return a[0]
