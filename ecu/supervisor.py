"""Whether the ECU may modulate the brake, decided in one place from the receive state and the estimates.

A real ABS hands the brake back to the driver's pressure when it cannot trust its inputs or has nothing to
do; absim's does the same: FAULT when wheel speed or the driver's demand is stale or the estimates are not
finite, PASS_THROUGH when the driver is not braking or the car is nearly stopped, ABS_ACTIVE otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from dbc.errors import ConfigError
from dbc.messages import BrakeMode, FaultFlag


@dataclass(frozen=True)
class SupervisorLimits:
    driver_threshold: float = 50.0  #: below this demand [Pa] the driver is not braking: pass through
    v_min: float = 0.3  #: below this estimated speed [m/s] ABS hands back to the driver (slip is ill-defined)

    def __post_init__(self) -> None:
        if not (self.driver_threshold >= 0 and self.v_min >= 0):
            raise ConfigError(f"supervisor limits must not be negative: {self}")


class Decision(NamedTuple):
    mode: BrakeMode
    pb: float  #: the pressure the simulator will apply [Pa]: the ECU's own command or the driver's
    faults: FaultFlag


def supervise(
    wheel_ok: bool, driver_ok: bool, driver_pb: float, v_hat: float, pb_control: float, lim: SupervisorLimits
) -> Decision:
    """Decide the mode. In ABS_ACTIVE the command never exceeds the driver's demand: a modulator can only
    take pressure away from what the master cylinder supplies."""
    faults = FaultFlag.NONE
    if not wheel_ok:
        faults |= FaultFlag.WHEEL_SPEED_TIMEOUT
    if not driver_ok:
        faults |= FaultFlag.DRIVER_DEMAND_TIMEOUT
    if not (math.isfinite(v_hat) and math.isfinite(pb_control)):
        faults |= FaultFlag.OBSERVER_DIVERGED
    if faults:
        return Decision(BrakeMode.FAULT, driver_pb, faults)
    if driver_pb < lim.driver_threshold or v_hat < lim.v_min:
        return Decision(BrakeMode.PASS_THROUGH, driver_pb, faults)
    return Decision(BrakeMode.ABS_ACTIVE, min(pb_control, driver_pb), faults)
