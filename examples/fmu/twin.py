"""The quadruple-tank process of ``quadtank.c`` as a Python :class:`umodel.Plant`.

K. H. Johansson, "The quadruple-tank process: a multivariable laboratory process with an
adjustable zero", IEEE Trans. Control Systems Technology 8(3):456-465, 2000, Eq. (1),
parameters of Table I, minimum-phase setting P- of Table II. Pump voltages ``v1, v2``
[V] in, lower levels ``h1, h2`` [cm] out.

:class:`QuadrupleTank` does the floating-point operations of the FMU's C source in the
same order (``n = ceil(H / dt_max)`` Runge-Kutta steps per sample), so it gives the FMU's
numbers bit for bit: it is the reference the FMU route is checked against, and the
Python plant of the per-step overhead benchmark.
"""

from __future__ import annotations

import math

import numpy as np

from umodel.plants.base import Plant

#: Table I and Table II (P-) of Johansson (2000); dt_max is the internal step [s]
PARAMETERS = dict(A1=28.0, A2=32.0, A3=28.0, A4=32.0, a1=0.071, a2=0.057, a3=0.071,
                  a4=0.057, k1=3.33, k2=3.35, gamma1=0.70, gamma2=0.60, g=981.0,
                  dt_max=0.5)


def _pos(x: float) -> float:
    return x if x > 0.0 else 0.0


class QuadrupleTank(Plant):
    """Johansson's quadruple tank sampled every ``dt`` seconds.

    The state is the tuple of levels ``(h1, h2, h3, h4)`` [cm]; :meth:`step` returns a
    new tuple (pure). ``start`` overrides level start values (default: empty tanks) and
    parameters of :data:`PARAMETERS`, as the FMU's ``start`` does.
    """

    kind = "quadruple-tank"

    def __init__(self, u_min=(0.0, 0.0), u_max=(10.0, 10.0), dt: float = 5.0,
                 start: dict | None = None):
        start = dict(start or {})
        self.levels0 = tuple(float(start.pop(f"h{i}", 0.0)) for i in range(1, 5))
        unknown = set(start) - set(PARAMETERS)
        if unknown:
            raise ValueError(f"unknown start values {sorted(unknown)}")
        self.par = {**PARAMETERS, **{k: float(v) for k, v in start.items()}}
        self.p = self.m = 2
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        self.dt = float(dt)
        self.output_names = ("h1", "h2")
        self.input_names = ("v1", "v2")

    def initial_state(self):
        return self.levels0

    def output(self, state) -> np.ndarray:
        return np.array(state[:2])

    def _deriv(self, x, v1, v2):
        # Eq. (1) of Johansson (2000), as deriv() in quadtank.c
        r = self.par
        q1 = r["a1"] * math.sqrt(2.0 * r["g"] * _pos(x[0]))
        q2 = r["a2"] * math.sqrt(2.0 * r["g"] * _pos(x[1]))
        q3 = r["a3"] * math.sqrt(2.0 * r["g"] * _pos(x[2]))
        q4 = r["a4"] * math.sqrt(2.0 * r["g"] * _pos(x[3]))
        return ((-q1 + q3 + r["gamma1"] * r["k1"] * v1) / r["A1"],
                (-q2 + q4 + r["gamma2"] * r["k2"] * v2) / r["A2"],
                (-q3 + (1.0 - r["gamma2"]) * r["k2"] * v2) / r["A3"],
                (-q4 + (1.0 - r["gamma1"]) * r["k1"] * v1) / r["A4"])

    def step(self, state, u):
        v1, v2 = float(u[0]), float(u[1])
        H = self.dt
        n = int(math.ceil(H / self.par["dt_max"]))
        h = H / n
        x = state
        for _ in range(n):      # rk4() in quadtank.c
            k1 = self._deriv(x, v1, v2)
            k2 = self._deriv([x[i] + 0.5 * h * k1[i] for i in range(4)], v1, v2)
            k3 = self._deriv([x[i] + 0.5 * h * k2[i] for i in range(4)], v1, v2)
            k4 = self._deriv([x[i] + h * k3[i] for i in range(4)], v1, v2)
            x = tuple(_pos(x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
                      for i in range(4))
        return x
