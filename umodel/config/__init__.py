"""Run configurations (docs/contract.md section 1): checked once at the edge, then built.

:func:`load_config` reads a TOML file, :func:`parse_config` checks a dict, :func:`build`
makes the plant, reference, noise and controller, :func:`run_config` simulates it on the
readable reference (``umodel.engine.run`` picks the compiled engine where it covers a run).
"""

from .run import (PLANTS, REFERENCE_MAKERS, REFERENCES, Built, RunConfig, build, default_imc,
                  load_config, make_reference, parse_config, register_plant,
                  register_reference, run_config)

__all__ = ["PLANTS", "REFERENCES", "REFERENCE_MAKERS", "Built", "RunConfig", "build",
           "default_imc", "load_config", "make_reference", "parse_config",
           "register_plant", "register_reference", "run_config"]
from . import arm, builtin, user  # noqa: F401,E402
