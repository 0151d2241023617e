"""The closed loop in one process, no bus: the plant integrated accurately between 1 ms ECU ticks.

Two loops, as in the paper: ``full_state`` (section 3: the controller sees the true states and theta;
figures 4-5) and ``observer`` (section 4: the ECU sees only wheel speed; figures 6-8).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from dbc.codec import Codec
from dbc.errors import ConfigError, SimulationError
from dbc.jit import kernel
from ecu import firmware as fwm
from ecu.calibration import Calibration, ControllerCalibration
from ecu.controller import control_law
from ecu.firmware import OUT, Firmware, firmware_tick, power_up, quantize
from ecu.observer import model_rates
from ecu.slip_table import slip_lookup
from ecu.supervisor import SupervisorLimits, supervise_code
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import Plant, initial_state, plant_advance
from vehicle_sim.road import PressureProfile, ThetaProfile, profile_slope, profile_value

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
    #: the whole loop as one numba-compiled call (the default); False runs the same source interpreted
    compiled: bool = True


#: The loop's record per tick, sampled at the tick (before the command of that tick is applied), by name.
COLUMNS = ("t", "z", "v", "x3", "distance", "theta", "omega", "pb", "sigma", "s_hat", "z_hat", "v_hat", "x3_hat",
           "theta_hat", "e_y", "nu_eq")
(C_T, C_Z, C_V, C_X3, C_DISTANCE, C_THETA, C_OMEGA, C_PB, C_SIGMA, C_S_HAT, C_Z_HAT, C_V_HAT, C_X3_HAT, C_THETA_HAT,
 C_E_Y, C_NU_EQ) = range(len(COLUMNS))

#: The loop's flat settings vector (``_settings``)
(L_DT, L_V_STOP, L_MAX_STEP, L_R, L_FULL_STATE, L_OBSERVER_X0, L_OX0_Z, L_OX0_V, L_OX0_X3, L_DRIVER, L_DRIVER_EVERY,
 L_QUANTIZE, L_Q_WHEEL, L_Q_DRIVER, L_Q_BRAKE) = range(15)
L_SIZE = 15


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

    @classmethod
    def of(cls, rows: np.ndarray) -> LoopResult:
        """From the loop's rows (``COLUMNS``), by name."""
        col = {name: rows[:, i] for i, name in enumerate(COLUMNS)}
        return cls(t=col["t"], x=rows[:, C_Z:C_DISTANCE + 1], theta=col["theta"], omega=col["omega"], pb=col["pb"],
                   sigma=col["sigma"], s_hat=col["s_hat"], x_hat=rows[:, C_Z_HAT:C_X3_HAT + 1],
                   theta_hat=col["theta_hat"], e_y=col["e_y"], nu_eq=col["nu_eq"])

    @property
    def slip(self) -> np.ndarray:
        v = self.x[:, 1]
        return np.where(v > 0, -self.x[:, 2] / np.where(v > 0, v, 1.0), 0.0)


def closed_loop(x, st, n_max: int, s, th_t, th_v, drv_t, drv_v, pp, p_obs, p_ctl, p_ecu, v_grid, theta_grid, padded,
                tick_out, rows) -> int:
    """The closed loop from the plant state x (updated in place) for up to n_max ticks: at each tick the wheel
    speed (quantized as the bus does, with ``s[L_QUANTIZE]``), the firmware's tick (or, with
    ``s[L_FULL_STATE]``, eq 30 on the true states and theta), the supervisor when there is a driver demand,
    then the plant over the tick. Rows (``COLUMNS``) go into ``rows``. Returns the number of rows, or
    -(rows + 1) if the plant's integrator failed after them. ``st`` is the firmware's state vector."""
    dt = s[L_DT]
    quant = s[L_QUANTIZE] != 0.0
    driver_every = int(s[L_DRIVER_EVERY])
    driver = 0.0
    for k in range(n_max):
        t = k * dt
        th = profile_value(t, th_t, th_v)
        omega = (x[1] + x[2]) / s[L_R]  # measured with the plant's true radius
        if quant:
            omega = quantize(omega, s[L_Q_WHEEL])
        if s[L_FULL_STATE] != 0.0:
            tgt, ds_dv, ds_dth = slip_lookup(x[1], th, v_grid, theta_grid, padded)
            dv = model_rates(x[0], x[1], x[2], 0.0, th, p_obs)[1]  # v' does not depend on Pb (eq 10)
            ds_dt = ds_dv * dv + ds_dth * profile_slope(t, th_t, th_v)
            pb, _, sig = control_law(x[0], x[1], x[2], th, tgt, ds_dt, p_ctl)
            s_hat, xh0, xh1, xh2, thh, ey, nueq = tgt, x[0], x[1], x[2], th, 0.0, 0.0
        else:
            if k == 0:
                power_up(st, omega, p_ecu[fwm.E_R], p_ecu[fwm.E_THETA_INIT])  # the firmware's own radius
                if s[L_OBSERVER_X0] != 0.0:
                    st[fwm.S_Z], st[fwm.S_V], st[fwm.S_X3] = s[L_OX0_Z], s[L_OX0_V], s[L_OX0_X3]
            firmware_tick(st, omega, dt if k else 0.0, p_obs, p_ctl, v_grid, theta_grid, padded, tick_out)
            pb = tick_out[fwm.O_PB_CONTROL]
            if s[L_DRIVER] != 0.0:
                if k % driver_every == 0:
                    driver = profile_value(t, drv_t, drv_v)
                    if quant:
                        driver = quantize(driver, s[L_Q_DRIVER])
                pb = supervise_code(True, True, driver, st[fwm.S_V], pb, p_ecu[fwm.E_DRIVER_THRESHOLD],
                                    p_ecu[fwm.E_V_MIN])[1]
                st[fwm.S_PB] = pb
            sig, s_hat = tick_out[fwm.O_SIGMA], tick_out[fwm.O_S_HAT]
            xh0, xh1, xh2, thh = st[fwm.S_Z], st[fwm.S_V], st[fwm.S_X3], st[fwm.S_THETA]
            ey, nueq = tick_out[fwm.O_E_Y], st[fwm.S_NU_EQ]
        pbq = quantize(pb, s[L_Q_BRAKE]) if quant else pb
        if s[L_FULL_STATE] == 0.0:
            st[fwm.S_PB] = pbq  # the observer's input is the command as its frame carries it, as in the ECU
        row = rows[k]
        row[C_T], row[C_Z], row[C_V], row[C_X3], row[C_DISTANCE] = t, x[0], x[1], x[2], x[3]
        row[C_THETA], row[C_OMEGA], row[C_PB], row[C_SIGMA], row[C_S_HAT] = th, omega, pb, sig, s_hat
        row[C_Z_HAT], row[C_V_HAT], row[C_X3_HAT], row[C_THETA_HAT] = xh0, xh1, xh2, thh
        row[C_E_Y], row[C_NU_EQ] = ey, nueq
        if x[1] < s[L_V_STOP] or k == n_max - 1:
            return k + 1
        if plant_advance(x, t, dt, pbq, th_t, th_v, s[L_MAX_STEP], pp)[1] < 0:
            return -(k + 2)
    return n_max


def _settings(cfg: LoopConfig) -> np.ndarray:
    """The loop's flat settings vector (L_* layout)."""
    s = np.zeros(L_SIZE)
    s[L_DT] = cfg.calibration.controller.tick  # the ECU tick is part of the firmware's calibration
    s[L_V_STOP], s[L_MAX_STEP], s[L_R] = cfg.v_stop, cfg.plant_max_step, cfg.plant.vehicle.r
    s[L_FULL_STATE] = cfg.mode == "full_state"
    if cfg.observer_x0 is not None:
        s[L_OBSERVER_X0] = 1.0
        s[L_OX0_Z], s[L_OX0_V], s[L_OX0_X3] = cfg.observer_x0
    if cfg.driver is not None:
        s[L_DRIVER] = 1.0
        s[L_DRIVER_EVERY] = cfg.codec.every("DriverBrakeDemand") if cfg.codec else 1
    s[L_DRIVER_EVERY] = max(s[L_DRIVER_EVERY], 1)
    if cfg.codec is not None:
        s[L_QUANTIZE] = 1.0
        for i, (msg, sig) in ((L_Q_WHEEL, ("WheelSpeedFront", "WheelSpeedFL")), (L_Q_DRIVER, ("DriverBrakeDemand",
                              "DriverPressure")), (L_Q_BRAKE, ("BrakeCommand", "BrakePressureCmd"))):
            signal = cfg.codec.db.get_message_by_name(msg).get_signal_by_name(sig)
            if signal.offset != 0 or signal.is_float:
                raise ConfigError(f"{msg}.{sig}: the closed loop quantizes unsigned scaled signals without offset")
            s[i] = signal.scale
    return s


def run_loop(cfg: LoopConfig) -> LoopResult:
    """Simulate the closed loop from t = 0 to t_end (or until v < v_stop)."""
    if cfg.mode not in ("full_state", "observer"):
        raise ConfigError(f"unknown loop mode {cfg.mode!r}")
    fw = Firmware(cfg.calibration, limits=cfg.limits)
    plant = Plant(cfg.plant, cfg.plant_max_step)
    n_max = int(round(cfg.t_end / cfg.calibration.controller.tick)) + 1
    x = initial_state(cfg.v0, cfg.vr0)
    rows = np.zeros((n_max, len(COLUMNS)))
    drv = cfg.driver or PressureProfile.constant(0.0)
    st = fw.new_state()
    p_obs, p_ctl, p_ecu, v_grid, theta_grid, padded = fw.params()
    n = kernel(closed_loop, cfg.compiled)(x, st, n_max, _settings(cfg), cfg.theta.times, cfg.theta.values,
                                          drv.times, drv.values, plant.pp, p_obs, p_ctl, p_ecu, v_grid, theta_grid,
                                          padded, np.zeros(len(OUT)), rows)
    if n < 0:
        k = -n - 1
        raise SimulationError(f"plant integrator did not converge in the tick from t = {rows[k - 1, C_T]:.4f} s "
                              f"(state {x}, pb {rows[k - 1, C_PB]} Pa)")
    return LoopResult.of(rows[:n])


def paper_controller(mode: LoopMode) -> ControllerCalibration:
    """The paper's gains: m1 = m2 = 5 with true states, 10 with the observer (sections 3 and 4)."""
    m = 5.0 if mode == "full_state" else 10.0
    return ControllerCalibration(m1=m, m2=m)
