"""A signal's newest value in file order, held over the wheel-speed samples that follow it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Held:
    """The newest value of one signal, carried from chunk to chunk: at each sample, the value of the newest
    frame before it in the file, or the one held from the chunks before."""

    value: float = 0.0  #: the newest value so far (before any frame: this default)
    seen: bool = False  #: a frame has given a value

    def at(self, rows: np.ndarray, values: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """The value in force at each of the (sorted) rows ``samples``, given the signal's frames at the sorted
        ``rows`` of the same chunk and their ``values``; the newest is held on."""
        if not values.size:
            return np.full(samples.size, self.value)
        before = np.searchsorted(rows, samples) - 1
        held = np.where(before >= 0, values[np.maximum(before, 0)], self.value)
        self.value, self.seen = float(values[-1]), True
        return held
