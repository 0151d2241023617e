"""The closed loop in one process, no bus: the plant integrated accurately between ECU ticks, any firmware.

The firmware (``ecu.interface``) runs in the ECU's own tick (``ecu.firmware.ecu_tick``), bound into the loop
by ``dbc.base.jit``, so that the whole stop is one compiled call. The paper's two loops are two firmwares:
``full_state`` (section 3: the controller sees the true states and theta; figures 4-5) and ``observer``
(section 4: the ECU sees only wheel speed; figures 6-8); ``LoopConfig.firmware`` runs any other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from dbc.base.errors import ConfigError, SimulationError
from dbc.codec import Codec
from ecu.calibration import Calibration, ControllerCalibration
from ecu.firmware import EO_CLAMPED, EO_MODE, EO_PB_CMD, EO_PB_LIMITED, FirmwareKernel, ecu_tick, quantize
from ecu.firmwares.full_state_smc import FullStateSmc
from ecu.firmwares.observer_smc import PAPER_INITIAL_ESTIMATE, ObserverSmc, ObserverSmcTuning
from ecu.interface import I_DRIVER_PB, I_DT, I_DTHETA, I_OMEGA, I_THETA, I_TICK, I_V, I_X3, I_Z, Firmware
from ecu.supervisor import ABS_ACTIVE, CLAMP_NAMES, WHEEL_FRESH, SupervisorLimits
from vehicle_sim.actuator import ActuatorParams
from vehicle_sim.car_scenario import CarWorld
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import MAX_STEP, slip
from vehicle_sim.road import PressureProfile, ThetaProfile, profile_value
from vehicle_sim.sensor import SensorParams
from vehicle_sim.tick import (
    S_DISTANCE,
    S_Z,
    SI_ADVANCE,
    SI_COMMAND,
    SI_COMMAND_IN_FORCE,
    SI_DRIVER,
    SI_NOISE,
    SI_T,
    SO_NEWTON_ITERATIONS,
    SO_OMEGA_MEASURED,
    SO_PB_APPLIED,
    new_io,
    quarter_tick,
    sim_params,
    sim_state,
    sim_truth,
    sim_wheels,
)

LoopMode = Literal["full_state", "observer"]


@dataclass(frozen=True)
class LoopConfig:
    mode: LoopMode = "observer"
    t_end: float = 5.0  #: [s]
    v0: float = 30.0  #: initial speed [m/s]
    vr0: float = 0.0  #: initial relative velocity v - r omega [m/s]
    #: (z, v, r omega - v) the observer starts from; None starts it as the ECU does, from the first
    #: wheel speed: (0, r omega, 0)
    observer_x0: tuple[float, float, float] | None = PAPER_INITIAL_ESTIMATE
    v_stop: float = 0.5  #: the run ends when the vehicle is slower than this [m/s]
    theta: ThetaProfile = ThetaProfile.constant(1.0)
    plant: PlantParams = PlantParams()
    actuator: ActuatorParams = ActuatorParams()  #: the brake's hydraulics (off by default: Pb as commanded)
    calibration: Calibration = field(default_factory=Calibration)
    plant_max_step: float = MAX_STEP  #: [s]
    #: the driver's demand; with one, the loop runs the ECU's supervisor (mode, command <= demand) as
    #: ``ecu.app`` does, the demand sampled at its 10 ms cycle
    driver: PressureProfile | None = None
    limits: SupervisorLimits = SupervisorLimits()
    #: quantize wheel speed, driver demand and brake command through the DBC, as the bus does
    codec: Codec | None = None
    #: the whole loop as one numba-compiled call (the default); False runs the same source interpreted
    compiled: bool = True
    #: the firmware to run; None: the paper's for ``mode`` (``paper_firmware``), flashed with ``calibration``
    firmware: Firmware | None = None
    sensor: SensorParams = SensorParams()  #: the wheel-speed sensor (off by default: the speed itself)
    #: the four-wheel car (``plant`` and ``theta`` then unused), which runs in ``tools.loop.car_loop``; None: the
    #: quarter car
    car: CarWorld | None = None


#: The loop's record per tick, sampled at the tick (before the command of that tick is applied), by name; the
#: firmware's signals follow (``LoopResult.signals``).
COLUMNS = ("t", "z", "v", "x3", "distance", "theta", "omega", "pb", "pb_applied", "clamped")
C_T, C_Z, C_V, C_X3, C_DISTANCE, C_THETA, C_OMEGA, C_PB, C_PB_APPLIED, C_CLAMPED = range(len(COLUMNS))
N_COLUMNS = len(COLUMNS)  #: where the firmware's signals begin in a row
#: ``LoopResult``'s fields that stack several columns or signals; each other field is the column, else the firmware's
#: signal, of its own name (NaN where the firmware has none)
STACKED = {"x": ("z", "v", "x3", "distance"), "x_hat": ("z_hat", "v_hat", "x3_hat")}

#: The loop's flat settings vector (``_settings``): the tick [s], the speed that ends the run [m/s], whether there
#: is a driver's demand, its frame's period in ticks, whether to quantize as the bus does, and the resolutions of
#: the wheel speed's, the demand's and the command's signals
SETTINGS = ("dt", "v_stop", "driver", "driver_every", "quantize", "q_wheel", "q_driver", "q_brake")
L_DT, L_V_STOP, L_DRIVER, L_DRIVER_EVERY, L_QUANTIZE, L_Q_WHEEL, L_Q_DRIVER, L_Q_BRAKE = range(len(SETTINGS))


class LoopResult(NamedTuple):
    """One row per tick, sampled at the tick (before the command of that tick is applied)."""

    t: np.ndarray  #: [s]
    x: np.ndarray  #: (n, 4) plant state z [m], v [m/s], r omega - v [m/s], distance [m]
    theta: np.ndarray  #: true road condition [-]
    omega: np.ndarray  #: wheel speed as the ECU measured it [rad/s]
    pb: np.ndarray  #: brake command computed at the tick [Pa]
    pb_applied: np.ndarray  #: the pressure the brake applied over the tick (the actuator's output) [Pa]
    #: whether the ECU's tick clamped the firmware's command (``ecu.supervisor.CLAMP_*``), as on the bus
    clamped: np.ndarray
    signals: dict  #: the firmware's signals by name, each (n,)
    sigma: np.ndarray  #: switching function the controller used [m/s] (NaN where the firmware has none)
    s_hat: np.ndarray  #: target slip [-] (NaN where the firmware has none)
    x_hat: np.ndarray  #: (n, 3) estimates z, v, x3 (the true states with true states; NaN where none)
    theta_hat: np.ndarray  #: road estimate (the true theta with true states; NaN where none) [-]
    e_y: np.ndarray  #: observer output error [rad/s] (NaN without an observer)
    nu_eq: np.ndarray  #: low-pass injection [m/s] (NaN without an observer)

    @classmethod
    def of(cls, rows: np.ndarray, signals: tuple[str, ...]) -> LoopResult:
        """From the loop's rows (``COLUMNS``, then the firmware's ``signals``), each field by its name (``STACKED``)."""
        sig = {name: rows[:, N_COLUMNS + i] for i, name in enumerate(signals)}
        named = {**sig, **{name: rows[:, i] for i, name in enumerate(COLUMNS)}}
        nan = np.full(rows.shape[0], math.nan)
        fields = {
            f: np.column_stack([named.get(n, nan) for n in STACKED[f]]) if f in STACKED else named.get(f, nan)
            for f in cls._fields
            if f != "signals"
        }
        return cls(signals=sig, **fields)

    @property
    def commands_clamped(self) -> dict[str, int]:
        """The ticks whose command was clamped, by bound, as the ECU on the bus reports them (``ecu.json``)."""
        return {name: int(np.count_nonzero(self.clamped == c)) for c, name in CLAMP_NAMES.items()}

    @property
    def slip(self) -> np.ndarray:
        """The true longitudinal slip at each tick (eq 2) [-]."""
        return slip(self.x)


def closed_loop(
    st, es, inp, n_max: int, s, drv_t, drv_v, sim, sim_in, sim_p, sim_out, noise, p_ecu, p, sig, eo, rows
) -> int:
    """The closed loop from the simulator's state ``sim`` (``vehicle_sim.tick``, updated in place) for up to n_max
    ticks: at each tick the wheel speed the sensor measured (``noise`` [rad/s], (ticks, wheels), sample k on tick
    k; quantized as the bus does, with ``s[L_QUANTIZE]``), the ECU's tick with the firmware bound into it (the
    supervisor when there is a driver demand), then the simulator's tick (``quarter_tick``: the command applied through
    the actuator, the plant over the tick, the next measurement), as the simulator on the bus runs it. Rows
    (``COLUMNS``, then the firmware's signals) go into ``rows``. Returns the number of rows, or -(rows + 1) if the
    plant's integrator failed after them. ``st``, ``es``, ``inp``, ``sig``, ``eo``: the ECU
    tick's vectors (``ecu.firmware``); ``sim_in``, ``sim_p``, ``sim_out``: the simulator tick's."""
    dt = s[L_DT]
    quant = s[L_QUANTIZE] != 0.0
    driver_every = int(s[L_DRIVER_EVERY])
    driver = 0.0
    n_sig = rows.shape[1] - N_COLUMNS  # the firmware's signals (sig has one entry at least)
    wheels = noise.shape[1]
    sim_in[SI_ADVANCE] = 0.0
    for w in range(wheels):
        sim_in[SI_NOISE + w] = noise[0, w]
    quarter_tick(sim, sim_in, sim_p, sim_out)  # the sensor's first measurement
    sim_in[SI_ADVANCE] = 1.0
    for k in range(n_max):
        t = k * dt
        z, v, x3, d, th, dth = sim_truth(sim, t, sim_p)
        omega = sim_out[SO_OMEGA_MEASURED]  # the front left wheel's
        if quant:
            omega = quantize(omega, s[L_Q_WHEEL])
        if s[L_DRIVER] != 0.0 and k % driver_every == 0:
            driver = profile_value(t, drv_t, drv_v)
            if quant:
                driver = quantize(driver, s[L_Q_DRIVER])
        inp[I_TICK], inp[I_DT], inp[I_OMEGA], inp[I_DRIVER_PB] = k, dt if k else 0.0, omega, driver
        inp[I_Z], inp[I_V], inp[I_X3], inp[I_THETA] = z, v, x3, th
        inp[I_DTHETA] = dth
        ecu_tick(st, es, inp, True, WHEEL_FRESH, True, 0, p_ecu, p, sig, eo)
        # the simulator's tick as on the bus: the ECU's command in force in ABS_ACTIVE (on every wheel), the
        # driver's demand (the profile itself, not its frame) the cap, none without a driver
        sim_in[SI_T] = t
        for w in range(wheels):
            sim_in[SI_COMMAND + w] = eo[EO_PB_CMD]
            sim_in[SI_NOISE + w] = noise[k + 1, w]
        sim_in[SI_COMMAND_IN_FORCE] = 1.0 if eo[EO_MODE] == ABS_ACTIVE else 0.0
        sim_in[SI_DRIVER] = profile_value(t, drv_t, drv_v) if s[L_DRIVER] != 0.0 else math.inf
        quarter_tick(sim, sim_in, sim_p, sim_out)
        row = rows[k]
        row[C_T], row[C_Z], row[C_V], row[C_X3], row[C_DISTANCE] = t, z, v, x3, d
        row[C_THETA], row[C_OMEGA], row[C_PB], row[C_PB_APPLIED] = th, omega, eo[EO_PB_LIMITED], sim_out[SO_PB_APPLIED]
        row[C_CLAMPED] = eo[EO_CLAMPED]
        for i in range(n_sig):
            row[N_COLUMNS + i] = sig[i]
        if v < s[L_V_STOP] or k == n_max - 1:
            return k + 1  # the last row: the tick past it is not the loop's
        if sim_out[SO_NEWTON_ITERATIONS] < 0:
            return -(k + 2)
    return n_max


def _settings(cfg: LoopConfig, fw: Firmware) -> np.ndarray:
    """The loop's flat settings vector (``SETTINGS``, L_* layout)."""
    s = np.zeros(len(SETTINGS))
    s[L_DT] = fw.calibration.controller.tick  # the ECU tick is part of the firmware's calibration
    s[L_V_STOP] = cfg.v_stop
    if cfg.driver is not None:
        s[L_DRIVER] = 1.0
        s[L_DRIVER_EVERY] = cfg.codec.every("DriverBrakeDemand") if cfg.codec else 1
    s[L_DRIVER_EVERY] = max(s[L_DRIVER_EVERY], 1)
    if cfg.codec is not None:
        s[L_QUANTIZE] = 1.0
        for i, (msg, sig) in (
            (L_Q_WHEEL, ("WheelSpeedFront", "WheelSpeedFL")),
            (L_Q_DRIVER, ("DriverBrakeDemand", "DriverPressure")),
            (L_Q_BRAKE, ("BrakeCommand", "BrakePressureCmd")),
        ):
            signal = cfg.codec.db.get_message_by_name(msg).get_signal_by_name(sig)
            if signal.offset != 0 or signal.is_float:
                raise ConfigError(f"{msg}.{sig}: the closed loop quantizes unsigned scaled signals without offset")
            s[i] = signal.scale
    return s


def paper_firmware(cfg: LoopConfig) -> Firmware:
    """The paper's firmware for ``cfg.mode``: the SMC on true states, or the observer-based one starting from
    ``observer_x0``."""
    if cfg.mode == "full_state":
        return FullStateSmc(cfg.calibration, cfg.limits)
    return ObserverSmc(cfg.calibration, cfg.limits, ObserverSmcTuning(initial_estimate=cfg.observer_x0))


def run_loop(cfg: LoopConfig) -> LoopResult:
    """Simulate the closed loop from t = 0 to t_end (or until v < v_stop)."""
    if cfg.car is not None:
        raise ConfigError("the four-wheel car runs in its own closed loop (tools.loop.car_loop.run_car_loop)")
    if cfg.mode not in ("full_state", "observer"):
        raise ConfigError(f"unknown loop mode {cfg.mode!r}")
    fw = cfg.firmware if cfg.firmware is not None else paper_firmware(cfg)
    settings = _settings(cfg, fw)
    fk = FirmwareKernel(fw, cfg.compiled, supervise=cfg.driver is not None, pb_step=settings[L_Q_BRAKE])
    sim_p = sim_params(cfg.plant, cfg.actuator, cfg.sensor.teeth, cfg.theta, settings[L_DT], cfg.plant_max_step)
    sim = sim_state(cfg.v0, cfg.vr0, cfg.actuator, sim_p)
    sim_in, sim_out = new_io()
    n_max = int(round(cfg.t_end / settings[L_DT])) + 1
    rows = np.zeros((n_max, len(COLUMNS) + len(fw.SIGNALS)))
    wheels = sim_wheels(sim_p)
    drv = cfg.driver or PressureProfile.constant(0.0)
    st, es, inp, sig, eo = fk.new_state()
    n = fk.of(closed_loop)(
        st,
        es,
        inp,
        n_max,
        settings,
        drv.times,
        drv.values,
        sim,
        sim_in,
        sim_p,
        sim_out,
        # one past the last row: each tick measures its end
        cfg.sensor.noise_samples((n_max + 1) * wheels).reshape(n_max + 1, wheels),
        fk.p_ecu,
        fk.p,
        sig,
        eo,
        rows,
    )
    if n < 0:
        k = -n - 1
        raise SimulationError(
            f"plant integrator did not converge in the tick from t = {rows[k - 1, C_T]:.4f} s "
            f"(state {sim[S_Z : S_DISTANCE + 1]}, pb {rows[k - 1, C_PB]} Pa)"
        )
    return LoopResult.of(rows[:n], fw.SIGNALS)


def paper_controller(mode: LoopMode) -> ControllerCalibration:
    """The paper's gains: m1 = m2 = 5 with true states, 10 with the observer (sections 3 and 4)."""
    m = 5.0 if mode == "full_state" else 10.0
    return ControllerCalibration(m1=m, m2=m)
