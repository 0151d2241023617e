"""``absim replay LOG``: a recorded CAN log through the ECU's observer, or onto a live bus with ``--to-bus``.

Offline it writes into DIR (``--out``): ``replay.rrd``, ``estimates.parquet`` (or ``.csv``) and
``summary.json``. An earlier replay's outputs are removed first; this one's are written under partial names
and renamed when it ends, also when it stops early (``--strict``, Ctrl-C, SIGTERM), so nothing replayed so
far is lost and a SIGKILL leaves nothing half-written in their place; ``summary.json``, written last, says
how it ended (docs/inputs.md).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import logging
import math
import os
import queue
import sys
import tempfile
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from dbc.base.errors import AbsimError, ConfigError, LogError, one_line
from dbc.base.scenario_file import load_scenario
from dbc.codec import load_file
from dbc.messages import MESSAGES
from dbc.node.bus import add_bus_arguments, describe, open_bus
from dbc.node.runtime import STOP, install_stop_handlers, partial_name, remove_partials, write_json
from ecu.firmwares.observer_smc import ObserverSmc
from ecu.interface import Firmware
from ecu.scenario import add_firmware_argument, ecu_config, ecu_firmware
from tools.replay import player
from tools.replay.engine import TIME_BASES, Replay, ReplayOptions, check_time_base
from tools.replay.logfile import EXTENDED, KINDS, LogFile, Problem, Problems, can_id_of
from tools.replay.signalmap import MapFile, SignalMap, absim_map, read_signal_map
from tools.replay.user_dbc import LENIENCY_KINDS, Leniency, UserDbc, load_user_dbc


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser(
        "replay",
        help="replay a recorded CAN log through the observer (or onto a bus with --to-bus)",
        description="Run the ECU's observer (and with --shadow its controller) on the wheel speed of a recorded "
        "CAN log of any format python-can reads (.log .asc .blf .trc .csv .db .mf4, and .gz of the text formats "
        "and .blf). Writes DIR/replay.rrd, DIR/estimates.parquet (or .csv) and DIR/summary.json. With --to-bus, "
        "play the log's frames onto a bus with their original timing instead.",
    )
    ap.add_argument("log", type=Path, metavar="LOG", help="the CAN log")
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
        help="format of the estimates (default: parquet, typed and four times faster to write than csv)",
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
    ap.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    # SIGTERM and Ctrl-C stop at the end of a chunk, so the outputs are closed whole (a Parquet file needs its footer)
    install_stop_handlers()
    problems = Problems(strict=args.strict, report=None if args.quiet else _print_problem)
    log = LogFile(args.log, problems)
    _library_logs(log.path, args.quiet)
    if args.to_bus:
        return _to_bus(args, log)
    doc, origin = load_scenario(args.scenario)
    cal, limits = ecu_config(doc, origin)
    mapfile = read_signal_map(args.signals) if args.signals is not None else None
    dbc, absim = _database(args.dbc, mapfile, args.strict_dbc)
    db = dbc.db
    if dbc.lenient and not args.quiet:
        print(f"absim replay: warning: {_lenient_text(args.dbc, dbc)}", file=sys.stderr)
    smap = _signal_map(args, mapfile, db, absim, cal.model.kb)
    opts = ReplayOptions(args.time_base, args.log_channel, args.max_gap, args.shadow, limits)
    check_time_base(opts.time_base, absim)  # before anything is written
    out = args.out if args.out is not None else default_out(args.log)
    writable_folder(out)
    shadow = ecu_firmware(doc, origin, args.firmware) if args.shadow else None
    summary = replay_log(
        log,
        ObserverSmc(cal),
        smap,
        db,
        absim,
        opts,
        out,
        table=args.table,
        rerun=not args.no_rerun,
        progress=not args.quiet and sys.stderr.isatty(),
        ignored=dbc.ignored,
        shadow=shadow,
    )
    if not args.quiet:
        print(_headline(summary, out))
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


def writable_folder(out: Path) -> None:
    """Make ``out`` and check that files can be made in it, before anything is read or written; ConfigError
    naming it otherwise (a read-only folder, a file in the way, a full disk)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise ConfigError(f"cannot write the replay's outputs into {out}: {e.strerror or e}") from None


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


def _database(path: Path | None, mapfile: MapFile | None, strict: bool) -> tuple[UserDbc, bool]:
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
    try:
        return db.get_message_by_name(name).frame_id == frame_id
    except KeyError:
        return False


def _signal_map(args: argparse.Namespace, mapfile: MapFile | None, db, absim: bool, kb: float) -> SignalMap:
    if mapfile is not None:
        return mapfile.resolve(db, kb)
    if not absim:
        raise ConfigError(
            f"{args.dbc} is not absim's DBC: give --signals MAP naming its wheel-speed and brake "
            f"signals (docs/replay-dbc.md)"
        )
    return absim_map(db)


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


def replay_log(
    log: LogFile,
    fw: ObserverSmc,
    smap: SignalMap,
    db,
    absim: bool,
    opts: ReplayOptions,
    out: Path,
    table: str = "parquet",
    rerun: bool = True,
    progress: bool = False,
    chunk: int = 1 << 16,
    ignored: tuple[Leniency, ...] = (),
    shadow: Firmware | None = None,
) -> dict:
    """Replay ``log`` into ``out`` through the observer of ``fw`` (and, with ``opts.shadow``, the firmware
    ``shadow``, by default ``fw``); returns the summary (also written to out/summary.json, on failure too).
    ``ignored``: what a lenient load of the DBC ignored, for the summary."""
    # pyarrow and rerun only here: `absim replay --help` and `--to-bus` need neither
    from tools.replay.output import RecordingSink, TableSink

    start = time.perf_counter()
    rp = Replay(fw, smap, log, log.problems, opts, db, absim, shadow=shadow)
    if log.path.name in OUTPUTS and log.path.resolve().parent == out.resolve():
        raise ConfigError(
            f"{log.path}: the log is one of the outputs a replay into {out} replaces; choose another --out"
        )
    # an earlier replay's outputs go first (its summary before the rest), so that none of them is ever left
    # beside this one's; this one's are written under partial names and renamed when it ends
    for name in OUTPUTS:
        (out / name).unlink(missing_ok=True)
    remove_partials(out, OUTPUTS)
    final = {"table": out / f"estimates.{table}", "recording": out / "replay.rrd" if rerun else None}
    rec = RecordingSink(partial_name(final["recording"])) if rerun else None
    tab = TableSink(partial_name(final["table"]), log.unit, rp.columns(), table)
    bar = _Progress(log) if progress else None
    frames = 0
    counts: dict[int, int] = {}
    error: str | None = None
    reported = 0

    def consume(chunks) -> None:
        nonlocal reported
        for cols, status in rp.stream(chunks):
            tab.samples(cols)
            if rec is not None:
                rec.samples(cols)
                if status is not None:
                    rec.status(status)
                t_now = float(cols["t"][-1]) if cols["t"].size else 0.0
                for p in log.problems.examples[reported:]:
                    rec.event(t_now, "WARN", str(p))
                reported = len(log.problems.examples)
            if STOP.is_set():  # stopped while the reader was already done: stop here too
                break

    # Three threads: this one reads (python-can's readers are Python and set the pace), a worker decodes
    # and writes the outputs, and ``Replay.stream`` runs the compiled observer on a third, without the GIL.
    handoff = _Handoff()
    pool = ThreadPoolExecutor(1, thread_name_prefix="replay")
    worker = pool.submit(consume, handoff)
    try:
        for chunk_frames in log.chunks(chunk):
            frames += len(chunk_frames)
            ids, n = _unique_counts(chunk_frames.can_id)
            for i, c in zip(ids, n):
                counts[i] = counts.get(i, 0) + c
            handoff.put(chunk_frames, worker)
            if STOP.is_set():
                error = "interrupted"
                break
            if bar is not None:
                bar.update(frames)
        handoff.close(worker)
        worker.result()
        if STOP.is_set():
            error = "interrupted"
    except KeyboardInterrupt:
        error = "interrupted"
        raise
    except BaseException as e:  # recorded in the summary, then the CLI reports it
        error = str(e) if isinstance(e, AbsimError) else f"{type(e).__name__}: {e}"
        raise
    finally:
        handoff.close(worker, discard=True)
        pool.shutdown(wait=True)
        if bar is not None:
            bar.done()
        if error is None and not rp.samples:
            error = _no_samples(log, smap, db, counts)
        with contextlib.ExitStack() as closing:  # both closed, whichever fails
            closing.callback(tab.close)
            if rec is not None:
                closing.callback(rec.close)
                if error:
                    rec.event(rp.last_row["t"] if rp.last_row else 0.0, "ERROR", f"replay stopped: {error}")
        # what was replayed is kept, whole; a replay that got no sample leaves no empty table or recording
        kept = {}
        for key, path in final.items():
            if path is not None and rp.samples:
                os.replace(partial_name(path), path)
                kept[key] = path
            elif path is not None:
                partial_name(path).unlink(missing_ok=True)
        summary = _summary(
            log,
            rp,
            smap,
            absim,
            opts,
            out,
            frames,
            counts,
            db,
            time.perf_counter() - start,
            error,
            kept.get("table"),
            kept.get("recording"),
            ignored,
        )
        write_json(out / "summary.json", summary)
    if not rp.samples and error != "interrupted":
        raise LogError(error)
    return summary


#: what a replay writes into its folder
OUTPUTS = ("summary.json", "replay.rrd", "estimates.csv", "estimates.parquet")


def _no_samples(log: LogFile, smap: SignalMap, db, counts: dict[int, int]) -> str:
    seen = ", ".join(_by_message(db, counts)) or "none"
    return (
        f"{log.path} has no usable {smap.wheel.message.name} frame (0x{smap.wheel.message.frame_id:X}) to run "
        f"the observer on; messages in it: {seen}"
    )


def _by_message(db, counts: dict[int, int]) -> dict[str, int]:
    names = {can_id_of(m.frame_id, m.is_extended_frame): m.name for m in db.messages}
    return {
        names.get(i, f"0x{i & ~EXTENDED:X}" + (" (extended)" if i & EXTENDED else "")): c
        for i, c in sorted(counts.items())
    }


class _Handoff:
    """Chunks from the reading thread to the worker, at most two waiting; iterating it is the worker's side."""

    _END = object()

    def __init__(self) -> None:
        self.q: queue.Queue = queue.Queue(maxsize=2)
        self.closed = False

    def put(self, item, worker: Future) -> None:
        while True:
            if worker.done():  # it failed (its error, here) or it was stopped: nothing more to hand over
                worker.result()
                return
            try:
                self.q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def close(self, worker: Future, discard: bool = False) -> None:
        """No more chunks; with discard, drop those still waiting (the replay is stopping on an error)."""
        if self.closed:
            return
        self.closed = True
        if discard:
            with contextlib.suppress(queue.Empty):
                while True:
                    self.q.get_nowait()
        while not worker.done():
            try:
                self.q.put(self._END, timeout=0.1)
                return
            except queue.Full:
                continue

    def __iter__(self):
        while (item := self.q.get()) is not self._END:
            yield item


def _unique_counts(ids: np.ndarray) -> tuple[list[int], list[int]]:
    u, c = np.unique(ids, return_counts=True)
    return u.tolist(), c.tolist()


def _summary(
    log: LogFile,
    rp: Replay,
    smap: SignalMap,
    absim: bool,
    opts: ReplayOptions,
    out: Path,
    frames: int,
    counts: dict[int, int],
    db,
    elapsed: float,
    error: str | None,
    table: Path | None,
    rrd: Path | None,
    ignored: tuple[Leniency, ...],
) -> dict:
    by_message = _by_message(db, counts)
    last = rp.last_row or {}
    s = {
        "log": str(log.path),
        "format": log.suffix + (".gz" if log.gz else ""),
        "dbc": "absim" if absim else "user",
        "dbc_load": {"mode": "lenient" if ignored else "strict", "ignored": [i.as_dict() for i in ignored]},
        "signals": {"wheel_speed": str(smap.wheel), smap.brake_table: str(smap.brake), "map": smap.origin},
        "time_base": "tick" if rp.use_tick else "stamps",
        "frames": frames,
        "frames_by_message": by_message,
        "error_and_remote_frames": log.error_frames,
        "samples": rp.samples,
        "observer_restarts": rp.restarts,
        "span_s": last["t"] - rp.t_first if last and rp.t_first is not None else None,
        "problems": {
            "total": log.problems.total(),
            **log.problems.summary(),
            "kinds": {k: KINDS[k] for k in log.problems.counts},
        },
        "final": {k: last[k] for k in ("v_hat", "theta_hat", "z_hat", "x3_hat") if k in last},
        "shadow": opts.shadow,
        "shadow_firmware": rp.shadow_fw.name if opts.shadow else None,
        "elapsed_s": round(elapsed, 3),
        "samples_per_s": round(rp.samples / elapsed) if elapsed > 0 else None,
        "outputs": {"table": str(table) if table else None, "recording": str(rrd) if rrd else None},
        "outcome": "completed" if error is None else "interrupted" if error == "interrupted" else "failed",
        "stopped": error,
    }
    if absim:
        st = rp.status
        s["ecu_status"] = {
            "frames": st.frames,
            "max_abs_diff": st.max_abs,
            "resolution": {k: st.resolution[k] for k in st.max_abs},
            "within_resolution": all(st.max_abs[k] <= st.resolution[k] for k in st.max_abs) if st.max_abs else None,
        }
    return s


def _headline(s: dict, out: Path) -> str:
    line = (
        f"{s['log']}: {s['samples']} wheel-speed samples of {s['frames']} frames in {s['elapsed_s']:.2f} s"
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


class _Progress:
    """A one-line progress bar on stderr, redrawn at most every 0.2 s."""

    def __init__(self, log: LogFile) -> None:
        self.log = log
        self.start = self.last = time.perf_counter()

    def update(self, frames: int) -> None:
        now = time.perf_counter()
        if now - self.last < 0.2:
            return
        self.last = now
        f = self.log.progress
        done = f"[{'#' * int(f * 30):<30}] {f:4.0%} " if f is not None else ""
        print(
            f"\r{self.log.path.name} {done}{frames / 1e6:.2f} M frames {now - self.start:.1f} s",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def done(self) -> None:
        print(file=sys.stderr)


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
