"""Replay's status comparison (absim DBC): each EcuStatus frame the ECU logged, beside the replayed estimate at
the wheel-speed sample it follows in the file (the ECU sends its status right after the tick that sample ran),
with the largest difference per signal against the DBC's resolution."""

from __future__ import annotations

import math

import numpy as np
from cantools.database.can import Database

from dbc import bulk
from ecu.app import STATUS as STATUS_SIGNALS  # each EcuStatus signal and the estimate it carries
from tools.replay.logfile import Frames
from tools.replay.selection import ChannelFilter


class StatusComparison:
    """The ECU's logged EcuStatus against the replayed estimate at the same sample, signal by signal, over the
    chunks of one replay."""

    def __init__(self, db: Database, channels: ChannelFilter) -> None:
        self.msg = db.get_message_by_name("EcuStatus")
        self.channels = channels
        self.frames = 0  #: status frames compared
        self.max_abs: dict[str, float] = {}  #: the largest |replayed - logged| per column
        #: the DBC's step of each column's status signal
        self.resolution = {col: float(self.msg.get_signal_by_name(sig).scale) for sig, col in STATUS_SIGNALS.items()}

    def compare(
        self, frames: Frames, samples: np.ndarray, out: dict[str, np.ndarray], last_row: dict[str, float] | None
    ) -> dict[str, np.ndarray] | None:
        """The chunk's status frames (``t``, ``log_time``, ``logged_*`` and ``replayed_*`` columns), given the
        chunk's samples at rows ``samples`` with their columns ``out`` and the last sample of the chunks before
        (``last_row``, None before any); None where the chunk has no status frame to compare."""
        m = self.msg
        rows = self.channels.of_length(frames, m)
        at = np.searchsorted(samples, rows) - 1  # -1: the sample is the last one of an earlier chunk
        if last_row is None:
            rows, at = rows[at >= 0], at[at >= 0]  # status before any sample: nothing to compare with
        if not rows.size:
            return None
        logged = bulk.decode_message(frames.data[rows, : m.length], m, STATUS_SIGNALS)

        def at_sample(col: str) -> np.ndarray:
            here = out[col][np.maximum(at, 0)] if out[col].size else np.zeros(at.size)
            return np.where(at >= 0, here, last_row[col] if last_row is not None else math.nan)

        res = {"t": at_sample("t"), "log_time": frames.t[rows]}
        for sig, col in STATUS_SIGNALS.items():
            res[f"logged_{col}"] = logged[sig]
            if col in out:
                res[f"replayed_{col}"] = at_sample(col)
                self._add(col, res[f"replayed_{col}"] - logged[sig])
        self.frames += rows.size
        return res

    def _add(self, name: str, diff: np.ndarray) -> None:
        if diff.size:
            self.max_abs[name] = max(self.max_abs.get(name, 0.0), float(np.nanmax(np.abs(diff))))
