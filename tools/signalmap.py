"""Which signals of a DBC the replayed observer reads, and how to turn them into its units.

The observer measures wheel speed omega [rad/s] and takes the brake pressure Pb [Pa] whose torque is kb Pb
(kb from the firmware's calibration). A production car's DBC names and scales these its own way, so a
small TOML file says where they are::

    [wheel_speed]
    message = "WHEEL_SPEEDS"     # DBC message name
    signal = "WHEEL_SPEED_FL"    # its signal, in the DBC's physical unit ...
    unit = "km/h"                # ... which is one of rad/s, rpm, km/h, m/s
    radius = 0.31                # rolling radius [m]: needed to read km/h or m/s (v = r omega)

    [brake_pressure]
    message = "BRAKE_PRESSURE"
    signal = "BRAKE_PRESSURE_FL"
    unit = "bar"                 # Pa, kPa, MPa, bar or psi
    gain = 1.0                   # logged pressure -> the pressure kb turns into torque (required)

With the absim DBC and no mapping file, replay reads WheelSpeedFront.WheelSpeedFL and
BrakeCommand.BrakePressureCmd, as the ECU does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from cantools.database.can import Database, Message, Signal

from dbc.config import read_toml
from dbc.errors import ConfigError
from tools.logfile import can_id_of

#: wheel-speed units -> factor to rad/s; None: needs the radius (a circumferential speed)
SPEED_UNITS = {"rad/s": 1.0, "rpm": 2.0 * math.pi / 60.0, "km/h": None, "m/s": None}
_LINEAR = {"km/h": 1.0 / 3.6, "m/s": 1.0}
#: pressure units -> factor to Pa
PRESSURE_UNITS = {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "bar": 1e5, "psi": 6894.757293168361}


@dataclass(frozen=True)
class Channel:
    """One signal the observer reads: physical value x scale = the model's quantity."""

    message: Message
    signal: Signal
    scale: float  #: DBC physical value -> rad/s (wheel speed) or Pa (brake pressure)

    @property
    def can_id(self) -> int:
        return can_id_of(self.message.frame_id, self.message.is_extended_frame)

    def __str__(self) -> str:
        return f"{self.message.name}.{self.signal.name}"


@dataclass(frozen=True)
class SignalMap:
    wheel: Channel
    brake: Channel
    origin: str  #: the mapping file, or "absim.dbc" for the defaults


def absim_map(db: Database) -> SignalMap:
    """The ECU's own inputs on the absim DBC."""
    return SignalMap(_channel(db, "WheelSpeedFront", "WheelSpeedFL", 1.0, "absim.dbc"),
                     _channel(db, "BrakeCommand", "BrakePressureCmd", 1.0, "absim.dbc"), "absim.dbc")


def load_signal_map(path: Path, db: Database) -> SignalMap:
    """A mapping file (module docstring) checked against the DBC; ConfigError names the file and key."""
    doc = read_toml(path, "signal map")
    if extra := set(doc) - {"wheel_speed", "brake_pressure"}:
        raise ConfigError(f"{path}: unknown table [{', '.join(sorted(extra))}]; expected [wheel_speed] and [brake_pressure]")
    ws = _section(doc, "wheel_speed", path, ("message", "signal", "unit"), ("radius",))
    bp = _section(doc, "brake_pressure", path, ("message", "signal", "unit", "gain"), ())
    unit = ws["unit"]
    if unit not in SPEED_UNITS:
        raise ConfigError(f"{path} [wheel_speed] unit: {unit!r} is not one of {', '.join(SPEED_UNITS)}")
    factor = SPEED_UNITS[unit]
    if factor is None:
        radius = _positive(ws.get("radius"), f"{path} [wheel_speed] radius", f"(needed to read {unit})")
        factor = _LINEAR[unit] / radius
    if bp["unit"] not in PRESSURE_UNITS:
        raise ConfigError(f"{path} [brake_pressure] unit: {bp['unit']!r} is not one of {', '.join(PRESSURE_UNITS)}")
    gain = _positive(bp["gain"], f"{path} [brake_pressure] gain", "")
    origin = str(path)
    return SignalMap(_channel(db, ws["message"], ws["signal"], factor, f"{path} [wheel_speed]"),
                     _channel(db, bp["message"], bp["signal"], PRESSURE_UNITS[bp["unit"]] * gain, f"{path} [brake_pressure]"),
                     origin)


def _section(doc: dict, name: str, path: Path, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
    sec = doc.get(name)
    if not isinstance(sec, dict):
        raise ConfigError(f"{path}: missing table [{name}] with {', '.join(required)}")
    if missing := [k for k in required if k not in sec]:
        raise ConfigError(f"{path} [{name}]: missing {', '.join(missing)}")
    if extra := set(sec) - set(required) - set(optional):
        raise ConfigError(f"{path} [{name}]: unknown key {', '.join(sorted(extra))}")
    for k in ("message", "signal", "unit"):
        if k in sec and not isinstance(sec[k], str):
            raise ConfigError(f"{path} [{name}] {k}: expected a string, got {sec[k]!r}")
    return sec


def _positive(value, where: str, why: str) -> float:
    """``value`` as a float if it is a finite number > 0; else ConfigError naming ``where`` (an integer past
    float's range, which TOML allows, too)."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float))
    try:
        x = float(value) if ok else math.nan
    except OverflowError:
        x = math.inf
    if not (math.isfinite(x) and x > 0):
        raise ConfigError(f"{where}: expected a positive number{' ' + why if why else ''}, got {value!r}")
    return x


def _channel(db: Database, message: str, signal: str, scale: float, where: str) -> Channel:
    try:
        msg = db.get_message_by_name(message)
    except KeyError:
        names = ", ".join(m.name for m in db.messages[:20])
        raise ConfigError(f"{where}: the DBC has no message {message!r} (it has {names})") from None
    try:
        sig = msg.get_signal_by_name(signal)
    except KeyError:
        raise ConfigError(f"{where}: message {message} has no signal {signal!r} "
                          f"(it has {', '.join(s.name for s in msg.signals)})") from None
    if msg.is_multiplexed():
        raise ConfigError(f"{where}: message {message} is multiplexed; replay reads plain messages only")
    return Channel(msg, sig, scale)
