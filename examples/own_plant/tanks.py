"""Plants for ``own_plant.toml`` and ``own_plant_control.toml``: a factory a run file
names as ``factory = "tanks:make_tank"`` (this folder is searched first)."""

import numpy as np

from umodel.plants import FunctionPlant


def make_tank(area=2.0, outlet=0.5, dt=1.0):
    """One tank with square-root outflow, ``dh/dt = (q - outlet sqrt(h)) / area``: a
    :class:`umodel.plants.FunctionPlant` in continuous time, inflow 0..1, level out."""
    return FunctionPlant(lambda h, q: (q - outlet * np.sqrt(np.maximum(h, 0.0))) / area,
                         lambda h: h, x0=[0.04], u_min=[0.0], u_max=[1.0], dt=dt,
                         continuous=True, output_names=["h"], input_names=["q"])


def make_lag(tau=10.0, gain=2.0):
    """A first-order lag ``gain / (tau s + 1)`` as a python-control TransferFunction
    (the run file then gives u_min, u_max and dt)."""
    import control
    return control.tf([gain], [tau, 1.0])
