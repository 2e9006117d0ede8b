"""Five plants from the literature, brought as a user brings them: the default controller
against the tuned PID.

    python benchmarks/user_plants.py [--seeds 3] [--plants tanks,silverbox,motor,lv,cstr]

Each plant runs through ``[plant] type = "python"`` (the factories below), as ``umodel
simulate`` runs it: a step reference at the steady states of chosen inputs (inside the
limits), 20 dB of output noise (the CSTR 40 dB, below), the metrics after the first hold.
The plants:

``tanks``      cascaded tanks with overflow (M. Schoukens, P. Mattsson, T. Wigren,
               J. P. Noel, "Cascaded tanks benchmark combining soft and hard
               nonlinearities", Workshop on Nonlinear System Identification Benchmarks,
               2016; the benchmark's model structure, parameters chosen here): pump
               voltage to the lower tank's level, square-root outflows, the upper tank
               overflowing (partly into the lower) above about 4.9 V, sampled every 4 s
``silverbox``  the Silverbox, an electronic Duffing oscillator (T. Wigren, J. Schoukens,
               "Three free data sets for development and benchmarking in nonlinear
               system identification", ECC 2013): ``y'' + 2 z w y' + w^2 (y + a y^3) =
               w^2 u``, 60 Hz, lightly damped (z = 0.1), a hardening spring, sampled at
               610.35 Hz
``motor``      a DC motor's speed with Coulomb friction (the static part of C. Canudas de
               Wit, H. Olsson, K. J. Astrom, P. Lischinsky, IEEE Trans. Autom. Control
               40(3), 1995; the motor of B. Friedland, Y.-J. Park, IEEE Trans. Autom.
               Control 37(10), 1992) and a saturating amplifier: set points that reverse
               through zero, where the shaft sticks; sampled every 5 ms
``lv``         the LV distillation column of S. Skogestad, I. Postlethwaite,
               "Multivariable Feedback Control", 2nd ed., 2005, Eq. 3.93 (scaled by 1/100),
               with static valve characteristics on L and V: 2x2, condition number about
               141 (strong input directionality), sampled every 3 min
``cstr``       the exothermic CSTR of M. A. Henson, D. E. Seborg (eds.), "Nonlinear
               Process Control", 1997, ch. 1 (A -> B, feed flow and coolant temperature
               to concentration and temperature), on its stable branch, sampled every
               0.05 min. Its noise is 40 dB: docs/contract.md scales the noise to the
               reference's mean square, and a temperature near 315 K at 20 dB would be
               a noise of 31.6 K on steps of at most 10.5 K

Columns: ``default`` (no ``[controller]`` table), ``pid`` (``type = "pid"``, the tuned
baseline) and ``horizon`` (``horizon = 30``, ``move_weight = 1.0``: the receding horizon
from the first closed-loop sample, its input moves weighted as much as its errors, H1 of
umodel/control/horizon.py). Each cell is the run's relative RMSE (the larger over the outputs) and, after
``h``, the sample of the supervisor's hand-over to the receding horizon; then the share
of samples with an input on a limit (``u_saturated_fraction``), and the share whose
one-step target the default's inverse held out of reach (``unreachable_steps``); last,
per U-model column, the runs and the plant medians on which it is ahead of the PID.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import umodel
from plant_runs import parse_args, print_medians, rk4, run_all, write_run


class _RK4(umodel.Plant):
    """A continuous-time plant integrated by RK4 over ``substeps`` per sample, the input
    held; the state is the plant's, ``x0`` its initial value."""

    substeps = 4
    x0: tuple = ()

    def rhs(self, x, u):
        raise NotImplementedError

    def post(self, x):
        return x

    def initial_state(self):
        return np.array(self.x0, float)

    def step(self, state, u):
        u = np.asarray(u, float)
        return rk4(lambda x: self.rhs(x, u), np.array(state, float),
                   self.dt / self.substeps, self.substeps, self.post)


class Tanks(_RK4):
    p, m = 1, 1
    output_names, input_names = ("x2",), ("u",)
    k1, k2, k3, k4, k5 = 0.054, 0.054, 0.060, 0.035, 0.3
    hmax = 10.0
    dt, x0 = 4.0, (1.0, 0.8)
    u_min, u_max = np.array([0.0]), np.array([6.5])

    def rhs(self, x, u):
        x1, x2 = max(x[0], 0.0), max(x[1], 0.0)
        q_in, q12 = self.k4 * u[0], self.k1 * math.sqrt(x1)
        over = 0.0
        if x1 >= self.hmax and q_in > q12:      # the upper tank is full: the excess overflows
            over, d1 = q_in - q12, 0.0
        else:
            d1 = q_in - q12
        d2 = self.k2 * math.sqrt(x1) + self.k5 * over - self.k3 * math.sqrt(x2)
        if x2 >= self.hmax and d2 > 0:
            d2 = 0.0
        return np.array([d1, d2])

    def post(self, x):
        return np.clip(x, 0.0, self.hmax)

    def output(self, state):
        return state[1:2].copy()


class Silverbox(_RK4):
    p, m = 1, 1
    w, z, a = 2 * math.pi * 60.0, 0.1, 10.0
    dt, x0, substeps = 1.0 / 610.35, (0.0, 0.0), 6
    u_min, u_max = np.array([-0.3]), np.array([0.3])

    def rhs(self, x, u):
        w2 = self.w * self.w
        return np.array([x[1], -2 * self.z * self.w * x[1] - w2 * (x[0] + self.a * x[0] ** 3)
                         + w2 * u[0]])

    def output(self, state):
        return state[:1].copy()


class Motor(umodel.Plant):
    """``J w' = Kt (v - Ke w) / R - b w - Tc sgn(w)``, the shaft stuck at ``w = 0`` while
    the drive torque is at most ``Tc``; the amplifier ``v = Vs tanh(g u / Vs)``; the
    armature inductance neglected (explicit Euler over 20 substeps)."""

    p, m = 1, 1
    J, R, Kt, Ke, b, Tc = 1e-3, 1.0, 0.1, 0.1, 1e-4, 0.02
    Vs, g, substeps = 12.0, 1.5, 20
    dt = 0.005
    u_min, u_max = np.array([-10.0]), np.array([10.0])

    def initial_state(self):
        return np.zeros(1)

    def output(self, state):
        return state.copy()

    def step(self, state, u):
        w = float(state[0])
        v = self.Vs * math.tanh(self.g * float(u[0]) / self.Vs)
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            drive = self.Kt * (v - self.Ke * w) / self.R - self.b * w
            if w == 0.0 and abs(drive) <= self.Tc:
                continue                       # stuck
            s = math.copysign(1.0, w if w != 0.0 else drive)
            wn = w + h * (drive - self.Tc * s) / self.J
            w = 0.0 if w != 0.0 and wn * w < 0 else wn    # crossing zero: it sticks there
        return np.array([w])


class LV(umodel.Plant):
    p, m = 2, 2
    output_names, input_names = ("yD", "xB"), ("L", "V")
    G = np.array([[0.878, -0.864], [1.082, -1.096]])
    tau, dt = 75.0, 3.0
    u_min, u_max = np.array([-1.0, -1.0]), np.array([1.0, 1.0])

    @staticmethod
    def valve(u):
        """L: a quadratic valve characteristic, V: a cubic (the reboiler's duty), both
        increasing on [-1, 1]."""
        return np.array([u[0] + 0.3 * u[0] ** 2, u[1] + 0.3 * u[1] ** 3])

    def initial_state(self):
        return np.zeros(2)

    def output(self, state):
        return state.copy()

    def step(self, state, u):
        a = math.exp(-self.dt / self.tau)
        return a * state + (1 - a) * self.G @ self.valve(np.asarray(u, float))


class CSTR(_RK4):
    p, m = 2, 2
    output_names, input_names = ("CA", "T"), ("q", "Tc")
    V, Caf, Tf, rho, Cp, dH, ER, k0, UA = (100.0, 1.0, 350.0, 1000.0, 0.239, -5e4, 8750.0,
                                           7.2e10, 5e4)
    dt, x0, substeps = 0.05, (0.926772, 317.742), 10
    u_min, u_max = np.array([80.0, 285.0]), np.array([110.0, 300.0])

    def rhs(self, x, u):
        ca, T = x
        q, tc = u
        r = self.k0 * math.exp(-self.ER / T) * ca
        return np.array([q / self.V * (self.Caf - ca) - r,
                         q / self.V * (self.Tf - T) - self.dH / (self.rho * self.Cp) * r
                         + self.UA / (self.V * self.rho * self.Cp) * (tc - T)])

    def output(self, state):
        return state.copy()


def make_tanks():
    return Tanks()


def make_silverbox():
    return Silverbox()


def make_motor():
    return Motor()


def make_lv():
    return LV()


def make_cstr():
    return CSTR()


#: per plant: factory, the inputs whose steady states are the levels, hold, steps, SNR dB
CASES = {
    "tanks": ("make_tanks", [[2.0], [4.0], [3.0], [5.5], [1.5]], 250, 1500, 20),
    "silverbox": ("make_silverbox", [[-0.2], [0.1], [0.25], [-0.05], [0.15]], 150, 900, 20),
    "motor": ("make_motor", [[3.5], [-2.8], [6.0], [-5.0], [1.2]], 150, 900, 20),
    "lv": ("make_lv", [[0.3, 0.3], [0.0, -0.3], [-0.4, -0.2], [0.5, -0.5]], 150, 1200, 20),
    "cstr": ("make_cstr", [[90, 290], [100, 298], [85, 294], [105, 288]], 150, 1200, 40),
}
COLUMNS = (("default", ""), ("pid", 'type = "pid"'),
           ("horizon", "horizon = 30\nmove_weight = 1.0"))


def run_file(folder: Path, case: str, seed: int, controller: str) -> Path:
    factory, inputs, hold, steps, snr = CASES[case]
    plant = globals()[factory]()
    levels = [[round(float(v), 6) for v in plant.steady_state(np.array(u, float))]
              for u in inputs]
    return write_run(folder, "user_plants", factory, levels, hold, steps, snr, seed,
                     controller)


def main(argv=None):
    cases, seeds = parse_args(argv, __doc__, CASES)
    runs = run_all(cases, seeds, COLUMNS, run_file)
    rows = {k: (max(s["relative_rmse"]), s.get("handover_at"), s["u_saturated_fraction"],
                s["unreachable_steps"] / s["steps"]) for k, s in runs.items()}
    names = [n for n, _ in COLUMNS]
    print("| plant | seed | " + " | ".join(names) + " | " +
          " | ".join(f"on a limit, {n}" for n in names) + " | out of reach, default |")
    print("|---|---:|" + "---:|" * (2 * len(names) + 1))
    for c in cases:
        for s in range(seeds):
            cells, sat = [], []
            for n in names:
                v, at, f, _ = rows[c, s, n]
                cells.append(f"{v:.3f}" + ("" if at is None else f" h{at}"))
                sat.append(f"{100 * f:.0f}%")
            sat.append(f"{100 * rows[c, s, 'default'][3]:.0f}%")
            print(f"| {c} | {s} | " + " | ".join(cells + sat) + " |")
    print_medians(rows, cases, seeds, names)
    print("\n| controller | runs ahead of the PID | runs | plant medians ahead | plants |")
    print("|---|---:|---:|---:|---:|")
    for n in names:
        if n == "pid":
            continue
        runs_ahead = sum(rows[c, s, n][0] < rows[c, s, "pid"][0]
                         for c in cases for s in range(seeds))
        plants_ahead = sum(np.median([rows[c, s, n][0] for s in range(seeds)])
                           < np.median([rows[c, s, "pid"][0] for s in range(seeds)])
                           for c in cases)
        print(f"| {n} | {runs_ahead} | {len(cases) * seeds} | {plants_ahead} | "
              f"{len(cases)} |")


if __name__ == "__main__":
    main()
