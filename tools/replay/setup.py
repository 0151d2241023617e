"""What a replay is set up from, once for one log or for every log of a fleet: the flags that shape it
(``ReplayFlags``) and what they load (``ReplaySetup``: the scenario's calibration and limits, the DBC, the signal
map, the options)."""

from __future__ import annotations

import functools
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cantools.database.can import Database

from dbc.base.errors import ConfigError
from dbc.codec import load_file
from dbc.messages import MESSAGES
from ecu.calibration import Calibration
from tools.replay.engine import ReplayOptions
from tools.replay.signalmap import MapFile, SignalMap, absim_map
from tools.replay.user_dbc import UserDbc, load_user_dbc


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
    log_tick: float | None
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
        log_tick=args.log_tick,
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


@functools.lru_cache(maxsize=8)
def replay_setup(o: ReplayFlags, wheel: str | None = None) -> ReplaySetup:
    """Load what the flags name, once per process for the same flags (a fleet's worker replays many logs); for a
    car's signal map, ``wheel``'s signals (``wheels_of``; None: its front-left wheel's)."""
    from dbc.base.scenario_file import load_scenario
    from ecu.scenario import ecu_config
    from tools.replay.signalmap import read_signal_map
    from tools.replay.timebase import check_time_base

    doc, origin = load_scenario(o.scenario)
    cal, limits = ecu_config(doc, origin)
    mapfile = read_signal_map(o.signals) if o.signals is not None else None
    dbc, absim = load_database(o.dbc, mapfile, o.strict_dbc)
    if mapfile is not None and wheel is not None:
        mapfile = mapfile.for_wheel(wheel)
    smap = signal_map_of(o.dbc, mapfile, dbc.db, absim, cal.model.kb)
    opts = ReplayOptions(
        time_base=o.time_base,
        channel=o.log_channel,
        max_gap=o.max_gap,
        log_tick=o.log_tick,
        shadow=o.shadow,
        limits=limits,
    )
    check_time_base(opts.time_base, absim)  # before anything is written
    return ReplaySetup(doc=doc, origin=origin, calibration=cal, dbc=dbc, absim=absim, signal_map=smap, options=opts)


def check_shadow_firmware(o: ReplayFlags) -> None:
    """With ``--shadow``, a user's ``--firmware`` tried in a process of its own first
    (``tools.loop.firmware_probe``): one that crashes or never returns is one line, and cannot take the replay,
    and what it has written, with it."""
    if o.shadow:
        from tools.loop.firmware_probe import check_firmware

        check_firmware(o.firmware, o.scenario, "--firmware")


def wheels_of(o: ReplayFlags) -> tuple[str, ...]:
    """The wheels a car's signal map names (fl, fr, rl, rr), or () for one wheel."""
    from tools.replay.signalmap import read_signal_map

    return tuple(w for w, _ in read_signal_map(o.signals).wheels) if o.signals is not None else ()


def replay_into(log, out: Path, o: ReplayFlags, progress: bool = False) -> dict:
    """Replay one log (a ``LogFile``) as the flags say into the folder ``out``; its summary (``summary.json``'s).
    A car's signal map replays each wheel on its own observer into ``out/<wheel>``, and the summary is theirs by
    wheel (``{"wheels": {"fl": ..., ...}}``)."""
    if wheels := wheels_of(o):
        from dbc.node.runtime import write_json

        by_wheel = {w: _replay_wheel(log, out / w, o, w, progress) for w in wheels}
        stopped = next((s["stopped"] for s in by_wheel.values() if s["stopped"]), None)
        summary = {"wheels": by_wheel, "stopped": stopped}
        write_json(out / "summary.json", summary)
        return summary
    return _replay_wheel(log, out, o, None, progress)


def _replay_wheel(log, out: Path, o: ReplayFlags, wheel: str | None, progress: bool) -> dict:
    from ecu.firmwares.observer_smc import ObserverSmc
    from ecu.scenario import ecu_firmware
    from tools.replay.driver import replay_log

    su = replay_setup(o, wheel)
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


def writable_folder(out: Path) -> None:
    """Make ``out`` and check that files can be made in it, before anything is read or written; ConfigError
    naming it otherwise (a read-only folder, a file in the way, a full disk)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise ConfigError(f"cannot write the replay's outputs into {out}: {e.strerror or e}") from None


def load_database(path: Path | None, mapfile: MapFile | None, strict: bool) -> tuple[UserDbc, bool]:
    """The DBC, and whether it is absim's own (then E2E, Tick and EcuStatus mean what the codec says).

    A user's DBC loads leniently where cantools refuses it for problems outside the messages replay reads."""
    if path is None:
        db = UserDbc(load_file(), ())
    else:
        mapped = mapfile.messages() if mapfile is not None else dict.fromkeys(MESSAGES, "the absim DBC's signals")
        db = load_user_dbc(path, mapped, strict=strict)
    ours = load_file()
    same = all(_has(db.db, m.name, m.frame_id) for m in ours.messages if m.name in MESSAGES)
    return db, same


def _has(db, name: str, frame_id: int) -> bool:
    """``db`` has a message ``name`` with the frame id ``frame_id``."""
    try:
        return db.get_message_by_name(name).frame_id == frame_id
    except KeyError:
        return False


def signal_map_of(dbc_path: Path | None, mapfile: MapFile | None, db, absim: bool, kb: float) -> SignalMap:
    """Where the wheel speed and the brake are in ``db``: the map file's (``kb``: the calibration's brake gain,
    for a map that gives the brake as a torque or a force), or absim's own signals on absim's DBC."""
    if mapfile is not None:
        return mapfile.resolve(db, kb)
    if not absim:
        raise ConfigError(
            f"{dbc_path} is not absim's DBC: give --signals MAP naming its wheel-speed and brake "
            f"signals (docs/replay-dbc.md)"
        )
    return absim_map(db)
