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
    obs, out = observer_step(state.observer, omega, state.pb, dt, fw.design)
    x = obs.x_hat
    ctl, s_hat, ds_dt, slip_hat = firmware_control(float(x[0]), float(x[1]), float(x[2]), obs.theta_hat,
                                                   float(out.dx_hat[1]), out.dtheta_hat, fw)
    return FirmwareState(obs, ctl.pb), TickResult(ctl, out, s_hat, ds_dt, slip_hat)


def firmware_control(z: float, v: float, x3: float, theta: float, dv: float, dtheta: float,
                     fw: Firmware) -> tuple[ControlOutput, float, float, float]:
    """The controller's half of a tick on the observer's estimates x_hat = (z [m], v [m/s], x3 [m/s]),
    theta_hat and their rates dv [m/s^2] and dtheta [1/s]: (eq 30's command, target slip s_hat, its
    derivative [1/s], estimated slip). Replay's shadow mode calls it on replayed estimates."""
    c = fw.calibration
    tgt = fw.table(v, theta)
    ds_dt = tgt.ds_dv * dv + tgt.ds_dtheta * dtheta  # chain rule for eq 28
    ctl = control((z, v, x3), theta, tgt.s, ds_dt, c.model, c.controller)
    slip_hat = -x3 / v if v > 0.0 else 0.0
    return ctl, tgt.s, ds_dt, slip_hat
