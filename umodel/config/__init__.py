"""Run configurations (docs/contract.md section 1): checked once at the edge, then built."""

from .run import (PLANTS, REFERENCE_MAKERS, REFERENCES, Built, RunConfig, build, default_imc,
                  load_config, make_reference, parse_config, register_plant,
                  register_reference, run)

__all__ = ["PLANTS", "REFERENCES", "REFERENCE_MAKERS", "Built", "RunConfig", "build",
           "default_imc", "load_config", "make_reference", "parse_config",
           "register_plant", "register_reference", "run"]
from . import arm, user  # noqa: F401,E402
