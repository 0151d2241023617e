"""Scenario files: TOML read once, and tables turned into frozen dataclasses with errors naming file and key.

A scenario is shared by the processes of a run; each side reads its own tables (the simulator
[vehicle], [road], [driver], [end]; the ECU [ecu]) and the top-level ``tick``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from dbc.errors import ConfigError

T = TypeVar("T")
#: The tables a scenario may have, beside top-level keys.
SCENARIO_KEYS = {"name", "description", "tick", "vehicle", "road", "driver", "end", "ecu", "actuator", "sensor",
                 "fault"}  # fault: dbc.faults


def load_scenario(path: str | Path | None) -> tuple[dict[str, Any], str]:
    """The scenario's TOML as a dict and its origin for messages; no path gives the built-in default ({})."""
    if path is None:
        return {}, "built-in default scenario"
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except OSError as e:
        raise ConfigError(f"cannot read scenario {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    unknown = set(doc) - SCENARIO_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown key {', '.join(sorted(unknown))} (known: {', '.join(sorted(SCENARIO_KEYS))})")
    return doc, str(path)


def table(doc: dict[str, Any], key: str, origin: str) -> dict[str, Any]:
    """Sub-table ``key`` of ``doc`` ({} if absent); ConfigError if it is not a table."""
    value = doc.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{origin}: [{key}] must be a table, got {value!r}")
    return value


def build(cls: type[T], values: dict[str, Any], where: str, **fixed: Any) -> T:
    """``cls(**values, **fixed)`` for a dataclass; an unknown key or a value of the wrong type is a
    ConfigError naming ``where`` (file and table) and the key."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = set(values) - (set(fields) - set(fixed))  # a fixed field is set elsewhere, not in this table
    if unknown:
        raise ConfigError(f"{where}: unknown key {', '.join(sorted(unknown))} (known: {', '.join(sorted(set(fields) - set(fixed)))})")
    for key, value in values.items():
        default = getattr(cls, key, None)
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            values = {**values, key: number(value, key, where) if isinstance(default, float) else value}
    try:
        return cls(**values, **fixed)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from None


def number(value: Any, key: str, where: str) -> float:
    """``value`` as a float; ConfigError naming ``where`` and ``key`` if it is not a number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: {key} must be a number, got {value!r}")
    return float(value)


def tick_of(doc: dict[str, Any], origin: str) -> float:
    """The run's tick [s] (top-level ``tick``, default 1 ms): the ECU tick and the lockstep exchange period."""
    tick = doc.get("tick", 1e-3)
    if isinstance(tick, bool) or not isinstance(tick, (int, float)) or not 1e-4 <= tick <= 0.1:
        raise ConfigError(f"{origin}: tick must be a number of seconds in [0.0001, 0.1], got {tick!r}")
    return float(tick)


def check_ranges(obj: Any, positive: tuple[str, ...] = (), nonnegative: tuple[str, ...] = ()) -> None:
    """ConfigError naming the first field of ``obj`` that is not a finite number > 0 (``positive``) or
    >= 0 (``nonnegative``); the frozen dataclasses of parameters call it from ``__post_init__``."""
    for names, ok, what in ((positive, lambda v: v > 0, "positive"), (nonnegative, lambda v: v >= 0, "non-negative")):
        for name in names:
            v = getattr(obj, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok(v):
                raise ConfigError(f"{name} must be a {what} number, got {v!r}")
