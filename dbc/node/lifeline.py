"""A child's ties to the ``absim run`` that started it: it dies with it, and it holds the run folder's lock.

``absim run`` starts each process of a run (bus server, logger, ECU, simulator) with its own pid in
``ABSIM_PARENT_PID`` and the descriptor of the run folder's lock (``tools.run.lock``) inherited and named in
``ABSIM_RUN_LOCK_FD``.

- ``die_with_parent`` asks the kernel for a signal when the parent dies (``PR_SET_PDEATHSIG``), from the child
  itself: a ``preexec_fn`` would run between fork and exec in a copy of a parent that has threads, where a
  lock another thread held at the fork (the dynamic loader's, an import's) is never released. The kernel sends
  the signal only for a death after the call, so the child then checks that its parent is still the one that
  started it: if not, the parent died in between and the signal comes now.
- ``held_fds`` is what a process passes on to a process of its own (a node to its recorder, ``absim run`` to
  the rerun CLI), so that the folder stays locked until the last process that writes into it is gone.

Standard library only (ctypes, os, signal): cheap enough to come first in a node's start.
"""

from __future__ import annotations

import ctypes
import os
import signal

PARENT_ENV = "ABSIM_PARENT_PID"  #: the pid of the ``absim run`` that started this process
RUN_LOCK_ENV = "ABSIM_RUN_LOCK_FD"  #: the inherited descriptor of the run folder's lock
_PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """Linux: get ``sig`` when the parent dies, and at once if it died before this call (under ``absim run``).

    SIGTERM lets a process that handles it stop cleanly; SIGKILL is for one that may not get to its handler
    (a compiled tick holds the interpreter's lock for as long as it runs)."""
    expected = os.environ.pop(PARENT_ENV, None)  # the process's own children have another parent
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(sig))
    except (OSError, AttributeError):  # not Linux: no such tie
        return
    if expected is not None and os.getppid() != int(expected):
        os.kill(os.getpid(), sig)


def held_fds() -> tuple[int, ...]:
    """The run folder's lock descriptor this process holds, if any: for ``subprocess.Popen(pass_fds=...)``."""
    try:
        fd = int(os.environ[RUN_LOCK_ENV])
        os.fstat(fd)
    except (KeyError, ValueError, OSError):
        return ()
    return (fd,)
