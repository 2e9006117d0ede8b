"""Packing of a U-model IMC controller and of a plant into the records of the kernels.

:func:`pack_controller` builds the ``(S, I)`` pair of :mod:`umodel.fast.record` from the
same arguments as :class:`~umodel.control.imc.UModelIMC`; :func:`pack_plant` the
``(PS, PI)`` pair of a :class:`~umodel.plants.HammersteinPlant` or
:class:`~umodel.plants.UModelPlant` at its initial state. Every field and block is put
by its declared name; the offsets come from :func:`umodel.fast.record.offsets`.

The start-up excitation levels are drawn here, at construction, with the calls
``UModelIMC._excitation`` makes (``rng.uniform(mid - half, mid + half)``, one ``(m,)``
draw per level, which is the same stream as one ``size=(k, m)`` draw), so the staircase
is bit for bit the reference's. With the supervisor on, the pool of its re-excitation
levels follows in the same call (:func:`umodel.control.supervisor.pool_size` levels), as
the reference draws it after the start-up's. The generator is left advanced by all levels
at once.
"""

from __future__ import annotations

import numpy as np

from ..control.imc import DIVERGENCE_FACTOR, IMCConfig, default_excitation_steps
from ..control.imc import hands_over as sup_hands_over
from ..control.supervisor import HANDOVER_MOVE_WEIGHT, pool_size, supervisor_state
from ..errors import DimensionError, ParameterError
from ..model import UModel
from ..plants import HammersteinPlant, UModelPlant
from . import record as R

__all__ = ["pack_controller", "pack_plant", "supports_controller", "supports_plant",
           "controller_dims", "horizon_covers", "grow_controller", "EST_CODES",
           "REMEDY_CODES"]

EST_CODES = {"lms": R.EST_LMS, "nlms": R.EST_NLMS, "eq38": R.EST_EQ38, "eq36": R.EST_EQ36,
             "rls": R.EST_RLS}
REMEDY_CODES = {"pinv": R.REM_PINV, "previous": R.REM_PREVIOUS,
                "regularize": R.REM_REGULARIZE}


def _not_covered(config: IMCConfig, model: UModel | None = None, handover_at=None):
    """``(IMCConfig field, why)`` of the first setting the kernels do not cover, or None
    (``model``: also what the compiled horizon needs of the model; ``handover_at``: a
    controller that gets the horizon at the supervisor's hand-over)."""
    if config.inverse != "newton":
        return "IMCConfig.inverse", f"the compiled path supports 'newton' only, got " \
                                    f"{config.inverse!r}"
    if config.structure != "fixed":
        return "IMCConfig.structure", f"the compiled path supports 'fixed' only, got " \
                                      f"{config.structure!r}"
    if (_horizon_cap(config, handover_at) > 0
            and not horizon_covers(config if model is None else model)):
        return "IMCConfig.horizon", "the compiled horizon covers an ARX A_0 (no RBF part) only"
    return None


def supports_controller(config: IMCConfig, model: UModel | None = None) -> bool:
    """The compiled path covers every IMC setting except the SISO ``roots`` and the
    ``coincidence`` inverses and structure selection; the supervisor and the receding
    horizon (:mod:`umodel.fast.horizon`, for an ARX ``A_0``: that of ``model``, or of
    ``config.a0`` without it) are compiled."""
    return _not_covered(config, model) is None


def horizon_covers(model) -> bool:
    """Whether the compiled horizon (:mod:`umodel.fast.horizon`) covers ``model`` (a
    :class:`~umodel.model.UModel`, or an :class:`IMCConfig` for the model it configures):
    an ``A_0`` linear in past outputs, the ARX part without RBF."""
    return bool(model.a0.has_arx and not model.a0.has_rbf
                and getattr(model, "feature_jacobians", None) is None)


def _horizon_cap(config: IMCConfig, handover_at=None) -> int:
    """``N`` of the horizon a controller packs room for: ``horizon.horizon`` above 1, or
    the hand-over's ``N`` when a hand-over sample is given (S4)."""
    if config.horizon.horizon > 1:
        return int(config.horizon.horizon)
    if handover_at is not None:
        return int(config.supervisor.handover)
    return 0


def supports_plant(plant) -> bool:
    """Exactly the Hammerstein (incl. the heat exchanger) and U-model plant classes."""
    return type(plant) in (HammersteinPlant, UModelPlant)


def _excitation(model: UModel, config: IMCConfig):
    n_exc = (config.excitation_steps if config.excitation_steps is not None
             else default_excitation_steps(model.n_features))
    return n_exc, -(-n_exc // config.excitation_hold)


def controller_dims(model: UModel, config: IMCConfig, handover_at=None) -> R.Dims:
    """The dimensions of the record of a controller of ``model`` under ``config``
    (``handover_at``: with room for the horizon the supervisor hands over to)."""
    _, n_lev = _excitation(model, config)
    return R.Dims(p=model.p, m=model.m, deg=model.degree, n0=model.n_features0,
                  n=model.n_features, nah=max(model.a0.na, 1), nbh=max(model.a0.nb, 1),
                  k=model.n_rbf, nlev=max(n_lev, 1), rls=config.estimator == "rls",
                  nrex=_pool(config), hz=_horizon_cap(config, handover_at))


def _pool(config: IMCConfig) -> int:
    """Levels of the supervisor's pool (0 without the supervisor)."""
    sup = config.supervisor
    return pool_size(sup, config.excitation_hold) if sup.enabled else 0


def pack_controller(model: UModel, config: IMCConfig, u_min, u_max,
                    rng: np.random.Generator, u_rest=None, theta0=None, handover_at=None):
    """``(S, I)`` of a fresh controller, equal in state to ``UModelIMC(...)`` at ``t = 0``.

    ``handover_at``: the sample at which the supervisor hands over to the receding
    horizon (S4), found in an earlier run of the same controller
    (:func:`umodel.control.supervisor.handover_at`); the kernels do not run the
    hand-over's test themselves, they take its sample."""
    why = _not_covered(config, model, handover_at)
    if why is not None:
        raise ParameterError(*why)
    p, m = model.p, model.m
    u_min = np.asarray(u_min, float)
    u_max = np.asarray(u_max, float)
    if u_min.shape != (m,) or u_max.shape != (m,):
        raise DimensionError(f"u_min and u_max: expected {m} limits each (one per input), "
                             f"got shapes {u_min.shape} and {u_max.shape}")
    if handover_at is not None and not sup_hands_over(config):
        raise ParameterError("pack_controller.handover_at", "this controller does not hand "
                             "over to the receding horizon (S4)")
    d = controller_dims(model, config, handover_at)
    n_exc, n_lev = _excitation(model, config)
    blocks, total = R.offsets(d)
    S = np.zeros(total)
    I = np.zeros(R.I_SIZE, np.int64)

    def put(name, value):
        o, size = blocks[name]
        v = np.asarray(value, float).reshape(-1)
        if v.size > size:  # pragma: no cover - a declaration out of step with the packing
            raise RuntimeError(f"block {name}: {v.size} values for {size} places")
        S[o:o + v.size] = v

    put("theta", model.zeros() if theta0 is None else np.array(theta0, float))
    floats = {"lr": config.learning_rate, "tol": config.newton.tol,
              "reg": config.newton.regularization, "scond": config.newton.singular_cond,
              "maxstep": config.newton.max_step, "alpha": config.feedback_filter,
              "rbfw": model.a0.rbf_width, "band": config.excitation_band,
              "probe_amp": config.probe_amplitude, "divf": DIVERGENCE_FACTOR}
    if d.rls:
        put("P", config.rls_p0 * np.eye(d.n))
        floats["trace_cap"] = config.rls_p0 * d.n
        floats["p0"] = config.rls_p0
    sup = config.supervisor
    floats["sup_tol"] = sup.tolerance
    hz = config.horizon
    ints_hz = {}
    if d.hz:
        rate = hz.u_rate_max
        if rate is not None:
            if len(rate) not in (1, m):
                raise ParameterError("HorizonOptions.u_rate_max", f"expected 1 or {m} numbers")
            put("hz_rmax", np.broadcast_to(np.asarray(rate, float), (m,)))
        floats["hz_lam"] = (hz.move_weight if handover_at is None
                            else HANDOVER_MOVE_WEIGHT)
        floats["hz_tol"] = hz.tol
        ints_hz = {"hz_cap": d.hz, "hz_on": int(handover_at is None),
                   "hz_at": -1 if handover_at is None else int(handover_at),
                   "hz_moves": hz.moves, "hz_maxit": hz.max_iter,
                   "hz_rate": int(rate is not None)}
    else:
        ints_hz = {"hz_at": -1}
    for name, value in floats.items():
        S[R.FLOAT_INDEX[name]] = value
    u_prev = (0.5 * (u_min + u_max) if u_rest is None
              else np.clip(np.asarray(u_rest, float), u_min, u_max))
    put("uprev", u_prev)
    put("uh", np.tile(u_prev, (d.nbh, 1)))
    put("ylo", np.full(p, np.inf))
    put("yhi", np.full(p, -np.inf))
    put("nscl", np.ones(p))
    put("umin", u_min)
    put("umax", u_max)
    put("span", u_max - u_min)
    if d.k:
        put("cent", model.rbf_centres)
    if n_lev + d.nrex:
        mid = 0.5 * (u_min + u_max)
        half = 0.5 * config.excitation_band * (u_max - u_min)
        put("lev", rng.uniform(mid - half, mid + half, size=(n_lev + d.nrex, m)))
    put("sup", supervisor_state())
    put("uprev2", u_prev)
    ints = {"p": p, "m": m, "deg": d.deg, "n0": d.n0, "n": d.n, "na": model.a0.na,
            "nb": model.a0.nb, "nah": d.nah, "nbh": d.nbh,
            "has_arx": int(model.a0.has_arx), "has_rbf": int(model.a0.has_rbf), "k": d.k,
            "est": EST_CODES[config.estimator], "remedy": REMEDY_CODES[config.newton.remedy],
            "maxit": config.newton.max_iter, "restarts": int(config.newton.restarts),
            "nexc": n_exc, "exchold": config.excitation_hold,
            "measured": int(config.regressor_outputs == "measured"), "nlev": d.nlev,
            "rcool": config.newton.restart_cooldown, "probe_after": config.probe_after,
            "sup": int(sup.enabled), "sup_after": sup.after, "sup_steps": sup.steps,
            "nrex": d.nrex, **ints_hz}
    for name, value in ints.items():
        I[R.INT_INDEX[name]] = value
    for name, (o, _) in blocks.items():
        I[R.BLOCK_SLOT[name]] = o
    return S, I


def grow_controller(S, I, model: UModel, config: IMCConfig, state):
    """``(S, I)`` of the packed controller ``(S, I)`` gone on with the longer ``model``
    at the supervisor's hand-over (S6 of :mod:`umodel.control.supervisor`), as
    ``UModelIMC._adopt``: every field and block copied by name, the model's sizes and
    the trace cap of ``P`` set for ``model``, and the estimator and the past data from
    ``state``, the :func:`umodel.control.structure.replay` of the data with ``model``
    (``(estimator state, phi, y_m, d_f, y_hist, u_hist)``)."""
    est, phi, ymn, df, y_hist, u_hist = state
    old = {name: int(I[i]) for name, i in R.INT_INDEX.items()}
    rls = old["est"] == R.EST_RLS
    d_old = R.Dims(p=old["p"], m=old["m"], deg=old["deg"], n0=old["n0"], n=old["n"],
                   nah=old["nah"], nbh=old["nbh"], k=old["k"], nlev=old["nlev"], rls=rls,
                   nrex=old["nrex"], hz=old["hz_cap"])
    d = d_old._replace(n0=model.n_features0, n=model.n_features,
                       nah=max(model.a0.na, 1), nbh=max(model.a0.nb, 1))
    if (model.p, model.m, model.degree, model.n_rbf) != (d.p, d.m, d.deg, d.k):
        raise DimensionError("grow_controller: the model's outputs, inputs, degree and RBF "
                             "part must be the controller's")
    blocks, total = R.offsets(d)
    sizes_old = {name: size for name, (_, size) in R.offsets(d_old)[0].items()}
    # the estimator's state and the past data, from the replay; every other block of
    # unchanged size copied (those of a new size are the step's scratch)
    values = {"theta": est.theta, "P": est.P if rls else np.zeros(1), "phi": phi,
              "phi0": phi[:model.n_features0], "ymn": ymn, "df": df, "yh": y_hist,
              "uh": u_hist}
    S2 = np.zeros(total)
    I2 = np.array(I, np.int64)
    S2[:R.F_SIZE] = S[:R.F_SIZE]
    for name, (o, size) in blocks.items():
        o_old = int(I[R.BLOCK_SLOT[name]])
        if name not in values and size == sizes_old[name]:
            S2[o:o + size] = S[o_old:o_old + size]
        I2[R.BLOCK_SLOT[name]] = o
    for name, v in values.items():
        o, size = blocks[name]
        v = np.asarray(v, float).reshape(-1)
        if v.size != size:  # pragma: no cover - a replay out of step with the model
            raise RuntimeError(f"block {name}: {v.size} values for {size} places")
        S2[o:o + size] = v
    if rls:
        S2[R.FLOAT_INDEX["trace_cap"]] = est.trace_cap
    sizes = {"n0": d.n0, "n": d.n, "na": model.a0.na, "nb": model.a0.nb, "nah": d.nah,
             "nbh": d.nbh}                       # the int fields that size the model
    for name, v in sizes.items():
        I2[R.INT_INDEX[name]] = v
    I2[R.INT_INDEX["has_phi"]] = 1
    I2[R.INT_INDEX["has_yh"]] = 1
    return S2, I2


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
        blocks = {"a": a, "b": b, "poly": poly, "c0": np.zeros(1), "C": np.zeros(1),
                  "umin": umin, "umax": umax, "ypast": y_past, "xh": x_hist,
                  "work": np.zeros(p + kk)}
        kind, deg = R.PLANT_HAMMERSTEIN, 0
    elif type(plant) is UModelPlant:
        a, C = np.asarray(plant.a, float), np.asarray(plant.coefficients, float)
        na, nb, kk, deg = len(a), 0, 0, C.shape[0]
        y_past, u_prev = state
        blocks = {"a": a, "b": np.zeros(1), "poly": np.zeros(1), "c0": plant.c0, "C": C,
                  "umin": umin, "umax": umax, "ypast": y_past, "xh": u_prev,
                  "work": np.zeros(p + 1)}
        kind = R.PLANT_UMODEL
    else:
        raise ParameterError("pack_plant.plant",
                             f"no compiled form of {type(plant).__name__}")
    PI = np.zeros(R.Q_SIZE, np.int64)
    parts, o = [], 0
    for name, _ in R.PLANT_BLOCKS:
        v = np.asarray(blocks[name], float).reshape(-1)
        PI[R.PLANT_BLOCK_SLOT[name]] = o
        parts.append(v)
        o += v.size
    PS = np.concatenate(parts)
    for name, value in {"kind": kind, "p": p, "m": m, "na": na, "nb": nb, "k": kk,
                        "deg": deg}.items():
        PI[R.PLANT_INT_INDEX[name]] = value
    return PS, PI
