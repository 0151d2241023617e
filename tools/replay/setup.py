"""What a replay is set up from, once for one log or for every log of a fleet: the flags that shape it
(``ReplayFlags``) and what they load (``ReplaySetup``: the scenario's calibration and limits, the DBC, the signal
map, the options)."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cantools.database.can import Database

from ecu.calibration import Calibration
from tools.replay.engine import ReplayOptions
from tools.replay.signalmap import SignalMap
from tools.replay.user_dbc import UserDbc


@dataclass(frozen=True)
class ReplayFlags:
    """The flags of ``absim replay`` that shape a log's replay (one log's, or the same for every log of a fleet)."""

    dbc: Path | None
    signals: Path | None
    strict_dbc: bool
    scenario: Path | None
    shadow: bool
    firmware: str | None
    table: str
    time_base: str
    log_channel: str | None
    max_gap: float
    strict: bool
    rerun: bool


def flags_of(args) -> ReplayFlags:
    """The flags of an ``absim replay`` command line (argparse's namespace)."""
    return ReplayFlags(
        dbc=args.dbc,
        signals=args.signals,
        strict_dbc=args.strict_dbc,
        scenario=args.scenario,
        shadow=args.shadow,
        firmware=args.firmware,
        table=args.table,
        time_base=args.time_base,
        log_channel=args.log_channel,
        max_gap=args.max_gap,
        strict=args.strict,
        rerun=not args.no_rerun,
    )


@dataclass(frozen=True)
class ReplaySetup:
    """What the flags load; every error names its file (a ConfigError)."""

    doc: dict[str, Any]  #: the scenario document
    origin: str  #: where it came from (a file, or the built-in scenario)
    calibration: Calibration
    dbc: UserDbc
    absim: bool  #: the DBC is absim's own
    signal_map: SignalMap
    options: ReplayOptions

    @property
    def db(self) -> Database:
        return self.dbc.db


@functools.lru_cache(maxsize=4)
def replay_setup(o: ReplayFlags) -> ReplaySetup:
    """Load what the flags name, once per process for the same flags (a fleet's worker replays many logs)."""
    from dbc.base.scenario_file import load_scenario
    from ecu.scenario import ecu_config
    from tools.replay.command import _database, _signal_map
    from tools.replay.signalmap import read_signal_map
    from tools.replay.timebase import check_time_base

    doc, origin = load_scenario(o.scenario)
    cal, limits = ecu_config(doc, origin)
    mapfile = read_signal_map(o.signals) if o.signals is not None else None
    dbc, absim = _database(o.dbc, mapfile, o.strict_dbc)
    smap = _signal_map(o.dbc, mapfile, dbc.db, absim, cal.model.kb)
    opts = ReplayOptions(
        time_base=o.time_base, channel=o.log_channel, max_gap=o.max_gap, shadow=o.shadow, limits=limits
    )
    check_time_base(opts.time_base, absim)  # before anything is written
    return ReplaySetup(doc=doc, origin=origin, calibration=cal, dbc=dbc, absim=absim, signal_map=smap, options=opts)


def replay_into(log, out: Path, o: ReplayFlags, progress: bool = False) -> dict:
    """Replay one log (a ``LogFile``) as the flags say into the folder ``out``; its summary (``summary.json``'s)."""
    from ecu.firmwares.observer_smc import ObserverSmc
    from ecu.scenario import ecu_firmware
    from tools.replay.command import writable_folder
    from tools.replay.driver import replay_log

    su = replay_setup(o)
    writable_folder(out)
    shadow = ecu_firmware(su.doc, su.origin, o.firmware) if o.shadow else None
    return replay_log(
        log,
        ObserverSmc(su.calibration),
        su.signal_map,
        su.db,
        su.absim,
        su.options,
        out,
        table=o.table,
        rerun=o.rerun,
        progress=progress,
        ignored=su.dbc.ignored,
        shadow=shadow,
    )
