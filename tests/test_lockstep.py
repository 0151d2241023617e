"""Lockstep on a real python-can bus (virtual, two threads): a late answer is missed once, and lockstep
resumes as soon as the ECU is heard again."""

from __future__ import annotations

import threading
import time
import uuid

import can

from dbc.base.scenario_file import load_scenario
from dbc.codec import Codec
from ecu.app import EcuApp
from ecu.firmwares.observer_smc import ObserverSmc
from tests.support.runs import DATA
from vehicle_sim import node as sim_node
from vehicle_sim.app import SimApp
from vehicle_sim.scenario import sim_scenario


def slow_once_ecu(
    ecu: EcuApp, bus: can.BusABC, stop: threading.Event, stall_at: int, stall_s: float, answered: list[int]
) -> None:
    """The ECU application on the bus, answering every tick, except that it stalls once before tick stall_at."""
    own = ecu.codec.ids_sent_by("ECU")
    while not stop.is_set():
        msg = bus.recv(0.05)
        if msg is None or msg.arbitration_id in own:
            continue
        tick = ecu.codec.peek_tick(msg) if msg.arbitration_id == 0x100 else None
        t = (tick if tick is not None else max(ecu.answer_tick, 0)) * 1_000_000
        ecu.receive(msg, t)
        if tick is None:
            continue
        if tick == stall_at:
            time.sleep(stall_s)
        for f in ecu.step(t):
            bus.send(f)
        answered.append(tick)


class WatchedSim(SimApp):
    """The simulator application, noting at each tick whether the ECU's answer to it had arrived."""

    def advance(self):
        self.on_time = [*getattr(self, "on_time", []), self.answered()]
        return super().advance()


def test_a_stalled_ecu_is_run_past_and_lockstep_resumes_when_it_is_heard_again():
    channel = f"lockstep-{uuid.uuid4().hex[:6]}"
    doc, origin = load_scenario(DATA / "short.toml")
    sc = sim_scenario(doc, origin)
    stop, answered = threading.Event(), []
    sim = WatchedSim(sc, Codec.from_file(tick_s=sc.tick))
    with (
        can.Bus(interface="virtual", channel=channel) as sim_bus,
        can.Bus(interface="virtual", channel=channel) as ecu_bus,
    ):
        # the stall outlasts the simulator's wait by 20 ms: long enough to be run past, short enough for the
        # ECU to be heard again before the compiled simulator, not waiting, has run through the last ticks
        # the ECU built (its kernel loaded) before the simulator's first tick, as a node is before it reports ready
        app = EcuApp(ObserverSmc(), Codec.from_file(tick_s=1e-3))
        ecu = threading.Thread(target=slow_once_ecu, args=(app, ecu_bus, stop, 100, 0.07, answered))
        ecu.start()
        try:
            summary = sim_node.serve(sim, sim_bus, None, "lockstep", answer_timeout=0.05)
        finally:
            stop.set()
            ecu.join(5)
    on_time = sim.on_time
    assert summary["ticks"] == 1000 and all(on_time[:100])  # lockstep up to the stall
    assert not on_time[100] and summary["answers_missed"] == on_time.count(False) > 0  # run past it
    resumed = len(on_time) - on_time[::-1].index(False)
    assert resumed < 1000 and all(on_time[resumed:])  # once the ECU is heard again, every tick waits for it
    assert sorted(set(answered)) == list(range(1000))  # the ECU answered every tick, late or not
