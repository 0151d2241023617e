"""Lockstep with frame faults: how many BrakeCommand frames answer a tick (``vehicle_sim.node``'s lockstep).

No clock and no bus: the simulator's node asks ``expected(sent)`` after each send and waits for that many.
"""

from __future__ import annotations

from dbc.messages import TICK_MODULUS, unwrap_tick
from dbc.node.faults import SendPath
from vehicle_sim.app import SimApp


class Answers:
    """Lockstep with frame faults: how many BrakeCommand frames answer this tick. The ECU answers each authentic
    WheelSpeedFront it gets (``ecu.node``), through its own send path; the simulator knows what its faults let
    out and runs the ECU's BrakeCommand faults on placeholders (the same faults, seeds and order give the same
    fate), so it waits for exactly the frames that come, valid or not, and never for one a fault removed. The
    firmware and the codecs know nothing of this: it is the test bench's knowledge of its own injections."""

    def __init__(self, app: SimApp, path: SendPath) -> None:
        self.app = app
        self.path = path
        db = app.codec.db
        brake = db.get_message_by_name("BrakeCommand")
        self.front = db.get_message_by_name("WheelSpeedFront").frame_id
        self.brake, self.brake_len = brake.frame_id, brake.length
        self.ecu = SendPath(app.faults, {"BrakeCommand": brake.frame_id}, app.scenario.tick)
        self.active = bool(path) or bool(path.freeze) or bool(self.ecu) or bool(self.ecu.freeze)
        self._newest = -1  #: the newest WheelSpeedFront sequence number out

    def expected(self, sent: list) -> int:
        """How many BrakeCommand frames will answer the frames ``sent`` this tick (what the faults let out)."""
        n = 0
        for m in sent:
            if m.arbitration_id != self.front:
                continue
            item = self.path.fates.get(id(m))
            if item is not None and (item.corrupted or item.copy or item.seq <= self._newest):
                continue  # the ECU's SecOC rejects it: no answer
            if item is not None:
                self._newest = item.seq
            tick = unwrap_tick(self.app.k, self.app.codec.peek_tick(m))
            if tick > self.app.k:
                tick -= TICK_MODULUS
            n += len(self.ecu.push(self.brake, self.ecu.item(self.brake, None, self.brake_len), tick))
        return n
