"""A python-control system as the plant: the quadruple tank of Johansson (2000).

K. H. Johansson, "The quadruple-tank process: a multivariable laboratory process with an
adjustable zero", IEEE Trans. Control Systems Technology 8(3), 2000. Four tanks with
square-root outflow; two pumps; the levels of the two lower tanks are measured. With
``gamma1 + gamma2 > 1`` (here 0.7, 0.6: the paper's P-, minimum phase setting) the
linearised plant is minimum phase; with ``gamma1 + gamma2 < 1`` (0.43, 0.34) it has a
zero in the right half plane.

    python examples/control_plant.py [--plot tanks.png] [--nonminimum-phase]
"""

import argparse

import numpy as np

import umodel
from umodel.plants import from_control

# Johansson (2000), Table I: areas (cm^2), outlet areas (cm^2), pump gains (cm^3/(V s)),
# sensor gain 0.5 V/cm; g in cm/s^2
AREA = (28.0, 32.0, 28.0, 32.0)
OUTLET = (0.071, 0.057, 0.071, 0.057)
PUMP = (3.33, 3.35)
KC, G = 0.5, 981.0


def make_tanks(gamma1=0.7, gamma2=0.6):
    """The nonlinear quadruple tank as a python-control ``NonlinearIOSystem``:
    states h1..h4 (cm), inputs the pump voltages v1, v2 (V), outputs 0.5 h1, 0.5 h2 (V)."""
    import control

    def update(t, h, v, params):
        g1, g2 = params["gamma1"], params["gamma2"]
        q = [a * np.sqrt(2 * G * max(hi, 0.0)) for a, hi in zip(OUTLET, h)]
        return np.array([
            (-q[0] + q[2] + g1 * PUMP[0] * v[0]) / AREA[0],
            (-q[1] + q[3] + g2 * PUMP[1] * v[1]) / AREA[1],
            (-q[2] + (1 - g2) * PUMP[1] * v[1]) / AREA[2],
            (-q[3] + (1 - g1) * PUMP[0] * v[0]) / AREA[3]])

    def output(t, h, v, params):
        return KC * np.asarray(h[:2])

    return control.nlsys(update, output, states=4, inputs=["v1", "v2"],
                         outputs=["y1", "y2"], params={"gamma1": gamma1, "gamma2": gamma2},
                         name="quadruple-tank")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", help="write the tracking figure here")
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--nonminimum-phase", action="store_true")
    args = ap.parse_args()
    gammas = (0.43, 0.34) if args.nonminimum_phase else (0.7, 0.6)
    plant = from_control(make_tanks(*gammas), u_min=[0, 0], u_max=[6, 6], dt=5.0)
    rng = np.random.default_rng(0)
    reference = umodel.signals.reachable_steps(plant, 200, args.steps + 1, rng)
    controller = umodel.default_controller(plant, hold=200, seed=0)
    result = umodel.simulate(plant, controller, reference)
    print({k: result.metrics[k] for k in ("rmse", "relative_rmse", "u_saturated_fraction")})
    if args.plot:
        from umodel.analysis.figures import tracking_figure
        tracking_figure(result, args.plot, title="Quadruple tank: default U-model IMC",
                        warmup=result.warmup)


if __name__ == "__main__":
    main()
