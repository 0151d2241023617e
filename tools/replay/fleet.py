"""Fleet replay: ``absim replay LOG LOG ...`` or ``absim replay FOLDER``, the logs replayed on the Dask engine
(``tools.engine.cluster``: a LocalCluster, or ``--scheduler``), one summary row per log.

Each log is replayed as ``absim replay LOG`` replays one (``tools.replay.driver.replay_log``: the same --dbc,
--signals, --scenario, --shadow and the rest), into a folder of its own under ``--out`` (named as a single
replay names its default folder), and its summary becomes one row of ``OUT/fleet.parquet``. A log that cannot
be replayed (unreadable, unknown format, no wheel-speed frame, a problem under ``--strict``) is a row with
status ``failed``, its error and its problems, never a failed command. The DBC, the signal map and the
scenario are checked once, before any log is sent out: a bad one is the command's error.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import sys
import time
from pathlib import Path

from dbc.base.errors import AbsimError, ConfigError, one_line
from tools.replay.setup import ReplayFlags, check_shadow_firmware, flags_of, replay_into, replay_setup

TABLE = "fleet.parquet"
COLUMNS = (
    "log",
    "status",
    "error",
    "out",
    "format",
    "frames",
    "samples",
    "span_s",
    "observer_restarts",
    "problems_total",
    "problems",
    "v_hat_final",
    "theta_hat_final",
    "outcome",
    "elapsed_s",
)
TASKS_PER_WORKER = 4  #: a task holds at most this share of the logs still to send, per worker
MAX_BATCH = 8  #: logs per task at most


def fleet_logs(paths: list[Path]) -> list[Path]:
    """The logs named: files as given, and every file of a folder whose format python-can reads (sorted)."""
    from tools.replay.logfile import FORMATS, _format_of

    logs = []
    for p in paths:
        if p.is_dir():
            found = sorted(
                f for f in p.iterdir() if f.is_file() and not f.name.startswith(".") and _format_of(f)[0] in FORMATS
            )
            if not found:
                raise ConfigError(f"{p}: no CAN log in the folder (python-can reads {' '.join(FORMATS)})")
            logs += found
        else:
            logs.append(p)
    return list(dict.fromkeys(logs))


def reads_mf4(logs: list[Path]) -> bool:
    """Whether any of the logs is an .mf4 file (python-can reads those through asammdf)."""
    from tools.replay.logfile import _format_of

    return any(_format_of(log)[0] == ".mf4" for log in logs)


def out_name(log: Path) -> str:
    """A log's folder under the fleet's --out: its file name and 8 hex digits of its absolute path (two logs of
    one name in two folders get two folders)."""
    digest = hashlib.sha256(str(log.resolve()).encode("utf-8", "surrogateescape")).hexdigest()[:8]
    return f"{log.name}-{digest}"


def replay_one(log: Path, out: Path, o: ReplayFlags) -> dict:
    """One log's replay into ``out``, as its summary row (failed, with its error and problems, if it failed)."""
    from tools.replay.logfile import LogFile, Problems

    row = dict.fromkeys(COLUMNS)
    row.update(log=str(log), out=str(out), status="ok")
    problems = Problems(strict=o.strict)
    t0 = time.perf_counter()
    try:
        s = replay_into(LogFile(log, problems), out, o)
        row.update(
            format=s["format"],
            frames=s["frames"],
            samples=s["samples"],
            span_s=s["span_s"],
            observer_restarts=s["observer_restarts"],
            v_hat_final=s["final"].get("v_hat"),
            theta_hat_final=s["final"].get("theta_hat"),
            outcome=s["outcome"],
            error=s["stopped"],
        )
        if s["outcome"] != "completed":
            row["status"] = "failed"
    except Exception as e:  # a bad log is a row with its problems
        row.update(
            status="failed",
            outcome="failed",
            error=one_line(str(e) if isinstance(e, AbsimError) else f"{type(e).__name__}: {e}", 500),
        )
    row["problems_total"] = problems.total()
    row["problems"] = ", ".join(f"{n} {k}" for k, n in problems.counts.items()) or None
    row["elapsed_s"] = round(time.perf_counter() - t0, 3)
    return row


def fleet_batches(work: list, workers: int) -> list[list]:
    """``work`` cut into tasks in order, each ``1 / (workers * TASKS_PER_WORKER)`` of what is left to send (at most
    MAX_BATCH, at least one log): few tasks while many logs are left, one log a task at the end, so that the
    workers run out of logs within about one log of each other (tasks of 8 logs to the end left one worker
    idle for up to 8 logs' time)."""
    tasks, i = [], 0
    while i < len(work):
        size = max(1, min(MAX_BATCH, -(-(len(work) - i) // (workers * TASKS_PER_WORKER))))
        tasks.append(work[i : i + size])
        i += size
    return tasks


def replay_batch(batch: list[tuple[str, str]], o: ReplayFlags) -> list[dict]:
    return [replay_one(Path(log), Path(out), o) for log, out in batch]


def warm_up(o: ReplayFlags) -> None:
    """Compile (or load from numba's cache) replay's observer loop in this worker, once, and load what every
    log's replay shares (``replay_setup``): a few samples through ``run_observer``, whatever the logs' DBC."""
    import numpy as np

    from ecu.firmwares.observer_smc import ObserverSmc
    from tools.replay.kernel import run_observer

    cal = replay_setup(o).calibration
    n = 4
    run_observer(
        np.full(n, 1e-3), np.full(n, 90.0), np.zeros(n), np.array([True] + [False] * (n - 1)), ObserverSmc(cal).design
    )


def replay_fleet(args: argparse.Namespace) -> int:
    """``absim replay`` with several logs or a folder (module docstring)."""
    from dbc.node.runtime import atomic_output, write_json
    from tools.engine.cluster import Engine, engine_options

    if args.to_bus:
        raise ConfigError("--to-bus plays one log onto the bus; a fleet replays offline")
    logs = fleet_logs(list(args.log))
    o = flags_of(args)
    replay_setup(o)  # a bad --dbc, --signals or --scenario is the command's error, before any log goes out
    check_shadow_firmware(o)
    out = args.out if args.out is not None else Path("runs/replay") / f"fleet-{out_name(logs[0])}"
    out.mkdir(parents=True, exist_ok=True)
    work = [(str(log), str(out / out_name(log))) for log in logs]
    engine = engine_options(args, progress=not args.quiet and sys.stdout.isatty())
    rows: list[dict] = []
    t0 = time.perf_counter()
    outcome, start_s, run_s, workers = "failed", None, None, None
    try:
        # no .mf4 among the logs: the workers start without asammdf and pandas (tools.engine.lean_worker)
        with Engine(engine, functools.partial(warm_up, o), lean=not reads_mf4(logs)) as eng:
            start_s = time.perf_counter() - t0  # the cluster up, replay's kernel loaded in each worker
            for got in eng.map(functools.partial(replay_batch, o=o), fleet_batches(work, eng.workers)):
                rows += got
            workers = eng.workers
            run_s = time.perf_counter() - t0 - start_s
        outcome = "completed"
    except KeyboardInterrupt:
        outcome = "interrupted"
        raise
    finally:
        import pyarrow as pa
        import pyarrow.parquet as pq

        order = {log: i for i, (log, _) in enumerate(work)}
        rows.sort(key=lambda r: order[r["log"]])
        if rows or outcome != "completed":
            with atomic_output(out / TABLE) as tmp:
                pq.write_table(pa.Table.from_pylist(rows, schema=_schema()), tmp)
            write_json(
                out / "fleet.json",
                {
                    "logs": len(work),
                    "replayed": len(rows),
                    "outcome": outcome,
                    "failed": sum(r["status"] != "ok" for r in rows),
                    "wall_s": round(time.perf_counter() - t0, 3),
                    "workers": workers,
                    "start_s": start_s and round(start_s, 3),
                    "run_s": run_s and round(run_s, 3),
                    "table": str(out / TABLE),
                },
            )
    failed = [r for r in rows if r["status"] != "ok"]
    if not args.quiet:
        print(
            f"absim replay: {len(rows)} logs on {workers} worker(s) in {time.perf_counter() - t0:.1f} s, "
            f"{len(failed)} failed; one row per log in {out / TABLE}"
        )
        for r in failed:
            print(f"absim replay: {r['log']}: {r['error']}", file=sys.stderr)
    return 0


def _schema():
    import pyarrow as pa

    types = {
        "frames": pa.int64(),
        "samples": pa.int64(),
        "observer_restarts": pa.int64(),
        "problems_total": pa.int64(),
        "span_s": pa.float64(),
        "v_hat_final": pa.float64(),
        "theta_hat_final": pa.float64(),
        "elapsed_s": pa.float64(),
    }
    return pa.schema([pa.field(c, types.get(c, pa.string())) for c in COLUMNS])
