"""The controller step specialised on one model shape: its sizes as compile-time constants.

:func:`umodel.fast.step.imc_step` reads the sizes of the model (outputs ``p``, inputs
``m``, degree ``M``, ``n0`` and ``n`` features) from the int header ``I`` at run time,
so one compiled copy serves every shape, and every small loop (over 2 outputs, 3
powers, ...) is a loop with a run-time trip count. :func:`step_for` returns a step
compiled with those sizes as constants: a jitted closure over the five numbers that
calls :func:`~umodel.fast.step.step_s` with them. numba types a closure's numbers as
literals, so it compiles ``step_s`` and every kernel below it once more for this shape
(the sizes are arguments all the way down). The inverse, which the step calls through
its address, is specialised the same way by :func:`solve_for`. LLVM then unrolls those
loops and keeps their values in registers. The arithmetic is the same operations in the same order (no
fast-math), so a specialised step gives the generic step's numbers bit for bit
(tested).

The price is a compile per shape on first use (the step and the inverse; the closed
loop takes the step as a function and is not compiled again). numba's disk cache keeps it: the cache
key of a closure includes the values it closes over, so each shape is one more entry
of the same cache file, and a second process loads it in well under a second. With
``NUMBA_DISABLE_JIT=1`` the generic step is returned (nothing to specialise).
"""

from __future__ import annotations

import warnings
from pathlib import Path

from .._jitcache import numba_cache_dir
from .jit import INTERNAL, jit_disabled as _jit_disabled, njit
from .newton import solve_s
from .step import imc_step, step_s

__all__ = ["step_for", "solve_for", "is_cached", "SIZE_FIELDS", "COMPILE_ESTIMATE_S"]

#: the header fields that become constants, in the order of :func:`step_for`'s arguments
SIZE_FIELDS = ("p", "m", "deg", "n0", "n")

_MADE: dict = {}

#: about how long a shape's first use compiles with two CPUs (the inverse in a helper
#: process), on the 2-core VM of docs/performance.md
#: (``benchmarks/fast_path.py --specialised-first-use``)
COMPILE_ESTIMATE_S = 22


def _make(p, m, deg, n0, n):
    @njit(cache=True)
    def imc_step_specialised(S, I, y, r_next, solve):
        """:func:`umodel.fast.step.imc_step` for one shape (:mod:`umodel.fast.specialise`)."""
        return step_s(S, I, y, r_next, p, m, deg, n0, n, solve)
    return imc_step_specialised


def _make_solve(p, m, deg):
    @njit(cache=True, **INTERNAL)
    def solve_specialised(S, I, p_, m_, deg_, scale, ou0, ouo):
        """:func:`umodel.fast.newton.solve_s` for one shape (its size arguments are
        those constants)."""
        return solve_s(S, I, p, m, deg, scale, ou0, ouo)
    return solve_specialised


_MADE_SOLVE: dict = {}


def _built(made, maker, shape, generic):
    """The kernel ``maker(*shape)`` (kept in ``made``), or ``generic`` when the cache
    folder cannot be created or numba finds no place for the cache; returns
    ``(kernel, why)``, ``why`` the exception of a fallback made now, else None."""
    if shape in made:
        return made[shape], None
    why = _cache_folder_error()
    if why is None:
        try:
            made[shape] = maker(*shape)
            return made[shape], None
        except RuntimeError as err:            # numba found no place for the cache
            why = err
    made[shape] = generic
    return generic, why


def solve_for(p: int, m: int, deg: int):
    """The inverse specialised on ``p`` outputs, ``m`` inputs and degree ``deg``, for the
    specialised step (its address: :func:`umodel.fast.newton.solve_address`); the
    generic :func:`~umodel.fast.newton.solve_s` where :func:`step_for` gives the
    generic step (which says why)."""
    if _jit_disabled():
        return solve_s
    return _built(_MADE_SOLVE, _make_solve, (int(p), int(m), int(deg)), solve_s)[0]


def _cache_folder_error():
    """Why the cache folder cannot be created (an exception), or None: a cache that
    cannot be written would make numba cache beside the sources."""
    try:
        from numba.core import config
        Path(config.CACHE_DIR or numba_cache_dir()).mkdir(parents=True, exist_ok=True)
    except (OSError, RuntimeError) as exc:
        return exc
    return None


def step_for(p: int, m: int, deg: int, n0: int, n: int):
    """The controller step specialised on this shape (compiled, or loaded from the disk
    cache, on its first call); the generic :func:`~umodel.fast.step.imc_step` under
    ``NUMBA_DISABLE_JIT=1`` or when the cache folder cannot be created (with a
    RuntimeWarning)."""
    if _jit_disabled():
        return imc_step
    shape = (int(p), int(m), int(deg), int(n0), int(n))
    step, why = _built(_MADE, _make, shape, imc_step)
    if why is not None:
        warnings.warn(f"umodel.fast: cannot build the step specialised on {shape} "
                      f"({why}); running the generic kernels", RuntimeWarning,
                      stacklevel=2)
    return step


def is_cached(p: int, m: int, deg: int, n0: int, n: int) -> bool:
    """Whether this process or the disk cache holds the step and the inverse specialised
    on this shape (else their first use compiles them); True under
    ``NUMBA_DISABLE_JIT=1``."""
    if _jit_disabled():
        return True
    from .newton import solve_signature
    from .prepare import SIGNATURES, _signatures, holds
    if not SIGNATURES:
        SIGNATURES.update(_signatures())
    step, solve = step_for(p, m, deg, n0, n), solve_for(p, m, deg)
    if step is imc_step:                      # no cache folder: the generic step runs
        return True
    return holds(step, SIGNATURES["imc_step"]) and holds(solve, solve_signature())
