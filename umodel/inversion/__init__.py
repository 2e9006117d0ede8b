"""Inverting the U-model: the controller of the IMC loop (paper Eq. 7-12).

:class:`NewtonSolver` is the MIMO Newton-Raphson inverse with damping, limits and the
three singular-Jacobian remedies; :func:`roots_inverse` is the SISO polynomial-root
inverse used as an independent check and as an option.
"""

from .newton import REMEDIES, NewtonOptions, NewtonResult, NewtonSolver
from .roots import roots_inverse

__all__ = ["REMEDIES", "NewtonOptions", "NewtonResult", "NewtonSolver", "roots_inverse"]
