"""The logger node's loop (``tools.run.canlog.log_bus``) on a real python-can bus, read back with python-can."""

from __future__ import annotations

import threading

import can

from tools.run.canlog import POLL_S, FlushingLogger, _deep_receive_buffer, log_bus


def test_a_polling_logger_takes_every_frame_in_order_and_the_last_ones_at_the_stop(tmp_path):
    path = tmp_path / "bus.log"
    logger, stop = FlushingLogger(path), threading.Event()
    with (
        can.Bus(interface="virtual", channel="canlog-poll", receive_own_messages=False) as node,
        can.Bus(interface="virtual", channel="canlog-poll") as bus,
    ):
        assert _deep_receive_buffer(bus)  # no socket of its own: it queues without loss, so it may be polled
        t = threading.Thread(target=log_bus, kwargs={"bus": bus, "logger": logger, "stop": stop, "poll_s": POLL_S})
        t.start()
        try:
            for k in range(2000):
                node.send(can.Message(arbitration_id=0x100 + k % 7, data=k.to_bytes(2, "big"), is_extended_id=False))
        finally:
            stop.set()  # at once: what is still queued is taken before the loop ends
            t.join(30)
        logger.stop()
    frames = list(can.LogReader(str(path)))
    assert [int.from_bytes(f.data, "big") for f in frames] == list(range(2000))
    assert [f.arbitration_id for f in frames] == [0x100 + k % 7 for k in range(2000)]
