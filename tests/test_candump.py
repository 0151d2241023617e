"""The in-process logger's candump writer (``tools.run.candump``) against python-can's own: the same bytes."""

from __future__ import annotations

import random

import can

from tools.run.candump import write_batch


def _frames(n: int, seed: int) -> list[can.Message]:
    rng = random.Random(seed)
    frames = []
    for _ in range(n):
        fd, ext = rng.random() < 0.5, rng.random() < 0.2
        frames.append(
            can.Message(
                timestamp=rng.choice([None, 0.0, 5.0, 1.7e9 + rng.random() * 10, rng.random()]),
                arbitration_id=rng.randrange(1 << 29 if ext else 1 << 11),
                is_extended_id=ext,
                is_remote_frame=rng.random() < 0.05,
                is_error_frame=rng.random() < 0.05,
                channel=rng.choice([None, "absim-abc", 0, 7, "1", "vcan0"]),
                data=rng.randbytes(rng.choice([0, 3, 8, 12, 16, 64] if fd else [0, 3, 8])),
                is_fd=fd,
                is_rx=rng.random() < 0.5,
                bitrate_switch=rng.random() < 0.5,
                error_state_indicator=rng.random() < 0.3,
            )
        )
    return frames


def test_a_batch_is_written_as_python_can_writes_it_frame_by_frame(tmp_path):
    for seed in range(5):
        frames = _frames(300, seed)
        theirs, ours = tmp_path / f"theirs{seed}.log", tmp_path / f"ours{seed}.log"
        with can.CanutilsLogWriter(theirs) as writer:
            for msg in frames:
                writer.on_message_received(msg)
        rng = random.Random(seed)
        with can.CanutilsLogWriter(ours) as writer:
            k = 0
            while k < len(frames):  # batches of any size, the first frame's timestamp carried across them
                n = rng.randrange(1, 40)
                write_batch(writer, frames[k : k + n])
                k += n
        assert ours.read_bytes() == theirs.read_bytes()
        back = [m for m in can.LogReader(ours) if not m.is_error_frame]
        assert [m.arbitration_id for m in back] == [m.arbitration_id for m in frames if not m.is_error_frame]
