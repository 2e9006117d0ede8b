"""Packing of a U-model IMC controller and of a plant into the flat arrays of the kernels.

:func:`pack_controller` builds the ``(S, I)`` pair of :mod:`umodel.fast.kernels` from the
same arguments as :class:`~umodel.control.imc.UModelIMC`; :func:`pack_plant` the
``(PS, PI)`` pair of a :class:`~umodel.plants.HammersteinPlant` or
:class:`~umodel.plants.UModelPlant` at its initial state.

The start-up excitation levels are drawn here, at construction, with the calls
``UModelIMC._excitation`` makes (``rng.uniform(mid - half, mid + half)``, one ``(m,)``
draw per level, which is the same stream as one ``size=(k, m)`` draw), so the staircase
is bit for bit the reference's. The generator is left advanced by all levels at once.
"""

from __future__ import annotations

import numpy as np

from ..control.imc import DIVERGENCE_FACTOR, IMCConfig, default_excitation_steps
from ..errors import ConfigError
from ..model import UModel
from ..plants import HammersteinPlant, UModelPlant
from . import kernels as K

__all__ = ["pack_controller", "pack_plant", "supports_controller", "supports_plant",
           "EST_CODES", "REMEDY_CODES"]

EST_CODES = {"lms": K.EST_LMS, "nlms": K.EST_NLMS, "eq38": K.EST_EQ38, "eq36": K.EST_EQ36,
             "rls": K.EST_RLS}
REMEDY_CODES = {"pinv": K.REM_PINV, "previous": K.REM_PREVIOUS,
                "regularize": K.REM_REGULARIZE}


def supports_controller(config: IMCConfig) -> bool:
    """The compiled path covers every IMC setting except the SISO ``roots`` inverse and
    the optional layers (a horizon above 1, the supervisor, structure selection)."""
    return (config.inverse == "newton" and config.horizon.horizon == 1
            and not config.supervisor.enabled and config.structure == "fixed")


def supports_plant(plant) -> bool:
    """Exactly the Hammerstein (incl. the heat exchanger) and U-model plant classes."""
    return type(plant) in (HammersteinPlant, UModelPlant)


def _blocks(sizes):
    offsets, o = {}, K.F_SIZE
    for name, size in sizes:
        offsets[name] = o
        o += int(size)
    return offsets, o


def pack_controller(model: UModel, config: IMCConfig, u_min, u_max,
                    rng: np.random.Generator, u_rest=None, theta0=None):
    """``(S, I)`` of a fresh controller, equal in state to ``UModelIMC(...)`` at ``t = 0``."""
    if not supports_controller(config):
        raise ConfigError("controller.inverse", "the compiled path supports 'newton' only")
    p, m, deg = model.p, model.m, model.degree
    u_min = np.asarray(u_min, float)
    u_max = np.asarray(u_max, float)
    if u_min.shape != (m,) or u_max.shape != (m,):
        raise ConfigError("plant.u_min", f"expected {m} limits")
    n0, n = model.n_features0, model.n_features
    nah, nbh = max(model.a0.na, 1), max(model.a0.nb, 1)
    kk = model.n_rbf
    n_exc = (config.excitation_steps if config.excitation_steps is not None
             else default_excitation_steps(n))
    hold = config.excitation_hold
    n_lev = -(-n_exc // hold)
    n_work = (p * n + 2 * n + p * m + n0 + 2 * p + m) + K.newton_work_size(p, m, deg)
    sizes = [("theta", p * n), ("P", n * n if config.estimator == "rls" else 1),
             ("phi", n), ("phi0", n0), ("ymn", p), ("df", p), ("ylo", p), ("yhi", p),
             ("noff", p), ("nscl", p), ("yh", nah * p), ("uh", nbh * m), ("uprev", m),
             ("linv", m * p), ("lev", max(n_lev, 1) * m), ("exccur", m), ("umin", m),
             ("umax", m), ("span", m), ("cent", max(kk, 1) * p), ("out_u", m),
             ("out_ym", p), ("out_e", p), ("out_mu", p), ("out_yp", p), ("out_tg", p),
             ("work", n_work)]
    off, total = _blocks(sizes)
    S = np.zeros(total)
    I = np.zeros(K.I_SIZE, np.int64)

    def put(name, value):
        v = np.asarray(value, float).reshape(-1)
        S[off[name]:off[name] + v.size] = v

    theta = model.zeros() if theta0 is None else np.array(theta0, float)
    put("theta", theta)
    if config.estimator == "rls":
        put("P", config.rls_p0 * np.eye(n))
        S[K.F_TRACE_CAP] = config.rls_p0 * n
    S[K.F_LR] = config.learning_rate
    S[K.F_TOL] = config.newton.tol
    S[K.F_REG] = config.newton.regularization
    S[K.F_SCOND] = config.newton.singular_cond
    S[K.F_MAXSTEP] = config.newton.max_step
    S[K.F_ALPHA] = config.feedback_filter
    S[K.F_RBFW] = model.a0.rbf_width
    S[K.F_BAND] = config.excitation_band
    S[K.F_PROBE_AMP] = config.probe_amplitude
    S[K.F_DIVF] = DIVERGENCE_FACTOR
    u_prev = (0.5 * (u_min + u_max) if u_rest is None
              else np.clip(np.asarray(u_rest, float), u_min, u_max))
    put("uprev", u_prev)
    put("uh", np.tile(u_prev, (nbh, 1)))
    put("ylo", np.full(p, np.inf))
    put("yhi", np.full(p, -np.inf))
    put("nscl", np.ones(p))
    put("umin", u_min)
    put("umax", u_max)
    put("span", u_max - u_min)
    if kk:
        put("cent", model.rbf_centres)
    if n_lev:
        mid = 0.5 * (u_min + u_max)
        half = 0.5 * config.excitation_band * (u_max - u_min)
        put("lev", rng.uniform(mid - half, mid + half, size=(n_lev, m)))
    hdr = {K.I_P: p, K.I_M: m, K.I_DEG: deg, K.I_N0: n0, K.I_N: n, K.I_NA: model.a0.na,
           K.I_NB: model.a0.nb, K.I_NAH: nah, K.I_NBH: nbh,
           K.I_HAS_ARX: int(model.a0.has_arx), K.I_HAS_RBF: int(model.a0.has_rbf),
           K.I_K: kk, K.I_EST: EST_CODES[config.estimator],
           K.I_REMEDY: REMEDY_CODES[config.newton.remedy], K.I_MAXIT: config.newton.max_iter,
           K.I_RESTARTS: int(config.newton.restarts), K.I_NEXC: n_exc, K.I_EXCHOLD: hold,
           K.I_MEASURED: int(config.regressor_outputs == "measured"),
           K.I_NLEV: max(n_lev, 1), K.I_RCOOL: config.newton.restart_cooldown,
           K.I_PROBE_AFTER: config.probe_after}
    for k, v in hdr.items():
        I[k] = v
    names = [name for name, _ in sizes]
    for k, name in zip(range(K.O_THETA, K.O_WORK + 1), names):
        I[k] = off[name]
    return S, I


def pack_plant(plant):
    """``(PS, PI)`` of a Hammerstein or U-model plant at :meth:`~Plant.initial_state`."""
    p, m = plant.p, plant.m
    state = plant.initial_state()
    umin, umax = np.asarray(plant.u_min, float), np.asarray(plant.u_max, float)
    if type(plant) is HammersteinPlant:
        a, b, poly = np.asarray(plant.a, float), np.asarray(plant.b, float), plant.poly
        na, nb, kk = len(a), len(b), poly.shape[1]
        y_past, x_hist = state
        y_past = y_past if na else np.zeros((1, p))
        blocks = [("a", a), ("b", b), ("poly", poly), ("c0", np.zeros(1)),
                  ("C", np.zeros(1)), ("umin", umin), ("umax", umax), ("ypast", y_past),
                  ("xh", x_hist), ("work", np.zeros(p + kk))]
        kind, deg = K.PLANT_HAMMERSTEIN, 0
    elif type(plant) is UModelPlant:
        a, C = np.asarray(plant.a, float), np.asarray(plant.coefficients, float)
        na, nb, kk, deg = len(a), 0, 0, C.shape[0]
        y_past, u_prev = state
        blocks = [("a", a), ("b", np.zeros(1)), ("poly", np.zeros(1)), ("c0", plant.c0),
                  ("C", C), ("umin", umin), ("umax", umax), ("ypast", y_past),
                  ("xh", u_prev), ("work", np.zeros(p + 1))]
        kind = K.PLANT_UMODEL
    else:
        raise ConfigError("plant.type", f"no compiled form of {type(plant).__name__}")
    PI = np.zeros(K.Q_SIZE, np.int64)
    parts, o = [], 0
    for k, (name, arr) in zip(range(K.Q_O_A, K.Q_O_WORK + 1), blocks):
        v = np.asarray(arr, float).reshape(-1)
        PI[k] = o
        parts.append(v)
        o += v.size
    PS = np.concatenate(parts) if parts else np.zeros(0)
    PI[K.Q_KIND], PI[K.Q_P], PI[K.Q_M], PI[K.Q_NA], PI[K.Q_NB] = kind, p, m, na, nb
    PI[K.Q_K], PI[K.Q_DEG] = kk, deg
    return PS, PI
