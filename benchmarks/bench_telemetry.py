"""Benchmark: the ECU tick's cost with Rerun telemetry on and off, side by side in one run.

    .venv/bin/python benchmarks/bench_telemetry.py [--ticks N]

Each variant runs the same ECU ticks (decode the simulator's frames, one firmware tick, encode the answer)
in one process with no bus; "on" adds the telemetry row and bus-health values per tick, with the columns
flushed to a .rrd file by the background thread as in a run. Prints per-tick means and the ratio.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from dbc.codec import Codec
from dbc.runtime import TxLog
from dbc.telemetry import RerunOptions
from ecu.app import EcuApp
from ecu.firmware import Firmware
from dbc.telemetry import NodeTelemetry
from ecu.node import NODE, SIGNALS, ecu_signal_values

MS = 1_000_000


def run(ticks: int, telemetry: Path | None) -> float:
    """Mean wall time of one ECU tick [us]."""
    sim, ecu, tx = Codec.from_file(), EcuApp(Firmware(), Codec.from_file(tick_s=1e-3)), TxLog()
    tel = NodeTelemetry("ecu", SIGNALS, ecu.codec, NODE, ecu.events, RerunOptions("bench", telemetry), False) if telemetry else None
    frames = []
    for k in range(ticks):  # the simulator's side, prepared outside the timing
        omega = 92.0 - 0.01 * (k % 4000)
        batch = [sim.encode("DriverBrakeDemand", {"DriverPressure": 5000.0})] if k % 10 == 0 else []
        batch.append(sim.encode("WheelSpeedFront", {"WheelSpeedFL": omega, "WheelSpeedFR": omega}, tick=k))
        frames.append(batch)
    t0 = time.perf_counter()
    for k, batch in enumerate(frames):
        for f in batch:
            ecu.receive(f, k * MS)
        for f in ecu.step(k * MS):
            tx.add(f)
        if tel:
            tel.tick(k * 1e-3, k, ecu_signal_values(ecu, 0.0), tx.counts)
    elapsed = time.perf_counter() - t0
    if tel:
        tel.close(ticks * 1e-3, ticks, "bench done")
    return elapsed / ticks * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=5, help="alternate off and on this many times; best of each")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        run(200, None)  # warm up imports and caches
        offs, ons = [], []
        for i in range(args.repeat):  # alternated, so a busy moment of the machine hits both alike
            offs.append(run(args.ticks, None))
            ons.append(run(args.ticks, Path(d) / f"ecu{i}.rrd"))
    off, on = min(offs), min(ons)
    print(f"ECU tick over {args.ticks} ticks, best of {args.repeat}: telemetry off {off:.1f} us, on {on:.1f} us, "
          f"ratio {on / off:.2f}, telemetry's share {on - off:.1f} us of a 1000 us tick")


if __name__ == "__main__":
    main()
