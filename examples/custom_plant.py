"""Your own plant as a umodel.Plant subclass, under the default U-model controller.

A continuous stirred-tank reactor, first-order exothermic reaction A -> B, the classic
benchmark of nonlinear process control (Seborg, Edgar, Mellichamp, Process Dynamics and
Control, 2nd ed., Example 2.5 / Table 2.3 parameters, scaled), sampled every 0.1 min:
input the coolant temperature, output the reactor temperature.

    python examples/custom_plant.py [--plot cstr.png]
"""

import argparse

import numpy as np

import umodel


class CSTR(umodel.Plant):
    """Exothermic CSTR; state (c_A, T), input coolant temperature T_c (K), output T (K)."""

    p, m = 1, 1
    dt = 0.1                                  # min
    u_min, u_max = np.array([290.0]), np.array([305.0])
    output_names, input_names = ("T",), ("Tc",)
    substeps = 20                             # RK4 steps per sample

    def rhs(self, x, tc):
        ca, T = x
        k = 7.2e10 * np.exp(-8750.0 / T)      # 1/min
        dca = 1.0 * (1.0 - ca) - k * ca       # q/V = 1, c_Af = 1 mol/L
        dT = 1.0 * (350.0 - T) + 209.2 * k * ca + 2.09 * (tc - T)
        return np.array([dca, dT])

    def initial_state(self):
        return np.array([0.5, 350.0])         # the rest point at T_c = 300 K

    def rest_input(self):
        return np.array([300.0])

    def output(self, state):
        return state[1:2].copy()

    def step(self, state, u):
        h = self.dt / self.substeps
        x = state
        for _ in range(self.substeps):        # RK4, input held (zero-order hold)
            k1 = self.rhs(x, u[0])
            k2 = self.rhs(x + 0.5 * h * k1, u[0])
            k3 = self.rhs(x + 0.5 * h * k2, u[0])
            k4 = self.rhs(x + h * k3, u[0])
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", help="write the tracking figure here")
    ap.add_argument("--steps", type=int, default=1200)
    args = ap.parse_args()
    plant = CSTR()
    levels = [plant.steady_state([u]) for u in (299.0, 302.0, 297.0, 300.5)]
    reference = umodel.signals.steps(levels, 300, args.steps + 1)
    controller = umodel.default_controller(plant, hold=300, seed=0)
    result = umodel.simulate(plant, controller, reference)
    print({k: result.metrics[k] for k in ("rmse", "relative_rmse", "u_saturated_fraction")})
    if args.plot:
        from umodel.analysis.figures import tracking_figure
        tracking_figure(result, args.plot, title="CSTR: default U-model IMC",
                        warmup=result.warmup)


if __name__ == "__main__":
    main()
