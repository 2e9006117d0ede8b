"""The compiler settings of umodel's kernels, and the small scalar helpers they share.

Every kernel module of :mod:`umodel.fast` compiles its functions with :func:`njit` of
this module: numba's ``njit`` with NumPy's error model, cached on disk. Kernels called
only from other kernels add :data:`INTERNAL` (no CPython or C wrapper is generated).

The disk cache of a kernel holds the code of every kernel it calls, which may live in
another module; numba itself keys a cached function on its own source file only. The
locator of :func:`umodel._jitcache.install_kernel_locator` therefore keys every kernel
of the files named in :data:`KERNEL_FILES` on all of them: an edit of any one of them
is never served stale from the cache.
"""

from __future__ import annotations

import math
from pathlib import Path

from .._jitcache import install_kernel_locator

try:  # numba is a dependency; the import guard only keeps the error message readable
    from numba import njit as _njit
except ImportError as exc:  # pragma: no cover
    raise ImportError("umodel.fast needs numba (pip install numba)") from exc

__all__ = ["njit", "INTERNAL", "jit_disabled", "KERNEL_FILES", "maxabs", "clip1", "all_finite",
           "pairwise_sum"]

#: the files whose kernels (and the constants and layout they read) make one cache key:
#: every module of :mod:`umodel.fast` that defines or feeds a compiled function
#: (``tests/test_fast_layout.py`` checks that none is missing)
KERNEL_FILES = ("jit.py", "constants.py", "record.py", "linalg.py", "grid.py",
                "newton.py", "features.py", "step.py", "plant.py", "loops.py",
                "pid_kernels.py", "specialise.py", "horizon.py")

install_kernel_locator(Path(__file__).resolve().parent, KERNEL_FILES)


def jit_disabled() -> bool:
    """Whether numba runs the kernels as plain Python (``NUMBA_DISABLE_JIT=1``)."""
    from numba.core import config
    return bool(config.DISABLE_JIT)


def njit(*args, **kwargs):
    """``numba.njit`` with NumPy's error model: a division by zero gives inf / nan (which
    the step checks for) instead of the test and branch that raising would need. Every
    compile of the kernel (not a load from the disk cache) holds the cache's compile
    lock (:func:`umodel.fast.prepare.compile_lock`): numba writes a kernel's cache index
    by reading and rewriting it, and two processes compiling kernels at once could lose
    each other's entries (a lost entry is a compile again in the next process)."""
    kwargs.setdefault("error_model", "numpy")
    made = _njit(*args, **kwargs)
    if hasattr(made, "compile"):                  # njit(fn): the dispatcher
        return _locked(made)
    if callable(made) and not args:               # njit(**options): a decorator
        return lambda fn: _locked(made(fn))
    return made                                   # NUMBA_DISABLE_JIT=1: the function


def _locked(dispatcher):
    if not hasattr(dispatcher, "compile"):
        return dispatcher
    compile_ = dispatcher.compile

    def compile(sig):
        from .prepare import compile_lock, holds
        try:
            cached = holds(dispatcher, sig)
        except Exception:  # noqa: BLE001 - a signature holds() cannot read: lock
            cached = False
        if cached:         # a load (numba replaces an index file whole: safe to read)
            return compile_(sig)
        with compile_lock():
            return compile_(sig)
    dispatcher.compile = compile
    return dispatcher


#: for kernels called only from other kernels: no CPython or C wrapper is generated
#: (each wrapper is code that every caller's module links in and LLVM optimises again;
#: about a sixth of a cold compile, measured with ``benchmarks/fast_path.py --cold``)
INTERNAL = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}


@njit(cache=True, inline="always")
def maxabs(v, k):
    """``np.max(np.abs(v[:k]))`` with NaN propagating as numpy does."""
    mx = abs(v[0])
    for i in range(1, k):
        a = abs(v[i])
        if a > mx or math.isnan(a):
            if not math.isnan(mx):
                mx = a
    return mx


@njit(cache=True, inline="always")
def clip1(v, lo, hi):
    """``np.clip`` of one value (NaN passes through, as in numpy)."""
    if v < lo:
        v = lo
    if v > hi:
        v = hi
    return v


@njit(cache=True, inline="always")
def all_finite(v, k):
    """Whether ``v[:k]`` holds no inf or NaN."""
    for i in range(k):
        if not math.isfinite(v[i]):
            return False
    return True


@njit(cache=True, inline="always")
def pairwise_sum(v, k):
    """numpy's pairwise summation of ``v[:k]`` (``k <= 128``), as in ``np.sum``."""
    if k < 8:
        s = 0.0
        for i in range(k):
            s += v[i]
        return s
    r0, r1, r2, r3 = v[0], v[1], v[2], v[3]
    r4, r5, r6, r7 = v[4], v[5], v[6], v[7]
    i = 8
    while i < k - (k % 8):
        r0 += v[i]
        r1 += v[i + 1]
        r2 += v[i + 2]
        r3 += v[i + 3]
        r4 += v[i + 4]
        r5 += v[i + 5]
        r6 += v[i + 6]
        r7 += v[i + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < k:
        s += v[i]
        i += 1
    return s
