"""The compiled kernels' entry points, by name (each is defined in its own module).

==========================  ====================================================
:func:`imc_step`            one controller sample (:mod:`umodel.fast.step`), which
                            calls the inverse ``solve_s`` through its address
:func:`closed_loop`         a whole run (many on threads: ``simulate_batch``)
                            (:mod:`umodel.fast.loops`)
:func:`plant_output`        a packed plant's output, :func:`plant_step` its step
                            (:mod:`umodel.fast.plant`)
:func:`newton_solve`        the inverse alone (:mod:`umodel.fast.newton`)
:func:`grid_search`         the inverse's global search alone (:mod:`umodel.fast.grid`)
:func:`step_for`            the step specialised on a model's shape
                            (:mod:`umodel.fast.specialise`)
==========================  ====================================================

The state they work on is declared in :mod:`umodel.fast.record` and packed by
:mod:`umodel.fast.layout`; the shared compiler settings and scalar helpers are in
:mod:`umodel.fast.jit`, the reference's constants in :mod:`umodel.fast.constants`, the
small linear algebra in :mod:`umodel.fast.linalg`, the pieces of the U-model in
:mod:`umodel.fast.features`; the PID loop is :mod:`umodel.fast.pid_kernels`.
"""

from __future__ import annotations

from .grid import grid_search
from .loops import closed_loop
from .newton import newton_solve
from .plant import plant_output, plant_step
from .specialise import step_for
from .step import imc_step

__all__ = ["imc_step", "closed_loop", "plant_output", "plant_step",
           "newton_solve", "grid_search", "step_for"]
