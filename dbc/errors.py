"""absim's one exception tree. Each error also subclasses the fitting built-in, as python-can's do."""

from __future__ import annotations


class AbsimError(Exception):
    """Root of every error absim raises on purpose; the CLI prints these as one ``error:`` line."""


class ConfigError(AbsimError, ValueError):
    """A scenario, calibration, profile or command-line value is invalid; the message names it."""
