"""The controller protocol: what the simulator, the real-time loop and the sweeps call.

Any object with these members can close a loop; the U-model IMC
(:class:`~umodel.control.imc.UModelIMC`, and its compiled twin
:class:`~umodel.fast.FastIMC`), the PID baseline
(:class:`~umodel.control.pid.PIDController`) and a user's own controller all go through
it, and no driver reads anything else.

Required
--------
``step(y, r_next) -> (u, info)``
    Called once per sample, after ``y(t)`` is measured, with the set point ``r(t+1)`` of
    the next sample (ERRATA 1: ``u(t)`` first acts on ``y(t+1)``). Returns the input
    ``u(t)`` (length ``m``; the driver clips it to the plant's limits before it reaches
    the plant, and records the clipped value) and ``info``: ``None``, or a
    :class:`~umodel.control.imc.StepInfo` whose fields the simulator records per sample
    (model output, controller input ``E(t+1)``, learning rates, ``eta``, ``|y'|``, and the
    flags exciting, singular, unreachable, at_limit, rejected, updated). A non-finite
    ``y`` (a lost reading) must not raise: hold the input.
``reset()``
    Back to the state it was constructed in, randomness included, so that a reset
    controller repeats its run exactly.
``diverged``
    ``True`` once the controller declares its own divergence. The drivers then take it
    out of the loop and hold its last input to the end of the run, as a supervisor's
    trip would.

Optional, recorded when present
-------------------------------
``theta``
    The current parameter estimate (an array of one fixed shape), stored per sample in
    :attr:`~umodel.simulation.SimulationResult.parameters`.
``regressor``
    The regressor built at the last step (``phi(t)``, Eq. 15), stored per sample in
    :attr:`~umodel.simulation.SimulationResult.regressors`; ``None`` before the first.
``run_info()``
    A dict of run-level facts merged into the result's :attr:`info` and the JSON summary
    at the end of a run (the supervisor's ``reexcitations``, the chosen ``structure``).
``extra_flags``
    Names of further per-sample flags the ``StepInfo`` carries (``reexciting``), recorded
    beside the standard ones.
``preview_length`` and ``set_preview(r)``
    A controller that uses reference preview (the receding horizon) says how many samples
    ahead it wants; the simulator then hands it ``r(t+1 .. t+N)`` before each ``step``
    (the last value held past the end). Without them it sees ``r(t+1)`` only.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller"]


@runtime_checkable
class Controller(Protocol):
    """A feedback controller as every driver sees it (see the module documentation)."""

    diverged: bool

    def step(self, y: np.ndarray, r_next: np.ndarray) -> tuple[np.ndarray, Any]:
        """Take ``y(t)`` and ``r(t+1)``; return ``u(t)`` and ``StepInfo`` or ``None``."""
        ...

    def reset(self) -> None:
        """Return to the state of construction (randomness included)."""
        ...
