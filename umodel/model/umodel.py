"""The MIMO U-model: structure, regressor, output and Jacobian from one definition.

The model of paper Eq. 4-5 (SISO: Eq. 2 and 15-16) is

    Y_m(t) = A_0(t) + sum_{j=1..M} A_j U^j(t-1)                    (Eq. 5)

with ``U^j`` the elementwise ``j``-th power of the input vector (Eq. 6) and ``A_0(t)`` a
function of past data (Eq. 14). ``A_0`` is written as ``Theta_0 phi_0(t)``: a matrix of
parameters times a feature vector built from past outputs and past inputs. Stacking the
features with the input powers gives the regressor actually used by the estimator
(ERRATA item 4)

    phi(t-1) = [phi_0; U(t-1); U^2(t-1); ...; U^M(t-1)]            (Eq. 15)
    Y_m(t)   = Theta phi(t-1)                                      (Eq. 16)

so that every row of ``Theta`` (one per output) is linear in its parameters.

Feature vectors ``phi_0`` (``A0Spec.kind``):

``"constant"``
    ``[1]``: ``A_0`` is a constant vector.
``"arx"``
    ``[1, y(t-1), ..., y(t-na), U(t-2), ..., U^M(t-2), ..., U^M(t-1-nb)]``: past outputs
    and the powers of past inputs, the usual choice for Hammerstein plants.
``"rbf"``
    ``[g_1, ..., g_K]``, Gaussian basis functions of the normalised previous output,
    ``g_k = exp(-||z - c_k||^2 / (2 w^2))`` (the paper's RBF network, Section 6.1).
``"arx+rbf"``
    both, ARX features first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DimensionError
from ..numeric import dot
from ..params import MAX_LAGS, MAX_RBF_NEURONS, check_fields, param

__all__ = ["A0Spec", "Normalisation", "UModel"]

_KINDS = ("constant", "arx", "rbf", "arx+rbf")


def _powers(u: np.ndarray, degree: int) -> np.ndarray:
    """``[u, u^2, ..., u^M]`` stacked on a new first axis, by repeated products
    (``u^j = u^(j-1) * u``): the powers of :meth:`UModel.evaluate` and
    :meth:`UModel.jacobian`, so that the regressor's ``Theta phi`` and the inverse's
    ``F(U)`` use the same numbers (``u ** j`` calls ``pow``, which differs in the last
    bit from the products for some ``u``, and costs more)."""
    out = np.empty((degree,) + u.shape)
    if degree:
        out[0] = u
    for j in range(1, degree):
        out[j] = out[j - 1] * u
    return out


@dataclass(frozen=True)
class A0Spec:
    """How the ``A_0`` term of the U-model is built from past data (Eq. 14)."""

    kind: str = param("arx", doc="features of `A_0`: a constant, an ARX regressor (past "
                      "outputs and powers of past inputs), the paper's RBF network, or both",
                      choices=_KINDS)
    output_lags: int = param(2, doc="ARX: past outputs `y(t-1) ... y(t-na)`", min=0,
                             max=MAX_LAGS)
    input_lags: int = param(1, doc="ARX: past inputs `U(t-2) ... U(t-1-nb)`, each with "
                            "powers 1..M", min=0, max=MAX_LAGS)
    rbf_neurons: int = param(2, doc="RBF: Gaussian neurons (centres on the diagonal of the "
                             "normalised output box)", min=1,
                             max=MAX_RBF_NEURONS)
    rbf_width: float = param(1.0, doc="RBF: width of every Gaussian, in normalised output "
                             "units", min=0.0, strict_min=True)

    def __post_init__(self):
        check_fields(self)

    @property
    def has_arx(self) -> bool:
        return self.kind in ("constant", "arx", "arx+rbf")

    @property
    def has_rbf(self) -> bool:
        return self.kind in ("rbf", "arx+rbf")

    @property
    def na(self) -> int:
        """Output lags actually used (0 unless the ARX part is on)."""
        return self.output_lags if self.kind in ("arx", "arx+rbf") else 0

    @property
    def nb(self) -> int:
        """Input lags actually used (0 unless the ARX part is on)."""
        return self.input_lags if self.kind in ("arx", "arx+rbf") else 0


@dataclass
class Normalisation:
    """Affine map of outputs to the RBF input space: ``z = (y - offset) / scale``."""

    offset: np.ndarray
    scale: np.ndarray

    @classmethod
    def identity(cls, p: int) -> "Normalisation":
        return cls(np.zeros(p), np.ones(p))


@dataclass(frozen=True)
class UModel:
    """Structure of a MIMO U-model with ``p`` outputs, ``m`` inputs and degree ``M``.

    Parameters are held outside, as a ``p x n_features`` matrix ``theta``; this object
    only knows the layout, so the estimator, the inverse and the analysis share it.
    """

    p: int
    """Number of outputs."""
    m: int
    """Number of inputs."""
    degree: int = 3
    """``M``, the highest power of ``U(t-1)`` (Eq. 4)."""
    a0: A0Spec = field(default_factory=A0Spec)
    """How ``A_0`` is built."""

    def __post_init__(self):
        if self.p < 1 or self.m < 1:
            raise ValueError("UModel: p >= 1 and m >= 1 required")
        if self.degree < 1:
            raise ValueError(f"UModel.degree: expected an int >= 1, got {self.degree}")

    # ------------------------------------------------------------------ layout
    @property
    def n_arx(self) -> int:
        if not self.a0.has_arx:
            return 0
        return 1 + self.p * self.a0.na + self.m * self.degree * self.a0.nb

    @property
    def n_rbf(self) -> int:
        return self.a0.rbf_neurons if self.a0.has_rbf else 0

    @property
    def n_features0(self) -> int:
        """Length of ``phi_0``, the ``A_0`` feature vector."""
        return self.n_arx + self.n_rbf

    @property
    def n_features(self) -> int:
        """Length of the stacked regressor ``phi`` (Eq. 15)."""
        return self.n_features0 + self.m * self.degree

    @property
    def rbf_centres(self) -> np.ndarray:
        """Centres ``c_k`` of the RBF neurons, spread on the diagonal of ``[-1, 1]^p``."""
        k = self.a0.rbf_neurons
        c = -1.0 + (2.0 * np.arange(k) + 1.0) / k
        return np.repeat(c[:, None], self.p, axis=1)

    def zeros(self) -> np.ndarray:
        """A zero parameter matrix ``theta`` of the right shape."""
        return np.zeros((self.p, self.n_features))

    # --------------------------------------------------------------- features
    def features0(self, y_hist: np.ndarray, u_hist: np.ndarray,
                  norm: Normalisation | None = None) -> np.ndarray:
        """``phi_0``: the ``A_0`` features for the next output (Eq. 14).

        Parameters
        ----------
        y_hist : (>= na, p) array
            Past outputs, row 0 the most recent (``y(t)`` when predicting ``y(t+1)``).
        u_hist : (>= nb, m) array
            Past inputs, row 0 the most recent one before the input being chosen
            (``U(t-1)`` when ``U(t)`` is chosen).
        norm : Normalisation, optional
            Output normalisation for the RBF part; identity if omitted.
        """
        parts = []
        if self.a0.has_arx:
            parts.append(np.ones(1))
            na, nb = self.a0.na, self.a0.nb
            if na:
                parts.append(np.asarray(y_hist[:na], float).reshape(-1))
            if nb:
                u = np.asarray(u_hist[:nb], float)
                parts.append(_powers(u, self.degree).transpose(1, 0, 2).reshape(-1))
        if self.a0.has_rbf:
            parts.append(self.rbf_features(np.asarray(y_hist[0], float), norm))
        return np.concatenate(parts) if parts else np.zeros(0)

    def rbf_features(self, y: np.ndarray, norm: Normalisation | None = None) -> np.ndarray:
        """Gaussian basis ``g_k = exp(-||z - c_k||^2 / (2 w^2))``, ``z`` the normalised ``y``."""
        z = y if norm is None else (y - norm.offset) / norm.scale
        d2 = np.sum((z[None, :] - self.rbf_centres) ** 2, axis=1)
        return np.exp(-d2 / (2.0 * self.a0.rbf_width ** 2))

    def input_powers(self, u: np.ndarray) -> np.ndarray:
        """``[U; U^2; ...; U^M]`` stacked (Eq. 6)."""
        return _powers(np.asarray(u, float), self.degree).reshape(-1)

    def regressor(self, phi0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The stacked regressor ``phi = [phi_0; U; ...; U^M]`` (Eq. 15, ERRATA item 4)."""
        return np.concatenate([phi0, self.input_powers(u)])

    # ------------------------------------------------------- output, Jacobian
    def split(self, theta: np.ndarray, phi0: np.ndarray):
        """Polynomial form ``Y_m(U) = c + sum_j A_j U^j`` for fixed past data.

        Returns
        -------
        c : (p,) array
            ``A_0(t) = Theta_0 phi_0``.
        A : (M, p, m) array
            ``A_j``, the matrix coefficients of ``U^j`` (Eq. 4).
        """
        theta = np.asarray(theta, float)
        if theta.shape != (self.p, self.n_features):
            raise DimensionError(f"theta: expected shape {(self.p, self.n_features)}, "
                                 f"got {theta.shape}")
        n0 = self.n_features0
        c = dot(theta[:, :n0], phi0)
        A = theta[:, n0:].reshape(self.p, self.degree, self.m).transpose(1, 0, 2)
        return c, A

    @staticmethod
    def evaluate(c: np.ndarray, A: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``F(U) = c + sum_j A_j U^j`` (Eq. 5)."""
        y = np.array(c, float, copy=True)
        uj = np.ones_like(u, dtype=float)
        for Aj in A:
            uj = uj * u
            y += dot(Aj, uj)
        return y

    @staticmethod
    def jacobian(A: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``F'(U)``, the p x m Jacobian ``sum_j j A_j diag(U^{j-1})`` (Eq. 10, 37)."""
        J = np.zeros(A.shape[1:])
        uj = np.ones_like(u, dtype=float)
        for j, Aj in enumerate(A, start=1):
            J += j * Aj * uj[None, :]
            uj = uj * u
        return J

    def output(self, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """``Y_m = Theta phi`` (Eq. 16)."""
        return dot(np.asarray(theta, float), phi)

    # ------------------------------------------------------ known parameters
    def theta_from_blocks(self, c0=None, a=(), b_powers=(), coefficients=(), rbf=None):
        """Assemble ``theta`` from named blocks in this model's layout.

        Parameters
        ----------
        c0 : (p,) array, optional
            The constant of ``A_0``.
        a : sequence of (p, p) arrays
            Coefficients of ``y(t-1), y(t-2), ...`` (at most ``na``).
        b_powers : sequence of (M, p, m) arrays
            Coefficients of the powers of ``U(t-2), U(t-3), ...`` (at most ``nb``).
        coefficients : sequence of (p, m) arrays
            ``A_1 ... A_M`` (at most ``M``).
        rbf : (p, K) array, optional
            RBF output weights.
        """
        theta = self.zeros()
        col = 0
        if self.a0.has_arx:
            if c0 is not None:
                theta[:, 0] = c0
            col = 1
            for k in range(self.a0.na):
                if k < len(a):
                    theta[:, col:col + self.p] = a[k]
                col += self.p
            for k in range(self.a0.nb):
                for j in range(self.degree):
                    if k < len(b_powers) and j < len(b_powers[k]):
                        theta[:, col:col + self.m] = b_powers[k][j]
                    col += self.m
        if self.a0.has_rbf:
            if rbf is not None:
                theta[:, col:col + self.n_rbf] = rbf
            col += self.n_rbf
        for j, Cj in enumerate(coefficients):
            if j >= self.degree:
                raise DimensionError(f"coefficients: {len(coefficients)} given for M = "
                                     f"{self.degree}")
            theta[:, col + j * self.m: col + (j + 1) * self.m] = Cj
        return theta
