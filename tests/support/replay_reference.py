"""The per-frame way to replay a log: python-can's ``LogReader``, cantools' decode of each frame and the
firmware's ``observer_step`` in Python, one frame at a time.

``tools.replay.engine`` is measured against it (``benchmarks/bench_replay.py``) and checked against it
(``tests/test_replay.py``): both must give the same estimates. It takes clean logs only; what to do with a
bad one is the fast path's business.
"""

from __future__ import annotations

import can
import numpy as np

from dbc.messages import unwrap_tick
from ecu.firmwares.observer_smc import ObserverSmc
from ecu.observer import observer_init, observer_step
from tools.replay.logfile import reader_options
from tools.replay.signalmap import SignalMap

COLUMNS = ("t", "omega_meas", "pb", "z_hat", "v_hat", "x3_hat", "theta_hat")


def replay_reference(
    path: str, fw: ObserverSmc, smap: SignalMap, use_tick: bool, max_gap: float = 0.2
) -> dict[str, np.ndarray]:
    """The estimates at every wheel-speed frame of the log at ``path``; on the tick time base the absim
    DBC's Tick signal places the samples, otherwise the timestamps. After a silence longer than max_gap [s]
    the observer powers up again, as in replay."""
    design, tick_s, r = fw.design, fw.calibration.controller.tick, fw.calibration.model.r
    wheel, brake = smap.wheel, smap.brake
    rows: list[tuple] = []
    state = None
    u = 0.0
    last = -1
    for msg in can.LogReader(path, **reader_options(path)):
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        if msg.arbitration_id == brake.message.frame_id and msg.is_extended_id == brake.message.is_extended_frame:
            u = brake.message.decode(bytes(msg.data), decode_choices=False)[brake.signal.name] * brake.scale
        elif msg.arbitration_id == wheel.message.frame_id and msg.is_extended_id == wheel.message.is_extended_frame:
            sig = wheel.message.decode(bytes(msg.data), decode_choices=False)
            omega = sig[wheel.signal.name] * wheel.scale
            if use_tick:
                tick = unwrap_tick(last, int(sig["Tick"]))
                t, dt = tick * tick_s, (tick - last) * tick_s
                last = tick
            else:
                t, dt = msg.timestamp, msg.timestamp - (rows[-1][0] if rows else msg.timestamp)
            if state is None or dt > max_gap:
                state, dt = observer_init(design, (0.0, omega * r, 0.0), omega), 0.0
            state, _ = observer_step(state, omega, u, dt, design)
            x = state.x_hat
            rows.append((t, omega, u, x[0], x[1], x[2], state.theta_hat))
    values = np.array(rows, dtype=float).reshape(-1, len(COLUMNS))
    return {name: values[:, i] for i, name in enumerate(COLUMNS)}
