"""``absim replay LOG``: a recorded CAN log through the ECU's observer, or onto a live bus with ``--to-bus``.

Offline it writes into DIR (``--out``): ``replay.rrd``, ``estimates.parquet`` (or ``.csv``) and
``summary.json`` (``tools.replay.driver``). This module is the command's arguments and dispatch.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import math
import sys
from pathlib import Path

from dbc.base.errors import one_line
from dbc.node.bus import add_bus_arguments, describe, open_bus
from dbc.node.runtime import install_stop_handlers
from ecu.scenario import add_firmware_argument
from tools.engine.cluster import add_engine_arguments
from tools.replay import player
from tools.replay.engine import ReplayOptions
from tools.replay.logfile import KINDS, LogFile, Problem, Problems
from tools.replay.setup import check_shadow_firmware, flags_of, replay_into, replay_setup
from tools.replay.timebase import TIME_BASES
from tools.replay.user_dbc import LENIENCY_KINDS, UserDbc


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser(
        "replay",
        help="replay a recorded CAN log through the observer (or onto a bus with --to-bus)",
        description="Run the ECU's observer (and with --shadow its controller) on the wheel speed of a recorded "
        "CAN log of any format python-can reads (.log .asc .blf .trc .csv .db .mf4, and .gz of the text formats "
        "and .blf). Writes DIR/replay.rrd, DIR/estimates.parquet (or .csv) and DIR/summary.json. With --to-bus, "
        "play the log's frames onto a bus with their original timing instead.",
    )
    ap.add_argument(
        "log",
        type=Path,
        nargs="+",
        metavar="LOG",
        help="the CAN log; several logs or a folder of them replay as a fleet on Dask, one row per log in "
        "DIR/fleet.parquet (docs/campaigns.md)",
    )
    ap.add_argument("--dbc", type=Path, default=None, metavar="FILE", help="the log's DBC (default: absim's)")
    ap.add_argument(
        "--signals",
        type=Path,
        default=None,
        metavar="MAP",
        help="TOML naming the wheel-speed and brake signals of --dbc (docs/replay-dbc.md)",
    )
    ap.add_argument(
        "--strict-dbc",
        action="store_true",
        help="refuse a DBC that cantools refuses strictly, also where the problem is outside the "
        "messages replay reads (default: load it leniently, with a warning)",
    )
    ap.add_argument(
        "--scenario",
        type=Path,
        default=None,
        metavar="FILE",
        help="scenario whose [ecu] calibration the observer uses (default: the firmware's defaults)",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder (default: runs/replay/<log's file name>-<hash of its path>)",
    )
    ap.add_argument("--shadow", action="store_true", help="also run the controller: what the ECU would have commanded")
    add_firmware_argument(ap, "the firmware --shadow runs")
    ap.add_argument(
        "--table",
        choices=("parquet", "csv"),
        default="parquet",
        help="format of the estimates (default: parquet: typed, and faster to write than csv)",
    )
    ap.add_argument(
        "--time-base",
        choices=TIME_BASES,
        default="auto",
        help="auto: the Tick signal on the absim DBC, the timestamps otherwise (default: auto)",
    )
    ap.add_argument(
        "--log-channel",
        default=None,
        metavar="CH",
        help="replay only frames logged on channel CH (as the log names it; needed when the wheel-speed "
        "message comes on several)",
    )
    ap.add_argument(
        "--max-gap",
        type=float,
        default=ReplayOptions.max_gap,
        metavar="S",
        help=f"a wheel-speed silence longer than S seconds restarts the observer (default: {ReplayOptions.max_gap})",
    )
    ap.add_argument(
        "--log-tick",
        type=float,
        default=None,
        metavar="S",
        help="the tick [s] a step of the log's Tick signal stands for (default: from the log's timestamps where they "
        "say it, else the ECU's tick)",
    )
    ap.add_argument("--strict", action="store_true", help="stop at the first problem in the log instead of skipping it")
    ap.add_argument(
        "--quiet", action="store_true", help="no progress bar and no per-problem lines (errors still print)"
    )
    ap.add_argument("--no-rerun", action="store_true", help="no replay.rrd")
    ap.add_argument("--to-bus", action="store_true", help="play the log onto the bus given by the bus options instead")
    ap.add_argument(
        "--key-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="with --to-bus: sign absim's secured frames anew with these SecOC keys (the node under test "
        "checks them; the recorded trailers belong to another run)",
    )
    player.add_play_arguments(ap)
    add_bus_arguments(ap)
    add_engine_arguments(ap)  # a fleet's
    ap.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    if len(args.log) > 1 or args.log[0].is_dir():
        from tools.replay.fleet import replay_fleet

        return replay_fleet(args)
    args.log = args.log[0]
    # SIGTERM and Ctrl-C stop at the end of a chunk, so the outputs are closed whole (a Parquet file needs its footer)
    install_stop_handlers()
    problems = Problems(strict=args.strict, report=None if args.quiet else _print_problem)
    log = LogFile(args.log, problems)
    _library_logs(log.path, args.quiet)
    if args.to_bus:
        return _to_bus(args, log)
    flags = flags_of(args)
    su = replay_setup(flags)
    check_shadow_firmware(flags)
    if su.dbc.lenient and not args.quiet:
        print(f"absim replay: warning: {_lenient_text(args.dbc, su.dbc)}", file=sys.stderr)
    out = args.out if args.out is not None else default_out(args.log)
    summary = replay_into(log, out, flags, progress=not args.quiet and sys.stderr.isatty())
    tick = summary.get("log_tick") or {}
    if not args.quiet and tick.get("from") == "timestamps" and tick.get("note"):  # "assumed": said in summary.json
        print(f"absim replay: {log.path}: {tick['note']}", file=sys.stderr)
    if not args.quiet:  # a car's map: a line per wheel
        for wheel, s in summary.get("wheels", {None: summary}).items():
            print(_headline(s, out / wheel if wheel else out, wheel))
    if summary["stopped"]:
        print(f"absim replay: {summary['stopped']}; the outputs hold what was replayed until then", file=sys.stderr)
        return 130
    return 0


def default_out(log: Path) -> Path:
    """``runs/replay/<log's file name>-<8 hex digits of its absolute path>``: two logs never share a folder,
    whether they differ in suffix only (drive.log, drive.blf) or in folder only (two runs' can.log), and
    replaying one log again writes over its own replay."""
    digest = hashlib.sha256(str(log.resolve()).encode("utf-8", "surrogateescape")).hexdigest()[:8]
    return Path("runs/replay") / f"{log.name}-{digest}"


def _library_logs(path: Path, quiet: bool) -> None:
    """What python-can's readers and asammdf log (an .asc frame whose DLC and data disagree, a .blf object of an
    unknown version) and Python's warnings as ``absim replay: FILE: ...`` lines, nothing with --quiet. The TRC reader's
    are left out:
    absim reports each line it skips itself, with its line number."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_OneLine(f"absim replay: {path}: %(name)s: %(message)s"))
    logging.captureWarnings(True)  # numpy's and the libraries' warnings too, as one line each
    for name in ("can", "asammdf", "py.warnings"):
        lib = logging.getLogger(name)
        lib.handlers[:] = [handler]
        lib.propagate = False
        lib.setLevel(logging.ERROR if quiet else logging.WARNING)
    logging.getLogger("can.io.trc").setLevel(logging.ERROR)


class _OneLine(logging.Formatter):
    """A record as one line, without the traceback a library attaches (asammdf logs one per bad block)."""

    def format(self, record: logging.LogRecord) -> str:
        record = logging.makeLogRecord({**record.__dict__, "exc_info": None, "exc_text": None, "stack_info": None})
        return one_line(super().format(record))


def _print_problem(p: Problem) -> None:
    print(f"absim replay: {p}", file=sys.stderr)


def _lenient_text(path: Path, dbc: UserDbc, most: int = 6) -> str:
    """The one warning of a lenient load: what was ignored, by kind, the first few of each."""
    parts = []
    for kind, what in LENIENCY_KINDS.items():
        items = list(dict.fromkeys(i.subject for i in dbc.ignored if i.kind == kind))
        if items:
            more = f" and {len(items) - most} more" if len(items) > most else ""
            parts.append(f"{what}: {', '.join(items[:most])}{more}")
    return (
        f"{path}: cantools refuses it strictly, for problems outside the messages replay reads; ignored "
        f"(summary.json lists them; --strict-dbc refuses the file): " + "; ".join(parts)
    )


def _headline(s: dict, out: Path, wheel: str | None = None) -> str:
    which = f" ({wheel})" if wheel else ""
    line = (
        f"{s['log']}{which}: {s['samples']} wheel-speed samples of {s['frames']} frames in {s['elapsed_s']:.2f} s"
        f"; v_hat {s['final'].get('v_hat', math.nan):.3f} m/s"
        f", theta_hat {s['final'].get('theta_hat', math.nan):.3f} at the end"
    )
    if s["problems"]["total"]:
        line += "; skipped or flagged: " + ", ".join(f"{n} {KINDS[k]}" for k, n in s["problems"]["counts"].items())
    st = s.get("ecu_status")
    if st and st["frames"]:
        worst = ", ".join(f"{k} {v:.4g}" for k, v in st["max_abs_diff"].items())
        line += f"; against the ECU's {st['frames']} status frames: max |diff| {worst}"
    return line + f"\n  outputs in {out}"


def _to_bus(args: argparse.Namespace, log: LogFile) -> int:
    opts = player.options_from(args)
    sign = None
    if args.key_file is not None:
        from dbc import secoc
        from dbc.codec import Codec

        sign = Codec.from_file(keys=secoc.node_keys(args.key_file)).authenticate
    with open_bus(args) as bus:
        stats = player.play(log, bus, opts, sign=sign)
    if not args.quiet:
        print(
            f"{log.path}: played {stats.frames} frames ({stats.loops} loop(s), {stats.log_seconds:.3f} s of log) onto "
            f"{describe(args)} in {stats.wall_seconds:.3f} s; worst lateness {stats.max_late_s * 1e3:.1f} ms"
        )
    return 0
