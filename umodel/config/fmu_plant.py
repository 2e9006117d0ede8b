"""The ``[plant] type = "fmu"`` table (docs/contract.md section 1): an FMI 2.0
co-simulation FMU as the plant.

.. code-block:: toml

    [plant]
    type = "fmu"
    path = "tank.fmu"                 # relative to the config file
    inputs = ["v1", "v2"]
    outputs = ["h1", "h2"]
    u_min = [0, 0]
    u_max = [10, 10]
    dt = 5.0                          # communication step
    start = { h1 = 12.0 }             # optional start values

Every error names its key: a missing FMU or one that is not FMI 2.0 co-simulation
(``plant.path``), a variable the FMU does not have (``plant.outputs[0]``), a start value
it does not take (``plant.start.h1``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError, ParameterError
from .keys import key, path_of, read
from .schema import Table, describe, get_float, join

__all__ = ["parse_fmu_plant", "FMU_KEYS"]

#: the keys of an FMU plant table (besides the ``type`` and ``noise_snr_db`` of every
#: plant); each sets the argument of :class:`~umodel.plants.fmu.FMUPlant` of its name
FMU_KEYS = (
    key("path", kind=str, form="a `.fmu` file", sets="FMUPlant.path",
        doc="an FMI 2.0 co-simulation FMU with a binary for this platform, relative to the "
            "config file"),
    key("inputs", kind=None, form="a non-empty list of names", sets="FMUPlant.inputs",
        doc="the FMU's Real input variables (or tunable parameters) driven by `u`, in "
            "order"),
    key("outputs", kind=None, form="a non-empty list of names", sets="FMUPlant.outputs",
        doc="the FMU's Real variables read as `y`, in order"),
    key("u_min", kind=np.ndarray, form="one number per input", sets="FMUPlant.u_min",
        doc="lower actuator limits"),
    key("u_max", kind=np.ndarray, form="one number per input, each > `u_min`",
        sets="FMUPlant.u_max", doc="upper actuator limits"),
    key("dt", kind=float, min=0.0, strict_min=True, sets="FMUPlant.dt",
        doc="communication step (s): one sample of the plant"),
    key("start", None, kind=dict, form="a table `{ name = value }`", sets="FMUPlant.start",
        doc="start values set before initialisation (parameters, initial states, inputs)"),
)
_F = {k.name: k for k in FMU_KEYS}


def _names(t: Table, key: str) -> list[str]:
    v = t.raw(key)
    if not isinstance(v, list) or not v:
        raise ConfigError(t.key(key), f"expected a non-empty list of variable names, got "
                                      f"{describe(v)}")
    for i, name in enumerate(v):
        if not isinstance(name, str) or not name:
            raise ConfigError(join(t.key(key), i), f"expected a variable name (a string), "
                                                  f"got {describe(name)}")
    return list(v)


def parse_fmu_plant(t: Table, base_dir: Path):
    """Check an ``[plant] type = "fmu"`` table and make its :class:`~umodel.plants.fmu.FMUPlant`.

    Parameters
    ----------
    t : Table
        The ``plant`` table.
    base_dir : Path
        Folder of the configuration file; a relative ``path`` is taken from there.

    Raises
    ------
    ConfigError
        With the key path of the offending value (``plant.path``, ``plant.outputs[0]``,
        ``plant.start.h1``, ...).
    UModelError
        FMPy is not installed (the ``fmu`` extra).
    """
    from ..plants.fmu import FMUPlant

    raw = read(t, _F["path"])
    path = Path(raw).expanduser()
    if not path.is_absolute():
        path = Path(base_dir) / path
    if not path.is_file():
        raise ConfigError(t.key("path"), f"no FMU file at {path}"
                          + (f" ({raw!r} is taken relative to {base_dir})"
                             if not Path(raw).is_absolute() else ""))
    inputs = _names(t, "inputs")
    outputs = _names(t, "outputs")
    u_min = read(t, _F["u_min"], length=len(inputs))
    u_max = read(t, _F["u_max"], length=len(inputs))
    dt = read(t, _F["dt"])
    st = read(t, _F["start"])
    start = None
    if st is not None:
        start = {}
        for name in st.data:
            v = st.raw(name)
            if isinstance(v, bool):
                start[name] = v
            else:
                start[name] = get_float(st, name)
    t.finish({"type", "noise_snr_db", *_F})
    try:
        return FMUPlant(path, inputs, outputs, u_min, u_max, dt, start=start)
    except ParameterError as exc:
        # FMUPlant names its arguments ("FMUPlant.outputs[0]", "FMUPlant.start.h1"): the
        # same names under the table's path
        raise ConfigError(path_of(exc.name, FMU_KEYS, t.path), exc.detail) from None
