"""The four-wheel car's closed loop in one process, no bus: the simulator's tick of the two-track car
(``vehicle_sim.tick.car_tick``, as the simulator on the bus runs it) and the four-wheel ECU's tick
(``ecu.firmware4.ecu_tick4``: the vehicle layer, the firmware on four wheels, the supervisor) with the firmware
bound into it, the whole stop one compiled call (``dbc.base.jit``).

Each tick the ECU gets the four wheel speeds the sensors measured (quantized as the bus does), the driver's demand
at its frame's cycle, the car's true speed (for the speed reference's error) and, for a firmware on true states
(``TRUTH``), each wheel's truth (``wheel_truth``); any other firmware sees NaN there, as on a bus. Its four
commands go to the four wheels while it is in ABS_ACTIVE, else the driver's pressure does.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from dbc.base.errors import ConfigError, SimulationError
from ecu.firmware import quantize
from ecu.firmware4 import EO4, WO, FirmwareKernel4, ecu_tick4
from ecu.interface import I_DRIVER_PB, I_DT, I_DTHETA, I_OMEGA, I_THETA, I_TICK, I_V, I_X3, I_Z, Firmware4, V
from ecu.scenario import ecu_firmware4
from ecu.supervisor import ABS_ACTIVE, WHEEL_FRESH
from tools.loop.closed_loop import L_DRIVER_EVERY, L_DT, L_Q_DRIVER, L_Q_WHEEL, L_QUANTIZE, L_V_STOP, LoopConfig
from tools.loop.closed_loop import _settings as loop_settings
from tools.loop.scenario import scenario_loop
from vehicle_sim import tick as vt
from vehicle_sim import two_track
from vehicle_sim.car_params import WHEELS
from vehicle_sim.road import PressureProfile, profile_value
from vehicle_sim.tick import car_tick, new_io, sim_params, sim_state, wheel_truth

#: The loop's record per tick besides the world's (``CarLoopResult``): time, the ECU's mode, its speed reference and
#: that reference's error against the true speed [m/s], then each wheel's command [Pa].
COLUMNS = ("t", "mode", "v_ref", "v_ref_error", *(f"pb_cmd_{w}" for w in WHEELS))
C_T, C_MODE, C_V_REF, C_V_REF_ERROR, C_PB_CMD = 0, 1, 2, 3, 4
N_COLUMNS = len(COLUMNS)


class CarLoopResult(NamedTuple):
    """One row per tick, sampled at the tick (before the commands of that tick are applied), by name."""

    rows: dict  #: ``COLUMNS`` by name, each (n,)
    world: dict  #: the simulator's state and its tick's outputs by name (``world_columns``), each (n,)
    signals: dict  #: the firmware's signals by name, each (n, 4): a column per wheel

    def __getitem__(self, name: str) -> np.ndarray:
        """A column of the rows or of the world by name."""
        return self.rows[name] if name in self.rows else self.world[name]


def car_closed_loop(
    sim, sim_in, sim_p, sim_out, noise, n_max: int, s, truth: bool, drv_t, drv_v, st, es, inp, veh, p_ecu, p_veh, p,
    sig, wo, eo, rows, world,
) -> int:  # fmt: skip
    """The car's closed loop from the simulator's state ``sim`` for up to n_max ticks (``s``: the loop's settings,
    ``tools.loop.closed_loop.SETTINGS``; ``noise`` (ticks, 4) [rad/s]; ``truth``: the firmware reads the wheels'
    true states): each tick the four-wheel ECU's tick on the four measured wheel speeds, then the simulator's with
    its commands. Rows (``COLUMNS``, then the firmware's
    signals, wheel after wheel) into ``rows``, the simulator's state at the tick and its tick's outputs into
    ``world``. Returns the number of rows, or -(rows + 1) if the car's integrator failed after them."""
    dt = s[L_DT]
    quant = s[L_QUANTIZE] != 0.0
    driver_every = int(s[L_DRIVER_EVERY])
    driver = 0.0
    n_sig = sig.shape[1]
    n_st = sim.size
    sim_in[vt.SI_ADVANCE] = 0.0
    for w in range(4):
        sim_in[vt.SI_NOISE + w] = noise[0, w]
    car_tick(sim, sim_in, sim_p, sim_out)  # the sensors' first measurement
    sim_in[vt.SI_ADVANCE] = 1.0
    for k in range(n_max):
        t = k * dt
        if k % driver_every == 0:
            driver = profile_value(t, drv_t, drv_v)
            if quant:
                driver = quantize(driver, s[L_Q_DRIVER])
        for w in range(4):
            omega = sim_out[vt.SO_OMEGA_MEASURED + w]
            if quant:
                omega = quantize(omega, s[L_Q_WHEEL])
            z = v = x3 = th = math.nan
            if truth:
                z, v, x3, th = wheel_truth(sim, sim_p, w)
            inp[w, I_TICK], inp[w, I_DT], inp[w, I_OMEGA], inp[w, I_DRIVER_PB] = k, dt if k else 0.0, omega, driver
            inp[w, I_Z], inp[w, I_V], inp[w, I_X3], inp[w, I_THETA], inp[w, I_DTHETA] = z, v, x3, th, 0.0
        veh[V.v_true] = sim[two_track.S_VX]
        ecu_tick4(st, es, inp, veh, True, WHEEL_FRESH, True, 0, p_ecu, p_veh, p, sig, wo, eo)
        row = rows[k]
        row[C_T], row[C_MODE], row[C_V_REF], row[C_V_REF_ERROR] = t, eo[EO4.mode], eo[EO4.v_ref], eo[EO4.v_ref_error]
        sim_in[vt.SI_T] = t
        for w in range(4):
            sim_in[vt.SI_COMMAND + w] = wo[WO.pb_cmd, w]
            sim_in[vt.SI_NOISE + w] = noise[k + 1, w]
            row[C_PB_CMD + w] = wo[WO.pb_cmd, w]
            for i in range(n_sig):
                row[N_COLUMNS + w * n_sig + i] = sig[w, i]
        sim_in[vt.SI_COMMAND_IN_FORCE] = 1.0 if eo[EO4.mode] == ABS_ACTIVE else 0.0
        sim_in[vt.SI_DRIVER] = profile_value(t, drv_t, drv_v)
        v = math.sqrt(sim[two_track.S_VX] ** 2 + sim[two_track.S_VY] ** 2)  # a spinning car's vx is not its speed
        for i in range(n_st):
            world[k, i] = sim[i]
        car_tick(sim, sim_in, sim_p, sim_out)
        for i in range(sim_out.size):
            world[k, n_st + i] = sim_out[i]
        if v < s[L_V_STOP] or k == n_max - 1:
            return k + 1
        if sim_out[vt.SO_NEWTON_ITERATIONS] < 0:
            return -(k + 2)
    return n_max


def world_columns(n_state: int) -> tuple[str, ...]:
    """The world's columns (``CarLoopResult.world``): the car's state (``two_track.STATE``, then the tick's own:
    ``tick_<i>``), then its tick's outputs (``vehicle_sim.tick.SIM_OUT``)."""
    own = tuple(f"tick_{i}" for i in range(two_track.N_STATES, n_state))
    return (*two_track.STATE, *own, *vt.SIM_OUT)


def scenario_car_loop(doc: dict[str, Any], origin: str, spec: str | None = None) -> tuple[LoopConfig, Firmware4]:
    """A car's scenario's closed loop as ``absim run`` plays it (``tools.loop.scenario.scenario_loop``) and its
    four-wheel firmware (``[ecu] firmware`` or ``spec``), flashed for the car ``[ecu.car]`` describes, as the ECU on
    the bus is (``ecu.scenario.ecu_firmware4``)."""
    cfg = scenario_loop(doc, origin)
    if cfg.car is None:
        raise ConfigError(f'{origin}: the four-wheel closed loop runs the car ([vehicle] model = "two-track")')
    return cfg, ecu_firmware4(doc, origin, spec)


def run_car_loop(cfg: LoopConfig, fw: Firmware4) -> CarLoopResult:
    """Simulate the car's closed loop from t = 0 to t_end (or until it is slower than v_stop)."""
    if cfg.car is None:
        raise ConfigError("the four-wheel closed loop needs a car (LoopConfig.car)")
    settings = loop_settings(cfg, fw)
    fk = FirmwareKernel4(fw, cfg.compiled, supervise=True, pb_step=_brake_step(cfg))
    dt = settings[L_DT]
    sim_p = sim_params(cfg.plant, cfg.actuator, cfg.sensor.teeth, cfg.theta, dt, two_track.MAX_STEP, cfg.car)
    sim = sim_state(cfg.v0, cfg.vr0, cfg.actuator, sim_p, cfg.car)
    sim_in, sim_out = new_io()
    n_max = int(round(cfg.t_end / dt)) + 1
    a = fk.new_state()
    n_sig = a.sig.shape[1]
    rows = np.zeros((n_max, N_COLUMNS + 4 * n_sig))
    names = world_columns(sim.size)
    world = np.zeros((n_max, len(names)))
    drv = cfg.driver or PressureProfile.constant(0.0)
    noise = cfg.sensor.noise_samples((n_max + 1) * 4).reshape(n_max + 1, 4)  # each tick measures its end
    n = fk.of(car_closed_loop)(
        sim,
        sim_in,
        sim_p,
        sim_out,
        noise,
        n_max,
        settings,
        fw.TRUTH,
        drv.times,
        drv.values,
        a.st,
        a.es,
        a.inp,
        a.veh,
        fk.p_ecu,
        fk.p_veh,
        fk.p,
        a.sig,
        a.wo,
        a.eo,
        rows,
        world,
    )
    if n < 0:
        k = -n - 1
        raise SimulationError(
            f"two-track integrator did not converge in the tick from t = {rows[k - 1, C_T]:.4f} s "
            f"(state {sim[: two_track.N_STATES]})"
        )
    rows = rows[:n]
    signals = {
        name: np.column_stack([rows[:, N_COLUMNS + w * n_sig + i] for w in range(4)])
        for i, name in enumerate(fw.SIGNALS)
    }
    return CarLoopResult(
        rows={name: rows[:, i] for i, name in enumerate(COLUMNS)},
        world={name: world[:n, i] for i, name in enumerate(names)},
        signals=signals,
    )


def _brake_step(cfg: LoopConfig) -> float:
    """The resolution of the four commands' signals [Pa] (0: no codec, not quantized)."""
    if cfg.codec is None:
        return 0.0
    msg = cfg.codec.db.get_message_by_name("WheelBrakeCommand")
    return msg.get_signal_by_name("BrakePressureFL").scale
