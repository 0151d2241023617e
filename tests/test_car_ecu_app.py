"""A car's ECU between frames (ecu.car_app): four wheel speeds in on WheelSpeedFront and WheelSpeedRear, four
pressures out on WheelBrakeCommand, through the real codec (E2E, SecOC keys of the run), in simulated time; the
plant is four of the paper's quarter cars, one per wheel, on a split-mu road."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from dbc import secoc
from dbc.base.errors import ConfigError
from dbc.codec import Codec
from dbc.messages import COMMAND, SECURED, WHEEL_PRESSURES, BrakeMode, FaultFlag, wrong_command
from ecu.calibration import Calibration, VehicleCalibration
from ecu.car_app import CarEcuApp
from ecu.diag import dtc
from ecu.diag.service import Diagnostics
from ecu.four_wheel import load_firmware4
from ecu.scenario import bus_firmware4, ecu_firmware
from ecu.supervisor import SupervisorLimits
from vehicle_sim.params import PlantParams
from vehicle_sim.plant import Plant, initial_state
from vehicle_sim.road import ThetaProfile

MS = 1_000_000
DRIVER = 5000.0  #: [Pa]
KEYS = secoc.Keys.generate(SECURED)
R = PlantParams().vehicle.r


class CarBench:
    """A four-wheel simulator stand-in: its own codec's frames, Rear then Front of each tick, decoded by the ECU."""

    def __init__(
        self, firmware: str = "observer-smc", vehicle: VehicleCalibration | None = None, compiled: bool = True
    ) -> None:
        self.tx, self.rx = Codec.from_file(keys=KEYS), Codec.from_file(keys=KEYS)
        fw = load_firmware4(firmware, [Calibration()] * 4, SupervisorLimits(), vehicle or VehicleCalibration())
        self.ecu = CarEcuApp(fw, Codec.from_file(tick_s=1e-3, keys=KEYS), compiled=compiled)
        self.log: list[can.Message] = []  #: every frame both sides sent, stamped, as a logger on the bus saw them

    def frames(self, k: int, omegas, driver: float = DRIVER, rear_tick: int | None = None) -> list[can.Message]:
        out = [self.tx.encode("DriverBrakeDemand", {"DriverPressure": driver})] if k % 10 == 0 else []
        fl, fr, rl, rr = omegas
        rear_tick = k if rear_tick is None else rear_tick
        out.append(self.tx.encode("WheelSpeedRear", {"WheelSpeedRL": rl, "WheelSpeedRR": rr}, tick=rear_tick))
        out.append(self.tx.encode("WheelSpeedFront", {"WheelSpeedFL": fl, "WheelSpeedFR": fr}, tick=k))
        return out

    def tick(self, k: int, frames: list[can.Message]) -> dict:
        for f in frames:
            self.ecu.receive(f, k * MS)
        out = self.ecu.step(k * MS)
        for j, f in enumerate([*frames, *out]):
            f.timestamp, f.channel = 1.7e9 + k * 1e-3 + j * 1e-5, 0
            self.log.append(f)
        assert out[-1].arbitration_id == 0x111 and out[-1].dlc == 32, "WheelBrakeCommand closes every answer"
        d = self.rx.decode(out[-1], k * MS)
        assert d is not None and d.name == "WheelBrakeCommand"
        return {**d.signals, "Tick": d.tick}


def split_mu(bench: CarBench, ticks: int, service: Diagnostics | None = None) -> list[dict]:
    roads = [ThetaProfile.parse(th) for th in ("0:1", "0:4", "0:1", "0:4")]  # left dry, right icy
    plants = [Plant(PlantParams()) for _ in range(4)]
    x = [initial_state(25.0) for _ in range(4)]
    answers = []
    for k in range(ticks):
        omegas = [(xi[1] + xi[2]) / R for xi in x]
        cmd = bench.tick(k, bench.frames(k, omegas))
        if service is not None:
            service.at_tick(k * MS, 0.0, False)
        pb = [cmd[name] if cmd["BrakeMode"] == BrakeMode.ABS_ACTIVE else DRIVER for name in WHEEL_PRESSURES]
        x = [plants[w].advance(x[w], k * 1e-3, 1e-3, min(pb[w], DRIVER), roads[w])[0] for w in range(4)]
        answers.append({**cmd, "omegas": omegas})
    return answers


@pytest.fixture(scope="module")
def split_mu_stop() -> tuple[CarBench, list[dict]]:
    """600 ms of the split-mu stop, once for the tests that read it, with the ECU's diagnostics sampling it."""
    bench = CarBench()
    bench.diag = Diagnostics(bench.ecu, None)
    return bench, split_mu(bench, 600, bench.diag)


def test_the_diagnostics_read_the_cars_live_values_and_confirm_no_fault_on_a_clean_split_mu_stop(split_mu_stop):
    """The live values (ReadDataByIdentifier's) are the car's: the speed reference and the front left wheel's
    signals, not NaN; the front wheels differ, and no DTC has failed."""
    bench, answers = split_mu_stop
    live = bench.diag.live
    assert all(math.isfinite(live[k]) for k in ("v_hat", "theta_hat", "slip", "pb_cmd"))
    assert live["v_hat"] == pytest.approx(bench.ecu.last.v_ref) and live["pb_cmd"] == bench.ecu.last.pb_cmd_fl
    assert bench.ecu.in_abs_control(599 * MS)  # the stop is in ABS control to its end
    failed = dtc.TEST_FAILED | dtc.PENDING | dtc.CONFIRMED
    assert not any(rec.status & failed for rec in bench.diag.memory.records.values()), bench.diag.memory.records


def test_a_split_mu_stop_gets_four_pressures_through_the_bus_and_the_front_wheels_differ_without_a_fault(
    split_mu_stop,
):
    bench, answers = split_mu_stop
    assert all(a["Tick"] == k and a["BrakeMode"] == BrakeMode.ABS_ACTIVE for k, a in enumerate(answers))
    last = answers[-1]
    # the dry front wheel brakes harder, by up to the yaw limiter's allowance (100 Pa + 500 Pa/s: 400 Pa at 0.6 s)
    assert last["BrakePressureFR"] + 300 < last["BrakePressureFL"] <= last["BrakePressureFR"] + 400.01
    assert all(a["BrakePressureRL"] == a["BrakePressureRR"] for a in answers)  # select-low on the rear axle
    # the front wheels disagree by far more than the quarter car's plausibility allows, and no fault is raised
    assert max(abs(a["omegas"][0] - a["omegas"][1]) for a in answers) > 5.0
    assert bench.ecu.faults & ~int(FaultFlag.BAD_CRC) == 0 and not bench.ecu.axles[0].implausible
    rec = bench.ecu.last
    assert rec.theta_hat_fl < 1.6 < 3.0 < rec.theta_hat_fr  # each wheel's own observer finds its own road
    assert rec.v_ref == pytest.approx(max(answers[-1]["omegas"]) * R, rel=0.05)
    assert rec.pb_cmd_fl == last["BrakePressureFL"] and rec.omega_rr == pytest.approx(
        answers[-1]["omegas"][3], abs=0.0025
    )  # 0.005 rad/s on the wire
    assert bench.ecu.entities["fr/theta_hat"] == "theta_hat_fr"


def test_rear_wheel_speeds_of_another_tick_are_no_sample_and_the_driver_gets_the_brake():
    bench = CarBench()
    omegas = [90.0] * 4
    for k in range(20):
        bench.tick(k, bench.frames(k, omegas))
    cmd = bench.tick(20, bench.frames(20, omegas, rear_tick=19))
    assert cmd["BrakeMode"] == BrakeMode.FAULT
    assert all(cmd[name] == DRIVER for name in WHEEL_PRESSURES)
    assert bench.ecu.faults & FaultFlag.WHEEL_SPEED_TIMEOUT
    assert bench.tick(21, bench.frames(21, omegas))["BrakeMode"] == BrakeMode.ABS_ACTIVE


def test_a_stuck_sensor_is_caught_where_its_axle_is_not_in_control():
    """The driver not braking: no wheel is in control, so the rear axle's check runs and a rear-right sensor stuck
    at 0 raises the implausible fault after the debounce."""
    bench = CarBench("no-abs")
    for k in range(10):
        bench.tick(k, bench.frames(k, [90.0, 90.0, 90.0, 0.0], driver=0.0))
    assert bench.ecu.axles[1].implausible and not bench.ecu.axles[0].implausible
    assert bench.ecu.faults & FaultFlag.WHEEL_SPEED_IMPLAUSIBLE
    assert any("rear wheel speeds implausible" in text for _, _, text in bench.ecu.events)


#: A firmware that releases its wheel, but asks for twice the driver's demand on every sixth tick, as the observer
#: SMC does now and then on a wheel it just released (the split-mu stop's locked rear-left wheel); from ``RELEASE``
#: ticks on it asks for the driver's demand: the wheel out of control.
PULSING = """
from ecu.interface import I_DRIVER_PB, I_TICK, Firmware

RELEASE = {release}


def start(st, inp, p):
    st[0] = 0.0


def step(st, inp, p, out):
    k = int(inp[I_TICK])
    out[0] = 0.0
    if k >= RELEASE:
        return inp[I_DRIVER_PB]
    return 2.0 * inp[I_DRIVER_PB] if k % 6 == 5 else 0.0


class Pulsing(Firmware):
    STATE = ("unused",)
    SIGNALS = ("unused",)
    start = staticmethod(start)
    step = staticmethod(step)
"""


def test_a_command_above_the_demand_for_a_tick_does_not_end_the_axles_control_and_raise_a_fault(tmp_path):
    """A locked rear-left wheel beside a turning rear-right one, both rear wheels released by their firmware but
    for one tick in six above the driver's demand: the rear axle is in control all along and no fault is raised
    (the split-mu stop on the bus gave the driver the brake at 2.03 s so). Once the firmware leaves the wheels at
    the driver's demand the hold runs out and the same sensors are implausible after the debounce."""
    release = 60
    source = tmp_path / "pulsing.py"
    source.write_text(PULSING.format(release=release))
    bench = CarBench(f"{source}:Pulsing", compiled=False)
    omegas = [90.0, 90.0, 0.0, 90.0]
    modes = [bench.tick(k, bench.frames(k, omegas))["BrakeMode"] for k in range(release)]
    assert modes[1:] == [BrakeMode.ABS_ACTIVE] * (release - 1)
    assert not bench.ecu.faults & FaultFlag.WHEEL_SPEED_IMPLAUSIBLE and not bench.ecu.axles[1].implausible
    hold = int(bench.ecu.axles[1].limits.control_hold_s * 1000)
    for k in range(release, release + hold):
        bench.tick(k, bench.frames(k, omegas))
    assert not bench.ecu.axles[1].implausible  # still inside the hold
    for k in range(release + hold, release + hold + 5):
        bench.tick(k, bench.frames(k, omegas))
    assert bench.ecu.axles[1].implausible and bench.ecu.faults & FaultFlag.WHEEL_SPEED_IMPLAUSIBLE


def test_a_node_that_hears_the_other_models_command_says_which_and_the_scenario_refuses_the_mismatch():
    line = wrong_command("quarter-car", COMMAND["two-track"])
    assert line is not None and "WheelBrakeCommand, a two-track ECU's command" in line and "quarter-car" in line
    assert "BrakeCommand, a quarter-car ECU's" in wrong_command("two-track", "BrakeCommand")
    assert wrong_command("two-track", "WheelBrakeCommand") is None and wrong_command("quarter-car", "EcuStatus") is None
    with pytest.raises(ConfigError, match=r"s.toml \[ecu.vehicle\]: a four-wheel car's ECU's"):
        ecu_firmware({"ecu": {"vehicle": {"yaw_limiter": False}}}, "s.toml")
    fw = bus_firmware4({"ecu": {"car": {"kb_front": 1.0}, "vehicle": {"yaw_limiter": False}}}, "s.toml")
    assert fw.calibrations[0].model.kb == 1.0 and fw.calibrations[2].model.kb == 0.34 and not fw.vehicle.yaw_limiter
    with pytest.raises(ConfigError, match=r"s.toml \[ecu.car\]: .*wheelbase"):
        bus_firmware4({"ecu": {"car": {"wheelbase": 0.0}}}, "s.toml")
    assert math.isclose(sum(c.model.Fn for c in fw.calibrations), 1701.0 * 9.81)  # the static loads sum to m g


def test_the_ecus_car_is_the_default_car():
    car_params = pytest.importorskip("vehicle_sim.car_params")  # the car's data, on branch car until it lands
    from ecu.calibration import CarCalibration

    car = car_params.CarParams()
    for name in CarCalibration.__dataclass_fields__:
        assert getattr(CarCalibration(), name) == getattr(car, name), name
    assert np.isfinite(car.mass)


def test_the_ecu_process_on_a_car_scenario_answers_four_wheels_on_the_default_bus(tmp_path):
    """``python -m ecu --scenario`` of a two-track scenario on the default bus: WheelBrakeCommand answers each tick,
    its pressures in its trace and its entities per wheel, read back from ecu_trace.csv."""
    import signal

    from dbc.node.runtime import read_trace
    from tests.conftest import ecu_process
    from tests.support.runs import KEYS as TEST_KEYS
    from tests.support.runs import rrd_series

    scenario = tmp_path / "car.toml"
    scenario.write_text('[vehicle]\nmodel = "two-track"\n\n[ecu]\nfirmware = "peak-seeking"\n')
    # interpreted: the same source, without a first compile of the car's tick in the process (the in-process tests
    # run it compiled)
    with ecu_process(tmp_path, "--scenario", str(scenario), "--interpreted") as (bus, out, ecu):
        tx = Codec.from_file(keys=TEST_KEYS)
        answers = {}
        for k in range(30):
            if k % 10 == 0:
                bus.send(tx.encode("DriverBrakeDemand", {"DriverPressure": DRIVER}))
            bus.send(tx.encode("WheelSpeedRear", {"WheelSpeedRL": 90.0, "WheelSpeedRR": 89.0}, tick=k))
            bus.send(tx.encode("WheelSpeedFront", {"WheelSpeedFL": 92.0 - 0.02 * k, "WheelSpeedFR": 91.0}, tick=k))
            while k not in answers:
                m = bus.recv(10.0)
                assert m is not None, f"no answer to tick {k}"
                assert m.arbitration_id != 0x110, "a car's ECU never sends the quarter car's BrakeCommand"
                if m.arbitration_id == 0x111:
                    d = tx.db.decode_message(m.arbitration_id, m.data, decode_choices=False)
                    answers[d["Tick"]] = d
        ecu.send_signal(signal.SIGTERM)
        assert ecu.wait(10) == 0, ecu.stdout.read()
    assert all(answers[k]["BrakeMode"] == BrakeMode.ABS_ACTIVE for k in range(30))
    tr = read_trace(out / "ecu_trace.csv")
    assert {"omega_fl", "omega_rr", "v_ref", "pb_cmd_fl", "pb_cmd_rr", "theta_hat_fr"} <= set(tr)
    by_tick = dict(zip(tr["sim_tick"].astype(int), tr["pb_cmd_rl"], strict=True))
    assert all(by_tick[k] == pytest.approx(answers[k]["BrakePressureRL"], abs=0.005) for k in range(30))
    assert tr["omega_rr"][-1] == pytest.approx(89.0, abs=0.005) and tr["v_ref"][-1] == pytest.approx(92.0 * R, rel=0.01)
    tick, _, pb_rl = rrd_series(out / "ecu.rrd", "/ecu/rl/pb_cmd")  # the recording, per wheel, read back
    assert dict(zip(tick.astype(int), pb_rl, strict=True))[29] == pytest.approx(
        answers[29]["BrakePressureRL"], abs=0.005
    )


CAR_MAP = """
[wheel_speed.fl]
message = "WheelSpeedFront"
signal = "WheelSpeedFL"
unit = "rad/s"
[wheel_speed.fr]
message = "WheelSpeedFront"
signal = "WheelSpeedFR"
unit = "rad/s"
[wheel_speed.rl]
message = "WheelSpeedRear"
signal = "WheelSpeedRL"
unit = "rad/s"
[wheel_speed.rr]
message = "WheelSpeedRear"
signal = "WheelSpeedRR"
unit = "rad/s"
[brake_pressure.fl]
message = "WheelBrakeCommand"
signal = "BrakePressureFL"
unit = "Pa"
gain = 1.0
[brake_pressure.fr]
message = "WheelBrakeCommand"
signal = "BrakePressureFR"
unit = "Pa"
gain = 1.0
[brake_pressure.rl]
message = "WheelBrakeCommand"
signal = "BrakePressureRL"
unit = "Pa"
gain = 1.0
[brake_pressure.rr]
message = "WheelBrakeCommand"
signal = "BrakePressureRR"
unit = "Pa"
gain = 1.0
"""


def test_replay_reads_a_cars_four_wheels_where_its_signal_map_names_them(tmp_path, absim, split_mu_stop):
    """A car's log (the split-mu stop above, every frame of both sides, written by python-can) replayed with a map
    that names the four wheels: one observer per wheel, each finding its own road; its summary by wheel."""
    import json
    import subprocess

    from dbc.base.errors import ConfigError as MapError
    from tests.support.synthetic import write_log
    from tools.replay.signalmap import read_signal_map

    bench, _ = split_mu_stop
    log = tmp_path / "car.blf"
    write_log(str(log), bench.log)
    smap = tmp_path / "car-map.toml"
    smap.write_text(CAR_MAP)
    out = tmp_path / "replay"
    done = subprocess.run(
        [absim, "replay", str(log), "--signals", str(smap), "--out", str(out), "--no-rerun"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert [line.split(": ")[0] for line in done.stdout.splitlines() if "samples" in line] == [
        f"{log} ({w})" for w in ("fl", "fr", "rl", "rr")
    ]
    summary = json.loads((out / "summary.json").read_text())
    final = {w: s["final"]["theta_hat"] for w, s in summary["wheels"].items()}
    assert final["fl"] < 1.6 and final["rl"] < 1.6 and final["fr"] > 3.0 and final["rr"] > 3.0
    assert all(s["samples"] == 600 for s in summary["wheels"].values())
    assert (out / "fr" / "summary.json").exists()
    # a map naming some wheels only is one line naming the missing table
    smap.write_text(CAR_MAP.split("[wheel_speed.rr]")[0])
    with pytest.raises(MapError, match=r"car-map.toml \[wheel_speed\]: .* missing \[wheel_speed.rr\]"):
        read_signal_map(smap)


def test_a_hard_reset_powers_the_car_ecu_up_again():
    """UDS ECUReset (``EcuApp.restart``) on a car: the four wheels' state and the tick's as at power-up."""
    bench = CarBench()
    for k in range(20):
        bench.tick(k, bench.frames(k, [90.0, 89.0, 88.0, 87.0]))
    assert bench.ecu.arrays.es[0] == 1.0  # started
    bench.ecu.restart()
    fresh = bench.ecu.kernel.new_state()
    for now, new in zip(bench.ecu.arrays, fresh, strict=True):
        np.testing.assert_array_equal(now, new)
    assert bench.tick(20, bench.frames(20, [90.0, 89.0, 88.0, 87.0]))["BrakeMode"] == BrakeMode.ABS_ACTIVE
