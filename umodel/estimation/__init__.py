"""Online estimation of the U-model parameters (paper Eq. 17, 25, 36-38).

One LMS-family update, :func:`lms_update`, takes the learning-rate rule as a small
callable (:mod:`.rates`); :class:`RLSState` / :func:`rls_update` is recursive least
squares with forgetting, the method a practitioner tries next.
"""

from .rates import (RATE_RULES, constant, eq36, eq38, make_rate, normalized, eta_of)
from .lms import LMSState, lms_update
from .rls import RLSState, rls_update

__all__ = ["RATE_RULES", "constant", "normalized", "eq38", "eq36", "make_rate", "eta_of",
           "LMSState", "lms_update", "RLSState", "rls_update"]
