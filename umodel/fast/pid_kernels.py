"""The compiled PID closed loop: :class:`umodel.control.pid.PIDController` against a
compiled plant (:mod:`umodel.fast.plant`), line by line the reference's step.

The PID state and gains live in one float array ``G`` (``G_*`` offsets, ``p`` entries
each, the decoupler ``K`` row-major m x p); the plant in ``PS`` / ``PI`` as for the IMC
loop. ``u0 + K w`` is summed in index order, as the reference's ``umodel.numeric.dot``.
"""

from __future__ import annotations

import numpy as np

from .jit import all_finite, clip1, maxabs, njit
from .plant import plant_advance, plant_output

__all__ = ["pid_loop", "G_KP", "G_KI", "G_KD", "G_INT", "G_DER", "G_YPREV", "G_U0",
           "G_K", "G_ULAST", "g_size"]

# offsets of the blocks of G, in units of p (K: m p; U0, ULAST: m)
G_KP, G_KI, G_KD, G_INT, G_DER, G_YPREV = 0, 1, 2, 3, 4, 5


@njit(cache=True)
def _blocks(p, m):
    """Offsets of ``u0``, ``K``, the last input, and the length of ``G``."""
    o_u0 = 6 * p
    o_k = o_u0 + m
    o_last = o_k + m * p
    return o_u0, o_k, o_last, o_last + 2 * m + p


def g_size(p, m):
    """Length of ``G`` for p outputs and m inputs (``u0``, ``K``, the last input, two
    scratch vectors of m and one of p)."""
    return 6 * p + m + m * p + 2 * m + p


@njit(cache=True)
def _pid_step(G, p, m, nfilt, has_prev, umin, umax, y, r_next, u):
    """One :meth:`PIDController.step <umodel.control.pid.PIDController.step>` (finite
    ``y``): ``u`` out, the state in ``G`` updated."""
    o_u0, o_k, o_last, _ = _blocks(p, m)
    o_raw = o_last + m          # u_raw (m), then push / w (p)
    o_w = o_raw + m
    a = 1.0 / (1.0 + nfilt)
    for i in range(p):
        e = r_next[i] - y[i]
        dy = (y[i] - G[G_YPREV * p + i]) if has_prev else 0.0
        G[G_DER * p + i] = a * G[G_DER * p + i] - G[G_KD * p + i] * (1 - a) * dy
        G[G_YPREV * p + i] = y[i]
    # w = kp e + I_new + D, I_new = I + ki e
    for i in range(p):
        e = r_next[i] - y[i]
        G[o_w + i] = (G[G_KP * p + i] * e + (G[G_INT * p + i] + G[G_KI * p + i] * e)
                      + G[G_DER * p + i])
    clipped = False
    for j in range(m):
        acc = 0.0
        for i in range(p):
            acc += G[o_k + j * p + i] * G[o_w + i]
        raw = G[o_u0 + j] + acc
        G[o_raw + j] = raw
        u[j] = clip1(raw, umin[j], umax[j])
        if u[j] != raw:
            clipped = True
    if clipped:
        # anti-windup: keep the integral where it would push an input further into its
        # limit (PIDController.step, conditional integration)
        for i in range(p):
            push = 0.0
            for j in range(m):
                push += G[o_k + j * p + i] * (G[o_raw + j] - u[j])
            e = r_next[i] - y[i]
            ke = G[G_KI * p + i] * e
            grow = np.sign(ke) == np.sign(push)
            if not (grow and push != 0):
                G[G_INT * p + i] = G[G_INT * p + i] + ke
        for i in range(p):
            e = r_next[i] - y[i]
            G[o_w + i] = G[G_KP * p + i] * e + G[G_INT * p + i] + G[G_DER * p + i]
        for j in range(m):
            acc = 0.0
            for i in range(p):
                acc += G[o_k + j * p + i] * G[o_w + i]
            u[j] = clip1(G[o_u0 + j] + acc, umin[j], umax[j])
    else:
        for i in range(p):
            G[G_INT * p + i] = G[G_INT * p + i] + G[G_KI * p + i] * (r_next[i] - y[i])
    for j in range(m):
        G[o_last + j] = u[j]


@njit(cache=True)
def pid_loop(G, nfilt, PS, PI, umin, umax, ref, noise, steps, bound, Y0, Y, U):
    """``umodel.simulation.simulate`` of a fresh PID against a compiled plant; fills
    ``Y0``, ``Y``, ``U`` and returns the samples run (fewer when the plant's output
    left ``bound``)."""
    p, m = Y0.shape[1], U.shape[1]
    o_u0, _, o_last, _ = _blocks(p, m)
    y0 = np.empty(p)
    y = np.empty(p)
    u = np.empty(m)
    for j in range(m):
        u[j] = G[o_u0 + j]          # PIDController._last before the first step
    has_prev = False
    for t in range(steps):
        plant_output(PS, PI, y0)
        if (not all_finite(y0, p)) or maxabs(y0, p) > bound:
            return t
        for i in range(p):
            y[i] = y0[i] + noise[t, i]
            Y0[t, i] = y0[i]
            Y[t, i] = y[i]
        if all_finite(y, p):
            _pid_step(G, p, m, nfilt, has_prev, umin, umax, y, ref[t + 1], u)
            has_prev = True
        else:                        # a non-finite reading: the last input (or u0)
            for j in range(m):
                u[j] = G[o_last + j] if has_prev else G[o_u0 + j]
        for j in range(m):
            U[t, j] = u[j]
        plant_advance(PS, PI, u, y0, 0)
    return steps

