"""Where a replay's samples go, chunk by chunk, for the Rerun recording: ``replay.rrd``, the live run's entity
layout and blueprint (the table of estimates: ``tools.replay.table``; a replay with ``--no-rerun`` never imports
rerun). It is a valid file after every chunk's write is flushed; the caller writes it under a partial name and
renames it when the replay ends.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from dbc.node.telemetry import APP_ID, log_event, sim_time_ns
from tools.run.blueprint import default_blueprint

#: replay column -> the live ECU's entity (``ecu.node.SIGNALS``), so one blueprint serves both
ECU_ENTITIES = {
    "omega_meas": "/ecu/omega_meas",
    "z_hat": "/ecu/z_hat",
    "v_hat": "/ecu/v_hat",
    "x3_hat": "/ecu/x3_hat",
    "theta_hat": "/ecu/theta_hat",
    "theta_raw": "/ecu/theta_raw",
    "e_y": "/ecu/e_y",
    "nu": "/ecu/nu",
    "nu_eq": "/ecu/nu_eq",
    "pb": "/ecu/pb_cmd",
    "s_hat": "/ecu/s_hat",
    "slip_hat": "/ecu/slip_hat",
    "sigma": "/ecu/sigma",
    "pb_control": "/ecu/pb_control",
    "pb_shadow": "/shadow/pb_cmd",
    "mode_shadow": "/shadow/mode",
}
ABSOLUTE_AFTER = 1e8  #: timestamps above this [s] are taken as seconds since the epoch (after 1973)


class RecordingSink:
    """``replay.rrd``: the samples as ``send_columns`` per chunk on the ``sim_time`` timeline (and ``tick`` on
    the absim DBC, ``log_time`` where the log's timestamps are absolute), the logged status under ``/log``
    and the problems as text logs under ``/replay/events``."""

    def __init__(self, path: Path, recording_id: str | None = None) -> None:
        self.path = path
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        self.rec.set_sinks(rr.FileSink(str(path)))
        self.rec.send_blueprint(default_blueprint())

    def _indexes(self, cols: dict[str, np.ndarray]) -> list:
        idx = [rr.TimeColumn("sim_time", duration=sim_time_ns(cols["t"]))]
        if "tick" in cols:
            idx.append(rr.TimeColumn("tick", sequence=cols["tick"]))
        stamps = cols["log_time"]
        if stamps.size and stamps[0] > ABSOLUTE_AFTER:
            idx.append(rr.TimeColumn("log_time", timestamp=np.round(stamps * 1e9).astype("datetime64[ns]")))
        return idx

    def samples(self, cols: dict[str, np.ndarray]) -> None:
        if not cols["t"].size:
            return
        idx = self._indexes(cols)
        for name, entity in ECU_ENTITIES.items():
            if name in cols:
                self.rec.send_columns(entity, indexes=idx, columns=rr.Scalars.columns(scalars=cols[name]))
        self.rec.send_columns("/ecu/vr_hat", indexes=idx, columns=rr.Scalars.columns(scalars=-cols["x3_hat"]))

    def status(self, res: dict[str, np.ndarray]) -> None:
        """The ECU's logged EcuStatus, at the time of the sample it reported on."""
        idx = self._indexes(res)
        for key, values in res.items():
            if key.startswith("logged_"):
                self.rec.send_columns(
                    f"/log/{key[len('logged_') :]}", indexes=idx, columns=rr.Scalars.columns(scalars=values)
                )

    def event(self, t: float, level: str, text: str) -> None:
        log_event(self.rec, "/replay/events", t, level, text)

    def close(self) -> None:
        self.rec.flush(timeout_sec=60.0)
        self.rec.disconnect()
