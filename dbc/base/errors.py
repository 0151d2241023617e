"""absim's one exception tree. Each error also subclasses the fitting built-in, as python-can's do."""

from __future__ import annotations


class AbsimError(Exception):
    """Root of every error absim raises on purpose; the CLI prints these as one ``error:`` line."""


class ConfigError(AbsimError, ValueError):
    """A scenario, calibration, profile or command-line value is invalid; the message names it."""


class DbcError(AbsimError):
    """The DBC does not load, breaks the codec's declarations, or names no such message; the text says which."""


class DecodeError(AbsimError, ValueError):
    """A received frame cannot be decoded; raised only where the caller asked for it, never in the loop."""


class BusError(AbsimError, ConnectionError):
    """The CAN bus cannot be opened or was lost; the text names the bus."""


class NodeError(AbsimError, RuntimeError):
    """A node of a run failed: a child process died, never became ready, or a lockstep answer never came."""


class SimulationError(AbsimError, ArithmeticError):
    """The plant's integrator failed (the state and inputs are in the message)."""


class LogError(AbsimError, ValueError):
    """A CAN log cannot be read or replayed; the text names the file and the line or frame."""


class ViewerError(AbsimError, RuntimeError):
    """The Rerun viewer cannot render here (the text names the package to install) or failed to."""


def one_line(text: str, limit: int = 2000) -> str:
    """``text`` as one printable line for an ``error:`` message: line breaks become " | ", control characters
    (a garbled file's NULs and escapes, which a terminal would act on) their escapes, and past ``limit``
    characters it is cut with "..."."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    flat = " | ".join(lines)
    out = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in flat)
    return out if len(out) <= limit else out[: limit - 3] + "..."
