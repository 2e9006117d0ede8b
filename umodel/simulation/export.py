"""A run's signals where engineers use them: pandas, CSV, Parquet, MATLAB, python-control.

:func:`signal_columns` names every sampled signal; :func:`save` writes them by file ending
(``.csv``, ``.parquet``, ``.mat``, ``.npz``, ``.json``), through a temporary file renamed
into place, so that an interrupted write never leaves half a file under the name asked.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..errors import ParameterError

__all__ = ["FORMATS", "save", "to_dataframe", "to_control", "mat_arrays", "to_jsonable"]

#: file endings :func:`save` knows
FORMATS = (".csv", ".parquet", ".mat", ".npz", ".json")


def to_jsonable(obj):
    """Numbers, lists and dicts only; non-finite floats become ``None`` (never NaN in JSON)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def to_dataframe(result):
    """The sampled signals as a :class:`pandas.DataFrame`, indexed by time ``t`` (s).

    Columns are those of :meth:`SimulationResult.columns`: ``r_<name>``, ``y_<name>``
    (noise-free), ``ymeas_<name>``, ``ymodel_<name>``, ``u_<name>``, ``mu_<name>`` and the
    per-sample flags.
    """
    try:
        import pandas as pd
    except ImportError as exc:                   # pragma: no cover - pandas is a test dep
        raise ImportError("to_dataframe needs pandas: pip install pandas") from exc
    cols = result.columns()
    t = cols.pop("t")
    return pd.DataFrame(cols, index=pd.Index(t, name="t"))


def mat_arrays(result) -> dict:
    """The MATLAB variables of a ``.mat`` log: ``t`` (n x 1), ``r``, ``y`` (noise-free),
    ``y_measured``, ``y_model`` (n x p), ``u`` (n x m), ``output_names``,
    ``input_names`` (cell arrays of strings), ``dt``, ``flags`` (a struct of n x 1)."""
    names = np.empty((len(result.output_names),), dtype=object)
    names[:] = list(result.output_names)
    inames = np.empty((len(result.input_names),), dtype=object)
    inames[:] = list(result.input_names)
    return {"t": result.time[:, None], "r": result.reference, "y": result.output,
            "y_measured": result.measured, "y_model": result.model_output,
            "u": result.inputs, "dt": float(result.dt), "output_names": names,
            "input_names": inames,
            "flags": {k: v.astype(np.int8)[:, None] for k, v in result.flags.items()}}


def save(result, path: str | os.PathLike) -> Path:
    """Write the sampled signals of ``result`` to ``path``; the format follows the ending.

    ``.csv`` (one header row, one row per sample), ``.parquet`` (pandas + pyarrow),
    ``.mat`` (MATLAB 5 format, :func:`mat_arrays`), ``.npz``, ``.json``. An existing file
    of that name is replaced (atomically: written beside it, then renamed).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in FORMATS:
        raise ParameterError("path", f"expected a file ending in one of {', '.join(FORMATS)}, "
                                  f"got {p.name!r}")
    cols = result.columns()
    tmp = p.with_name(f".{p.name}.{os.getpid()}.part")
    try:
        if suffix == ".csv":
            names = list(cols)
            data = np.column_stack([np.asarray(cols[n], float) for n in names])
            np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="",
                       fmt="%.10g")
        elif suffix == ".parquet":
            import pandas as pd
            pd.DataFrame(cols).to_parquet(tmp, index=False)
        elif suffix == ".mat":
            from scipy.io import savemat
            with open(tmp, "wb") as fh:
                savemat(fh, mat_arrays(result), do_compression=True, oned_as="column")
        elif suffix == ".npz":
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **cols)
        else:
            tmp.write_text(json.dumps(to_jsonable(cols), allow_nan=False))
        tmp.replace(p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return p


def to_control(result):
    """The run as python-control's :class:`control.TimeResponseData`.

    Outputs are the noise-free ``y°`` (p x n), inputs the applied ``u`` (m x n), with the
    signal names as labels, so that ``resp.plot()`` and
    ``control.step_info(resp.outputs[i], resp.time)`` work.
    """
    try:
        import control
    except ImportError as exc:
        raise ImportError("to_control needs python-control: pip install control") from exc
    return control.TimeResponseData(
        result.time, result.output.T, inputs=result.inputs.T,
        output_labels=list(result.output_names), input_labels=list(result.input_names),
        title="umodel closed loop", issiso=(result.output.shape[1] == 1
                                            and result.inputs.shape[1] == 1))
