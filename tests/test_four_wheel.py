"""The four-wheel firmware interface: a single-wheel firmware runs on each wheel through PerWheel unchanged (a user's
docs/examples/bang_bang.py and the built-ins), the paper's observer SMC on four wheels has four observers that
each find their own road, and the four-wheel tick compiled is the interpreted one."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dbc.base.errors import ConfigError
from ecu.calibration import Calibration, VehicleCalibration
from ecu.firmware import EO_MODE, EO_PB_CMD, FirmwareKernel, ecu_tick
from ecu.firmware4 import EO4, WO, FirmwareKernel4, ecu_tick4
from ecu.four_wheel import PerWheel, WheelModels, load_firmware4, wheel_calibrations
from ecu.interface import BUILTIN, I_DRIVER_PB, I_DT, I_OMEGA, I_TICK, Firmware4, V, load_firmware
from ecu.supervisor import ABS_ACTIVE, WHEEL_FRESH, SupervisorLimits
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import Plant, initial_state
from vehicle_sim.road import ThetaProfile

BANG_BANG = str(Path(__file__).parents[1] / "docs" / "examples" / "bang_bang.py") + ":BangBang"
#: a car's four wheels as the ECU is flashed with them: front heavier, front brakes stronger
CAR = WheelModels(load=(4600.0, 4600.0, 3300.0, 3300.0), kb=(0.95, 0.95, 0.6, 0.6), J=(2.6,) * 4, r=(0.323,) * 4)
OFF = VehicleCalibration(reference=False, select_low_rear=False, yaw_limiter=False)
DT = 1e-3
DRIVER = 5000.0  #: [Pa], the scenarios' demand (the paper's brake gain)


def wheel_speeds(n: int) -> np.ndarray:
    """n ticks of four wheel speeds [rad/s]: a car slowing at 6 m/s^2, FL nearly locking from 0.2 s, FR cycling, RR
    the fastest throughout, at 5 % slip."""
    t = np.arange(n) * DT
    v = 25.0 - 6.0 * t
    slip = np.stack(
        [np.clip(0.05 + (t - 0.2) * 5, 0.05, 0.9), 0.1 + 0.04 * np.sin(20 * t), 0.08 + 0 * t, 0.05 + 0 * t], 1
    )
    return v[:, None] * (1 - slip) / 0.323


def run4(fw4, omegas, compiled=False, v_true=None) -> tuple[np.ndarray, np.ndarray]:
    """The four-wheel tick over the rows of omegas: (commands sent, ticks x 4; the car's outputs, ticks x eo)."""
    k4 = FirmwareKernel4(fw4, compiled=compiled)
    a = k4.new_state()
    tick = k4.of(ecu_tick4)
    cmds, eos = [], []
    for k, row in enumerate(omegas):
        a.inp[:, I_TICK], a.inp[:, I_DT], a.inp[:, I_OMEGA], a.inp[:, I_DRIVER_PB] = k, DT if k else 0.0, row, DRIVER
        a.veh[V.v_true] = math.nan if v_true is None else v_true[k]
        tick(a.st, a.es, a.inp, a.veh, True, WHEEL_FRESH, True, 0, k4.p_ecu, k4.p_veh, k4.p, a.sig, a.wo, a.eo)
        cmds.append(a.wo[WO.pb_cmd].copy())
        eos.append(a.eo.copy())
    return np.array(cmds), np.array(eos)


def run1(fw, omegas) -> np.ndarray:
    """The quarter car's tick on one wheel's speeds: the commands sent."""
    k1 = FirmwareKernel(fw, compiled=False)
    st, es, inp, sig, eo = k1.new_state()
    tick = k1.of(ecu_tick)
    out = []
    for k, omega in enumerate(omegas):
        inp[I_TICK], inp[I_DT], inp[I_OMEGA], inp[I_DRIVER_PB] = k, DT if k else 0.0, omega, DRIVER
        tick(st, es, inp, True, WHEEL_FRESH, True, 0, k1.p_ecu, k1.p, sig, eo)
        assert eo[EO_MODE] == ABS_ACTIVE
        out.append(eo[EO_PB_CMD])
    return np.array(out)


@pytest.mark.parametrize("spec", [BANG_BANG, "rule-based", "slip-pi", "peak-seeking"])
def test_a_single_wheel_firmware_runs_on_each_wheel_unchanged(spec):
    """Without the vehicle layer, each wheel's commands are exactly what the quarter car's tick gives that firmware
    on that wheel's speeds alone, with that wheel's calibration."""
    omegas = wheel_speeds(600)
    cals = wheel_calibrations(Calibration(), CAR)
    fw4 = load_firmware4(spec, cals, SupervisorLimits(), OFF)
    assert isinstance(fw4, PerWheel) and len({id(fw) for fw in fw4.wheels}) == 4
    cmds, eos = run4(fw4, omegas)
    assert (eos[:, EO4.mode] == ABS_ACTIVE).all()
    for w in range(4):
        alone = run1(load_firmware(spec, cals[w], SupervisorLimits()), omegas[:, w])
        np.testing.assert_array_equal(cmds[:, w], alone, err_msg=f"wheel {w}")
    assert (cmds[:, 0] < cmds[:, 2] - 1000).any()  # the front-left wheel's lock is dumped, the rolling rear wheel not


def test_each_wheel_is_flashed_with_its_own_model_unless_the_scenario_sets_it():
    cals = wheel_calibrations(Calibration(), CAR)
    assert cals[0].model.Fn == pytest.approx(4600.0) and cals[3].model.Fn == pytest.approx(3300.0)
    assert (cals[0].model.kb, cals[2].model.kb) == (0.95, 0.6)
    fixed = wheel_calibrations(Calibration(), CAR, given=("kb",))
    assert {c.model.kb for c in fixed} == {Calibration().model.kb}  # [ecu.model] kb: all four, mis-calibrated


def test_the_vehicle_layer_acts_on_every_firmware_and_the_reference_is_recorded_with_its_error():
    omegas = wheel_speeds(600)
    v_true = 25.0 - 6.0 * np.arange(600) * DT
    fw4 = load_firmware4(BANG_BANG, wheel_calibrations(Calibration(), CAR), SupervisorLimits(), VehicleCalibration())
    cmds, eos = run4(fw4, omegas, v_true=v_true)
    np.testing.assert_array_equal(cmds[:, 2], cmds[:, 3])  # select-low: one command on the rear axle
    np.testing.assert_allclose(eos[:, EO4.v_ref], 0.95 * v_true, rtol=1e-12)  # RR confirms it every tick
    np.testing.assert_allclose(eos[:, EO4.v_ref_error], -0.05 * v_true, rtol=1e-9)


def split_mu_stop(fw4: Firmware4, compiled: bool, t_end: float = 0.8) -> dict[str, np.ndarray]:
    """Four independent quarter-car wheels (the paper's plant; no load transfer, the test is the ECU's) on a
    split-mu road: left dry (theta 1), right icy (theta 4), each driven by its wheel's command in ABS_ACTIVE."""
    roads = [ThetaProfile.parse(th) for th in ("0:1", "0:4", "0:1", "0:4")]
    plants = [Plant(PlantParams()) for _ in range(4)]
    x = [initial_state(25.0) for _ in range(4)]
    k4 = FirmwareKernel4(fw4, compiled=compiled, pb_step=0.01)
    a = k4.new_state()
    tick = k4.of(ecu_tick4)
    r = PlantParams().vehicle.r
    rows = {"theta_hat": [], "pb": [], "control": [], "yaw_limited": []}
    theta_col = fw4.SIGNALS.index("theta_hat")
    pb = np.zeros(4)
    for k in range(int(t_end / DT)):
        a.inp[:, I_TICK], a.inp[:, I_DT], a.inp[:, I_DRIVER_PB] = k, DT if k else 0.0, DRIVER
        a.inp[:, I_OMEGA] = [(xi[1] + xi[2]) / r for xi in x]
        tick(a.st, a.es, a.inp, a.veh, True, WHEEL_FRESH, True, 0, k4.p_ecu, k4.p_veh, k4.p, a.sig, a.wo, a.eo)
        pb = a.wo[WO.pb_cmd].copy() if a.eo[EO4.mode] == ABS_ACTIVE else np.full(4, DRIVER)
        x = [plants[w].advance(x[w], k * DT, DT, pb[w], roads[w])[0] for w in range(4)]
        rows["theta_hat"].append(a.sig[:, theta_col].copy())
        rows["pb"].append(pb)
        rows["control"].append(a.wo[WO.pb_control].copy())
        rows["yaw_limited"].append(a.wo[WO.yaw_limited].copy())
    return {name: np.array(v) for name, v in rows.items()}


def test_the_papers_observer_smc_on_four_wheels_has_four_observers_that_each_find_their_road():
    fw4 = load_firmware4("observer-smc", [Calibration()] * 4, SupervisorLimits(), OFF)
    run = split_mu_stop(fw4, compiled=True)
    theta = run["theta_hat"][-1]
    assert theta[0] < 1.6 and theta[2] < 1.6  # dry on the left
    assert theta[1] > 3.0 and theta[3] > 3.0  # icy on the right
    assert run["pb"][-1, 0] > 2 * run["pb"][-1, 1]  # the dry wheel brakes harder


def test_the_four_wheel_tick_compiled_is_the_interpreted_one_bit_for_bit():
    fw4 = load_firmware4(
        "observer-smc", wheel_calibrations(Calibration(), CAR), SupervisorLimits(), VehicleCalibration()
    )
    fast, slow = split_mu_stop(fw4, True, 0.3), split_mu_stop(fw4, False, 0.3)
    for name in fast:
        np.testing.assert_array_equal(fast[name], slow[name], err_msg=name)


def test_a_four_wheel_firmware_on_a_quarter_car_is_one_line_saying_so(tmp_path):
    path = tmp_path / "car_fw.py"
    path.write_text(
        "from ecu.interface import Firmware4\n"
        "def step4(st, inp, veh, p, sig, cmd):\n    cmd[:] = inp[:, 3]\n"
        "class Car(Firmware4):\n    step4 = staticmethod(step4)\n"
    )
    with pytest.raises(ConfigError, match=r"Car is a four-wheel firmware: the quarter car .* runs a single-wheel one"):
        load_firmware(f"{path}:Car", Calibration(), SupervisorLimits())
    fw4 = load_firmware4(f"{path}:Car", [Calibration()] * 4, SupervisorLimits(), VehicleCalibration())
    assert type(fw4).__name__ == "Car"
    cmds, _ = run4(fw4, wheel_speeds(50))
    assert (cmds[-1] == DRIVER).all()  # the driver's demand through its own step, on all four


def test_every_built_in_firmware_loads_on_four_wheels():
    for name in BUILTIN:
        fw4 = load_firmware4(name, [Calibration()] * 4, SupervisorLimits(), VehicleCalibration())
        assert fw4.new_state().shape[0] == 4 and fw4.name == load_firmware(name, Calibration(), SupervisorLimits()).name


def test_on_split_mu_the_yaw_limiter_holds_the_dry_front_wheel_back_while_the_icy_one_is_in_control():
    """The paper's firmware on four wheels, dry left and icy right: with the limiter the dry front wheel's command
    stays within the allowance above the icy one's (yaw_free, growing at yaw_rate from the first tick a front wheel
    is in control); without it the dry wheel takes what its own firmware asks at once."""
    cals, vehicle = [Calibration()] * 4, VehicleCalibration()
    on = split_mu_stop(load_firmware4("observer-smc", cals, SupervisorLimits(), vehicle), True, 0.4)
    off = split_mu_stop(
        load_firmware4("observer-smc", cals, SupervisorLimits(), VehicleCalibration(yaw_limiter=False)), True, 0.4
    )
    limited = on["yaw_limited"][:, 0] != 0
    assert limited.any() and not on["yaw_limited"][:, 1].any()  # the dry (left) front wheel only
    k0 = int(np.flatnonzero((on["control"][:, :2] < DRIVER).any(axis=1))[0])  # a front wheel first in control
    k = np.flatnonzero(limited)
    allow = vehicle.yaw_free + vehicle.yaw_rate * DT * (k - k0)
    assert np.allclose(on["pb"][k, 0], on["pb"][k, 1] + allow, atol=0.01)  # at the bound (0.01 Pa grid)
    assert on["pb"][50, 0] < off["pb"][50, 0] - 200  # 50 ms in: held back
