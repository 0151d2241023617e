"""One source, compiled where it is hot: numba compiles absim's plain scalar maths, the interpreted path runs it.

A kernel is an ordinary Python function of floats, ints and float64 arrays (the firmware tick, the plant
step, the closed loop). ``compiled(fn)`` gives the numba-compiled twin of ``fn``: every absim function it
calls by its bare global name is compiled first and bound in its place, recursively, so the compiled tree
runs the very code objects the interpreted path runs; no equation is written twice.

numba is imported on the first ``compiled`` call only, so nothing that stays interpreted pays for it.
Compiled code is cached on disk (numba's cache) under ``~/.cache/absim/numba/<hash>``, the hash taken over
the source of every module the kernel's tree of functions comes from: numba's own cache notices an edit only in the file of
the outermost function. ``NUMBA_CACHE_DIR`` overrides the place (and then the hash is the user's business).
"""

from __future__ import annotations

import functools
import hashlib
import os
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: Packages whose functions a kernel may call; anything else (math, numpy) numba types on its own.
_PACKAGES = ("ecu", "vehicle_sim", "dbc", "tools")
#: error_model numpy: no ZeroDivisionError checks (no divisor in a kernel can be zero: the callers guard). No
#: fast-math: the compiled code does the interpreted code's IEEE operations in the same order, so both paths
#: give the same bits (a run on the bus puts the same frames out either way, where a difference of 1e-16
#: would now and then round to another DBC step and, through the closed loop, grow).
OPTIONS: dict[str, Any] = dict(nogil=True, cache=True, error_model="numpy")
#: ``fma=True`` adds contract: each a * b + c one fused multiply-add, rounded once instead of twice. That
#: shortens chains of dependent operations (replay's observer loop: 1.6x) and moves results by rounding only.
FMA: dict[str, Any] = dict(fastmath={"contract"})

_compiled: dict[tuple[Callable, bool], Callable] = {}


def _is_kernel_function(obj: object) -> bool:
    return isinstance(obj, types.FunctionType) and (obj.__module__ or "").split(".")[0] in _PACKAGES


def _callees(fn: Callable) -> dict[str, Callable]:
    """The absim functions ``fn`` calls by bare global name, by that name."""
    found = {name: fn.__globals__.get(name) for name in fn.__code__.co_names}
    return {name: f for name, f in found.items() if _is_kernel_function(f) and f is not fn}


def _tree(fn: Callable, seen: dict[Callable, None] | None = None) -> list[Callable]:
    """``fn`` and every absim function it calls, directly or not."""
    seen = {} if seen is None else seen
    if fn not in seen:
        seen[fn] = None
        for callee in _callees(fn).values():
            _tree(callee, seen)
    return list(seen)


def cache_dir(fn: Callable, fma: bool = False) -> Path:
    """Where the compiled tree of kernel ``fn`` is cached: named by a hash of its modules' sources (and the
    options: numba's cache does not tell two compilations of one function apart)."""
    if env := os.environ.get("NUMBA_CACHE_DIR"):
        return Path(env) / ("fma" if fma else "ieee")
    return _hashed_dir(fn, fma)


@functools.cache
def _hashed_dir(fn: Callable, fma: bool) -> Path:
    h = hashlib.sha256(b"fma" if fma else b"ieee")
    for path in sorted({f.__code__.co_filename for f in _tree(fn)}):
        h.update(Path(path).name.encode() + Path(path).read_bytes())
    from importlib.metadata import version

    h.update(version("numba").encode())
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "absim" / "numba" / h.hexdigest()[:16]


def compiled(fn: Callable, fma: bool = False) -> Callable:
    """The numba twin of ``fn``, with every absim function it calls (by bare global name) compiled and bound
    in its place; ``fma`` contracts multiply-adds (``FMA``). Memoized per process: each function is compiled
    (or loaded from the cache) once per option set."""
    if (hit := _compiled.get((fn, fma))) is not None:
        return hit
    import numba

    numba.config.CACHE_DIR = str(cache_dir(fn, fma))
    return _compile(fn, fma, numba)


def _compile(fn: Callable, fma: bool, numba) -> Callable:
    if (hit := _compiled.get((fn, fma))) is not None:
        return hit
    env = dict(fn.__globals__)
    for name, callee in _callees(fn).items():
        env[name] = _compile(callee, fma, numba)
    clone = types.FunctionType(fn.__code__, env, fn.__name__, fn.__defaults__, fn.__closure__)
    clone.__qualname__ = fn.__qualname__
    clone.__module__ = fn.__module__
    jitted = numba.njit(**OPTIONS, **(FMA if fma else {}))(clone)
    _compiled[(fn, fma)] = jitted
    return jitted


def bisect_right(a, x: float) -> int:
    """How many of the sorted values a[0], a[1], ... are <= x (``bisect.bisect_right``) as plain scalar code that
    kernels call: ``a`` a float64 array in compiled code, an array or a tuple interpreted."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


def kernel(fn: Callable, compile: bool = True) -> Callable:
    """``compiled(fn)`` or, for debugging, ``fn`` itself: the interpreted path runs the same source."""
    return compiled(fn) if compile else fn


def is_cached(fn: Callable) -> bool:
    """Whether kernel ``fn`` was compiled and cached before (``mark_cached`` after its first compile)."""
    return (cache_dir(fn) / f"{fn.__module__}.{fn.__qualname__}.ready").exists()


def mark_cached(fn: Callable) -> None:
    """Note that kernel ``fn`` is in the cache, so that the next start knows it will not compile."""
    if not is_cached(fn):
        d = cache_dir(fn)
        d.mkdir(parents=True, exist_ok=True)
        (d / f"{fn.__module__}.{fn.__qualname__}.ready").touch()
