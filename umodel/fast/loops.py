"""The closed loop of the compiled path: ``umodel.simulation.simulate`` for a packed
plant and a packed controller (:func:`closed_loop`). It releases the GIL, so that
:func:`umodel.fast.simulate_batch` runs many side by side on threads."""

from __future__ import annotations

import numpy as np

from .jit import all_finite, maxabs, njit
from .plant import plant_advance, plant_output
from .record import (F_OUT_ETA, I_AT_LIMIT, I_DIVERGED, I_EXCITING, I_HAS_PHI, I_HZ_CAP,
                     I_HZ_NREF, I_M, I_N, I_P, I_REEXCITING, I_REJECTED, I_SINGULAR,
                     I_UNREACHABLE, I_UPDATED, O_HZ_REF, O_OUT_MU, O_OUT_TG, O_OUT_U,
                     O_OUT_YM, O_OUT_YP, O_PHI, O_THETA)

__all__ = ["closed_loop"]


@njit(cache=True, nogil=True)
def closed_loop(step, solve, S, I, PS, PI, ref, noise, steps, bound, record, Y0, Y, U, YM, E, MU,
                ETA, YP, FL, TH, PHI):
    """``umodel.simulation.simulate`` for a compiled plant and the compiled IMC.

    ``step`` is the controller step, :func:`~umodel.fast.step.imc_step` (or one
    specialised on the model's shape, :mod:`umodel.fast.specialise`), passed as a
    first-class function (``numba.types.FunctionType``, the first type of
    ``umodel.fast.prepare.SIGNATURES["closed_loop"]``): the loop calls it through its
    address instead of linking its code in, so the step's machine code is compiled
    once, not again inside every loop (the larger part of a cold compile of the loop,
    ``benchmarks/fast_path.py --cold``). ``solve`` is the address of the inverse the
    step calls (:func:`umodel.fast.newton.solve_address`).

    Fills the record arrays (one row per sample) and returns ``(n_done, diverged_at)``,
    ``diverged_at = -1`` when the run did not diverge. After the controller declares
    divergence it is out of the loop and the input is held to the end of the run; only
    a diverged plant output ends the run early. ``record``: also ``Theta`` and
    ``phi`` per sample (``TH``, ``PHI``). A controller with a receding horizon gets the
    reference preview ``r(t+1..t+N)`` before each step, its last row held past the end
    of ``ref`` (as ``umodel.simulation.simulate`` gives it).
    """
    p, m, n = I[I_P], I[I_M], I[I_N]
    y0 = np.empty(p)
    y = np.empty(p)
    out_u = S[I[O_OUT_U]:I[O_OUT_U] + m]
    oym, omu, oyp, otg = I[O_OUT_YM], I[O_OUT_MU], I[O_OUT_YP], I[O_OUT_TG]
    oth, ophi = I[O_THETA], I[O_PHI]
    hz, oref, nref = I[I_HZ_CAP], I[O_HZ_REF], ref.shape[0]
    diverged_at = -1
    for t in range(steps):
        plant_output(PS, PI, y0)
        if (not all_finite(y0, p)) or maxabs(y0, p) > bound:
            return t, (t if diverged_at < 0 else diverged_at)
        for r in range(p):
            y[r] = y0[r] + noise[t, r]
            Y0[t, r] = y0[r]
            Y[t, r] = y[r]
        # after the controller declared divergence it is out of the loop and its input
        # held (umodel.simulation.simulate); its record stays NaN, its flags 0
        if diverged_at < 0:
            if hz > 0:
                for k in range(hz):
                    row = min(t + 1 + k, nref - 1)
                    for r in range(p):
                        S[oref + k * p + r] = ref[row, r]
                I[I_HZ_NREF] = hz
            step(S, I, y, ref[t + 1], solve)
            for r in range(p):
                YM[t, r] = S[oym + r]
                E[t, r] = S[otg + r]
                MU[t, r] = S[omu + r]
                YP[t, r] = S[oyp + r]
            ETA[t] = S[F_OUT_ETA]
            FL[t, 0] = I[I_EXCITING]
            FL[t, 1] = I[I_SINGULAR]
            FL[t, 2] = I[I_UNREACHABLE]
            FL[t, 3] = I[I_AT_LIMIT]
            FL[t, 4] = I[I_REJECTED]
            FL[t, 5] = I[I_UPDATED]
            FL[t, 6] = I[I_REEXCITING]
            if record:
                for r in range(p):
                    for k in range(n):
                        TH[t, r, k] = S[oth + r * n + k]
                if I[I_HAS_PHI]:
                    for k in range(n):
                        PHI[t, k] = S[ophi + k]
            if I[I_DIVERGED]:
                diverged_at = t
        for i in range(m):
            U[t, i] = out_u[i]
        plant_advance(PS, PI, out_u, y0, 0)
    return steps, diverged_at
