"""Two plants with dead time, written as a user writes a plant of their own
(``[plant] type = "python"``, ``factory = "dead_time_plants:make_..."``), for
``benchmarks/dead_time.py``.

* :class:`HammersteinDeadTime`: a static polynomial followed by a second-order linear
  block, the Hammerstein structure of the process identification literature (K. S.
  Narendra and P. G. Gallman, "An iterative method for the identification of nonlinear
  systems using a Hammerstein model", IEEE Trans. Automatic Control 11 (1966) 546-550;
  E. Eskinat, S. H. Johnson and W. L. Luyben, "Use of Hammerstein models in
  identification of nonlinear systems", AIChE Journal 37 (1991) 255-268), with ``d``
  samples of dead time. The numbers are umodel's: ``x = u + 0.5 u^2 - 0.1 u^3``
  (monotone on ``[0, 2]``), ``y(t+1) = 1.2 y(t) - 0.4 y(t-1) + 0.15 x(t-d) + 0.05
  x(t-1-d)`` (poles ``0.6 +/- 0.2j``, unit static gain from ``x``): ``u(t)`` first
  moves ``y(t+1+d)``.
* :class:`WoodBerry`: the distillation column of R. K. Wood and M. W. Berry, "Terminal
  composition control of a binary distillation column", Chemical Engineering Science
  28 (1973) 1707-1717, in deviation variables (distillate and bottoms compositions xD,
  xB in mol %; reflux R and steam S in lb/min)::

      [xD]   [ 12.8 e^-s  / (16.7 s + 1)   -18.9 e^-3s / (21.0 s + 1) ] [R]
      [xB] = [  6.6 e^-7s / (10.9 s + 1)   -19.4 e^-3s / (14.4 s + 1) ] [S]

  sampled at 1 minute with a zero-order hold (each first-order lag exactly, its dead
  time a whole number of samples), the flows through valves that saturate smoothly,
  ``v = 1.2 tanh(u / 1.2)`` lb/min (umodel's addition, to make it nonlinear), ``u`` in
  ``[-1, 1]``.
"""

from __future__ import annotations

import numpy as np

import umodel


class HammersteinDeadTime(umodel.Plant):
    p, m = 1, 1
    output_names, input_names = ("y",), ("u",)
    kind = "hammerstein-dead-time"

    def __init__(self, delay: int = 2):
        self.delay = int(delay)
        self.u_min, self.u_max = np.array([0.0]), np.array([2.0])

    @staticmethod
    def static(u):
        return u + 0.5 * u ** 2 - 0.1 * u ** 3

    def initial_state(self):
        # [y(t), y(t-1), x(t-1), ..., x(t-2-d)], at rest at u = 0
        return np.zeros(4 + self.delay)

    def output(self, state):
        return state[:1].copy()

    def step(self, state, u):
        d = self.delay
        xs = np.concatenate([[self.static(float(u[0]))], state[2:-1]])   # x(t), x(t-1), ...
        y = 1.2 * state[0] - 0.4 * state[1] + 0.15 * xs[d] + 0.05 * xs[d + 1]
        return np.concatenate([[y, state[0]], xs])


class WoodBerry(umodel.Plant):
    p, m = 2, 2
    output_names, input_names = ("xD", "xB"), ("R", "S")
    kind = "wood-berry"
    GAIN = np.array([[12.8, -18.9], [6.6, -19.4]])
    TAU = np.array([[16.7, 21.0], [10.9, 14.4]])            # minutes
    DELAY = np.array([[1, 3], [7, 3]])                       # minutes = samples

    def __init__(self, saturation: float = 1.2):
        self.dt = 1.0
        self.saturation = float(saturation)
        self.u_min, self.u_max = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
        self.pole = np.exp(-self.dt / self.TAU)

    def initial_state(self):
        # the four lags' outputs, then v(t-1) ... v(t-7) of both valves
        return np.zeros(4 + 2 * int(self.DELAY.max()))

    def output(self, state):
        return state[:4].reshape(2, 2).sum(axis=1)

    def step(self, state, u):
        v = self.saturation * np.tanh(np.asarray(u, float) / self.saturation)
        nh = int(self.DELAY.max())
        hist = np.vstack([v[None, :], state[4:].reshape(nh, 2)])       # hist[k] = v(t-k)
        lag = state[:4].reshape(2, 2)
        # ZOH of K e^{-Ds} / (tau s + 1): x(t+1) = a x(t) + K (1 - a) v(t - D)
        new = self.pole * lag + self.GAIN * (1 - self.pole) * np.array(
            [[hist[self.DELAY[i, j], j] for j in range(2)] for i in range(2)])
        return np.concatenate([new.ravel(), hist[:nh].ravel()])


def make_hammerstein_dead_time(delay: int = 2):
    return HammersteinDeadTime(delay)


def make_wood_berry(saturation: float = 1.2):
    return WoodBerry(saturation)
