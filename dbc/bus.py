"""How a node attaches to the bus: python-can's own bus flags, config file and environment.

``add_bus_arguments`` and ``open_bus`` reuse ``can.cli``, so ``-i/--interface``, ``-c/--channel``,
``-b/--bitrate`` and ``--bus-kwargs`` mean what they mean to python-can's tools; with none of them python-can
reads its config file and CAN_INTERFACE / CAN_CHANNEL.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable

import can
import can.cli
import can.util

from dbc.errors import BusError

_BUS_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "bus_kwargs")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add python-can's bus flags to ``parser``."""
    can.cli.add_bus_arguments(parser, group_title="CAN bus (python-can's flags, config file and environment)")


def bus_given(ns: argparse.Namespace) -> bool:
    """Whether a bus is chosen: any of python-can's flags (they leave absent ones out of the namespace), or
    an interface in python-can's config file or CAN_INTERFACE environment."""
    if any(k in ns for k in _BUS_KEYS):
        return True
    try:
        return bool(can.util.load_config().get("interface"))
    except can.CanError:  # python-can raises when nothing names an interface
        return False


def bus_argv(ns: argparse.Namespace) -> list[str]:
    """The bus flags of ``ns`` as a command line, to start a child process on the same bus."""
    argv: list[str] = []
    if "interface" in ns:
        argv += ["-i", ns.interface]
    if "channel" in ns:
        argv += ["-c", str(ns.channel)]
    if "bitrate" in ns:
        argv += ["-b", str(ns.bitrate)]
    if "fd" in ns and ns.fd:
        argv.append("--fd")
    if "data_bitrate" in ns:
        argv += ["--data-bitrate", str(ns.data_bitrate)]
    if "bus_kwargs" in ns and ns.bus_kwargs:
        argv += ["--bus-kwargs", *(f"{k}={v}" for k, v in ns.bus_kwargs.items())]
    return argv


def describe(ns: argparse.Namespace) -> str:
    """A short description of the bus the flags select, for logs and summaries."""
    parts = [f"{k}={getattr(ns, k)}" for k in _BUS_KEYS if k in ns]
    return " ".join(parts) if parts else "python-can config/environment"


def open_bus(ns: argparse.Namespace, **kwargs) -> can.BusABC:
    """Open the bus the flags (or python-can's config and environment) select; BusError says why not."""
    try:
        return can.cli.create_bus_from_namespace(ns, **kwargs)
    except argparse.ArgumentError as e:
        cause = e.__cause__ or e
        raise BusError(f"cannot open the CAN bus ({describe(ns)}): {cause}") from cause


def drain(bus: can.BusABC, own_ids: Iterable[int] = ()) -> list[can.Message]:
    """Every frame waiting on ``bus`` now, without blocking, minus the ids this node sends itself
    (udp_multicast echoes a node's own frames back to it)."""
    own = frozenset(own_ids)
    out = []
    while (msg := bus.recv(0.0)) is not None:
        if msg.arbitration_id not in own:
            out.append(msg)
    return out
