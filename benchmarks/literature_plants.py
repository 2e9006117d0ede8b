"""Plants from the nonlinear and adaptive control literature, as umodel plants.

Each plant is a :class:`~umodel.plants.Plant` whose state is a flat array, and whose
``step`` also takes a batch of states ``(B, nx)`` with inputs ``(B, m)``: the exact-model
predictive anchor of ``benchmarks/literature.py`` differentiates the true equations by
finite differences over such a batch. ``u(t)`` first acts on ``y(t+1)`` (ERRATA 1).

=====================  ==============================================================
``np1-hammerstein``    Narendra & Parthasarathy (1990), Example 1: a Hammerstein plant
                       whose input nonlinearity is a sum of sines (many extrema)
``np2-rational``       Narendra & Parthasarathy (1990), Example 2: dynamics rational in
                       the last two outputs, input additive
``np3-cubic``          Narendra & Parthasarathy (1990), Example 3: cubic input, output
                       saturation ``y / (1 + y^2)``
``np-mimo``            Narendra & Parthasarathy (1990), the two-input two-output
                       example: cross-coupling through the outputs
``quad-tank-mp``       Johansson (2000), quadruple tank, minimum-phase setting P-
``quad-tank-nmp``      Johansson (2000), quadruple tank, non-minimum-phase setting P+
``vdv-cstr``           van de Vusse reactor (van de Vusse 1964) with the parameters of
                       Doyle, Ogunnaike & Pearson (1995): inverse response (NMP) at low
                       dilution rates
``wiener``             a Wiener plant (structure of Hunter & Korenberg 1986): second-order
                       linear block followed by a saturating static output map
=====================  ==============================================================

References
----------
K. S. Narendra, K. Parthasarathy, "Identification and control of dynamical systems using
neural networks", IEEE Trans. Neural Networks 1(1), 4-27, 1990.
K. H. Johansson, "The quadruple-tank process: a multivariable laboratory process with an
adjustable zero", IEEE Trans. Control Systems Technology 8(3), 456-465, 2000.
J. G. van de Vusse, "Plug-flow type reactor versus tank reactor", Chem. Eng. Sci. 19,
994-997, 1964; F. J. Doyle III, B. A. Ogunnaike, R. K. Pearson, "Nonlinear model-based
control using second-order Volterra models", Automatica 31(5), 697-714, 1995.
I. W. Hunter, M. J. Korenberg, "The identification of nonlinear biological systems:
Wiener and Hammerstein cascade models", Biological Cybernetics 55, 135-144, 1986.
"""

from __future__ import annotations

import numpy as np

from umodel.errors import UnreachableError
from umodel.plants import Plant

__all__ = ["LiteraturePlant", "PLANTS", "make_plant"]


class LiteraturePlant(Plant):
    """A plant with a flat state ``x``; subclasses give ``_next(x, u)`` and ``_out(x)``
    that work on one state ``(nx,)`` or a batch ``(B, nx)``."""

    citation: str = ""
    kind = "literature"
    x_rest: np.ndarray
    #: samples a constant input is held to find its steady state
    settle: int = 3000

    def initial_state(self):
        return self.steady_state_state(self.rest_input())

    def output(self, state):
        return self._out(np.asarray(state, float))

    def step(self, state, u):
        u = np.clip(np.asarray(u, float), self.u_min, self.u_max)
        return self._next(np.asarray(state, float), u)

    def steady_state_state(self, u):
        x = np.array(self.x_rest, float)
        u = np.asarray(u, float)
        for _ in range(self.settle):
            xn = self.step(x, u)
            if np.max(np.abs(xn - x)) <= 1e-11 * (1 + np.max(np.abs(x))):
                return xn
            x = xn
        if np.max(np.abs(self.step(x, u) - x)) > 1e-6 * (1 + np.max(np.abs(x))):
            raise UnreachableError(f"{self.kind}: no steady state for u = {u}")
        return x

    def steady_state(self, u):
        return self._out(self.steady_state_state(u))


# --------------------------------------------------------------- Narendra & P.
class NP1Hammerstein(LiteraturePlant):
    """``y(t+1) = 0.3 y(t) + 0.6 y(t-1) + f(u(t))``,
    ``f(u) = 0.6 sin(pi u) + 0.3 sin(3 pi u) + 0.1 sin(5 pi u)`` (N&P 1990, Example 1)."""

    kind = "np1-hammerstein"
    citation = "Narendra & Parthasarathy (1990), Example 1"
    p, m = 1, 1
    u_min, u_max = np.array([-1.0]), np.array([1.0])
    x_rest = np.zeros(2)                                    # y(t), y(t-1)

    @staticmethod
    def f(u):
        return 0.6 * np.sin(np.pi * u) + 0.3 * np.sin(3 * np.pi * u) + 0.1 * np.sin(
            5 * np.pi * u)

    def _next(self, x, u):
        y, y1 = x[..., 0], x[..., 1]
        return np.stack([0.3 * y + 0.6 * y1 + self.f(u[..., 0]), y], axis=-1)

    def _out(self, x):
        return x[..., :1]


class NP2Rational(LiteraturePlant):
    """``y(t+1) = y(t) y(t-1) (y(t) + 2.5) / (1 + y(t)^2 + y(t-1)^2) + u(t)``
    (N&P 1990, Example 2)."""

    kind = "np2-rational"
    citation = "Narendra & Parthasarathy (1990), Example 2"
    p, m = 1, 1
    u_min, u_max = np.array([-2.0]), np.array([2.0])
    x_rest = np.zeros(2)

    def steady_input(self, y):
        """The input that holds ``y`` at steady state: ``u = y - y^2 (y + 2.5) /
        (1 + 2 y^2)``."""
        y = float(np.asarray(y, float)[0])
        return np.array([y - y * y * (y + 2.5) / (1 + 2 * y * y)])

    def _next(self, x, u):
        y, y1 = x[..., 0], x[..., 1]
        yn = y * y1 * (y + 2.5) / (1 + y * y + y1 * y1) + u[..., 0]
        return np.stack([yn, y], axis=-1)

    def _out(self, x):
        return x[..., :1]


class NP3Cubic(LiteraturePlant):
    """``y(t+1) = y(t) / (1 + y(t)^2) + u(t)^3`` (N&P 1990, Example 3)."""

    kind = "np3-cubic"
    citation = "Narendra & Parthasarathy (1990), Example 3"
    p, m = 1, 1
    u_min, u_max = np.array([-1.0]), np.array([1.0])
    x_rest = np.zeros(1)

    def _next(self, x, u):
        y = x[..., 0]
        return (y / (1 + y * y) + u[..., 0] ** 3)[..., None]

    def steady_state_state(self, u):
        # y - y / (1 + y^2) = u^3, i.e. y^3 - u^3 y^2 - u^3 = 0: one real root (the
        # recursion near y = 0 is an integrator, too slow to settle by iteration)
        c = float(np.asarray(u, float)[0]) ** 3
        roots = np.roots([1.0, -c, 0.0, -c])
        return np.array([float(np.real(roots[np.argmin(np.abs(np.imag(roots)))]))])

    def _out(self, x):
        return x[..., :1]


class NPMimo(LiteraturePlant):
    """``y1(t+1) = c y1(t) / (1 + y2(t)^2) + u1(t)``,
    ``y2(t+1) = c y1(t) y2(t) / (1 + y2(t)^2) + u2(t)``: the two-input two-output
    example of N&P (1990), cross-coupled through the outputs, with its output terms
    damped by ``c = 0.4`` (with ``c = 1``, as published, ``y1`` integrates while
    ``y2 = 0`` and many constant inputs have no steady state; damped, every input in
    the limits has one)."""

    kind = "np-mimo"
    citation = "Narendra & Parthasarathy (1990), multivariable example, damped (c = 0.4)"
    p, m = 2, 2
    u_min, u_max = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    x_rest = np.zeros(2)
    c = 0.4

    def _next(self, x, u):
        y1, y2 = x[..., 0], x[..., 1]
        d = 1 + y2 * y2
        return np.stack([self.c * y1 / d + u[..., 0], self.c * y1 * y2 / d + u[..., 1]],
                        axis=-1)

    def _out(self, x):
        return x[..., :2]


# ------------------------------------------------------------ quadruple tank
class QuadrupleTank(LiteraturePlant):
    """Johansson's (2000) quadruple tank: four levels ``h`` (cm), pump voltages ``v``
    (V), outputs the measured levels of the lower tanks ``kc h1``, ``kc h2`` (V).

    ``dh1/dt = -a1/A1 sqrt(2 g h1) + a3/A1 sqrt(2 g h3) + g1 k1/A1 v1``
    ``dh2/dt = -a2/A2 sqrt(2 g h2) + a4/A2 sqrt(2 g h4) + g2 k2/A2 v2``
    ``dh3/dt = -a3/A3 sqrt(2 g h3) + (1 - g2) k2/A3 v2``
    ``dh4/dt = -a4/A4 sqrt(2 g h4) + (1 - g1) k1/A4 v1``

    with the paper's values; the zero is in the right half plane when
    ``g1 + g2 < 1`` (setting P+). Sampled every ``dt = 5 s``, pumps
    in ``[0, 4] V``, at rest at mid-range.
    (RK4 with 2.5 s sub-steps.)
    """

    p, m = 2, 2
    dt = 5.0
    u_min, u_max = np.array([0.0, 0.0]), np.array([4.0, 4.0])
    x_rest = np.full(4, 5.0)
    A = np.array([28.0, 32.0, 28.0, 32.0])
    a = np.array([0.071, 0.057, 0.071, 0.057])
    kc, g = 0.5, 981.0
    settle = 20000

    def __init__(self, nmp: bool):
        self.nmp = nmp
        self.k = np.array([3.14, 3.29]) if nmp else np.array([3.33, 3.35])
        self.gamma = np.array([0.43, 0.34]) if nmp else np.array([0.70, 0.60])
        self.kind = "quad-tank-nmp" if nmp else "quad-tank-mp"
        self.citation = ("Johansson (2000), quadruple tank, setting "
                         + ("P+ (non-minimum phase)" if nmp else "P- (minimum phase)"))

    def rest_input(self):
        return 0.5 * (self.u_min + self.u_max)

    def _f(self, h, v):
        A, a, g, k, gm = self.A, self.a, self.g, self.k, self.gamma
        q = a * np.sqrt(2 * g * np.maximum(h, 0.0))           # outflows
        v1, v2 = v[..., 0], v[..., 1]
        return np.stack([(-q[..., 0] + q[..., 2] + gm[0] * k[0] * v1) / A[0],
                         (-q[..., 1] + q[..., 3] + gm[1] * k[1] * v2) / A[1],
                         (-q[..., 2] + (1 - gm[1]) * k[1] * v2) / A[2],
                         (-q[..., 3] + (1 - gm[0]) * k[0] * v1) / A[3]], axis=-1)

    def _next(self, x, u):
        h, n = x, 2
        hs = self.dt / n
        for _ in range(n):
            k1 = self._f(h, u)
            k2 = self._f(h + 0.5 * hs * k1, u)
            k3 = self._f(h + 0.5 * hs * k2, u)
            k4 = self._f(h + hs * k3, u)
            h = np.maximum(h + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4), 0.0)
        return h

    def _out(self, x):
        return self.kc * x[..., :2]

    def steady_state_state(self, u):
        # closed form: lower tanks fed by the upper ones (Johansson 2000, Eq. 1)
        u = np.asarray(u, float)
        A, a, g, k, gm = self.A, self.a, self.g, self.k, self.gamma
        q3 = (1 - gm[1]) * k[1] * u[1]
        q4 = (1 - gm[0]) * k[0] * u[0]
        q1 = gm[0] * k[0] * u[0] + q3
        q2 = gm[1] * k[1] * u[1] + q4
        q = np.array([q1, q2, q3, q4])
        return (q / a) ** 2 / (2 * g)


# ---------------------------------------------------------------------- CSTR
class VanDeVusse(LiteraturePlant):
    """van de Vusse reactor ``A -> B -> C``, ``2A -> D``; state ``(cA, cB)`` (mol/L),
    input the dilution rate ``D = F/V`` (1/h), output ``cB``::

        dcA/dt = -k1 cA - k3 cA^2 + D (cAf - cA)
        dcB/dt =  k1 cA - k2 cB  - D cB

    ``k1 = 50 /h``, ``k2 = 100 /h``, ``k3 = 10 L/(mol h)``, ``cAf = 10 mol/L`` (Doyle,
    Ogunnaike & Pearson 1995). Below the dilution rate of greatest ``cB`` (about
    ``D = 68 /h`` here) the steady-state gain is positive; for ``D`` up to a few tens
    of 1/h the response of ``cB`` to a step in ``D`` starts the other way
    (non-minimum phase). Sampled every ``dt = 0.002 h`` (7.2 s), ``D`` in ``[5, 40]``.
    """

    kind = "vdv-cstr"
    citation = "van de Vusse (1964); parameters of Doyle, Ogunnaike & Pearson (1995)"
    p, m = 1, 1
    dt = 0.002
    u_min, u_max = np.array([5.0]), np.array([40.0])
    x_rest = np.array([3.0, 1.1])
    k1, k2, k3, caf = 50.0, 100.0, 10.0, 10.0

    def rest_input(self):
        return 0.5 * (self.u_min + self.u_max)

    def _f(self, x, D):
        ca, cb = x[..., 0], x[..., 1]
        return np.stack([-self.k1 * ca - self.k3 * ca * ca + D * (self.caf - ca),
                         self.k1 * ca - self.k2 * cb - D * cb], axis=-1)

    def _next(self, x, u):
        D, n = u[..., 0], 4
        hs = self.dt / n
        for _ in range(n):
            k1 = self._f(x, D)
            k2 = self._f(x + 0.5 * hs * k1, D)
            k3 = self._f(x + 0.5 * hs * k2, D)
            k4 = self._f(x + hs * k3, D)
            x = x + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def _out(self, x):
        return x[..., 1:2]

    def steady_state_state(self, u):
        D = float(np.asarray(u, float)[0])
        b = self.k1 + D
        ca = (-b + np.sqrt(b * b + 4 * self.k3 * D * self.caf)) / (2 * self.k3)
        return np.array([ca, self.k1 * ca / (self.k2 + D)])


# -------------------------------------------------------------------- Wiener
class WienerPlant(LiteraturePlant):
    """Wiener plant: ``x(t+1) = 1.5 x(t) - 0.7 x(t-1) + u(t) + 0.5 u(t-1)``, output
    ``y = tanh(x / 4)``. The linear block (poles ``0.75 +/- 0.37j``, zero at ``-0.5``,
    static gain 12.5) is this benchmark's choice in the structure of Hunter & Korenberg
    (1986); the output map saturates, so the plant's gain falls towards the ends of the
    range and the model's ``A_0`` sees a nonlinear function of past outputs."""

    kind = "wiener"
    citation = "Wiener structure (Hunter & Korenberg 1986); parameters of this benchmark"
    p, m = 1, 1
    u_min, u_max = np.array([-0.5]), np.array([0.5])
    x_rest = np.zeros(3)                                  # x(t), x(t-1), u(t-1)

    def _next(self, x, u):
        xn = 1.5 * x[..., 0] - 0.7 * x[..., 1] + u[..., 0] + 0.5 * x[..., 2]
        return np.stack([xn, x[..., 0], u[..., 0]], axis=-1)

    def _out(self, x):
        return np.tanh(x[..., :1] / 4.0)


PLANTS = {
    "np1-hammerstein": NP1Hammerstein,
    "np2-rational": NP2Rational,
    "np3-cubic": NP3Cubic,
    "np-mimo": NPMimo,
    "quad-tank-mp": lambda: QuadrupleTank(False),
    "quad-tank-nmp": lambda: QuadrupleTank(True),
    "vdv-cstr": VanDeVusse,
    "wiener": WienerPlant,
}


def make_plant(name: str) -> LiteraturePlant:
    """A fresh plant by name (:data:`PLANTS`)."""
    return PLANTS[name]()


# ------------------------------------------- random Hammerstein plants, batched
class BatchedHammerstein(LiteraturePlant):
    """A :class:`~umodel.plants.HammersteinPlant` (e.g. one of
    ``benchmarks/random_hammerstein.py``) with a flat state ``[y(t-1..t-na), x(t..)]``,
    the same equations, so that the exact-model anchor can run it over a batch."""

    def __init__(self, plant, name):
        self.h = plant
        self.kind = name
        self.citation = "benchmarks/random_hammerstein.py " + name
        self.p, self.m = plant.p, plant.m
        self.u_min, self.u_max = plant.u_min, plant.u_max
        self.na, self.nb = len(plant.a), len(plant.b)
        ys, xs = plant.initial_state()
        self.x_rest = np.concatenate([ys.reshape(-1), xs.reshape(-1)])

    def rest_input(self):
        return self.h.rest_input()

    def _split(self, x):
        p, m, na = self.p, self.m, self.na
        yp = x[..., :na * p].reshape(x.shape[:-1] + (na, p))
        xh = x[..., na * p:].reshape(x.shape[:-1] + (self.nb, m))
        return yp, xh

    def _y(self, yp, xh):
        y = 0.0
        for k, ak in enumerate(self.h.a):
            y = y + yp[..., k, :] @ ak.T
        for k, bk in enumerate(self.h.b):
            y = y + xh[..., k, :] @ bk.T
        return y

    def _next(self, x, u):
        yp, xh = self._split(x)
        y_now = self._y(yp, xh)
        pw = u[..., :, None] ** np.arange(self.h.poly.shape[1])
        x_next = np.sum(self.h.poly * pw, axis=-1)
        if self.na:
            yp = np.concatenate([y_now[..., None, :], yp[..., :-1, :]], axis=-2)
        xh = np.concatenate([x_next[..., None, :], xh[..., :-1, :]], axis=-2)
        flat = x.shape[:-1] + (-1,)
        return np.concatenate([yp.reshape(flat), xh.reshape(flat)], axis=-1)

    def _out(self, x):
        return self._y(*self._split(x))

    def steady_state_state(self, u):
        ys, xs = self.h.initial_state() if u is None else (
            np.tile(self.h.steady_state(u), (self.na, 1)),
            np.tile(self.h.nonlinearity(np.clip(u, self.u_min, self.u_max)), (self.nb, 1)))
        return np.concatenate([ys.reshape(-1), xs.reshape(-1)])


def random_hammerstein(offset: int, index: int) -> BatchedHammerstein:
    """Plant ``index`` of ``benchmarks/random_hammerstein.py --offset offset``."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from random_hammerstein import random_plant
    from umodel.plants import HammersteinPlant
    d = random_plant(index, offset)
    plant = HammersteinPlant.from_arrays(d["poly"], d["a"], d["b"], d["u_min"], d["u_max"])
    return BatchedHammerstein(plant, f"rh{offset}-{index}")


for _i in (10, 14, 23):
    PLANTS[f"rh5000-{_i}"] = (lambda i: lambda: random_hammerstein(5000, i))(_i)
