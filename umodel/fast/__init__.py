"""The compiled fast path of the adaptive U-model IMC loop (numba).

The readable reference is :class:`umodel.control.imc.UModelIMC` with
:class:`umodel.inversion.NewtonSolver` and :func:`umodel.simulation.simulate`; this
package runs the same algorithm compiled, in three shapes:

:class:`FastIMC`
    a controller with the same ``step(y, r_next) -> (u, info)``, one compiled call per
    sample on preallocated arrays (for the real-time loop);
:func:`simulate_fast`
    a whole closed loop with a Hammerstein plant (incl. the heat exchanger) or a U-model
    plant, returning the same :class:`~umodel.simulation.SimulationResult`;
:func:`simulate_batch`, :func:`run_configs_fast`
    many independent closed loops in one compiled call, parallel over runs;
:func:`run_config_fast`
    :func:`umodel.config.run` through the compiled path, falling back to the reference
    for what it does not cover (PID, other plants, the SISO ``roots`` inverse).

Agreement with the reference
----------------------------
The kernels follow the reference's algorithm step by step, and its order of
floating-point operations where that order is visible in Python. It is not visible
inside numpy's BLAS matrix-vector products, its SIMD ``power`` and ``exp``, or LAPACK's
SVD and LU, so single operations can differ in the last bit; the start-up excitation
staircase is bit for bit identical. These last-bit differences stay at the level of
``1e-12`` relative over whole runs for stable loops (see ``tests/test_fast.py`` for the
tolerances tested and why), but a discrete decision taken exactly at a threshold (a
Newton residual at its tolerance, a smallest singular value at the singular cut) may go
the other way, so agreement is a tolerance, not an identity.

The kernels (:mod:`umodel.fast.kernels`) are written once and also run as plain Python
with ``NUMBA_DISABLE_JIT=1``; they are compiled on first use and cached on disk
(``cache=True``), in ``~/.cache/umodel/numba`` (:mod:`umodel._jitcache`).
"""

from .._jitcache import numba_cache

with numba_cache():     # the compiled code goes to the user cache, not beside the sources
    from .api import (FLAG_NAMES, FastIMC, run_config_fast, run_configs_fast, simulate_batch,
                      simulate_fast, supports)

__all__ = ["FastIMC", "simulate_fast", "simulate_batch", "run_config_fast",
           "run_configs_fast", "supports", "FLAG_NAMES"]
