"""Learning-rate rules: small callables ``rate(eta, yprime) -> mu`` (one ``mu`` per output).

``eta = 1 / ||phi||^2`` is Eq. 25 with the full stacked regressor (ERRATA item 4);
``yprime`` holds, per output row ``i``, the model's derivative with respect to the input,
taken as the Euclidean norm of row ``i`` of the Jacobian of Eq. 37 (for SISO: ``|dy/du|``).

===========  ====================================================================
rule         ``mu_i(t)``
===========  ====================================================================
constant     ``lr``                             (plain LMS, Eq. 17)
normalized   ``lr * eta``                       (NLMS; stable for ``0 < lr < 2``: ERRATA 8)
eq38         ``lr * 2 eta |y'_i|``              (the paper's Eq. 38 as printed)
eq36         ``lr * 2 eta / |y'_i|``            (the bound of Eq. 36 solved for ``mu``)
===========  ====================================================================

The paper's Eq. 38 writes ``mu < 2 eta y'`` while its own Eq. 36 gives
``mu < 2 eta / y'``; by ERRATA item 8 the true mean-value factor is 1 and the correct
bound is the NLMS one, ``mu < 2 eta``. All three are offered, each under its own name, so
that a run shows how each behaves. ``|y'|`` is used so that the rules stay positive
(a negative ``mu`` would turn LMS into gradient ascent); ``eq36`` floors ``|y'|`` at
``1e-6``. :class:`~umodel.control.imc.UModelIMC` passes ``y' = 1`` during its start-up
excitation: at ``Theta(0) = 0`` the model's derivative is 0, where ``eq38`` would never
update and ``eq36`` would take ``mu = 2e6 eta``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import ParameterError
from ..numeric import dot

__all__ = ["constant", "normalized", "eq38", "eq36", "make_rate", "eta_of", "RATE_RULES"]

Rate = Callable[[float, np.ndarray], np.ndarray]
_YPRIME_FLOOR = 1e-6


def eta_of(phi: np.ndarray) -> float:
    """``eta(t) = 1 / ||phi||^2`` (Eq. 25, ERRATA item 4); ``inf`` for a zero regressor."""
    n2 = dot(phi, phi)
    return 1.0 / n2 if n2 > 0.0 else np.inf


def constant(lr: float) -> Rate:
    """Constant learning rate ``mu = lr`` (Eq. 17 with fixed ``mu``)."""
    def rate(eta, yprime):
        return np.full(np.shape(yprime), lr)
    rate.rule, rate.lr = "constant", lr
    return rate


def normalized(lr: float) -> Rate:
    """Normalised LMS, ``mu = lr * eta`` (``0 < lr < 2`` by Eq. 36 with ``y' = 1``)."""
    def rate(eta, yprime):
        return np.full(np.shape(yprime), lr * eta)
    rate.rule, rate.lr = "normalized", lr
    return rate


def eq38(lr: float) -> Rate:
    """The paper's Eq. 38 as printed, ``mu = lr * 2 eta |y'|`` (Section 6.2 uses lr = 0.95)."""
    def rate(eta, yprime):
        return lr * 2.0 * eta * np.abs(yprime)
    rate.rule, rate.lr = "eq38", lr
    return rate


def eq36(lr: float) -> Rate:
    """The rule consistent with Eq. 36, ``mu = lr * 2 eta / |y'|``."""
    def rate(eta, yprime):
        return lr * 2.0 * eta / np.maximum(np.abs(yprime), _YPRIME_FLOOR)
    rate.rule, rate.lr = "eq36", lr
    return rate


RATE_RULES = {"lms": constant, "nlms": normalized, "eq38": eq38, "eq36": eq36}


def make_rate(estimator: str, lr: float) -> Rate:
    """The rate callable of an LMS-family estimator name (``lms``, ``nlms``, ``eq38``, ``eq36``)."""
    try:
        return RATE_RULES[estimator](lr)
    except KeyError:
        raise ParameterError("IMCConfig.estimator",
                          f"expected one of {sorted(RATE_RULES) + ['rls']}, got {estimator!r}")
