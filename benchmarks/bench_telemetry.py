"""Benchmark: the ECU tick's cost with recording (CSV trace and Rerun telemetry) on and off, side by side.

    .venv/bin/python benchmarks/bench_telemetry.py [--ticks N] [--repeat R] [--no-run-file] [--write FILE | --no-write]

Each variant runs the same ECU ticks (decode the simulator's frames, one firmware tick, encode the answer)
in one process with no bus; "on" adds what ``ecu.node.serve`` does per tick: the records the compiled tick
wrote (``EcuApp.record_to``, a block every few ticks) and the bus health to a ``dbc.node.recorder.handle.Recorder``,
whose recorder process writes ecu_trace.csv and ecu.rrd as in a run (its
start and its finishing the files are outside the timing; its work runs beside the loop, as in a run).
Off, on and on with the recorder process stopped (SIGSTOP, its rows waiting in the shared ring: the node's
side alone, without the recorder working beside it on the other core) alternate, best of R each, as wall
time and as this process's CPU time (the node's cost: the recorder process's work is not in it, the price of
a core of its own on a busy machine is in the wall time). The ratio on against off is the median of the R
ratios of an "on" and the "off" run just before it: on this shared machine the same ticks cost 12 or 21 us
from one run to the next, so that the ratio of two bests compares a fast run with a slow one as often as not,
while two neighbouring runs mostly share the machine's state. Then ``Recorder.tick_rows``' own cost per tick,
alone, on the same records. The loop runs where a lockstep run's node does (``dbc.node.placement``): on a core reserved
for it, the recorder on the others.

First, the recording file a run leaves: one default ``absim run``, then the files its end merges into
run.rrd (the nodes' .rrd, the layout, the run's own part) merged by ``rerun rrd merge`` alone and by
``tools.run.recording.merge`` (``rerun rrd optimize``: merged and compacted in one pass, what ``absim run``
does), alternated, best of R: the time each takes (what compacting adds to ``absim run``), the file's size
and its chunks (the recording's, read back with rerun's RrdReader, and the layout's).
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from figure_file import Printout, add_write_argument

from dbc.codec import Codec
from dbc.node import placement
from dbc.node.recorder.handle import Recorder
from dbc.node.runtime import TxLog
from dbc.node.telemetry import RerunOptions
from ecu.app import BLOCK, EcuApp
from ecu.firmwares.observer_smc import ObserverSmc
from ecu.node import NODE
from ecu.node import recording as ecu_recording
from tools.run import recording

MS = 1_000_000


def recorder(out: Path, app: EcuApp, tx: TxLog) -> Recorder:
    """The ECU node's recorder, writing into ``out`` (``tx``: what the node sent), returned once its process is
    up (it has opened the .rrd): in a run it starts with the node, long before the simulator's first tick."""
    rec = Recorder(
        "ecu",
        out / "ecu_trace.csv",
        rerun=RerunOptions("bench", out / "ecu.rrd"),
        codec=app.codec,
        dbc_node=NODE,
        tx_counts=tx.counts,
        **ecu_recording(app),  # as the ECU node's
    )
    deadline = time.monotonic() + 30
    while not (out / "ecu.rrd").exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.2)
    return rec


def frames(ticks: int) -> list[list]:
    """The simulator's side of ``ticks`` ticks, prepared outside the timing."""
    sim, out = Codec.from_file(), []
    for k in range(ticks):
        omega = 92.0 - 0.01 * (k % 4000)
        batch = [sim.encode("DriverBrakeDemand", {"DriverPressure": 5000.0})] if k % 10 == 0 else []
        batch.append(sim.encode("WheelSpeedFront", {"WheelSpeedFL": omega, "WheelSpeedFR": omega}, tick=k))
        out.append(batch)
    return out


def run(batches: list[list], out: Path | None, stopped: bool = False) -> tuple[float, float]:
    """Mean wall time and CPU time of this process of one ECU tick [us], recording into ``out`` (None: no
    recording), with the recorder process stopped while the ticks run if ``stopped``."""
    app, tx = EcuApp(ObserverSmc(), Codec.from_file(tick_s=1e-3)), TxLog()
    app.warm_up()
    rec = recorder(out, app, tx) if out else None
    app.record_to(rec.tick_rows if rec else None)
    pid = int((out / ".ecu.recorder").read_text()) if stopped else None
    if pid:
        os.kill(pid, signal.SIGSTOP)
    t0, c0 = time.perf_counter(), time.process_time()
    for k, batch in enumerate(batches):
        for f in batch:
            app.receive(f, k * MS)
        for f in app.step(k * MS):
            tx.add(f)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if pid:
        os.kill(pid, signal.SIGCONT)
    if rec:
        app.hand_over()
        rec.close(len(batches) * 1e-3, len(batches), "bench done")
    return wall / len(batches) * 1e6, cpu / len(batches) * 1e6


def recorder_alone(rows: int, out: Path) -> float:
    """Mean cost per tick [us] of ``Recorder.tick_rows`` on the ECU's records, a block at a time as
    ``EcuApp.record_to`` hands them over, with nothing else in the loop."""
    app, tx = EcuApp(ObserverSmc(), Codec.from_file(tick_s=1e-3)), TxLog()
    for f in app.step(0):
        tx.add(f)
    blocks = []
    for k in range(0, rows, BLOCK):
        b = np.repeat(app.records[:1], BLOCK, axis=0)
        b[:, 0], b[:, 1] = (k + np.arange(BLOCK)) * 1e-3, k + np.arange(BLOCK)
        blocks.append(b)
    rec = recorder(out, app, tx)
    t0 = time.perf_counter()
    for b in blocks:
        rec.tick_rows(b)
    elapsed = time.perf_counter() - t0
    rec.close(rows * 1e-3, rows, "bench done")
    return elapsed / rows * 1e6


def chunks(rrd: Path) -> tuple[int, int, int]:
    """(the recording's chunks, its entities, the layout's chunks) of a .rrd, read back with RrdReader."""
    from rerun.chunk import RrdReader

    r = RrdReader(rrd)
    rec = list(r.stream())
    return len(rec), len({c.entity_path for c in rec}), sum(sum(1 for _ in r.stream(store=b)) for b in r.blueprints())


def run_file(repeat: int, out: Printout) -> None:
    """The default run's run.rrd: merged only against merged and compacted (``recording.merge``)."""
    absim = Path(sys.executable).with_name("absim")
    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "run"
        res = subprocess.run([str(absim), "run", "--out", str(run)], capture_output=True, text=True)
        if res.returncode != 0:
            raise SystemExit(f"absim run failed: {res.stderr.strip()[-300:]}")
        inputs = [run / n for n in (*recording.NODE_RECORDINGS, recording.BLUEPRINT, "run_meta.rrd")]
        merged, compact = Path(d) / "merged.rrd", Path(d) / "compact.rrd"
        t_merge, t_opt = [], []
        for _ in range(repeat):  # alternated
            t = time.perf_counter()
            subprocess.run(
                [*recording.rerun_cli(), "rrd", "merge", *map(str, inputs), "-o", str(merged)],
                check=True,
                capture_output=True,
            )
            t_merge.append(time.perf_counter() - t)
            t = time.perf_counter()
            recording.merge(inputs, compact)
            t_opt.append(time.perf_counter() - t)
        out(
            f"run.rrd of the default stop ({sum(p.stat().st_size for p in inputs) / 1e6:.1f} MB in "
            f"{len(inputs)} files), best of {repeat}:"
        )
        for name, path, t in (
            ("rrd merge alone", merged, min(t_merge)),
            ("merge + optimize (absim run)", compact, min(t_opt)),
        ):
            n, entities, layout = chunks(path)
            out(
                f"  {name:28} {t * 1e3:6.0f} ms  {path.stat().st_size / 1e6:5.2f} MB  {n:5d} chunks of "
                f"{entities} entities (+ {layout} of the layout)"
            )
        out(
            f"  compacting adds {(min(t_opt) - min(t_merge)) * 1e3:+.0f} ms to absim run's end "
            f"(goal: <= 8 MB and <= 200 chunks)\n"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=9, help="alternate off and on this many times; best of each")
    ap.add_argument("--no-run-file", action="store_true", help="skip the run.rrd figures (and their absim run)")
    add_write_argument(ap, "telemetry.md")
    args = ap.parse_args()
    out = Printout("Recording's cost: the ECU tick with recording on and off, and run.rrd", __file__, ("rerun-sdk",))
    if not args.no_run_file:
        run_file(args.repeat, out)
    batches = frames(args.ticks)
    # as in a lockstep run (dbc.node.placement): the node's tick on the core reserved for the chain, its recorder
    # on the others
    with tempfile.TemporaryDirectory() as d, placement.reserve(placement.CHAIN):
        run(batches[:200], None)  # warm up imports and caches
        offs, ons, stops, alone = [], [], [], []
        for i in range(args.repeat):  # alternated, so a busy moment of the machine hits all alike
            offs.append(run(batches, None))
            for name, runs in (("on", ons), ("stopped", stops)):
                (Path(d) / f"{name}{i}").mkdir()
                runs.append(run(batches, Path(d) / f"{name}{i}", stopped=name == "stopped"))
        for i in range(args.repeat):
            (Path(d) / f"alone{i}").mkdir()
            alone.append(recorder_alone(args.ticks, Path(d) / f"alone{i}"))
    (wall_off, cpu_off), (wall_on, cpu_on), (wall_st, cpu_st) = (
        tuple(min(r[i] for r in runs) for i in (0, 1)) for runs in (offs, ons, stops)
    )
    # the pairs' ratios (wall, CPU): each "on" against the "off" just before it
    wall_ratio, cpu_ratio = (statistics.median(on[i] / off[i] for on, off in zip(ons, offs)) for i in (0, 1))
    cpu_extra = statistics.median(on[1] - off[1] for on, off in zip(ons, offs))
    out(f"ECU tick over {args.ticks} ticks, best of {args.repeat}, wall time / CPU time of the node's process:")
    out(
        f"  recording off {wall_off:.2f} / {cpu_off:.2f} us, on {wall_on:.2f} / {cpu_on:.2f} us, on with the "
        f"recorder stopped (the node's side alone) {wall_st:.2f} / {cpu_st:.2f} us; Recorder.tick_rows alone "
        f"{min(alone):.2f} us"
    )
    # the last line is the figure (benchmarks/bench_bus.py quotes it)
    out(
        f"on against off, median of {args.repeat} neighbouring pairs: CPU ratio {cpu_ratio:.2f} "
        f"({cpu_extra:+.2f} us per tick; best {cpu_on:.2f} against {cpu_off:.2f} us; Recorder.tick_rows alone "
        f"{min(alone):.2f} us, {min(alone) / cpu_off:.1%}); wall ratio {wall_ratio:.2f}"
    )
    out.write(args.write, __doc__)


if __name__ == "__main__":
    main()
