"""The paper's experiments (Section 6), reproducible with one call or ``umodel reproduce``.

:mod:`.section6` defines the experiments as run configurations (the same TOML schema as
``umodel simulate``), runs them and writes figures, tables and a summary;
:mod:`.figures` draws the paper-style figures and the arm's workspace figure.
"""

from .section6 import EXPERIMENTS_FULL, Experiment, experiments, reproduce, run_experiment

__all__ = ["Experiment", "experiments", "EXPERIMENTS_FULL", "reproduce", "run_experiment"]
