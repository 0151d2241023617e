"""The closed loop in one process, no bus: the plant integrated accurately between 1 ms ECU ticks.

Two loops, as in the paper: ``full_state`` (section 3: the controller sees the true states and theta;
figures 4-5) and ``observer`` (section 4: the ECU sees only wheel speed; figures 6-8).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from dbc.codec import Codec
from dbc.errors import ConfigError
from ecu.calibration import Calibration, ControllerCalibration
from ecu.controller import control
from ecu.firmware import Firmware, firmware_step
from ecu.model import state_derivative
from ecu.slip_table import SlipTable
from ecu.supervisor import SupervisorLimits, supervise
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import Plant, initial_state
from vehicle_sim.road import PressureProfile, ThetaProfile

LoopMode = Literal["full_state", "observer"]


@dataclass(frozen=True)
class LoopConfig:
    mode: LoopMode = "observer"
    t_end: float = 5.0  #: [s]
    v0: float = 30.0  #: initial speed [m/s]
    vr0: float = 0.0  #: initial relative velocity v - r omega [m/s]
    #: (z, v, r omega - v) the observer starts from; None starts it as the ECU does, from the first
    #: wheel speed: (0, r omega, 0)
    observer_x0: tuple[float, float, float] | None = (0.0, 30.1, -0.1)
    v_stop: float = 0.5  #: the run ends when the vehicle is slower than this [m/s]
    theta: ThetaProfile = ThetaProfile.constant(1.0)
    plant: PlantParams = PlantParams()
    calibration: Calibration = field(default_factory=Calibration)
    plant_max_step: float = 2.5e-4  #: [s]
    #: the driver's demand; with one, the loop runs the ECU's supervisor (mode, command <= demand) as
    #: ``ecu.app`` does, the demand sampled at its 10 ms cycle
    driver: PressureProfile | None = None
    limits: SupervisorLimits = SupervisorLimits()
    #: quantize wheel speed, driver demand and brake command through the DBC, as the bus does
    codec: Codec | None = None


class LoopResult(NamedTuple):
    """One row per tick, sampled at the tick (before the command of that tick is applied)."""

    t: np.ndarray  #: [s]
    x: np.ndarray  #: (n, 4) plant state z [m], v [m/s], r omega - v [m/s], distance [m]
    theta: np.ndarray  #: true road condition [-]
    omega: np.ndarray  #: wheel speed [rad/s]
    pb: np.ndarray  #: brake command computed at the tick [Pa]
    sigma: np.ndarray  #: switching function the controller used [m/s]
    s_hat: np.ndarray  #: target slip [-]
    x_hat: np.ndarray  #: (n, 3) observer estimates (the true states in full_state mode)
    theta_hat: np.ndarray  #: road estimate (the true theta in full_state mode) [-]
    e_y: np.ndarray  #: observer output error [rad/s] (0 in full_state mode)
    nu_eq: np.ndarray  #: low-pass injection [m/s] (0 in full_state mode)

    @property
    def slip(self) -> np.ndarray:
        v = self.x[:, 1]
        return np.where(v > 0, -self.x[:, 2] / np.where(v > 0, v, 1.0), 0.0)


def run_loop(cfg: LoopConfig) -> LoopResult:
    """Simulate the closed loop from t = 0 to t_end (or until v < v_stop)."""
    plant = Plant(cfg.plant, cfg.plant_max_step)
    r = cfg.plant.vehicle.r
    x = initial_state(cfg.v0, cfg.vr0)
    fw = Firmware(cfg.calibration) if cfg.mode == "observer" else None
    if cfg.mode not in ("full_state", "observer"):
        raise ConfigError(f"unknown loop mode {cfg.mode!r}")
    fw_state = None
    q = _Quantizer(cfg.codec)
    mc, cc = cfg.calibration.model, cfg.calibration.controller
    dt = cc.tick  # the ECU tick is part of the firmware's calibration
    n_max = int(round(cfg.t_end / dt)) + 1
    rows = []
    for k in range(n_max):
        t = k * dt
        th = cfg.theta(t)
        omega = q("WheelSpeedFront", "WheelSpeedFL", (x[1] + x[2]) / r)
        if fw is None:
            tgt = shipped_table()(x[1], th)
            dv = state_derivative(x[:3], 0.0, th, mc)[1]  # v' does not depend on Pb (eq 10)
            ds_dt = tgt.ds_dv * dv + tgt.ds_dtheta * cfg.theta.slope(t)
            ctl = control((x[0], x[1], x[2]), th, tgt.s, ds_dt, mc, cc)
            pb, sig, s_hat, xh, thh, ey, nueq = ctl.pb, ctl.sigma, tgt.s, x[:3], th, 0.0, 0.0
        else:
            if fw_state is None:
                x0 = cfg.observer_x0 if cfg.observer_x0 is not None else (0.0, omega * mc.r, 0.0)
                fw_state = fw.init(x0, omega)
            fw_state, res = firmware_step(fw_state, omega, dt if k else 0.0, fw)
            pb = res.control.pb
            if cfg.driver is not None:
                if k % (cfg.codec.every("DriverBrakeDemand") if cfg.codec else 1) == 0:
                    driver = q("DriverBrakeDemand", "DriverPressure", cfg.driver(t))
                pb = supervise(True, True, driver, fw_state.observer.x_hat[1], pb, cfg.limits).pb
                fw_state = fw_state._replace(pb=pb)
            o = fw_state.observer
            sig, s_hat, xh, thh = res.control.sigma, res.s_hat, o.x_hat, o.theta_hat
            ey, nueq = res.observer.e_y, o.nu_eq
        rows.append((t, *x, th, omega, pb, sig, s_hat, *xh, thh, ey, nueq))
        if x[1] < cfg.v_stop or k == n_max - 1:
            break
        x, _ = plant.advance(x, t, dt, q("BrakeCommand", "BrakePressureCmd", pb), cfg.theta)
    a = np.array(rows)
    return LoopResult(a[:, 0], a[:, 1:5], a[:, 5], a[:, 6], a[:, 7], a[:, 8], a[:, 9], a[:, 10:13], a[:, 13], a[:, 14], a[:, 15])


class _Quantizer:
    """A value as the receiver decodes it from its frame, or unchanged without a codec."""

    def __init__(self, codec: Codec | None) -> None:
        self.codec = codec

    def __call__(self, message: str, signal: str, value: float) -> float:
        if self.codec is None:
            return value
        return self.codec.quantize(message, {signal: value})[signal]


@functools.cache
def shipped_table() -> SlipTable:
    """The firmware's slip table, loaded once: the full-state loop uses the same calibration data as the ECU."""
    return SlipTable.load()


def paper_controller(mode: LoopMode) -> ControllerCalibration:
    """The paper's gains: m1 = m2 = 5 with true states, 10 with the observer (sections 3 and 4)."""
    m = 5.0 if mode == "full_state" else 10.0
    return ControllerCalibration(m1=m, m2=m)
