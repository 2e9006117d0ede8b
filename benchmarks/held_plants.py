"""Plants whose one-step model has a false extremum, as a user brings them: the default
controller with and without ``supervisor_handover_held``, and the tuned PID.

    python benchmarks/held_plants.py [--seeds 3] [--plants ph,dead-zone-nmp,level]

Each plant runs through ``[plant] type = "python"`` (the factories below), as
``umodel simulate`` runs it: a step reference at steady states of chosen inputs, 30 dB
of output noise, the metrics after the first hold. Plants (SISO):

``ph``             pH neutralisation at constant volume (Hall & Seborg, "Modelling and
                   self-tuning control of a multivariable pH neutralization process",
                   ACC 1989; Henson & Seborg, IEEE Trans. Control Syst. Technol. 2(3),
                   1994): base flow 12-18 ml/s to pH, sampled every 15 s; the
                   titration curve is flat around pH 7 and steep above it
``dead-zone-nmp``  a dead zone (Tao & Kokotovic, IEEE Trans. Autom. Control 39(1),
                   1994) before ``(1 - s) / (s + 1)^3`` (Astrom & Hagglund, "Benchmark
                   systems for PID control", IFAC PID'00), sampled every 0.5 s: no
                   effect of the input on [-0.2, 0.3], and a right-half-plane zero
``level``          a level fed by a pump against a fixed outflow, ``y(t+1) = y(t) +
                   0.05 (u(t) - 0.5)``, u in [0, 1]: an integrator whose input moves
                   the level less in a sample than the noise (no steady state off u = 0.5,
                   so the PID baseline is tuned on the run's own reference)

Columns: ``default`` (no ``[controller]`` table), ``held off``
(``supervisor_handover_held = false``: a pinned loop whose target is out of reach with
its input inside the limits does not count towards the hand-over, S4 of
umodel/control/supervisor.py), ``pid`` (``type = "pid"``, the tuned baseline). Each cell
is the run's relative RMSE (one output) and, after ``h``, the sample of the hand-over.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import umodel
from plant_runs import parse_args, print_medians, rk4, run_all, write_run


class PH(umodel.Plant):
    """Reaction invariants ``Wa``, ``Wb`` of the acid (q1), buffer (q2) and base (q3)
    streams; the pH solves ``Wa + 10^(pH-14) - 10^-pH + Wb (1 + 2 10^(pH-pK2)) / (1 +
    10^(pK1-pH) + 10^(pH-pK2)) = 0`` (bisection; the left side increases with the pH)."""

    p, m = 1, 1
    output_names, input_names = ("pH",), ("q3",)
    pK1, pK2 = 6.35, 10.25
    W = ((3e-3, 0.0), (-3e-2, 3e-2), (-3.05e-3, 5e-5))     # (Wa, Wb) of q1, q2, q3
    dt, substeps = 15.0, 2
    q1, q2, volume = 16.6, 0.55, 2898.0
    u_min, u_max = np.array([12.0]), np.array([18.0])

    def _mix(self, q3):
        q = (self.q1, self.q2, q3)
        return [sum(qi * w[k] for qi, w in zip(q, self.W)) / sum(q) for k in (0, 1)]

    def initial_state(self):
        return np.array(self._mix(15.6))

    def rest_input(self):
        return np.array([15.6])

    def _rhs(self, x, q3):
        feed = self._mix(q3)
        q = self.q1 + self.q2 + q3
        return np.array([q * (feed[k] - x[k]) / self.volume for k in (0, 1)])

    def step(self, state, u):
        q3 = float(u[0])
        return rk4(lambda x: self._rhs(x, q3), np.array(state, float),
                   self.dt / self.substeps, self.substeps)

    def output(self, state):
        wa, wb = float(state[0]), float(state[1])
        lo, hi = 0.0, 14.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            f = (wa + 10.0 ** (mid - 14.0) - 10.0 ** (-mid) + wb * (
                1 + 2 * 10.0 ** (mid - self.pK2)) / (
                1 + 10.0 ** (self.pK1 - mid) + 10.0 ** (mid - self.pK2)))
            lo, hi = (lo, mid) if f > 0 else (mid, hi)
        return np.array([0.5 * (lo + hi)])

    def steady_state(self, u):
        return self.output(self._mix(float(np.clip(u, self.u_min, self.u_max)[0])))


class DeadZoneNMP(umodel.Plant):
    """``v = DZ(u)`` (slope 1 above 0.3, 0.8 below -0.2, 0 between), then ``(1 - s) /
    (s + 1)^3`` sampled with a zero-order hold (exact, ``scipy.linalg.expm``)."""

    p, m = 1, 1
    dt = 0.5
    u_min, u_max = np.array([-1.0]), np.array([1.0])

    def __init__(self):
        from scipy.linalg import expm
        A = np.array([[0, 1, 0], [0, 0, 1], [-1, -3, -3]], float)
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = A * self.dt, np.array([0, 0, 1.0]) * self.dt
        E = expm(M)
        self.Ad, self.Bd, self.C = E[:3, :3], E[:3, 3], np.array([1.0, -1.0, 0.0])

    @staticmethod
    def dead_zone(u):
        return 1.0 * (u - 0.3) if u >= 0.3 else 0.8 * (u + 0.2) if u <= -0.2 else 0.0

    def initial_state(self):
        return np.zeros(3)

    def output(self, state):
        return np.array([self.C @ state])

    def step(self, state, u):
        return self.Ad @ state + self.Bd * self.dead_zone(float(u[0]))

    def steady_state(self, u):
        return np.array([self.dead_zone(float(np.clip(u, self.u_min, self.u_max)[0]))])


class Level(umodel.Plant):
    """``y(t+1) = y(t) + 0.05 (u(t) - 0.5)``."""

    p, m = 1, 1
    u_min, u_max = np.array([0.0]), np.array([1.0])

    def initial_state(self):
        return np.ones(1)

    def rest_input(self):
        return np.array([0.5])

    def output(self, state):
        return state.copy()

    def step(self, state, u):
        return state + 0.05 * (u[0] - 0.5)


def make_ph():
    return PH()


def make_dead_zone_nmp():
    return DeadZoneNMP()


def make_level():
    return Level()


#: per plant: factory, the inputs whose steady states are the levels (the level's own
#: levels: integrating, it has none), hold, steps
CASES = {
    "ph": ("make_ph", [14.0, 16.5, 13.0, 17.2, 15.6], 100, 1500),
    "dead-zone-nmp": ("make_dead_zone_nmp", [0.7, -0.6, 0.45, -0.9, 0.9], 100, 1500),
    "level": ("make_level", None, 300, 1200),
}
LEVEL_LEVELS = [1.0, 2.0, 1.5, 3.0]
COLUMNS = (("default", ""), ("held off", "supervisor_handover_held = false"),
           ("pid", 'type = "pid"'))


def run_file(folder: Path, case: str, seed: int, controller: str) -> Path:
    factory, inputs, hold, steps = CASES[case]
    plant = globals()[factory]()
    levels = (LEVEL_LEVELS if inputs is None else
              [round(float(plant.steady_state(np.array([u]))[0]), 6) for u in inputs])
    return write_run(folder, "held_plants", factory, levels, hold, steps, 30, seed,
                     controller)


def main(argv=None):
    cases, seeds = parse_args(argv, __doc__, CASES)
    runs = run_all(cases, seeds, COLUMNS, run_file)
    rows = {k: (max(s["relative_rmse"]), s.get("handover_at")) for k, s in runs.items()}
    names = [n for n, _ in COLUMNS]
    print("| plant | seed | " + " | ".join(names) + " |")
    print("|---|---:|" + "---:|" * len(names))
    for c in cases:
        for s in range(seeds):
            cells = []
            for n in names:
                v, at = rows[c, s, n]
                cells.append(f"{v:.3f}" + ("" if at is None else f" h{at}"))
            print(f"| {c} | {s} | " + " | ".join(cells) + " |")
    print_medians(rows, cases, seeds, names)


if __name__ == "__main__":
    main()
