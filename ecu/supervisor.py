"""Whether the ECU may modulate the brake, decided in one place from the receive state and the estimates.

A real ABS hands the brake back to the driver's pressure when it cannot trust its inputs or has nothing to
do; absim's does the same: FAULT when wheel speed or the driver's demand is stale or the estimates are not
finite, PASS_THROUGH when the driver is not braking or the car is nearly stopped, ABS_ACTIVE otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from dbc.base.errors import ConfigError
from dbc.messages import BrakeMode, FaultFlag


@dataclass(frozen=True)
class SupervisorLimits:
    driver_threshold: float = 50.0  #: below this demand [Pa] the driver is not braking: pass through
    v_min: float = 0.3  #: below this estimated speed [m/s] ABS hands back to the driver (slip is ill-defined)

    def __post_init__(self) -> None:
        if not (0 <= self.driver_threshold < math.inf and 0 <= self.v_min < math.inf):
            raise ConfigError(f"supervisor limits must not be negative (nor infinite): {self}")


class Decision(NamedTuple):
    mode: BrakeMode
    pb: float  #: the pressure the simulator will apply [Pa]: the ECU's own command or the driver's
    faults: FaultFlag


def supervise(
    wheel_ok: bool, driver_ok: bool, driver_pb: float, v_hat: float, pb_control: float, lim: SupervisorLimits
) -> Decision:
    """Decide the mode. In ABS_ACTIVE the command never exceeds the driver's demand: a modulator can only
    take pressure away from what the master cylinder supplies."""
    mode, pb, faults = supervise_code(
        wheel_ok, driver_ok, float(driver_pb), float(v_hat), float(pb_control), lim.driver_threshold, lim.v_min
    )
    return Decision(BrakeMode(mode), float(pb), FaultFlag(faults))


def supervise_code(
    wheel_ok: bool,
    driver_ok: bool,
    driver_pb: float,
    v_hat: float,
    pb_control: float,
    driver_threshold: float,
    v_min: float,
) -> tuple:
    """``supervise`` on plain numbers, for the compiled tick: (BrakeMode as int, pb [Pa], FaultFlag as int)."""
    faults = 0
    if not wheel_ok:
        faults |= WHEEL_SPEED_TIMEOUT
    if not driver_ok:
        faults |= DRIVER_DEMAND_TIMEOUT
    if not (math.isfinite(v_hat) and math.isfinite(pb_control)):
        faults |= OBSERVER_DIVERGED
    if faults:
        return FAULT, driver_pb, faults
    if driver_pb < driver_threshold or v_hat < v_min:
        return PASS_THROUGH, driver_pb, faults
    return ABS_ACTIVE, min(pb_control, driver_pb), faults


# the enums' values as plain ints: compiled code takes no enum members
FAULT, PASS_THROUGH, ABS_ACTIVE = int(BrakeMode.FAULT), int(BrakeMode.PASS_THROUGH), int(BrakeMode.ABS_ACTIVE)
WHEEL_SPEED_TIMEOUT = int(FaultFlag.WHEEL_SPEED_TIMEOUT)
DRIVER_DEMAND_TIMEOUT = int(FaultFlag.DRIVER_DEMAND_TIMEOUT)
OBSERVER_DIVERGED = int(FaultFlag.OBSERVER_DIVERGED)
