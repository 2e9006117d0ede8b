"""The built-in plants and references of a run file (docs/configuration.md): their tables
checked key by key, the steady-state range a level must lie in, and the checks of derived
quantities (noise level, recorded size) that only the whole configuration can make."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError, DimensionError, UModelError
from ..model import UModel
from ..plants import HammersteinPlant, UModelPlant, heat_exchanger
from ..plants.base import recursion_steady_state
from .keys import key, read
from .run import MAX_RECORDED_VALUES, MAX_STEPS, register_plant, register_reference
from .schema import Table, get_matrix, get_matrix_list, get_padded_rows

__all__ = ["steady_state_range", "HEAT_EXCHANGER_KEYS", "HAMMERSTEIN_KEYS", "UMODEL_KEYS",
           "STEPS_KEYS", "RANDOM_STEPS_KEYS", "REACHABLE_STEPS_KEYS"]


def _names(keys) -> set[str]:
    return {"type", *(k.name for k in keys)}


# ------------------------------------------------------------- the key tables
_U_MIN = key("u_min", kind=np.ndarray, form="`m` numbers", doc="lower actuator limits")
_U_MAX = key("u_max", kind=np.ndarray, form="`m` numbers, each > `u_min`",
             doc="upper actuator limits")


#: ``[plant] type = "heat-exchanger"`` (:func:`umodel.plants.heat_exchanger`)
HEAT_EXCHANGER_KEYS = (
    key("u_min", None, kind=np.ndarray, form="2 numbers", shown="`[0, 0]`",
        doc="lower valve limits: normalised openings; the range contains the "
            "nonlinearity's minimum near 0.26, so the inverse meets both branches and a "
            "zero derivative as the paper's plant does"),
    key("u_max", None, kind=np.ndarray, form="2 numbers, each > `u_min`", shown="`[1, 1]`",
        doc="upper valve limits"),
    key("cubic", 24.201, doc="the `u^3` coefficient of the static nonlinearity (paper "
                             "Section 6.2; some sources quote -24.201)"),
)

_A = key("a", [], kind=None, shown="none", form="a list of `p x p` matrices",
         doc="output coefficients: `y(t) = sum_k a[k] @ y(t-1-k) + ...`; the recursion "
             "must be stable (spectral radius < 1)")

#: ``[plant] type = "hammerstein"`` (docs/contract.md, section 1)
HAMMERSTEIN_KEYS = (
    key("poly", kind=None, form="`m` lists of at least 2 numbers",
        doc="one polynomial per input, constant first: `x_i(t) = sum_k c_k u_i(t-1)**k`"),
    _A,
    key("b", kind=None, form="a non-empty list of `p x m` matrices",
        doc="input coefficients: `y(t) = ... + sum_k b[k] @ x(t-k) + v(t)`"),
    _U_MIN,
    _U_MAX,
)

#: ``[plant] type = "umodel"`` (docs/contract.md, section 1)
UMODEL_KEYS = (
    key("c0", kind=np.ndarray, form="`p` numbers", doc="the constant of the U-model"),
    _A,
    key("coefficients", kind=None, form="a non-empty list of `p x m` matrices",
        doc="`C_1 ... C_M`: `y(t) = c0 + sum_k a[k] @ y(t-1-k) + sum_j C_j @ (u(t-1) ** j)"
            " + v(t)`"),
    _U_MIN,
    _U_MAX,
)

_HOLD = key("hold", kind=int, min=1, max=MAX_STEPS, doc="samples each level is held")
_ALLOW = key("allow_unreachable", False,
             doc="accept levels outside the plant's steady-state range (else refused: no "
                 "input holds them)")

#: ``[reference] type = "steps"``
STEPS_KEYS = (
    key("levels", kind=None, form="a matrix, one row of `p` numbers per level (one "
        "output: a list of numbers too)", doc="the levels, repeated cyclically"),
    _HOLD,
    _ALLOW,
)

#: ``[reference] type = "random-steps"``
RANDOM_STEPS_KEYS = (
    key("low", kind=np.ndarray, form="`p` numbers", doc="least level, per output"),
    key("high", kind=np.ndarray, form="`p` numbers, each >= `low`",
        doc="greatest level, per output: levels uniform in `[low, high]`"),
    _HOLD,
    _ALLOW,
)

#: ``[reference] type = "reachable-steps"``
REACHABLE_STEPS_KEYS = (
    _HOLD,
    key("margin", 0.1, min=0.0, max=0.49,
        doc="the constant inputs are drawn in the limits shrunk by this fraction of the "
            "range at each end; the levels are the steady states they hold"),
)
_K = {t: {k.name: k for k in keys} for t, keys in (
    ("heat-exchanger", HEAT_EXCHANGER_KEYS), ("hammerstein", HAMMERSTEIN_KEYS),
    ("umodel", UMODEL_KEYS), ("steps", STEPS_KEYS), ("random-steps", RANDOM_STEPS_KEYS),
    ("reachable-steps", REACHABLE_STEPS_KEYS))}


# ------------------------------------------------------------------ plants
def _limits(t: Table, m: int | None):
    u_min = read(t, _U_MIN, length=m)
    u_max = read(t, _U_MAX, length=u_min.size)
    bad = np.flatnonzero(u_min >= u_max)
    if bad.size:
        i = int(bad[0])
        raise ConfigError(t.key("u_min"), f"u_min[{i}] = {u_min[i]} must be < u_max[{i}] = "
                                          f"{u_max[i]}")
    return u_min, u_max


def _len_hint(v):
    """Length of a raw list value, ``None`` if it is not a non-empty list."""
    return len(v) if isinstance(v, list) and v else None


def _agreed(*lengths):
    """The length all given hints agree on, else ``None`` (then no key is trusted)."""
    given = {n for n in lengths if n is not None}
    return given.pop() if len(given) == 1 else None


def _rows_hint(v):
    """Rows of the first matrix of a raw list of matrices."""
    return _len_hint(v[0]) if _len_hint(v) else None


@register_plant("hammerstein", HAMMERSTEIN_KEYS)
def _hammerstein(t: Table):
    # the shape b must have, from the other keys: p from a[0], m from the limits / poly;
    # so a 2x2 plant with a 2x3 b[0] is reported on b[0] (docs/contract.md section 3)
    d = t.data
    m_hint = _agreed(_len_hint(d.get("u_min")), _len_hint(d.get("u_max")),
                     _len_hint(d.get("poly")))
    b = get_matrix_list(t, "b", shape=(_rows_hint(d.get("a")), m_hint))
    p, m = b[0].shape
    a = get_matrix_list(t, "a", shape=(p, p), default=[], allow_empty=True)
    # one polynomial per input, each of its own degree (zero-padded to the longest)
    poly = get_padded_rows(t, "poly", rows=m, min_length=2)
    u_min, u_max = _limits(t, m)
    plant = HammersteinPlant.from_arrays(poly, a, b, u_min, u_max)
    if not plant.is_stable():
        raise ConfigError(t.key("a"), "the linear block is unstable (spectral radius >= 1)")
    return plant


@register_plant("heat-exchanger", HEAT_EXCHANGER_KEYS)
def _heat_exchanger(t: Table):
    k = _K["heat-exchanger"]
    u_min = read(t, k["u_min"], length=2)
    u_max = read(t, k["u_max"], length=2)
    cubic = read(t, k["cubic"])
    plant = heat_exchanger(u_min, u_max, cubic)
    if np.any(plant.u_min >= plant.u_max):
        raise ConfigError(t.key("u_min"), "u_min must be < u_max")
    return plant


@register_plant("umodel", UMODEL_KEYS)
def _umodel(t: Table):
    # shape hints as for "hammerstein": p from c0 and a[0], m from the limits
    d = t.data
    coeffs = get_matrix_list(t, "coefficients", shape=(
        _agreed(_len_hint(d.get("c0")), _rows_hint(d.get("a"))),
        _agreed(_len_hint(d.get("u_min")), _len_hint(d.get("u_max")))))
    p, m = coeffs[0].shape
    c0 = read(t, _K["umodel"]["c0"], length=p)
    a = get_matrix_list(t, "a", shape=(p, p), default=[], allow_empty=True)
    u_min, u_max = _limits(t, m)
    plant = UModelPlant(c0=c0, a=np.asarray(a, float).reshape(-1, p, p),
                        coefficients=np.array(coeffs), u_min=u_min, u_max=u_max)
    if not plant.is_stable():
        raise ConfigError(t.key("a"), "the output recursion is unstable "
                                      "(spectral radius >= 1)")
    return plant


# -------------------------------------------------------------- references
@register_reference("steps", STEPS_KEYS)
def _steps(t: Table, plant):
    raw = t.data.get("levels")
    if plant.p == 1 and isinstance(raw, list) and raw and not any(
            isinstance(v, list) for v in raw):
        # one output: [0.5, 1.5] is [[0.5], [1.5]]
        used, t = t._used, Table({**t.data, "levels": [[v] for v in raw]}, t.path)
        t._used = set(used)
    levels = get_matrix(t, "levels", shape=(None, plant.p))
    _within_output_range(t, "levels", levels, plant)
    if not read(t, _ALLOW):
        _within_steady_state_range(t, "levels", levels, plant)
    hold = read(t, _HOLD)
    t.finish(_names(STEPS_KEYS))
    return {"levels": levels, "hold": hold}


def _within_output_range(t: Table, key, values, plant):
    """Set points the plant cannot physically reach are a configuration error: the robot
    arm's joints end at hard stops (ERRATA 9: reject unreachable targets clearly)."""
    geometry = getattr(plant, "geometry", None)      # RobotArm.geometry (config/arm.py)
    if geometry is None:
        return
    lim = geometry.limits
    for index in np.ndindex(np.shape(values)):
        v, j = values[index], index[-1]
        if abs(v) > lim[j]:
            where = t.key(key) + "".join(f"[{k}]" for k in index)
            raise ConfigError(where, f"expected a joint angle within +/-{lim[j]:.4g} rad "
                                     f"(joint {j + 1}'s hard stops), got {v:g}")


def steady_state_range(plant) -> tuple[np.ndarray, np.ndarray] | None:
    """Per output, the least and greatest steady state of inputs within the limits.

    Exact for the plants whose steady state is a sum of one function per input (the
    Hammerstein plants, the heat exchanger, the U-model plant): the range over the box of
    limits is then the sum of each input's range. A plant of another type may offer
    ``steady_state_range() -> (lo, hi)``; ``None`` where no range is known.
    """
    hook = getattr(plant, "steady_state_range", None)
    if callable(hook):
        return hook()
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            if isinstance(plant, HammersteinPlant):
                # y = G N(u), G = (I - sum a)^-1 sum b, N one polynomial per input
                gain = plant.dc_gain()
                polys = [gain[:, [j]] * plant.poly[j][None, :] for j in range(plant.m)]
                const = np.zeros(plant.p)
            elif isinstance(plant, UModelPlant):
                # y = (I - sum a)^-1 (c0 + sum_k C_k u^k): Eq. 5 at steady state
                inv = recursion_steady_state(plant.a, np.eye(plant.p))
                coef = np.einsum("ip,kpj->jik", inv, plant.coefficients)   # (m, p, M)
                polys = [np.concatenate([np.zeros((plant.p, 1)), coef[j]], axis=1)
                         for j in range(plant.m)]
                const = inv @ plant.c0
            else:
                return None
        except UModelError:
            return None
        lo, hi = const.copy(), const.copy()
        for j, rows in enumerate(polys):
            a, b = float(plant.u_min[j]), float(plant.u_max[j])
            for i, c in enumerate(rows):
                v = _poly_range(c, a, b)
                lo[i] += v[0]
                hi[i] += v[1]
    return lo, hi


def _poly_range(c: np.ndarray, a: float, b: float) -> tuple[float, float]:
    """Least and greatest value of ``sum_k c[k] u^k`` over ``a <= u <= b``: at an end or
    at a real root of the derivative inside (``numpy.polynomial``)."""
    from numpy.polynomial import polynomial as P
    points = [a, b]
    d = np.trim_zeros(P.polyder(c), "b")
    if d.size > 1 and np.all(np.isfinite(d)):
        roots = P.polyroots(d)
        points += [float(r.real) for r in roots
                   if abs(r.imag) <= 1e-9 * (1 + abs(r.real)) and a < r.real < b]
    values = P.polyval(np.array(points), c)
    return float(np.min(values)), float(np.max(values))


def _within_steady_state_range(t: Table, key, values, plant):
    """A set point outside the plant's steady-state range (inputs on their limits) is held
    by no input: the loop would sit on a limit for the whole run. A configuration
    error, named for the level (``reference.levels[i]``, ``reference.low[j]``), unless
    the reference says ``allow_unreachable = true`` (a study of the loop asked for the
    impossible)."""
    rng = steady_state_range(plant)
    if rng is None:
        return
    lo, hi = rng
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ConfigError(_plant_scale_key(plant), "the plant's steady-state output "
                                                   "overflows within its input limits")
    values = np.asarray(values, float)
    names = plant.output_names_or_default()
    for index in np.ndindex(values.shape):
        v, j = values[index], index[-1]
        tol = 1e-9 * (1.0 + abs(hi[j] - lo[j]) + abs(v))
        if v < lo[j] - tol or v > hi[j] + tol:
            where = t.key(key) + "".join(f"[{k}]" for k in index)
            if values.ndim == 2:     # a list of level vectors: name the level
                where = f"{t.key(key)}[{index[0]}]"
            raise ConfigError(where, f"{names[j]} = {v:g} is outside the plant's steady-"
                                     f"state range [{lo[j]:.4g}, {hi[j]:.4g}] for inputs "
                                     f"within u_min..u_max: no input holds it")


def _plant_scale_key(plant) -> str:
    """The key that sets the size of a plant's steady-state output (for messages)."""
    return {"heat-exchanger": "plant.cubic", "hammerstein": "plant.poly",
            "umodel": "plant.coefficients"}.get(plant.kind, "plant")


def _reference_bound(reference: dict, rtype: str, plant) -> tuple[float, str] | None:
    """Largest ``|r|`` a reference can take, and the key that sets it."""
    if rtype == "steps":
        return float(np.max(np.abs(reference["levels"]))), "reference.levels"
    if rtype == "random-steps":
        return (float(max(np.max(np.abs(reference["low"])),
                          np.max(np.abs(reference["high"])))), "reference.high")
    if rtype == "reachable-steps":
        rng = steady_state_range(plant)
        if rng is not None:
            return float(max(np.max(np.abs(rng[0])), np.max(np.abs(rng[1])))), \
                _plant_scale_key(plant)
    return None


def _check_noise_level(snr, reference: dict, plant, rtype: str):
    """The noise of ``noise_snr_db`` (``sigma = rms(r) / 10^(S/20)``, docs/contract.md
    section 1) must be a finite number, as must the reference it is scaled to."""
    bound = _reference_bound(reference, rtype, plant)
    if bound is None:
        return
    size, key = bound
    if not math.isfinite(size):
        raise ConfigError(key, "the reference's levels overflow within the plant's limits")
    if snr is not None and not math.isfinite(size * 10.0 ** (-snr / 20.0)):
        raise ConfigError("plant.noise_snr_db", f"noise of {snr:g} dB below a reference of "
                                                f"size {size:.3g} overflows")


def _check_recorded_size(steps: int, plant, controller):
    """A run records its parameters at every sample (``steps x p x n`` values, ``n`` the
    regressor length): bounded by :data:`MAX_RECORDED_VALUES`."""
    if controller is not None and controller["type"] == "pid":
        return
    from .run import default_imc
    imc = controller["imc"] if controller is not None else default_imc(plant)
    n = UModel(plant.p, plant.m, imc.degree, imc.a0).n_features
    values = steps * plant.p * n
    if values > MAX_RECORDED_VALUES:
        raise ConfigError("steps", f"{steps} steps of a model with {plant.p} x {n} "
                                   f"parameters record {values:.3g} values, more than the "
                                   f"{MAX_RECORDED_VALUES:.0e} a run may hold: fewer steps, "
                                   f"or a smaller model (degree, lags, rbf_neurons)")


@register_reference("random-steps", RANDOM_STEPS_KEYS)
def _random_steps(t: Table, plant):
    k = _K["random-steps"]
    low = read(t, k["low"], length=plant.p)
    high = read(t, k["high"], length=plant.p)
    if np.any(low > high):
        raise ConfigError(t.key("low"), "low must be <= high")
    _within_output_range(t, "low", low, plant)
    _within_output_range(t, "high", high, plant)
    if not read(t, _ALLOW):
        _within_steady_state_range(t, "low", low, plant)
        _within_steady_state_range(t, "high", high, plant)
    hold = read(t, _HOLD)
    t.finish(_names(RANDOM_STEPS_KEYS))
    return {"low": low, "high": high, "hold": hold}


@register_reference("reachable-steps", REACHABLE_STEPS_KEYS)
def _reachable(t: Table, plant):
    hold = read(t, _HOLD)
    margin = read(t, _K["reachable-steps"]["margin"])
    t.finish(_names(REACHABLE_STEPS_KEYS))
    try:
        plant.steady_state(plant.rest_input())
    except DimensionError as exc:                       # the plant breaks its protocol
        raise ConfigError("plant", str(exc)) from None
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(t.key("type"), f"'reachable-steps' needs a plant with a steady "
                                         f"state: {exc}")
    return {"hold": hold, "margin": margin}


