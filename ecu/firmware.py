"""One ECU tick: observer, optimal-slip target and sliding-mode controller, as one pure function.

The ECU process, the in-process runner, replay and the tests all call ``firmware_step``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

from ecu.calibration import Calibration
from ecu.controller import ControlOutput, control
from ecu.observer import ObserverDesign, ObserverOutput, ObserverState, observer_init, observer_step
from ecu.slip_table import SlipTable


class FirmwareState(NamedTuple):
    observer: ObserverState
    pb: float  #: the command in force since the last tick [Pa]


class TickResult(NamedTuple):
    control: ControlOutput
    observer: ObserverOutput
    s_hat: float  #: target slip from the table [-]
    ds_hat_dt: float  #: its time derivative [1/s]
    slip_hat: float  #: estimated slip -x3_hat / x2_hat [-]


@dataclass(frozen=True)
class Firmware:
    """The flashed firmware: calibration, slip table and the observer design derived from them."""

    calibration: Calibration = field(default_factory=Calibration)
    table: SlipTable = field(default_factory=SlipTable.load)
    design: ObserverDesign = field(init=False)

    def __post_init__(self) -> None:
        c = self.calibration
        object.__setattr__(self, "design", ObserverDesign(c.model, c.observer))

    def init(self, x_hat0: tuple[float, float, float], y0: float | None = None) -> FirmwareState:
        """State at power-up: observer at x_hat0 = (z [m], v [m/s], r omega - v [m/s]), no brake command."""
        return FirmwareState(observer_init(self.design, x_hat0, y0), 0.0)


def firmware_step(state: FirmwareState, omega: float, dt: float, fw: Firmware) -> tuple[FirmwareState, TickResult]:
    """One tick: advance the observer by dt [s] to the wheel speed omega [rad/s] under the command in force,
    then compute the next brake command. dt = 0 (the first tick) runs the controller on the initial estimate."""
    c = fw.calibration
    obs, out = observer_step(state.observer, omega, state.pb, dt, fw.design)
    x, th = obs.x_hat, obs.theta_hat
    tgt = fw.table(x[1], th)
    ds_dt = tgt.ds_dv * out.dx_hat[1] + tgt.ds_dtheta * out.dtheta_hat  # chain rule for eq 28
    ctl = control((x[0], x[1], x[2]), th, tgt.s, ds_dt, c.model, c.controller)
    slip_hat = -x[2] / x[1] if x[1] > 0.0 else 0.0
    return FirmwareState(obs, ctl.pb), TickResult(ctl, out, tgt.s, ds_dt, slip_hat)
