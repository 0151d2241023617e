"""Benchmark: replay's speed, each figure and ratio measured side by side in one run.

    .venv/bin/python benchmarks/bench_replay.py [--samples N] [--repeat R] [--write FILE | --no-write]

A synthetic drive (``tests.support.synthetic``: wheel speed, brake command at 1 kHz, driver demand at 100 Hz, about
2.1 frames per wheel-speed sample) is written as candump .log, .asc and .blf by python-can. Then, best of R
runs each, alternated so a busy moment of the machine hits all alike:

1. in memory, the frames already in columns: decode + observer (``Replay.stream``, the compiled observer
   on a second thread while the next chunk is decoded), then the same with the columnar Rerun recording;
   in wheel-speed samples per second (target: 1 million or more); beside them the compiled observer alone;
2. from the file, per format: python-can's reader alone (``for msg in can.LogReader(f)``), absim's whole
   replay (``replay_log``: read, decode, observer, replay.rrd, estimates.parquet, summary.json) and its ratio to
   the reader (target: 1.5 or less);
3. the naive path on the .log (``tests.support.replay_reference``: LogReader, cantools per frame, ``observer_step``
   in Python), its ratio to absim's replay, and the largest difference between the two paths' estimates.

numba's compilation is done (and cached) before anything is timed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from figure_file import Printout, add_write_argument

# the test helpers (tests.support) are not installed: the repository root on the path
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can
import numpy as np
import pyarrow.parquet as pq

from dbc.codec import load_file
from ecu.firmwares.observer_smc import ObserverSmc
from tests.support.replay_reference import replay_reference
from tests.support.synthetic import drive_frames, write_log
from tools.replay.driver import replay_log
from tools.replay.engine import Replay, ReplayOptions
from tools.replay.logfile import LogFile, Problems, reader_options
from tools.replay.output import RecordingSink
from tools.replay.signalmap import absim_map

FORMATS = (".log", ".asc", ".blf")


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000, help="wheel-speed samples in the drive (default 200000)")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs of each (default 3)")
    add_write_argument(ap, "replay.md")
    args = ap.parse_args()
    out = Printout("Replay's speed", __file__, ("python-can", "numba", "rerun-sdk"))
    fw, db = ObserverSmc(), load_file()
    smap = absim_map(db)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        t = time.perf_counter()
        frames = list(drive_frames(args.samples))
        for ext in FORMATS:
            write_log(str(d / f"drive{ext}"), frames)
        out(
            f"drive: {args.samples} wheel-speed samples, {len(frames)} frames; written as {' '.join(FORMATS)} "
            f"in {time.perf_counter() - t:.1f} s"
        )
        del frames
        log = d / "drive.log"
        chunks = list(LogFile(log).chunks())

        def core(rrd: Path | None) -> None:
            rp = Replay(fw, smap, LogFile(log), Problems(), ReplayOptions(), db, True)
            sink = RecordingSink(rrd) if rrd else None
            for cols, _ in rp.stream(chunks):  # as replay_log runs it: the observer on its own thread
                if sink:
                    sink.samples(cols)
            if sink:
                sink.close()

        core(None)  # compile (or load numba's cache) and warm up
        n = args.samples
        t_core = best(lambda: core(None), args.repeat)
        t_rrd = best(lambda: core(d / "core.rrd"), args.repeat)
        rp = Replay(fw, smap, LogFile(log), Problems(), ReplayOptions(), db, True)
        prepared = [rp._prepare(c) for c in chunks]

        def observer_alone() -> None:
            rp.state = None
            for p in prepared:
                rp._observe(p)

        t_obs = best(observer_alone, args.repeat)
        out(f"\nin memory, {n} samples:")
        out(f"  the compiled observer alone  {t_obs:7.3f} s  {n / t_obs / 1e6:6.2f} M samples/s")
        out(f"  decode + observer            {t_core:7.3f} s  {n / t_core / 1e6:6.2f} M samples/s  (target >= 1)")
        out(
            f"  + columnar Rerun recording   {t_rrd:7.3f} s  {n / t_rrd / 1e6:6.2f} M samples/s  "
            f"(the recording alone {t_rrd - t_core:.3f} s)"
        )

        out("\nfrom the file (whole replay: read, decode, observer, replay.rrd, estimates.parquet, summary.json):")
        out(f"  {'format':7} {'python-can read':>16} {'absim replay':>13} {'ratio':>6}  (target ratio <= 1.5)")
        fast = {}
        for ext in FORMATS:
            path = d / f"drive{ext}"
            dest = d / f"out{ext}"
            dest.mkdir()
            reads, replays = [], []
            for _ in range(args.repeat):  # alternated
                t = time.perf_counter()
                for _msg in can.LogReader(str(path), **reader_options(path)):
                    pass
                reads.append(time.perf_counter() - t)
                t = time.perf_counter()
                replay_log(LogFile(path, Problems()), fw, smap, db, True, ReplayOptions(), dest)
                replays.append(time.perf_counter() - t)
            r, p = min(reads), min(replays)
            fast[ext] = p
            out(f"  {ext:7} {r:14.3f} s {p:11.3f} s {p / r:6.2f}")

        t = time.perf_counter()
        ref = replay_reference(str(log), fw, smap, use_tick=True)
        t_naive = time.perf_counter() - t
        t_fast = fast[".log"]
        est = pq.read_table(d / "out.log" / "estimates.parquet")
        diff = {k: float(np.max(np.abs(est[k].to_numpy() - ref[k]))) for k in ("v_hat", "theta_hat", "z_hat", "x3_hat")}
        out(
            f"\nnaive path on .log (LogReader + cantools per frame + observer_step in Python): {t_naive:.3f} s, "
            f"{t_naive / t_fast:.1f}x absim's replay ({t_fast:.3f} s)"
        )
        out("  largest difference between the paths' estimates: " + ", ".join(f"{k} {v:.1e}" for k, v in diff.items()))
    out.write(args.write, __doc__)


if __name__ == "__main__":
    main()
