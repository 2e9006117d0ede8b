"""The U-model (paper Section 2, Eq. 2-6 and 14-16).

``Y_m(t) = A_0(t) + sum_{j=1..M} A_j U^j(t-1)`` with ``A_0`` a function of past data.
"""

from .umodel import A0Spec, UModel, Normalisation

__all__ = ["A0Spec", "UModel", "Normalisation"]
