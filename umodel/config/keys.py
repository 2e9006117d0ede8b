"""One schema for the ``[controller]`` keys: each key of a run file names the library
parameter it sets, and that parameter's declaration (:func:`umodel.params.param`: type,
default, bounds, documentation) is the only place those facts live.

The reader (:func:`read_imc`), the error messages (a :class:`~umodel.errors.ParameterError`
of the library turned into the key path, :func:`key_of`) and the key table of
docs/configuration.md (:func:`markdown_table`, checked by the test suite) all come from
:data:`IMC_KEYS`.

    python -m umodel.config.keys          # print the tables of docs/configuration.md
"""

from __future__ import annotations

import dataclasses

from ..control.horizon import HorizonOptions
from ..control.imc import DEFAULT_RATES, IMCConfig
from ..control.supervisor import SupervisorOptions
from ..errors import ConfigError, ParameterError
from ..inversion import NewtonOptions
from ..model import A0Spec
from ..params import ParamSpec
from .schema import Table, get_bool, get_float, get_int, get_str, get_vector

__all__ = ["IMC_KEYS", "PID_KEYS", "read_imc", "key_of", "markdown_table"]

#: ``[controller]`` key of ``type = "umodel-imc"`` -> the parameter it sets (a path of
#: dataclass fields from :class:`~umodel.control.imc.IMCConfig`)
IMC_KEYS: dict[str, tuple[str, ...]] = {
    "estimator": ("estimator",),
    "learning_rate": ("learning_rate",),
    "degree": ("degree",),
    "a0": ("a0", "kind"),
    "output_lags": ("a0", "output_lags"),
    "input_lags": ("a0", "input_lags"),
    "rbf_neurons": ("a0", "rbf_neurons"),
    "rbf_width": ("a0", "rbf_width"),
    "rls_p0": ("rls_p0",),
    "inverse": ("inverse",),
    "singular_remedy": ("newton", "remedy"),
    "newton_max_iter": ("newton", "max_iter"),
    "newton_tol": ("newton", "tol"),
    "newton_max_step": ("newton", "max_step"),
    "newton_restarts": ("newton", "restarts"),
    "newton_restart_cooldown": ("newton", "restart_cooldown"),
    "excitation_steps": ("excitation_steps",),
    "excitation_hold": ("excitation_hold",),
    "excitation_band": ("excitation_band",),
    "feedback_filter": ("feedback_filter",),
    "regressor_outputs": ("regressor_outputs",),
    "probe_after": ("probe_after",),
    "probe_amplitude": ("probe_amplitude",),
    "structure": ("structure",),
    "horizon": ("horizon", "horizon"),
    "move_weight": ("horizon", "move_weight"),
    "u_rate_max": ("horizon", "u_rate_max"),
    "horizon_moves": ("horizon", "moves"),
    "horizon_max_iter": ("horizon", "max_iter"),
    "supervisor": ("supervisor", "enabled"),
    "supervisor_after": ("supervisor", "after"),
    "supervisor_tolerance": ("supervisor", "tolerance"),
    "supervisor_steps": ("supervisor", "steps"),
}

#: ``[controller] type = "pid"`` keys and their documentation (the PID's own reader is
#: :func:`umodel.config.run._parse_controller`)
PID_KEYS: dict[str, str] = {
    "kp": "proportional gain, one number or one per channel (all of kp, ki, kd, or none: "
          "none = the tuned baseline)",
    "ki": "integral gain per sample",
    "kd": "derivative gain",
    "derivative_filter": "`N` of the derivative filter, pole at `1/(1+N)` [10]",
    "decouple": "a static decoupler, the inverse steady-state gain at mid-range [true]",
}

_OWNERS = {"IMCConfig": (), "A0Spec": ("a0",), "NewtonOptions": ("newton",),
           "HorizonOptions": ("horizon",), "SupervisorOptions": ("supervisor",)}
_CLASSES = {(): IMCConfig, ("a0",): A0Spec, ("newton",): NewtonOptions,
            ("horizon",): HorizonOptions, ("supervisor",): SupervisorOptions}


def _spec(path: tuple[str, ...]) -> ParamSpec:
    cls = _CLASSES[path[:-1]]
    for f in dataclasses.fields(cls):
        if f.name == path[-1]:
            return f.metadata["param"]
    raise KeyError(path)


def _default(path: tuple[str, ...], base=None):
    obj = base if base is not None else IMCConfig()
    for name in path:
        obj = getattr(obj, name)
    return obj


def key_of(name: str, table: str = "controller") -> str:
    """The key path of a parameter error's ``Owner.field`` (``NewtonOptions.remedy`` ->
    ``controller.singular_remedy``)."""
    owner, _, fname = name.partition(".")
    path = _OWNERS.get(owner, None)
    if path is not None:
        full = path + (fname,)
        for key, p in IMC_KEYS.items():
            if p == full:
                return f"{table}.{key}"
    return f"{table}.{fname or owner}"


def _read(t: Table, key: str, spec: ParamSpec, default):
    if spec.kind is tuple:         # one number for every input, or one per input
        v = t.raw(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return (get_float(t, key, min_value=0.0, strict_min=True),)
        return tuple(float(x) for x in get_vector(t, key))
    if spec.choices is not None:
        return get_str(t, key, default=default, choices=list(spec.choices))
    if spec.kind is bool:
        return get_bool(t, key, default=default)
    if spec.kind is int:
        return get_int(t, key, default=default, min_value=spec.min, max_value=spec.max)
    if spec.kind is float:
        if spec.strict_min:
            return get_float(t, key, default=default, min_value=spec.min, strict_min=True,
                             max_value=spec.max)
        return get_float(t, key, default=default, min_value=spec.min, max_value=spec.max)
    return get_str(t, key, default=default)


def read_imc(t: Table, base: IMCConfig) -> IMCConfig:
    """The ``[controller]`` keys of a U-model IMC over ``base`` (the plant's defaults).

    A key that is absent keeps ``base``'s value; ``learning_rate`` absent with an
    estimator other than ``base``'s takes that estimator's default.
    """
    values: dict[tuple[str, ...], object] = {}
    for key, path in IMC_KEYS.items():
        if key in t:
            values[path] = _read(t, key, _spec(path), None)
        else:
            t.raw(key, None)                           # read: not an unknown key
    est = values.get(("estimator",), base.estimator)
    if ("learning_rate",) not in values:
        values[("learning_rate",)] = (base.learning_rate if est == base.estimator
                                      else DEFAULT_RATES[est])
    try:
        groups: dict[tuple[str, ...], dict] = {k: {} for k in _CLASSES}
        for path, v in values.items():
            groups[path[:-1]][path[-1]] = v
        nested = {name[0]: dataclasses.replace(getattr(base, name[0]), **groups[name])
                  for name in _CLASSES if name}
        return dataclasses.replace(base, **nested, **groups[()])
    except ParameterError as exc:
        raise ConfigError(key_of(exc.name, t.path or "controller"), exc.detail) from None


def markdown_table() -> str:
    """The key table of ``[controller] type = "umodel-imc"`` (docs/configuration.md)."""
    rows = ["| key | default | allowed | meaning |", "|---|---|---|---|"]
    for key, path in IMC_KEYS.items():
        spec = _spec(path)
        d = _default(path)
        if key == "learning_rate":
            shown = "per estimator"
        elif d is None:
            shown = "auto" if key == "excitation_steps" else "none"
        elif isinstance(d, bool):
            shown = str(d).lower()
        elif isinstance(d, str):
            shown = f"`{d}`"
        else:
            shown = f"{d:g}"
        allowed = ("`true`, `false`" if spec.kind is bool else "numbers > 0"
                   if spec.kind is tuple else spec.bounds_text())
        rows.append(f"| `{key}` | {shown} | {allowed} | {spec.doc} |")
    return "\n".join(rows)


if __name__ == "__main__":   # pragma: no cover - a documentation helper
    print(markdown_table())
