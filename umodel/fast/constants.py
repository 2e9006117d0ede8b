"""The reference's constants that the kernels read, as copies (an internal API).

numba freezes a global into the compiled code, so the kernels read these values from
this module, not from the reference's: ``tests/test_fast.py`` checks every copy against
its original (:mod:`umodel.inversion.newton`, :mod:`umodel.estimation.rates`), and the
cache key of the kernels covers this file (:data:`umodel.fast.jit.KERNEL_FILES`).
"""

from __future__ import annotations

from .jit import njit

__all__ = ["BOOST_MIN", "BOOST_FLOOR", "STALL", "GRID_MAX_INPUTS", "GRID_CANDIDATES",
           "PROBE_ITER", "YPRIME_FLOOR", "grid_size"]

#: umodel.inversion.newton.BOOST_MIN, BOOST_FLOOR: the adaptive Levenberg-Marquardt term
BOOST_MIN = 1e-3
BOOST_FLOOR = 1e-7

#: umodel.inversion.newton.STALL: relative decrease below which Newton has stalled
STALL = 1e-6

#: umodel.inversion.newton.GRID_MAX_INPUTS, GRID_CANDIDATES, PROBE_ITER
GRID_MAX_INPUTS = 4
GRID_CANDIDATES = 3
PROBE_ITER = 3

#: umodel.estimation.rates._YPRIME_FLOOR: the least |y'| of the Eq. 36 rate
YPRIME_FLOOR = 1e-6


@njit(cache=True, inline="always")
def grid_size(m):
    """``umodel.inversion.newton.grid_size``: 33, 17, 7, 5 points per input for 1..4
    inputs."""
    if m == 1:
        return 33
    if m == 2:
        return 17
    if m == 3:
        return 7
    return 5
