"""The firmware's calibration: its own copy of the plant model and the tuning of observer and controller.

In a car the ECU is flashed with a model of the vehicle it expects; these values default to the paper's
tables A1 and A2, and a user may set them wrong on purpose to test a mis-calibrated ECU against the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from dbc.base.errors import ConfigError
from dbc.base.scenario_file import check_ranges, check_rates

#: the most observer substeps a tick may take (``tick / max_substep``): the default is 10, and 1e4 of them fill
#: most of a 1 ms tick; a smaller max_substep is a calibration that never finishes its tick
MAX_SUBSTEPS = 10_000


@dataclass(frozen=True)
class ModelCalibration:
    """The firmware's model of tyre and vehicle (defaults: tables A1 and A2; g and kb as in docs/decisions.md)."""

    vs: float = 6.57  #: Stribeck velocity [m/s]
    sigma0: float = 181.54  #: bristle stiffness [1/m]
    sigma1: float = 0.70  #: bristle damping [s/m]
    sigma2: float = 0.0018  #: viscous relative damping [s/m]
    mu_c: float = 0.8  #: normalised Coulomb friction [-]
    mu_s: float = 1.55  #: normalised static friction [-]
    alpha: float = 0.5  #: Stribeck exponent [-]
    r: float = 0.323  #: rolling radius [m]
    J: float = 2.603  #: wheel inertia [kg m^2]
    m: float = 1701.0  #: vehicle mass [kg]
    sigma_v: float = 0.005  #: rolling resistance [s/m]
    sigma_w: float = 1.0  #: rotational viscous friction [N m s/rad]
    g: float = 9.81  #: gravity [m/s^2]
    kb: float = 0.85  #: brake gain [N m/Pa]

    def __post_init__(self) -> None:
        check_ranges(
            self,
            positive=("vs", "sigma0", "sigma1", "mu_c", "mu_s", "alpha", "r", "J", "m", "g", "kb"),
            nonnegative=("sigma2", "sigma_v", "sigma_w"),
        )

    @property
    def Fn(self) -> float:
        """Normal load per wheel m g / 4 [N]."""
        return self.m * self.g / 4.0

    @property
    def q(self) -> float:
        """g + Fn r^2 / J (eq 12) [m/s^2]."""
        return self.g + self.Fn * self.r**2 / self.J


@dataclass(frozen=True)
class ControllerCalibration:
    """Sliding-mode controller, eq 30, with the sigmoid sigma / (|sigma| + delta) for sgn."""

    m1: float = 10.0  #: linear reaching gain [1/s] (the paper: 5 with true states, 10 with the observer)
    m2: float = 10.0  #: switching gain [m/s^2]
    delta: float = 0.001  #: sigmoid width [m/s]
    pb_max: float = 2.0e7  #: upper limit on the brake pressure [Pa]; never binds in the paper's runs
    #: how long each command is held, the ECU tick [s]. The reaching law is met over the tick (implicit
    #: Euler, see ``controller``); 0 evaluates eq 30 in continuous time, as the paper does.
    tick: float = 1e-3

    def __post_init__(self) -> None:
        check_ranges(self, positive=("delta", "pb_max"), nonnegative=("m1", "m2", "tick"))


@dataclass(frozen=True)
class ObserverCalibration:
    """Sliding-mode observer, eqs 35-49."""

    k: float = 50.0  #: gain of the discontinuous injection nu = k sgn(e_y) [1/s ... units of f(x3) x1]
    delta: float = 0.001  #: sigmoid width [rad/s]
    gamma: float = -1.0  #: the scalar of eqs 40/41 [1/s]; -1 gives the published gains
    tau_eq: float = 0.002  #: time constant of the low-pass filter that extracts nu_eq from nu [s]
    tau_theta: float = 0.02  #: time constant of the filter on the theta estimate (section 4) [s]
    theta_init: float = 2.5  #: road condition assumed before eq 49 can be evaluated [-]
    theta_min: float = 0.5  #: eq 49's raw estimate is clipped to [theta_min, theta_max] [-]
    theta_max: float = 6.0
    z_guard: float = 1e-4  #: eq 49 is not evaluated while |x1_hat| is below this [m]
    vr_guard: float = 0.05  #: ... or while |x3_hat| is below this [m/s]
    max_substep: float = 1e-4  #: the observer integrates in substeps no longer than this [s]

    def __post_init__(self) -> None:
        check_ranges(
            self,
            positive=("k", "delta", "tau_eq", "tau_theta", "theta_init", "theta_min", "theta_max", "max_substep"),
            nonnegative=("z_guard", "vr_guard"),
        )
        if not (self.gamma < 0 and math.isfinite(self.gamma)):
            raise ConfigError(f"gamma must be negative (eq 40), got {self.gamma}")
        if not self.theta_min < self.theta_max:
            raise ConfigError(f"theta_min ({self.theta_min}) must be below theta_max ({self.theta_max})")
        if not self.theta_min <= self.theta_init <= self.theta_max:
            raise ConfigError(
                f"theta_init ({self.theta_init}) must be within [theta_min, theta_max] = "
                f"[{self.theta_min}, {self.theta_max}], where eq 49's estimate is clipped"
            )


@dataclass(frozen=True)
class ActuatorCalibration:
    """The firmware's model of its hydraulic modulator (the plant's ``[actuator]``; defaults: none, the
    pressure as commanded). The paper's firmware ignores it; ``peak_seeking`` predicts the applied pressure."""

    dead_time: float = 0.0  #: valve switching delay [s]
    tau: float = 0.0  #: first-order lag [s]
    build_rate: float = math.inf  #: the fastest rise [Pa/s]
    dump_rate: float = math.inf  #: the fastest fall [Pa/s]

    def __post_init__(self) -> None:
        check_ranges(self, nonnegative=("dead_time", "tau"))
        check_rates(self, ("build_rate", "dump_rate"))


@dataclass(frozen=True)
class SensorCalibration:
    """The firmware's knowledge of its wheel-speed sensor (the plant's ``[sensor]``; default: none, the speed as
    it is). A production ECU is coded with its tone wheel's teeth; the paper's firmware ignores it, and
    ``peak_seeking`` dates each edge-to-edge sample by it."""

    teeth: int = 0  #: teeth of the tone wheel, timed edge to edge (0: the speed itself)

    def __post_init__(self) -> None:
        if not isinstance(self.teeth, int) or isinstance(self.teeth, bool) or self.teeth < 0:
            raise ConfigError(f"teeth must be a non-negative whole number, got {self.teeth!r}")


@dataclass(frozen=True)
class CarCalibration:
    """What a four-wheel car's ECU is flashed with about its car (the scenario's ``[ecu.car]``; the names are the
    car's own, ``vehicle_sim.car_params.CarParams``, and so are the defaults: the default car). Each wheel's model
    follows from it (``ecu.four_wheel.WheelModels.of``); set it off the plant's to test a mis-calibrated ECU."""

    mass: float = 1701.0  #: [kg]
    wheelbase: float = 2.68  #: [m]
    cog_to_front: float = 1.10  #: the centre of gravity behind the front axle [m]
    wheel_radius: float = 0.323  #: [m]
    wheel_inertia: float = 2.603  #: per wheel [kg m^2]
    kb_front: float = 1.36  #: brake gain of each front wheel [N m/Pa]
    kb_rear: float = 0.34  #: brake gain of each rear wheel [N m/Pa]
    g: float = 9.81  #: [m/s^2]
    cog_height: float = 0.50  #: the centre of gravity's height [m]: the load transfer under braking

    def __post_init__(self) -> None:
        check_ranges(
            self,
            positive=("mass", "wheelbase", "wheel_radius", "wheel_inertia", "kb_front", "kb_rear", "g"),
            nonnegative=("cog_height",),
        )
        if not 0.0 < self.cog_to_front < self.wheelbase:
            raise ConfigError(
                f"cog_to_front ({self.cog_to_front} m) must lie between the axles (0 and {self.wheelbase} m)"
            )


@dataclass(frozen=True)
class VehicleCalibration:
    """The four-wheel ECU's vehicle layer (``ecu.vehicle_layer``; the scenario's ``[ecu.vehicle]``): each part on or
    off, and its numbers. A quarter car has no vehicle layer."""

    reference: bool = True  #: the supervisor's speed and the firmware's v_ref from the four wheels (else: none)
    select_low_rear: bool = True  #: both rear wheels get the lower rear command
    yaw_limiter: bool = True  #: the high-mu front wheel's pressure builds up slowly on split-mu
    a_min: float = 0.5  #: the reference's slope bounds [m/s^2] (as rule-based's speed reference) ...
    a_max: float = 12.0
    margin: float = 1.0  #: ... its margin over the measured deceleration [-]
    a_rise: float = 5.0  #: the fastest the reference rises [m/s^2]: a braked car does not speed up
    a_start: float = 9.0  #: the reference's slope before its first measurement [m/s^2]
    #: the yaw limiter: from a front wheel's coming into control the front wheels' pressures may differ by this at
    #: once [Pa] ...
    yaw_free: float = 100.0
    #: ... and by this more each second [Pa/s]: the default car's front brakes' yaw moment grows by 1.7 kN m/s, the
    #: full split-mu moment in about 1.8 s (docs/car.md, "The yaw-moment build-up limiter")
    yaw_rate: float = 500.0
    #: each wheel's normal load estimated from the reference's deceleration (``ecu.vehicle_layer.wheel_load``) and
    #: given to its firmware (``I_LOAD``); off: every wheel keeps its static load
    load_estimate: bool = True
    #: the lag of that deceleration, the body's pitch [s] (the default car's, docs/car.md)
    pitch_lag: float = 0.1

    def __post_init__(self) -> None:
        check_ranges(
            self,
            positive=("a_min", "a_max", "margin", "a_rise", "a_start", "yaw_rate", "pitch_lag"),
            nonnegative=("yaw_free",),
        )
        if not self.a_min <= self.a_max:
            raise ConfigError(f"a_min ({self.a_min}) must not be above a_max ({self.a_max})")


@dataclass(frozen=True)
class Calibration:
    """Everything the firmware is flashed with."""

    model: ModelCalibration = field(default_factory=ModelCalibration)
    observer: ObserverCalibration = field(default_factory=ObserverCalibration)
    controller: ControllerCalibration = field(default_factory=ControllerCalibration)
    actuator: ActuatorCalibration = field(default_factory=ActuatorCalibration)
    sensor: SensorCalibration = field(default_factory=SensorCalibration)
    #: the wheel's normal load gained per m/s^2 of the car's deceleration [kg]: a car's front wheels m h / (2 L),
    #: its rear ones the opposite (``ecu.four_wheel.WheelModels``); 0: a quarter car, whose load does not move
    load_transfer: float = 0.0

    def __post_init__(self) -> None:
        if self.controller.tick / self.observer.max_substep > MAX_SUBSTEPS:
            raise ConfigError(
                f"[ecu.observer] max_substep = {self.observer.max_substep} s makes "
                f"{self.controller.tick / self.observer.max_substep:.3g} observer substeps a tick of "
                f"{self.controller.tick} s; at most {MAX_SUBSTEPS} fit in a tick"
            )
