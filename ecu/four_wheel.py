"""The four-wheel firmware interface: what ECU logic for a car gets each tick and gives back, and the adapter that
runs a single-wheel firmware (``ecu.interface``) on each wheel, unchanged.

A four-wheel firmware is a subclass of ``ecu.interface.Firmware4`` with two plain scalar functions (compiled by
``dbc.base.jit`` into the four-wheel tick, ``ecu.firmware4``):

- ``start4(st, inp, veh, p)``: power-up on the first valid wheel speeds; fills the state ``st``, shape
  (4, len(STATE)): one row per wheel (``WHEELS``' order).
- ``step4(st, inp, veh, p, sig, cmd)``: one tick; fills ``cmd`` (4,) with the four commands [Pa] and ``sig``,
  shape (4, len(SIGNALS)), with the signals it wants recorded, per wheel (``/ecu/<wheel>/<name>``).

``inp`` has shape (4, len(ecu.interface.INPUTS)): row w is the single-wheel firmware's input vector of wheel w (its
wheel speed, the driver's demand, the command in force for it, its truth in the closed loop). ``veh`` is the
vehicle's (``VEHICLE``): the car's true speed (closed loop; NaN on a bus) and the vehicle layer's speed reference
and its slope (``ecu.vehicle_layer``), computed before the firmware's step. ``p`` is what ``params()`` builds.

``PerWheel`` is a ``Firmware4`` made of four single-wheel firmwares, one per wheel, each flashed with its wheel's
calibration (``wheel_calibrations``): every wheel has its own state, observer and estimates.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from dbc.base.errors import ConfigError
from dbc.base.scenario_file import build
from ecu.calibration import Calibration, CarCalibration, VehicleCalibration
from ecu.firmware import all_finite, fw_start, fw_step
from ecu.interface import DEFAULT, I_DT, I_PB_APPLIED, Firmware, Firmware4, firmware_class
from ecu.supervisor import SupervisorLimits
from ecu.vehicle_layer import WHEELS


class WheelModels(NamedTuple):
    """What the ECU is flashed with about each wheel of its car, in ``WHEELS``' order: the static normal load [N],
    the brake gain [N m/Pa], the wheel's inertia [kg m^2] and rolling radius [m], and the load it gains per m/s^2
    of the car's deceleration [kg] (0: none)."""

    load: tuple[float, float, float, float]
    kb: tuple[float, float, float, float]
    J: tuple[float, float, float, float]
    r: tuple[float, float, float, float]
    transfer: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @classmethod
    def of(cls, car: CarCalibration) -> WheelModels:
        """The wheels of the car the ECU is flashed for: each front wheel carries half of m g b / L, each rear one
        half of m g a / L (a, b: the centre of gravity behind the front axle and ahead of the rear one), and under
        a deceleration d each front wheel half of m d h / L more, each rear one as much less (Gillespie's axle
        loads, as the car's: docs/car.md)."""
        front = car.mass * car.g * (car.wheelbase - car.cog_to_front) / car.wheelbase / 2.0
        rear = car.mass * car.g * car.cog_to_front / car.wheelbase / 2.0
        transfer = car.mass * car.cog_height / car.wheelbase / 2.0
        return cls(
            load=(front, front, rear, rear),
            kb=(car.kb_front, car.kb_front, car.kb_rear, car.kb_rear),
            J=(car.wheel_inertia,) * 4,
            r=(car.wheel_radius,) * 4,
            transfer=(transfer, transfer, -transfer, -transfer),
        )


def wheel_calibrations(
    base: Calibration, wheels: WheelModels, given: Sequence[str] = ()
) -> tuple[Calibration, Calibration, Calibration, Calibration]:
    """Each wheel's calibration: ``base`` with its model's m, kb, J and r from the car (m = 4 load / g, so that the
    model's normal load m g / 4 is the wheel's own) and its load transfer, but for the model keys ``given`` (set in
    ``[ecu.model]``: a mis-calibrated ECU), which stay the base's on every wheel."""
    out = []
    for w in range(len(WHEELS)):
        values = {"m": 4.0 * wheels.load[w] / base.model.g, "kb": wheels.kb[w], "J": wheels.J[w], "r": wheels.r[w]}
        model = dataclasses.replace(base.model, **{k: v for k, v in values.items() if k not in given})
        out.append(dataclasses.replace(base, model=model, load_transfer=wheels.transfer[w]))
    return tuple(out)


def wheel_step(st, inp, p, sig) -> float:
    """One single-wheel firmware's tick on its wheel's rows, restarting it alone if its state is not finite (as
    ``ecu.firmware.ecu_tick`` restarts a quarter car's): its command [Pa]."""
    if not all_finite(st):
        inp[I_DT], inp[I_PB_APPLIED] = 0.0, 0.0
        fw_start(st, inp, p)
    return fw_step(st, inp, p, sig)


def per_wheel_start(st, inp, veh, p) -> None:
    """``PerWheel``'s start4: the single-wheel firmware's start on each wheel, with that wheel's params."""
    fw_start(st[0], inp[0], p[0])
    fw_start(st[1], inp[1], p[1])
    fw_start(st[2], inp[2], p[2])
    fw_start(st[3], inp[3], p[3])


def per_wheel_step(st, inp, veh, p, sig, cmd) -> None:
    """``PerWheel``'s step4: the single-wheel firmware's step on each wheel (unrolled: each wheel's params are a
    tuple of their own, indexed by a constant)."""
    cmd[0] = wheel_step(st[0], inp[0], p[0], sig[0])
    cmd[1] = wheel_step(st[1], inp[1], p[1], sig[1])
    cmd[2] = wheel_step(st[2], inp[2], p[2], sig[2])
    cmd[3] = wheel_step(st[3], inp[3], p[3], sig[3])


class PerWheel(Firmware4):
    """A single-wheel firmware on each of the four wheels, unchanged: ``wheels`` are its four instances, each
    flashed with its wheel's calibration (one class)."""

    start4 = staticmethod(per_wheel_start)
    step4 = staticmethod(per_wheel_step)

    def __init__(self, wheels: Sequence[Firmware], vehicle: VehicleCalibration | None = None) -> None:
        if len({type(fw) for fw in wheels}) != 1:
            raise ConfigError("PerWheel runs one firmware on every wheel")
        super().__init__(tuple(fw.calibration for fw in wheels), wheels[0].limits, vehicle, wheels[0].tuning)
        self.wheels = tuple(wheels)
        cls = type(wheels[0])
        self.STATE, self.SIGNALS, self.V_REF = cls.STATE, cls.SIGNALS, cls.V_REF
        self.TRUTH, self.ENTITIES = cls.TRUTH, cls.ENTITIES

    @property
    def name(self) -> str:
        return self.wheels[0].name

    @property
    def single(self) -> type[Firmware]:
        """The single-wheel firmware's class (bound as ``fw_start``, ``fw_step``)."""
        return type(self.wheels[0])

    def params(self) -> tuple:
        return tuple(tuple(np.ascontiguousarray(a, dtype=np.float64) for a in fw.params()) for fw in self.wheels)

    def new_state(self) -> np.ndarray:
        rows = [fw.new_state() for fw in self.wheels]
        return np.ascontiguousarray(np.stack(rows))


def load_firmware4(
    spec: str | None,
    calibrations: Sequence[Calibration],
    limits: SupervisorLimits,
    vehicle: VehicleCalibration,
    tuning: dict[str, Any] | None = None,
    where: str = "firmware",
) -> Firmware4:
    """The four-wheel firmware ``spec`` names (the default: the paper's on every wheel), flashed with the four
    wheels' calibrations, the supervisor's limits, the vehicle layer's calibration and its tuning: a single-wheel
    firmware runs on every wheel through ``PerWheel``."""
    cls = firmware_class(spec or DEFAULT, where, four_wheel=True)
    tune = build(cls.Tuning, dict(tuning or {}), f"{where} [ecu.tuning]")
    if issubclass(cls, Firmware4):
        return cls(tuple(calibrations), limits, vehicle, tune)
    return PerWheel([cls(cal, limits, tune) for cal in calibrations], vehicle)
