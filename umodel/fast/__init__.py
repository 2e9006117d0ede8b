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
:func:`simulate_batch`
    many independent closed loops in one compiled call, parallel over runs;
:func:`simulate_pid_fast`, :func:`tune_pid_fast`
    the PID baseline on the compiled loop, and its ITAE tuning (cached).

Which engine a command runs, and the fallback to the reference for what the kernels do
not cover, is decided by :mod:`umodel.engine`; :func:`prepare` compiles (or loads from
the disk cache) only the entry points a run needs, with one line while it compiles.

Agreement with the reference
----------------------------
The kernels follow the reference's algorithm step by step, in its order of
floating-point operations; the reference sums its small products and solves its small
systems in that same order (:mod:`umodel.numeric`), not through BLAS and LAPACK. Whole
runs of the default controller on the built-in plants are then identical bit for bit.
What stays in LAPACK or in numpy's SIMD routines (the ``pinv`` and ``previous``
remedies, the singular-value test, ``power`` and ``exp`` on CPUs with AVX-512) can
differ in the last bit, and a discrete decision taken exactly at a threshold may then go
the other way: there agreement is a tolerance (``tests/test_fast.py``), not an identity.

The kernels (their entry points named in :mod:`umodel.fast.kernels`, each defined in a
module of its concern: :mod:`~umodel.fast.step`, :mod:`~umodel.fast.newton`,
:mod:`~umodel.fast.grid`, :mod:`~umodel.fast.linalg`, :mod:`~umodel.fast.features`,
:mod:`~umodel.fast.plant`, :mod:`~umodel.fast.loops`) work on the state record declared
in :mod:`umodel.fast.record`. They are written once and also run as plain Python with
``NUMBA_DISABLE_JIT=1``; they are compiled on first use and cached on disk
(``cache=True``), in ``~/.cache/umodel/numba``, keyed on all kernel files together
(:mod:`umodel._jitcache`).
"""

from .._jitcache import numba_cache

with numba_cache():     # the compiled code goes to the user cache, not beside the sources
    from . import prepare as _prepare_module
    _prepare_module.note_cache_dir()
    from .api import FLAG_NAMES, FastIMC, batch_key, simulate_batch, simulate_fast, supports
    from .pid import pid_supported, simulate_pid_fast, tune_pid_fast
    from .prepare import prepare

__all__ = ["FastIMC", "simulate_fast", "simulate_batch", "batch_key", "supports",
           "FLAG_NAMES", "simulate_pid_fast", "tune_pid_fast", "pid_supported", "prepare"]
