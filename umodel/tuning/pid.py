"""The project's reproducible PID tuning: the static decoupler from finite differences of
the steady-state map, then ``(kp, ki, kd)`` minimising the ITAE of a noise-free
step-response run on the plant (Nelder-Mead on the logarithms of the gains).

It simulates closed loops, so it lives above the controllers and the simulator.
"""

from __future__ import annotations

import numpy as np

from ..control.pid import PIDController, PIDGains, static_decoupler
from ..errors import DimensionError

__all__ = ["tune_pid", "GRID_POINTS", "operating_inputs"]


#: the coarse grid before Nelder-Mead: proportional gains x integral ratios ``ki / kp``
GRID_KP = np.logspace(-3, 0.5, 8)
GRID_RATIOS = (0.02, 0.1, 0.5)
#: the grid's points, the first closed-loop runs of a tuning
GRID_POINTS = len(GRID_KP) * len(GRID_RATIOS)

#: ``decoupler`` not given: :func:`tune_pid` computes it
_COMPUTE = object()


def operating_inputs(plant) -> list:
    """The inputs whose steady states the tuning reference steps through
    (:func:`umodel.config.run.pid_tuning_reference`): the centre of the limits shrunk by
    10% at each end, then each corner (the ends of each axis for more than 3 inputs),
    each followed by the centre."""
    lo = plant.u_min + 0.1 * (plant.u_max - plant.u_min)
    hi = plant.u_max - 0.1 * (plant.u_max - plant.u_min)
    mid = 0.5 * (lo + hi)
    m = plant.m
    if m <= 3:
        corners = [np.where([(k >> i) & 1 for i in range(m)], hi, lo) for k in range(2 ** m)]
    else:
        corners = [np.where(np.arange(m) == i, v, mid) for i in range(m) for v in (lo, hi)]
    inputs = [mid]
    for c in corners:
        inputs += [c, mid]
    return inputs


def tune_pid(plant, reference: np.ndarray, warmup: int = 0, decouple: bool = True,
             u0=None, max_evals: int = 150, simulate_fn=None, progress=None,
             decoupler=_COMPUTE) -> PIDGains:
    """Tune the decoupled PID on ``plant`` by minimising ITAE on ``reference`` (noise-free).

    Parameters
    ----------
    plant : Plant
    reference : (n + 1, p) array
        Tuning reference (the run's own reference shape, without noise).
    decouple : bool
        Use the inverse steady-state gain at ``u0`` as a static decoupler (needs
        ``plant.steady_state``; falls back to identity if unavailable or singular).
    progress : callable, optional
        ``progress(k, total)`` as the ``k``-th closed-loop run of at most ``total``
        (:data:`GRID_POINTS` + ``max_evals``) starts.
    decoupler : array or None, optional
        ``static_decoupler(plant, u0)`` where the caller has it already (it simulates
        the plant to its steady states); computed here if not given.
    """
    from scipy.optimize import minimize

    from ..simulation.closed_loop import simulate
    simulate_fn = simulate_fn or simulate
    p, m = plant.p, plant.m
    if p != m:
        raise DimensionError(f"pid needs as many inputs as outputs, "
                                             f"got {p} outputs and {m} inputs")
    u0 = 0.5 * (plant.u_min + plant.u_max) if u0 is None else np.asarray(u0, float)
    if not decouple:
        K = None
    else:
        K = static_decoupler(plant, u0) if decoupler is _COMPUTE else decoupler
    n = len(reference) - 1
    tw = np.arange(n) * plant.dt
    scale = np.maximum(np.std(reference[:n], axis=0), 1e-12)

    runs = [0]
    total = GRID_POINTS + max_evals

    def cost(logg):
        runs[0] += 1
        if progress is not None:
            progress(min(runs[0], total), total)
        kp, ki, kd = np.exp(logg)
        g = PIDGains(np.full(p, kp), np.full(p, ki), np.full(p, kd), decoupler=K, u0=u0)
        res = simulate_fn(plant, PIDController(g, plant.u_min, plant.u_max), reference, None,
                          n, warmup=warmup, record_parameters=False)
        if res.diverged or len(res.output) < n:
            return 1e30
        err = np.abs(res.reference - res.output) / scale
        return float(np.sum(tw[warmup:, None] * err[warmup:]))

    # a coarse grid first (Nelder-Mead alone starts inside an unstable region and stays
    # there), then Nelder-Mead from the best grid point
    grid = [(np.log(kp), np.log(kp * ratio), np.log(kp * 0.01))
            for kp in GRID_KP for ratio in GRID_RATIOS]
    costs = [cost(np.array(g)) for g in grid]
    start = np.array(grid[int(np.argmin(costs))])
    best = minimize(cost, start, method="Nelder-Mead",
                    options={"maxfev": max_evals, "xatol": 1e-2, "fatol": 1e-4,
                             "initial_simplex": start + np.array(
                                 [[0, 0, 0], [0.7, 0, 0], [0, 0.7, 0], [0, 0, 2.0]])})
    kp, ki, kd = np.exp(best.x)
    return PIDGains(np.full(p, kp), np.full(p, ki), np.full(p, kd), decoupler=K, u0=u0)
