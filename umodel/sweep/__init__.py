"""Parameter sweeps: many closed-loop runs from one sweep file, locally or on a cluster.

``umodel.sweep.grid``     sweep files (``[base]`` + ``[grid]``), the Cartesian product,
                          up-front checks, run hashes
``umodel.sweep.runner``   batches of runs on ``dask.distributed``, resume, the per-run engine
``umodel.sweep.table``    the result table: columns, part files, consolidation
``umodel.sweep.plot``     the stability map (relative RMSE over ``mu/eta`` and SNR)

Only :mod:`~umodel.sweep.grid` is needed to read a sweep; running one needs the ``sweep``
extra (dask.distributed, pandas, pyarrow).
"""

from .grid import PlannedRun, SweepSpec, expand, grid_key, load_sweep, parse_sweep, run_hash

__all__ = ["PlannedRun", "SweepSpec", "expand", "grid_key", "load_sweep", "parse_sweep",
           "run_hash"]
