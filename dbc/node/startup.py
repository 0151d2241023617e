"""Where a process's start-up goes: the wall-clock moments it finished each stage, for summary.json's
``startup_stages_s`` (``tools.run.timeline``).

A node's process begins its stages once imported (``STAGES.begin()``, ``dbc.node.shell.run``) and notes each
as it finishes it (``STAGES.mark("kernels")``); its report carries ``STAGES.doc()``: when the process started
(``process_start_unix``: before the interpreter ran a line, so its own start-up and imports count) and the
moment each stage ended, all on the wall clock (``time.time()``), which every process of a run shares. Nodes
run as threads of another program (``absim run --in-process``, the tests) never begin: their marks are nothing.
"""

from __future__ import annotations

import os
import time
from pathlib import Path


def process_start_unix() -> float | None:
    """When this process started [s, unix time], from /proc (Linux; to 10 ms: the kernel's clock tick), or None
    where /proc says nothing: the process's age is the machine's uptime less its start after boot."""
    try:
        stat = Path("/proc/self/stat").read_text()
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        now = time.time()
        start_ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, starttime, in clock ticks after boot
        return now - (uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


class Stages:
    """A process's stages in the order it finished them: (name, unix time) each; the first counts from the
    process's start (or, where that is unknown, from when this object was made)."""

    def __init__(self) -> None:
        self.start_unix = process_start_unix() or time.time()
        self.marks: list[tuple[str, float]] = []

    def begin(self) -> None:
        """The process is a node's, its imports done: from now on ``mark`` notes the stages (the first,
        ``imports``, now)."""
        self.marks = [("imports", time.time())]

    def mark(self, name: str) -> None:
        """Stage ``name`` ends now (nothing before ``begin``)."""
        if self.marks:
            self.marks.append((name, time.time()))

    def doc(self) -> dict:
        """For the process's report: ``start_unix`` and each stage's end (``<name>_unix``), in order; empty
        before ``begin``."""
        if not self.marks:
            return {}
        return {"start_unix": self.start_unix, **{f"{name}_unix": t for name, t in self.marks}}


#: this process's stages
STAGES = Stages()
