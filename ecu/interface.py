"""The firmware interface: what ECU logic gets each tick, what it gives back, and how it is found.

A firmware is a subclass of ``Firmware`` with two plain scalar functions (numba compiles them where it can,
``dbc.base.jit``; the interpreted path runs the same source):

- ``start(st, inp, p)``: power-up on the first valid wheel speed (and again when the state is not finite);
  fills the state vector ``st`` (``STATE`` names its entries).
- ``step(st, inp, p, out) -> float``: one tick; returns the brake command [Pa] and writes the signals it
  wants recorded into ``out`` (``SIGNALS`` names them: ``/ecu/<name>`` in Rerun, columns of ecu_trace.csv).

``inp`` is the tick's inputs (``INPUTS``, by the ``I_*`` indices): the tick number, dt [s] since the last
sample used (0 on the first), the wheel speed [rad/s], the driver's demand [Pa], the command in force over the
last interval as the wheel got it [Pa], and the plant's true z [m], v [m/s], x3 [m/s], theta and dtheta/dt
[1/s], which only the closed loop has (NaN on a bus: a firmware that reads them says ``TRUTH = True``). ``p``
is the tuple of float64 arrays ``params()`` builds once from the calibration.

Around every firmware the ECU runs the same supervisor (``ecu.supervisor``): the command is never above the
driver's demand, and the ECU passes the driver's pressure through when it is not braking, when the speed
estimate (the signal ``V_REF``; the wheel's speed r omega if there is none) is below v_min, or when the
inputs are stale.

A firmware is named ``package.module:Name`` (an installed module) or ``path/to/file.py:Name``, or by one of
the built-in names of ``BUILTIN``: the scenario key ``[ecu] firmware`` and ``absim ecu --firmware``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from dbc.base.errors import ConfigError
from dbc.base.jit import register_module
from dbc.base.scenario_file import build
from ecu.calibration import Calibration, VehicleCalibration
from ecu.supervisor import SupervisorLimits
from ecu.vectors import indices

#: What a firmware gets each tick, by name (``I_*``). ``load`` is the wheel's normal load [N] as a car's vehicle layer
#: estimates it under load transfer (``ecu.vehicle_layer.wheel_load``); 0 where nobody estimates it (a quarter car,
#: or the estimate off): a firmware then uses the load it was flashed with.
INPUTS = ("tick", "dt", "omega", "driver_pb", "pb_applied", "z", "v", "x3", "theta", "dtheta", "load")
I_TICK, I_DT, I_OMEGA, I_DRIVER_PB, I_PB_APPLIED, I_Z, I_V, I_X3, I_THETA, I_DTHETA, I_LOAD = range(len(INPUTS))

#: The built-in firmwares by short name (``absim ecu --firmware NAME``, ``absim bench control``).
BUILTIN = {
    "observer-smc": "ecu.firmwares.observer_smc:ObserverSmc",
    "full-state-smc": "ecu.firmwares.full_state_smc:FullStateSmc",
    "no-abs": "ecu.firmwares.no_abs:NoAbs",
    "rule-based": "ecu.firmwares.rule_based:RuleBasedAbs",
    "slip-pi": "ecu.firmwares.slip_pi:SlipPi",
    "peak-seeking": "ecu.firmwares.peak_seeking:PeakSeekingSmc",
}
DEFAULT = "observer-smc"  #: the paper's firmware


@dataclasses.dataclass(frozen=True)
class NoTuning:
    """A firmware without tuning of its own."""


class Logic:
    """What a quarter car's firmware (``Firmware``) and a car's (``Firmware4``) both declare: their state and
    signals by name, their speed estimate, whether they read the truth, their Rerun entities and tuning."""

    STATE: ClassVar[tuple[str, ...]] = ()
    SIGNALS: ClassVar[tuple[str, ...]] = ()
    V_REF: ClassVar[str | None] = None  #: the signal that is its vehicle-speed estimate [m/s]
    TRUTH: ClassVar[bool] = False  #: reads the plant's true state (closed loop only)
    ENTITIES: ClassVar[dict[str, str]] = {}  #: further Rerun entities, as expressions over the signals
    Tuning: ClassVar[type] = NoTuning

    def __init__(self, limits: SupervisorLimits | None, tuning: Any) -> None:
        self.limits = limits or SupervisorLimits()
        self.tuning = tuning if tuning is not None else self.Tuning()

    @property
    def name(self) -> str:
        return type(self).__name__


class Firmware(Logic):
    """ECU logic behind the firmware interface (module docstring). A subclass sets ``STATE``, ``SIGNALS``,
    ``start``, ``step`` and ``params``; ``Tuning`` (a frozen dataclass, the scenario's ``[ecu.tuning]``) and
    ``V_REF`` where it has them."""

    def __init__(
        self, calibration: Calibration | None = None, limits: SupervisorLimits | None = None, tuning: Any = None
    ) -> None:
        super().__init__(limits, tuning)
        self.calibration = calibration or Calibration()

    @staticmethod
    def start(st, inp, p) -> None:
        """Power-up: fill ``st`` from the first valid sample."""

    @staticmethod
    def step(st, inp, p, out) -> float:
        """One tick: the command [Pa]; the signals into ``out``."""
        return 0.0

    def params(self) -> tuple:
        """The float64 arrays ``start`` and ``step`` take as ``p``, built once."""
        return (np.zeros(1),)

    def new_state(self) -> np.ndarray:
        """The state vector before power-up."""
        return np.zeros(max(len(self.STATE), 1))


#: The vehicle's entries of a four-wheel tick (``veh``): the car's true speed at its centre of gravity [m/s] (the
#: caller's; NaN on a bus), the vehicle layer's speed reference [m/s] and its slope [m/s^2] (``ecu.vehicle_layer``).
VEHICLE = ("v_true", "v_ref", "a_ref")
V = indices(VEHICLE)


class Firmware4(Logic):
    """Four-wheel ECU logic (``ecu.four_wheel``): ``start4(st, inp, veh, p)`` and ``step4(st, inp, veh, p, sig,
    cmd)`` on a row per wheel of state, inputs and signals; ``cmd`` gets the four commands [Pa]. A subclass sets
    ``STATE``, ``SIGNALS`` (per wheel), ``start4``, ``step4`` and ``params``; ``V_REF`` names a wheel's speed
    estimate where it has one (the supervisor's speed where the vehicle layer's reference is off)."""

    def __init__(
        self,
        calibrations: tuple[Calibration, ...],
        limits: SupervisorLimits | None = None,
        vehicle: VehicleCalibration | None = None,
        tuning: Any = None,
    ) -> None:
        if len(calibrations) != 4:
            raise ConfigError(f"a four-wheel firmware takes 4 calibrations (fl, fr, rl, rr), got {len(calibrations)}")
        super().__init__(limits, tuning)
        self.calibrations = tuple(calibrations)
        self.vehicle = vehicle or VehicleCalibration()

    @property
    def calibration(self) -> Calibration:
        """The front-left wheel's calibration: the tick [s] and what the wheels share."""
        return self.calibrations[0]

    @staticmethod
    def start4(st, inp, veh, p) -> None:
        """Power-up: fill ``st`` from the first valid samples."""

    @staticmethod
    def step4(st, inp, veh, p, sig, cmd) -> None:
        """One tick: the four commands [Pa] into ``cmd``, the signals into ``sig``."""

    def params(self) -> tuple:
        """The float64 arrays ``start4`` and ``step4`` take as ``p``, built once."""
        return (np.zeros(1),)

    def new_state(self) -> np.ndarray:
        """The state before power-up, a row per wheel."""
        return np.zeros((4, max(len(self.STATE), 1)))


def firmware_class(spec: str, where: str = "firmware", four_wheel: bool = False) -> type[Firmware | Firmware4]:
    """The firmware class ``spec`` names: a built-in name, ``package.module:Name`` or ``file.py:Name``. A quarter car
    (``four_wheel`` False) takes a single-wheel ``Firmware`` only; a car takes either (``ecu.four_wheel``)."""
    spec = BUILTIN.get(spec, spec)
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(
            f"{where}: {spec!r} is not a firmware: expected package.module:Name, path/to/file.py:Name "
            f"or one of {', '.join(BUILTIN)}"
        )
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise ConfigError(f"{where}: no firmware file {path}")
        # a module of its own per file, by its place: numba's compiled functions are named by module and name, and two
        # users' bang_bang.py in two folders must not share one
        name = f"absim_user_firmware_{path.stem}_{hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:8]}"
        loader = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(loader)
        sys.modules[name] = module  # numba's cache and pickling find it by name
        try:
            loader.loader.exec_module(module)
        except Exception as e:  # the user's code: say where it failed
            raise ConfigError(f"{where}: {path} failed to load: {type(e).__name__}: {e}") from None
    else:
        try:
            module = importlib.import_module(module_name)
        except ImportError as e:
            raise ConfigError(f"{where}: cannot import {module_name}: {e}") from None
    cls = getattr(module, attr, None)
    if isinstance(cls, type) and issubclass(cls, Firmware4) and not four_wheel:
        raise ConfigError(
            f'{where}: {attr} is a four-wheel firmware: the quarter car ([vehicle] model = "quarter-car") runs a '
            "single-wheel one (ecu.interface.Firmware)"
        )
    if not (isinstance(cls, type) and issubclass(cls, (Firmware, Firmware4))):
        raise ConfigError(f"{where}: {module_name} has no Firmware subclass {attr}")
    register_module(module.__name__)
    return cls


def load_firmware(
    spec: str | None,
    calibration: Calibration,
    limits: SupervisorLimits,
    tuning: dict[str, Any] | None = None,
    where: str = "firmware",
) -> Firmware:
    """The firmware ``spec`` names (the default: the paper's), flashed with the calibration, the supervisor's
    limits and its tuning (the keys of its ``Tuning``)."""
    cls = firmware_class(spec or DEFAULT, where)
    tune = build(cls.Tuning, dict(tuning or {}), f"{where} [ecu.tuning]")
    return cls(calibration, limits, tune)
