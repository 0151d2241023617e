"""A recorded drive of any length on the absim DBC, as frames: for the replay benchmark and tests, where a
long log is wanted without running the plant for all of it.

One stop is simulated (``tools.loop.closed_loop``: the plant and the observer-based ECU from 30 m/s on a dry road,
5 s at 1 ms) and repeated as often as asked, as a logger that records only while braking would: between two
stops the Tick signal and the timestamps jump by ``pause`` (longer than replay's default ``max_gap``, so
the observer powers up again at each stop, as the ECU would). The frames are the simulator's and the ECU's
(DriverBrakeDemand every 10 ticks, WheelSpeedRear, WheelSpeedFront and BrakeCommand every tick), encoded by
the codec with E2E, ticks and the DBC's quantization, in the order a lockstep run puts them on the bus.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Iterator

import can
import numpy as np

from dbc.codec import Codec
from ecu.calibration import Calibration
from tools.loop.closed_loop import LoopConfig, paper_controller, run_loop
from vehicle_sim.road import ThetaProfile

DRIVER_PA = 5000.0  #: the driver's demand in the frames [Pa]


@functools.cache
def one_stop() -> tuple[np.ndarray, np.ndarray]:
    """(omega [rad/s], pb [Pa]) of one simulated stop at 1 ms; pb[k] is the command sent at tick k."""
    r = run_loop(
        LoopConfig(
            mode="observer",
            t_end=5.0,
            theta=ThetaProfile.constant(1.0),
            calibration=Calibration(controller=paper_controller("observer")),
        )
    )
    return r.omega, r.pb


def drive_frames(samples: int, t0: float = 1.7e9, tick_s: float = 1e-3, pause: float = 0.5) -> Iterator[can.Message]:
    """``samples`` ticks of stops one after the other, timestamps from t0 [s since the epoch]."""
    codec = Codec.from_file(tick_s=tick_s)
    omega, pb = one_stop()
    skip = round(pause / tick_s)
    for k in range(samples):
        stop, i = divmod(k, omega.size)
        tick = k + stop * skip
        stamp = t0 + tick * tick_s
        w = float(omega[i])
        frames = [
            codec.encode("WheelSpeedRear", {"WheelSpeedRL": w, "WheelSpeedRR": w}, tick=tick),
            codec.encode("WheelSpeedFront", {"WheelSpeedFL": w, "WheelSpeedFR": w}, tick=tick),
        ]
        if k % 10 == 0:
            frames.insert(0, codec.encode("DriverBrakeDemand", {"DriverPressure": DRIVER_PA}))
        frames.append(codec.encode("BrakeCommand", {"BrakeMode": 1, "BrakePressureCmd": float(pb[i])}, tick=tick))
        for j, f in enumerate(frames):
            f.timestamp = stamp + j * 1e-5
            f.channel = 0
            yield f


def write_log(path: str, frames) -> int:
    """Write frames with python-can's writer for the path's suffix; returns how many."""
    n = 0
    with can.Logger(path) as log:
        for f in frames:
            log.on_message_received(f)
            n += 1
        if isinstance(log, can.SqliteWriter):
            # python-can's sqlite writer drops what its thread has not written yet when it stops: wait for it
            deadline = time.monotonic() + 120.0
            while log.num_frames < n and time.monotonic() < deadline:
                time.sleep(0.01)
    return n
