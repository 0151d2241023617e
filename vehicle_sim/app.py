"""The simulator application: the plant between frames, the brake it applies, the frames it publishes.

No clock and no bus: ``vehicle_sim.node`` runs it in lockstep or on the wall clock. The sim's batch for
tick k ends with WheelSpeedFront, the frame the ECU answers, so lockstep order on the bus is fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import can

from dbc.base.errors import ConfigError, SimulationError
from dbc.base.slip import longitudinal_slip
from dbc.codec import Codec, Decoded
from dbc.messages import TICK_MODULUS, BrakeMode, BrakeSource
from dbc.node.faults import Fault, Sensor
from vehicle_sim import tick, two_track
from vehicle_sim.car_params import WHEELS
from vehicle_sim.car_record import CAR_SIGNALS, CarRecord, CarTick
from vehicle_sim.plant import MAX_STEP, N_STATES
from vehicle_sim.scenario import SimScenario

#: the members the tick compares with, read once rather than looked up at every tick
_ECU, _FALLBACK, _ABS_ACTIVE = BrakeSource.ECU, BrakeSource.DRIVER_FALLBACK, BrakeMode.ABS_ACTIVE


class SimTick(NamedTuple):
    t: float  #: simulated time [s]
    tick: int
    z: float
    v: float
    x3: float
    distance: float
    omega: float
    slip: float
    theta: float
    driver_pb: float  #: the driver's demand [Pa]
    pb_applied: float  #: the pressure applied over this tick [Pa]
    source: int  #: BrakeSource: ECU or DRIVER_FALLBACK
    accel: float  #: vehicle acceleration [m/s^2]


#: The Rerun entities /sim/<name>, each an expression over sim_trace.csv's columns (``SimTick``'s fields,
#: computed by the recorder). Every field is an entity of its own name, but for the timeline (t, tick) and
#: the fields shown under other names: adding a field to ``SimTick`` (and its value to ``SimApp.advance``)
#: adds its entity.
RENAMED = {"r_omega": "v + x3", "vr": "-x3", "pb_source": "source"}
SIGNALS = {
    **{f: f for f in SimTick._fields if f not in ("t", "tick", "x3", "source")},
    **RENAMED,
}


def record_fields(sc: SimScenario) -> tuple[tuple[str, ...], dict[str, str]]:
    """The trace's columns and the Rerun entities of a scenario's plant: the quarter car's or the car's."""
    return (SimTick._fields, SIGNALS) if sc.car is None else (CarTick._fields, CAR_SIGNALS)


@dataclass
class SimApp:
    """The simulator between frames, one tick of ``vehicle_sim.tick`` (``quarter_tick``, ``car_tick``) per tick, of
    the quarter car or the four-wheel car (``scenario.car``). ``compiled`` runs the tick compiled by numba (the
    default), False the same source interpreted, for debugging."""

    scenario: SimScenario
    codec: Codec
    compiled: bool = True
    faults: tuple[Fault, ...] = ()  #: the run's faults (``dbc.node.faults``): the sensor faults act on the measurement

    def __post_init__(self) -> None:
        sc = self.scenario
        # what the scenario asks must fit the frames that carry it
        wheel = self.codec.db.get_message_by_name("WheelSpeedFront").get_signal_by_name("WheelSpeedFL").maximum
        if sc.v0 / sc.plant.vehicle.r > wheel:
            raise ConfigError(f"v0 = {sc.v0} m/s turns the wheel faster than the DBC's {wheel} rad/s")
        demand = self.codec.db.get_message_by_name("DriverBrakeDemand").get_signal_by_name("DriverPressure").maximum
        if max(p for _, p in sc.driver.knots) > demand:
            raise ConfigError(f"[driver] pressure above the DBC's {demand} Pa")
        car = sc.car
        max_step = MAX_STEP if car is None else two_track.MAX_STEP
        self._p = tick.sim_params(sc.plant, sc.actuator, sc.sensor.teeth, sc.theta, sc.tick, max_step, car)
        #: the tick's state (``vehicle_sim.tick.SIM_STATE``), updated in place by the tick
        self._st = tick.sim_state(sc.v0, sc.vr0, sc.actuator, self._p, car)
        #: the plant's state, a view of the tick's: the quarter car's (z, v, x3, distance), the car's
        #: (``two_track.STATE``)
        self.x = self._st[tick.S_Z : tick.S_Z + N_STATES] if car is None else self._st[: two_track.N_STATES]
        self._v, self._distance = (1, 3) if car is None else (two_track.S_VX, two_track.S_DISTANCE)
        self.wheels = tick.sim_wheels(self._p)  #: 1 (the quarter car: its wheel on all four signals) or 4
        self._tick = tick.sim_kernel(self._st, self._p, self.compiled)
        self._inp, self._out = tick.new_io()
        #: the sensors' noise, sample k (of each wheel) on tick k's measurement (one past the last tick: the tick
        #: measures its end)
        n = round(sc.t_max / sc.tick) + 2
        self._noise = sc.sensor.noise_samples(n * self.wheels).reshape(n, self.wheels)
        #: the car's record each tick and its figures for the summary
        self.car_stats = CarRecord(self.compiled, self.x, self._inp, self._out, self._p) if car is not None else None
        self._r = sc.plant.vehicle.r
        self._every_driver = self.codec.every("DriverBrakeDemand")
        self.sensor = Sensor(self.faults, sc.tick)  #: the front-left wheel-speed sensor, with its faults
        self._wheel_max = wheel
        #: a command that answers a tick older than this is stale, however it came: the BrakeCommand's timeout
        self.max_age = max(1, round(self.codec.timeout_ns("BrakeCommand") / (sc.tick * 1e9)))
        self.stale_command_ticks = 0  #: ticks whose valid command was not used: it answers too old a tick
        self.k = 0
        self.command: Decoded | None = None  #: newest valid brake command (zero-order hold)
        #: the commands the simulator takes: the quarter car BrakeCommand; the car WheelBrakeCommand (four pressures)
        #: and, until every ECU sends that, BrakeCommand's one pressure on all four wheels
        self.commands = ("BrakeCommand",) if car is None else ("WheelBrakeCommand", "BrakeCommand")
        self._brake_ids = {self.codec.db.get_message_by_name(n).frame_id for n in self.commands}
        self.heard_k = -1  #: the tick during which the last BrakeCommand frame came, valid or not (-1: none yet)
        self.fallback_k: int | None = None  #: the tick since which the driver has had the brake (None: the ECU has it)
        self.source = BrakeSource.ECU
        self.events: list[tuple[float, str, str]] = []  #: (t, level, text): mode changes, fallbacks
        self.auth_alarms: list[float] = []  #: [s] times AUTH_FAILURES was raised
        self.last: SimTick | CarTick | None = None
        self._set_noise(0)
        self._tick(self._st, self._inp, self._p, self._out)  # no advance yet: the sensor's first measurement

    @staticmethod
    def is_cached(car: bool) -> bool:
        """Whether the compiled tick of the car (else the quarter car's: ``vehicle_sim.tick``) and the car's record
        are in the on-disk cache already."""
        return tick.tick_is_cached(car) and (not car or CarRecord.is_cached())

    @property
    def t(self) -> float:
        return self.k * self.scenario.tick

    def t_ns(self, k: int | None = None) -> int:
        return round((self.k if k is None else k) * self.scenario.tick * 1e9)

    @property
    def v(self) -> float:
        """The vehicle's (forward) speed [m/s]."""
        return self.x.item(self._v)

    @property
    def distance(self) -> float:
        """The distance travelled [m]."""
        return self.x.item(self._distance)

    @property
    def speed(self) -> float:
        """The vehicle's speed over the ground [m/s]: a spinning car's forward speed is not its speed."""
        if self.scenario.car is None:
            return self.v
        return math.hypot(self.x.item(two_track.S_VX), self.x.item(two_track.S_VY))

    def done(self) -> bool:
        return self.speed < self.scenario.v_stop or self.t >= self.scenario.t_max - 1e-12

    def frames(self) -> list[can.Message]:
        """The frames of tick k: periodic ones first, WheelSpeedFront last."""
        out = []
        # the sensors' measurements of tick k (the last tick's end); a quarter car's one wheel on all four
        o = tick.SO_OMEGA_MEASURED
        w = self._out.item(o)
        fr, rl, rr = (w, w, w) if self.wheels == 1 else (self._out.item(o + i) for i in (1, 2, 3))
        if self.k % self._every_driver == 0:  # and SimStatus: both on a 10 ms cycle
            out.append(self.codec.encode("DriverBrakeDemand", {"DriverPressure": self.scenario.driver(self.t)}))
            pb = self._out.item(tick.SO_PB_APPLIED) if self.last is not None else 0.0  # the front left's
            out.append(
                self.codec.encode("SimStatus", {"BrakeSource": int(self.source), "AppliedPressure": pb}, saturate=True)
            )
        out.append(self.codec.encode("WheelSpeedRear", {"WheelSpeedRL": rl, "WheelSpeedRR": rr}, tick=self.k))
        fl = min(self.sensor.read(w, self.k), self._wheel_max) if self.sensor else w
        out.append(self.codec.encode("WheelSpeedFront", {"WheelSpeedFL": fl, "WheelSpeedFR": fr}, tick=self.k))
        return out

    def _set_noise(self, k: int) -> None:
        """The sensors' noise on tick k's measurement [rad/s] into the tick's inputs (none past the scenario's end)."""
        for w in range(self.wheels):
            self._inp[tick.SI_NOISE + w] = self._noise.item(k, w) if k < self._noise.shape[0] else 0.0

    def receive(self, msg: can.Message, t_ns: int) -> Decoded | None:
        if msg.arbitration_id in self._brake_ids:
            self.heard_k = self.k
        d = self.codec.decode(msg, t_ns)
        if d is not None and d.name in self.commands:
            self.command = d
        return d

    def answered(self) -> bool:
        """Whether the ECU has answered tick k (lockstep)."""
        return self.command is not None and self.command.tick == self.k % TICK_MODULUS

    def advance(self) -> SimTick:
        """Choose the pressure (the ECU's valid command, else the driver's), integrate one tick and measure the
        wheel speed at its end (``vehicle_sim.tick``)."""
        sc = self.scenario
        t, t_ns = self.t, self.t_ns()
        self.codec.check_timeouts(t_ns)
        driver = sc.driver(t)
        command, in_force = 0.0, 0.0  # the tick holds a command in force to [0, driver] (vehicle_sim.tick)
        cmd = self.command
        if cmd is not None and self.codec.is_valid(cmd.name, t_ns) and self._recent(cmd):
            source = _ECU
            if int(cmd.signals["BrakeMode"]) == _ABS_ACTIVE:
                in_force = 1.0
                if cmd.name == "WheelBrakeCommand":
                    command = tuple(cmd.signals[f"BrakePressure{w.upper()}"] for w in WHEELS)
                else:
                    command = cmd.signals["BrakePressureCmd"]
        else:
            source = _FALLBACK
        if source != self.source:
            self.fallback_k = self.k if source == _FALLBACK else None
            if source == _FALLBACK:
                self.events.append(
                    (t, "WARN", "no valid brake command from the ECU: falling back to the driver's pressure")
                )
            else:
                self.events.append((t, "INFO", "valid brake commands again: the ECU has the brake"))
            self.source = source
        # AUTH_FAILURES raised or cleared. Forged and replayed frames never reach the plant (the codec rejects
        # them); the simulator falls back to the driver only when no authentic command is fresh, so that a
        # forger cannot switch the ABS off by flooding the bus
        if (event := self.codec.auth_event(t_ns)) is not None:
            self.events.append((t, *event))
            if self.codec.auth_raised:
                self.auth_alarms.append(t)
        inp = self._inp
        inp[tick.SI_T], inp[tick.SI_ADVANCE], inp[tick.SI_DRIVER] = t, 1.0, driver
        # a pressure per wheel, or BrakeCommand's one on every wheel (the car's kb_front, kb_rear split it)
        inp[tick.SI_COMMAND_IN_FORCE], inp[tick.SI_COMMAND : tick.SI_COMMAND + self.wheels] = in_force, command
        self._set_noise(self.k + 1)  # on the measurement of the tick's end
        if sc.car is not None:
            return self._advance_car(t, driver, source, command)
        z, v, x3, d = self.x.tolist()
        self._tick(self._st, inp, self._p, self._out)
        if self._out[tick.SO_NEWTON_ITERATIONS] < 0:
            raise SimulationError(
                f"plant integrator did not converge at state {self.x} (pb {command} Pa, theta {sc.theta(t)}, t {t} s)"
            )
        pb = self._out.item(tick.SO_PB_APPLIED)
        v_next = self.x.item(1)
        rec = SimTick(
            t=t,
            tick=self.k,
            z=z,
            v=v,
            x3=x3,
            distance=d,
            omega=(v + x3) / self._r,
            slip=longitudinal_slip(v, x3, 0.0),
            theta=sc.theta(t),
            driver_pb=driver,
            pb_applied=pb,
            source=int(source),
            accel=(v_next - v) / sc.tick,
        )
        self.last = rec
        self.k += 1
        return rec

    def _advance_car(self, t: float, driver: float, source: int, command: float | tuple) -> CarTick:
        """``advance`` of the four-wheel car, from the tick's inputs set."""
        x = self.x.copy()
        self._tick(self._st, self._inp, self._p, self._out)
        if self._out[tick.SO_NEWTON_ITERATIONS] < 0:
            raise SimulationError(f"two-track integrator did not converge at state {x} (pb {command} Pa, t {t} s)")
        rec = self.car_stats.record(self.k, int(source), x, self.x, self._inp, self._out, self._p)
        self.last = rec
        self.k += 1
        return rec

    def _recent(self, command: Decoded) -> bool:
        """Whether a valid command answers a recent enough tick (its Tick echo): a delayed one is stale."""
        if (self.k - command.tick) % TICK_MODULUS <= self.max_age:
            return True
        self.stale_command_ticks += 1
        return False

    def ecu_silent_from_s(self) -> float | None:
        """When the ECU went silent [s], if it was at the end: the driver has the brake (the command timed out)
        and no BrakeCommand frame, valid or not, has come since; else None (the ECU has the brake, or it sends
        frames that are rejected, which is another fault)."""
        if self.fallback_k is None or self.heard_k >= self.fallback_k:
            return None
        return (self.heard_k + 1) * self.scenario.tick
