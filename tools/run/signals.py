"""How ``absim run`` takes SIGINT, SIGTERM and SIGHUP: each ends the run as Ctrl-C does, with its summary.

Before the nodes start a signal raises at once (``Interrupted``, a KeyboardInterrupt): there is nothing to
tear down. While they run, the handler only notes it, and ``check()``, which the supervising loops call every
20 ms, raises it: the exception comes at a known point, never halfway through a teardown. Once the teardown
has begun (``shield()``), further signals are noted and otherwise ignored, so that a second Ctrl-C, or a
SIGTERM after a SIGHUP, cannot cut the teardown or the summary short.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
RAISE, POLL, NOTE = "raise", "poll", "note"


class Interrupted(KeyboardInterrupt):
    """The run was told to stop by ``signum``; a command that ends on it exits with 128 + signum."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.name = signal.Signals(signum).name


class RunSignals:
    """The run's signal handling: ``installed()`` around the command, ``poll()`` once the nodes start,
    ``check()`` in their supervising loops, ``shield()`` when the teardown begins."""

    def __init__(self) -> None:
        self.mode = RAISE
        self.received: list[int] = []  #: every signal that came, in order
        self._raised = False

    @contextlib.contextmanager
    def installed(self) -> Iterator[RunSignals]:
        self.mode, self.received, self._raised = RAISE, [], False
        old = {s: signal.signal(s, self._on_signal) for s in SIGNALS}
        try:
            yield self
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)

    def _on_signal(self, signum: int, frame: object) -> None:
        self.received.append(signum)
        if self.mode == RAISE and not self._raised:
            self._raised = True
            raise Interrupted(signum)

    def poll(self) -> None:
        """From here on a signal waits for ``check()``."""
        if self.mode == RAISE:
            self.mode = POLL

    def check(self) -> None:
        """Raise Interrupted for the first signal that came, once."""
        if self.received and not self._raised and self.mode == POLL:
            self._raised = True
            raise Interrupted(self.received[0])

    def shield(self) -> None:
        """From here on signals are only noted."""
        self.mode = NOTE

    def first(self) -> Interrupted | None:
        """The first signal that came, if any."""
        return Interrupted(self.received[0]) if self.received else None


#: absim run's one instance
RUN_SIGNALS = RunSignals()
