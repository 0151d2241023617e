"""The ECU process: ``absim ecu`` / ``python -m ecu``. Runs until stopped (SIGTERM or Ctrl-C).

Lockstep (the default): the ECU computes on arrival. It collects the simulator's batch for a tick and,
when WheelSpeedFront closes it, decodes the batch at that tick's time (tick x period), runs one tick and
answers with the same tick; BrakeCommand is the last frame of its answer.

Real-time: a tick every period of the wall clock with absolute deadlines; each tick takes the newest
valid wheel speed. At the end it reports how late ticks started (p50, p99, max) and the deadline misses.
"""

from __future__ import annotations

import argparse
import dataclasses
import threading
from pathlib import Path

from dbc.bus import add_bus_arguments, describe, drain, open_bus
from dbc.codec import Codec
from dbc.config import load_scenario
from dbc.messages import unwrap_tick
from dbc.runtime import (
    STOP,
    Lateness,
    Ticker,
    TxLog,
    die_with_parent,
    install_stop_handlers,
    node_main,
    signal_ready,
    stop_reason,
    write_json,
)
from dbc.recorder import Recorder
from dbc.telemetry import RerunOptions, add_rerun_arguments, options_from
from ecu.app import EcuApp, EcuTick
from ecu.config import ecu_config
from ecu.firmware import Firmware

NODE = "ECU"


#: ecu_trace.csv's columns: a tick's row, what the recorder gets
TRACE_COLUMNS = (*EcuTick._fields, "late_ms")
#: the Rerun entities /ecu/<signal>, each an expression over the row's columns (computed by the recorder)
SIGNALS = {"omega_meas": "omega", "z_hat": "z_hat", "v_hat": "v_hat", "x3_hat": "x3_hat", "vr_hat": "-x3_hat",
           "theta_hat": "theta_hat", "theta_raw": "theta_raw", "e_y": "e_y", "nu": "nu", "nu_eq": "nu_eq",
           "s_hat": "s_hat", "slip_hat": "slip_hat", "sigma": "sigma", "pb_control": "pb_control", "pb_cmd": "pb_cmd",
           "mode": "mode", "faults": "faults", "late_ms": "late_ms"}


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--scenario", type=Path, default=None, help="scenario file (TOML) with the [ecu] calibration")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="time mode (default: lockstep)")
    ap.add_argument("--out", type=Path, default=None, help="folder for ecu_trace.csv and ecu.json")
    add_bus_arguments(ap)
    add_rerun_arguments(ap)


def run(args: argparse.Namespace) -> int:
    """The process: signals, the scenario's calibration, the bus, then ``serve`` until stopped."""
    install_stop_handlers()
    die_with_parent()
    doc, origin = load_scenario(args.scenario)
    cal, limits = ecu_config(doc, origin)
    app = EcuApp(Firmware(cal), Codec.from_file(tick_s=cal.controller.tick), limits)
    with open_bus(args) as bus:
        serve(app, bus, args.out, args.mode, describe(args), rerun=options_from(args, "ecu"))
    return 0


def serve(app: EcuApp, bus, out: Path | None, mode: str, bus_desc: str = "", stop: threading.Event | None = None,
          rerun: RerunOptions = RerunOptions(enabled=False)) -> dict:
    """Run the ECU on ``bus`` until ``stop`` is set (by default ``STOP``: SIGTERM or SIGINT); write
    ecu_trace.csv, ecu.json (and ecu.rrd) into ``out``."""
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    tx = TxLog()
    period = round(app.tick_s * 1e9)
    stats: dict = {"mode": mode, "bus": bus_desc, "tick_s": app.tick_s, "end": "stopped"}
    stop = STOP if stop is None else stop
    running = lambda: not stop.is_set()  # noqa: E731
    ticker = None
    rec = Recorder("ecu", out / "ecu_trace.csv" if out else None, TRACE_COLUMNS, rerun, app.codec, NODE,
                   mode == "realtime", signals=SIGNALS, events=app.events)
    rec.event(0.0, 0, "INFO", f"ECU started ({mode}, {bus_desc})")

    def answer(t_ns: int, late_ms: float = 0.0) -> None:
        tx.send(bus, app.step(t_ns))
        p = app.last  # sim_tick < 0 (before the simulator's first frame): the trace only, no place on its timeline
        rec.tick(p.t, p.sim_tick, (*p, late_ms), tx.counts)

    signal_ready(out, "ecu")
    try:
        if mode == "lockstep":
            _lockstep(app, bus, answer, period, running)
        else:
            ticker = Ticker(period)
            _realtime(app, bus, answer, ticker, running)
        stats["end"] = stop_reason() if stop is STOP else "stopped"
    finally:
        # the report first: it must survive whatever closing the other files does
        if ticker is not None:
            stats["lateness"] = Lateness.of(ticker.lateness_ns, period)._asdict()
        stats.update(ticks=app.k, tx=tx.summary(), rx=dataclasses.asdict(app.codec.counts()))
        if app.last is not None:
            stats["last"] = app.last._asdict()
        if out:
            write_json(out / "ecu.json", stats)
        tick = max(app.answer_tick, 0)
        rec.close(tick * app.tick_s, tick, f"ECU {stats['end']} after {app.k} ticks")  # the trace and .rrd complete
    return stats


def _lockstep(app: EcuApp, bus, answer, period: int, running) -> None:
    own = app.codec.ids_sent_by(NODE)
    front = app.codec.db.get_message_by_name("WheelSpeedFront").frame_id
    batch = []
    last_tick = -1  # unwrapped
    while running():
        msg = bus.recv(0.1)
        if msg is None or msg.arbitration_id in own:
            continue
        batch.append(msg)
        tick16 = app.codec.peek_tick(msg) if msg.arbitration_id == front else None
        if tick16 is None:
            continue
        last_tick = unwrap_tick(last_tick, tick16)
        t_ns = last_tick * period
        for m in batch:
            app.receive(m, t_ns)
        batch.clear()
        answer(t_ns)


def _realtime(app: EcuApp, bus, answer, ticker: Ticker, running) -> None:
    own = app.codec.ids_sent_by(NODE)
    while running():
        late = ticker.wait()
        t_ns = ticker.now_ns()
        for msg in drain(bus, own):
            app.receive(msg, t_ns)
        answer(t_ns, late / 1e6)


def main(argv: list[str] | None = None) -> int:
    return node_main("python -m ecu", __doc__, add_arguments, run, argv)
