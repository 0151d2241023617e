"""The injector node: the bus and process faults of ``dbc.node.faults`` (flood, attack, kill, hang), from one process
on the bus that ``absim run`` starts beside the logger when a run has such faults.

It knows the simulated time from the wheel-speed frames' Tick, as any node on the bus could, and acts when
the tick it hears enters a fault's window:

* ``flood``: ``load`` of the bus's capacity (a classic 8-byte frame with stuffing is about 125 bits, so 500 kbit/s
  carry 4 frames a millisecond) in frames of ids the DBC does not define, every tick.
* ``attack``: an attacker that has the bus secret but not the SecOC keys. ``forge``: for every wheel-speed
  frame, a BrakeCommand of 0 Pa in ABS_ACTIVE with a valid E2E (public CRC and Data IDs, the current Tick, the
  next alive counter) and a made-up MAC; ``replay``: every genuine BrakeCommand it hears, sent again;
  ``random``: frames of the DBC's ids with random bytes and random lengths.
* ``kill``: SIGKILL of a node's process (the pids ``absim run`` passes); ``hang``: SIGSTOP of the ECU at
  ``at`` and SIGCONT at ``until`` (and at the injector's own stop, so that the ECU can end cleanly).

What it sent is counted like any node's (``injector.json``: ``tx``, and its actions with their ticks), so
that the run can check its frames against the CAN log too.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import sys
import time
from pathlib import Path

from dbc.node import placement
from dbc.node.lean import node_process
from dbc.node.lifeline import die_with_parent
from dbc.node.runtime import STOP, TxLog, install_stop_handlers, node_main, signal_ready, write_json

BITS_PER_FRAME = 125  #: a classic CAN frame of 8 data bytes, with its overhead and bit stuffing (~111-135 bits)
FLOOD_IDS = tuple(range(0x7E0, 0x7F0))  #: ids absim's DBC does not define (a babbling diagnostic node)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    from dbc.node.bus import add_bus_arguments
    from dbc.node.faults import add_fault_argument

    ap.add_argument("--scenario", type=Path, default=None, help="scenario file (TOML): its tick and [[fault]] entries")
    ap.add_argument("--out", type=Path, required=True, help="run folder: the ready file and injector.json")
    ap.add_argument(
        "--pid", action="append", default=[], metavar="NODE=PID", help="a node's process, for kill and hang"
    )
    add_fault_argument(ap)
    add_bus_arguments(ap)


class Injector:
    """The bus and process faults of a run, driven by the ticks it hears. ``send(frame)`` puts a frame on the bus."""

    def __init__(self, faults, tick_s: float, pids: dict[str, int], send) -> None:
        import can

        from dbc.codec import Codec
        from dbc.messages import MESSAGES

        self._can = can
        self.send = send
        self.tick_s = tick_s
        self.pids = pids
        self.actions: list[tuple[int, str]] = []  #: (tick, what was done)
        self.faults = [
            (f, *f.window(tick_s), f.rng("injector")) for f in faults if f.kind in ("flood", "attack", "kill", "hang")
        ]
        self.done: set[int] = set()  #: faults whose one-off action (kill, hang's stop) was taken
        self.stopped: set[int] = set()  #: pids this injector stopped (SIGSTOP) and has not continued
        db = Codec.from_file().db
        self._command = db.get_message_by_name("BrakeCommand")
        self._brake_ids = MESSAGES["BrakeCommand"].e2e.data_ids
        self._ids = [(m.frame_id, m.length) for m in db.messages]
        self._counter = 0
        self._flood_carry = 0.0
        self.tick = -1

    def on_frame(self, msg) -> None:
        """A frame heard on the bus: a wheel-speed frame moves time on; a BrakeCommand is there to replay."""
        from dbc.messages import unwrap_tick

        if msg.arbitration_id == self._command.frame_id:
            self._counter = msg.data[1] & 0x0F if len(msg.data) > 1 else self._counter
            for f, first, last, _ in self.faults:
                if f.kind == "attack" and f["mode"] == "replay" and first <= self.tick < last:
                    for _ in range(f["rate"]):
                        self._out(
                            self._can.Message(
                                arbitration_id=msg.arbitration_id, data=msg.data, is_fd=msg.is_fd, is_extended_id=False
                            )
                        )
            return
        if msg.arbitration_id != 0x100 or len(msg.data) < 4:
            return
        tick = unwrap_tick(self.tick, msg.data[2] | msg.data[3] << 8)
        if tick <= self.tick:
            return
        self.tick = tick
        for i, (f, first, last, rng) in enumerate(self.faults):
            if f.kind == "kill" and tick >= first and i not in self.done:
                self.done.add(i)
                self._signal(f["node"], signal.SIGKILL, f"SIGKILL {f['node']}")
            elif f.kind == "hang":
                if first <= tick < last and i not in self.done:
                    self.done.add(i)
                    self._signal("ecu", signal.SIGSTOP, "SIGSTOP ecu")
                elif tick >= last and i in self.done and self.pids.get("ecu") in self.stopped:
                    self._signal("ecu", signal.SIGCONT, "SIGCONT ecu")
            elif first <= tick < last:
                if f.kind == "flood":
                    self._flood(f, rng)
                elif f["mode"] == "forge":
                    for _ in range(f["rate"]):
                        self._forge(tick)
                elif f["mode"] == "random":
                    for _ in range(f["rate"]):
                        self._random(rng)

    def _out(self, frame) -> None:
        self.send(frame)

    def _signal(self, node: str, sig: int, what: str) -> None:
        pid = self.pids.get(node)
        if pid is None:
            self.actions.append((self.tick, f"{what}: no such process"))
            return
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            self.actions.append((self.tick, f"{what}: already gone"))
            return
        if sig == signal.SIGSTOP:
            self.stopped.add(pid)
        elif sig == signal.SIGCONT:
            self.stopped.discard(pid)
        self.actions.append((self.tick, what))

    def _flood(self, f, rng: random.Random) -> None:
        self._flood_carry += f["load"] * f["bitrate"] * self.tick_s / BITS_PER_FRAME
        n, self._flood_carry = int(self._flood_carry), self._flood_carry - int(self._flood_carry)
        for _ in range(n):
            self._out(
                self._can.Message(arbitration_id=rng.choice(FLOOD_IDS), data=rng.randbytes(8), is_extended_id=False)
            )

    def _forge(self, tick: int) -> None:
        from dbc.e2e import crc
        from dbc.messages import BrakeMode

        self._counter = (self._counter + 1) % 16
        data = bytearray(
            self._command.encode(
                {
                    "Crc": 0,
                    "AliveCounter": self._counter,
                    "BrakeMode": int(BrakeMode.ABS_ACTIVE),
                    "Tick": tick % 65536,
                    "BrakePressureCmd": 0.0,
                    "SecOCFreshness": tick % 65536,
                    "SecOCMac": 0,
                }
            )
        )
        data[0] = crc(data, self._brake_ids)  # a valid E2E: the CRC and its Data IDs are public
        self._out(self._can.Message(arbitration_id=self._command.frame_id, data=data, is_fd=True, is_extended_id=False))

    def _random(self, rng: random.Random) -> None:
        fid, length = rng.choice(self._ids)
        n = rng.choice((length, 8, 16)) if length == 16 else rng.choice((length, rng.randrange(0, 9)))
        self._out(self._can.Message(arbitration_id=fid, data=rng.randbytes(n), is_fd=n > 8, is_extended_id=False))

    def release(self) -> None:
        """Continue every process this injector stopped (the run's teardown must reach it)."""
        for pid in list(self.stopped):
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
            self.actions.append((self.tick, f"SIGCONT {pid} at the injector's stop"))
        self.stopped.clear()


def run(args: argparse.Namespace) -> int:
    from dbc.base.scenario_file import load_scenario, tick_of
    from dbc.node.bus import open_bus
    from dbc.node.faults import all_faults

    placement.apply(placement.SIDE)
    install_stop_handlers()
    die_with_parent()
    doc, origin = load_scenario(args.scenario)
    faults = all_faults(doc, origin, args.fault)
    pids = {}
    for item in args.pid:
        name, _, pid = item.partition("=")
        pids[name] = int(pid)
    tx = TxLog()
    report: dict = {"faults": [f.spec() for f in faults]}
    bus_lost = None
    with open_bus(args) as bus:
        inj = Injector(faults, tick_of(doc, origin), pids, lambda m: tx.send(bus, [m]))
        signal_ready(args.out, "injector")
        try:
            while not STOP.is_set():
                msg = bus.recv(0.05)
                if msg is not None:
                    inj.on_frame(msg)
        except Exception as e:  # noqa: BLE001 - the bus is gone (a killed bus server): wait to be stopped
            bus_lost = repr(e)
        finally:
            inj.release()
        report.update(tx=tx.summary(), actions=inj.actions, last_tick=inj.tick, bus_lost=bus_lost)
        write_json(args.out / "injector.json", report)
        while bus_lost and not STOP.is_set():
            time.sleep(0.05)
    return 0


def main(argv: list[str] | None = None) -> int:
    return node_main("python -m tools.run.injector", __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    node_process()
    sys.exit(main())
