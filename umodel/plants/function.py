"""Plants from a user's functions and from python-control systems.

:class:`FunctionPlant` wraps an update and an output function, in discrete time or (with
``continuous=True``) a right-hand side sampled with a zero-order hold.
:func:`from_control` turns a python-control ``StateSpace``, ``TransferFunction`` or
``NonlinearIOSystem`` into a plant: a discrete-time system is stepped directly, a
continuous-time linear one is discretised exactly (zero-order hold, matrix exponential),
a continuous-time nonlinear one is integrated over each sample by SciPy's adaptive
``solve_ivp`` with the input held.

Timing (ERRATA 1): the state carries the input applied last, ``u(t-1)``; an output
function that takes an input (a feedthrough ``D``, or python-control's
``outfcn(t, x, u, params)``) sees that held input, never the one being chosen, so there is
no algebraic loop.
"""

from __future__ import annotations

import inspect
from typing import Callable

import numpy as np

from ..errors import DimensionError, UModelError
from .base import Plant

__all__ = ["FunctionPlant", "from_control", "zoh_integrate"]

#: default tolerances of the adaptive ODE solver over one sample (``solve_ivp``)
ODE_RTOL = 1e-8
ODE_ATOL = 1e-10


def _arity(fn) -> int:
    """Positional parameters ``fn`` takes (``*args`` counts as many)."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return -1
    n = 0
    for prm in sig.parameters.values():
        if prm.kind == prm.VAR_POSITIONAL:
            return 99
        if prm.kind in (prm.POSITIONAL_ONLY, prm.POSITIONAL_OR_KEYWORD) and \
                prm.default is prm.empty:
            n += 1
    return n


def _vec(v, what: str, size: int | None = None) -> np.ndarray:
    a = np.asarray(v, float).reshape(-1)
    if size is not None and a.size != size:
        raise DimensionError(f"{what}: expected {size} values, got {a.size}")
    return a


def zoh_integrate(rhs: Callable, t0: float, x: np.ndarray, u: np.ndarray, dt: float,
                  rtol: float = ODE_RTOL, atol: float = ODE_ATOL) -> np.ndarray:
    """``x(t0 + dt)`` of ``dx/dt = rhs(t, x, u)`` with ``u`` held (zero-order hold), by
    SciPy's adaptive ``solve_ivp`` (RK45; LSODA when RK45 gives up, e.g. stiff)."""
    from scipy.integrate import solve_ivp

    def f(t, xx):
        return rhs(t, xx, u)
    sol = solve_ivp(f, (t0, t0 + dt), x, method="RK45", rtol=rtol, atol=atol)
    if not sol.success:
        sol = solve_ivp(f, (t0, t0 + dt), x, method="LSODA", rtol=rtol, atol=atol)
        if not sol.success:
            raise UModelError(f"plant: the ODE solver failed over the sample at "
                              f"t = {t0:g} s: {sol.message}")
    return sol.y[:, -1].copy()


class _HeldInputPlant(Plant):
    """A plant whose state is ``(k, x, u_prev)``: sample index, state vector, held input."""

    kind = "python"

    def _setup(self, x0, u_min, u_max, dt, output_names=(), input_names=()):
        self.u_min = _vec(u_min, "u_min")
        self.u_max = _vec(u_max, "u_max", self.u_min.size)
        if self.u_min.size == 0:
            raise DimensionError("u_min: expected at least one input")
        bad = np.flatnonzero(~(self.u_min < self.u_max))
        if bad.size:
            i = int(bad[0])
            raise DimensionError(f"u_min[{i}] = {self.u_min[i]} must be < u_max[{i}] = "
                                 f"{self.u_max[i]}")
        if not (np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max))):
            raise DimensionError("u_min, u_max: expected finite limits")
        self.m = self.u_min.size
        if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
            raise DimensionError(f"dt: expected a sample time > 0 in seconds, got {dt!r}")
        self.dt = float(dt)
        self.x0 = _vec(x0, "x0")
        y = self._out(0, self.x0, self.rest_input())
        self.p = y.size
        if self.p == 0:
            raise DimensionError("output: the output function returned no values")
        self.output_names = tuple(output_names) if output_names else ()
        self.input_names = tuple(input_names) if input_names else ()
        for what, names, n in (("output_names", self.output_names, self.p),
                               ("input_names", self.input_names, self.m)):
            if names and len(names) != n:
                raise DimensionError(f"{what}: expected {n} names, got {len(names)}")

    # subclasses provide _next(k, x, u) and _out(k, x, u_prev)
    def initial_state(self):
        return (0, self.x0.copy(), self.rest_input())

    def output(self, state) -> np.ndarray:
        k, x, u_prev = state
        return self._out(k, x, u_prev)

    def step(self, state, u):
        k, x, _ = state
        u = self.clip(u)
        return (k + 1, self._next(k, x, u), u)

    def state_vector(self, state) -> np.ndarray:
        """The plant's own state ``x(t)`` of a driver's state."""
        return state[1]


class FunctionPlant(_HeldInputPlant):
    """A plant from an update and an output function.

    Parameters
    ----------
    update : callable
        Discrete time: ``x(t+1) = update(x, u)``. Continuous time (``continuous=True``):
        ``dx/dt = update(x, u)``, integrated over each sample with ``u`` held. With
        ``params`` the call is ``update(x, u, params)``; a function of four arguments is
        called python-control's way, ``update(t, x, u, params)`` (``t`` in seconds).
    output : callable
        ``y = output(x)``, ``output(x, params)``, or ``output(t, x, u, params)`` with
        ``u`` the input held over the last sample (ERRATA 1).
    x0 : array_like
        Initial state ``x(0)``.
    u_min, u_max : array_like
        Actuator limits, one per input.
    dt : float
        Sample time in seconds (default 1.0).
    params : dict, optional
        Passed to the functions that take it.
    continuous : bool
        ``update`` is a right-hand side ``dx/dt`` (sampled with a zero-order hold by
        SciPy's adaptive ``solve_ivp``, tolerances ``rtol``, ``atol``).
    output_names, input_names : sequence of str, optional

    Examples
    --------
    A tank with square-root outflow, ``dh/dt = (q - 0.5 sqrt(h)) / 2``, sampled every 1 s:

    >>> import numpy as np
    >>> from umodel.plants import FunctionPlant
    >>> tank = FunctionPlant(lambda h, q: (q - 0.5 * np.sqrt(np.maximum(h, 0))) / 2,
    ...                      lambda h: h, x0=[1.0], u_min=[0.0], u_max=[1.0], dt=1.0,
    ...                      continuous=True)
    >>> tank.p, tank.m
    (1, 1)
    >>> round(float(tank.steady_state([0.25])[0]), 4)     # 0.5 sqrt(h) = 0.25: h = 0.25
    0.25
    """

    def __init__(self, update: Callable, output: Callable, x0, u_min, u_max,
                 dt: float = 1.0, params: dict | None = None, continuous: bool = False,
                 output_names=(), input_names=(), rtol: float = ODE_RTOL,
                 atol: float = ODE_ATOL, kind: str = "python"):
        if not callable(update) or not callable(output):
            raise DimensionError("FunctionPlant: update and output must be callables")
        self.update_fn, self.output_fn = update, output
        self.params = dict(params) if params else None
        self.continuous = bool(continuous)
        self.rtol, self.atol = float(rtol), float(atol)
        self.kind = kind
        self._ua, self._oa = _arity(update), _arity(output)
        self._setup(x0, u_min, u_max, dt, output_names, input_names)
        x1 = self._next(0, self.x0, self.rest_input())
        if x1.shape != self.x0.shape:
            raise DimensionError(f"update: returned {x1.size} state values for a state of "
                                 f"{self.x0.size} (x0)")

    def _f(self, t, x, u):
        a = self._ua
        if a >= 4:
            return self.update_fn(t, x, u, self.params or {})
        if a == 3:
            return self.update_fn(x, u, self.params or {})
        return self.update_fn(x, u)

    def _next(self, k, x, u):
        if self.continuous:
            return zoh_integrate(lambda t, xx, uu: _vec(self._f(t, xx, uu), "update"),
                                 k * self.dt, x, u, self.dt, self.rtol, self.atol)
        return _vec(self._f(k * self.dt, x, u), "update")

    def _out(self, k, x, u_prev):
        a = self._oa
        if a >= 4:
            y = self.output_fn(k * self.dt, x, u_prev, self.params or {})
        elif a == 2:
            y = self.output_fn(x, self.params or {})
        else:
            y = self.output_fn(x)
        return _vec(y, "output")


class _LinearPlant(_HeldInputPlant):
    """``x(t+1) = A x + B u``, ``y = C x + D u_prev`` (the exact ZOH of a continuous one)."""

    kind = "control-lti"

    def __init__(self, A, B, C, D, x0, u_min, u_max, dt, output_names, input_names):
        self.A, self.B, self.C, self.D = (np.atleast_2d(np.asarray(M, float))
                                          for M in (A, B, C, D))
        if x0 is None:
            x0 = np.zeros(self.A.shape[0])
            lo, hi = _vec(u_min, "u_min"), _vec(u_max, "u_max")
            rest = np.where((lo <= 0) & (hi >= 0), 0.0, 0.5 * (lo + hi))
            try:       # at rest under the rest input (Plant.rest_input)
                x0 = np.linalg.solve(np.eye(self.A.shape[0]) - self.A, self.B @ rest)
            except np.linalg.LinAlgError:
                pass
        self._setup(x0, u_min, u_max, dt, output_names, input_names)

    def _next(self, k, x, u):
        return self.A @ x + self.B @ u

    def _out(self, k, x, u_prev):
        return self.C @ x + self.D @ u_prev

    def steady_state(self, u):
        """Closed form ``(C (I - A)^{-1} B + D) u`` where ``I - A`` is invertible."""
        u = self.clip(u)
        try:
            x = np.linalg.solve(np.eye(self.A.shape[0]) - self.A, self.B @ u)
        except np.linalg.LinAlgError:
            return super().steady_state(u)
        if np.max(np.abs(np.linalg.eigvals(self.A))) >= 1.0:
            return super().steady_state(u)      # unstable: the simulation says so
        return self.C @ x + self.D @ u


def from_control(sys, u_min, u_max, dt: float | None = None, x0=None,
                 params: dict | None = None, rtol: float = ODE_RTOL,
                 atol: float = ODE_ATOL) -> Plant:
    """A plant from a python-control system.

    Parameters
    ----------
    sys : control.StateSpace, control.TransferFunction or control.NonlinearIOSystem
    u_min, u_max : array_like
        Actuator limits, one per input.
    dt : float, optional
        Sample time in seconds: required for a continuous-time system; for a
        discrete-time one it must agree with ``sys.dt`` (``dt = True`` systems take 1 s).
    x0 : array_like, optional
        Initial state (default: linear systems at rest under the rest input, nonlinear
        ones at zero).
    params : dict, optional
        Parameters of a ``NonlinearIOSystem`` (over its own ``params``).

    Notes
    -----
    A continuous-time linear system is discretised exactly with a zero-order hold
    (``expm`` of the augmented matrix); a continuous-time nonlinear one is integrated over
    each sample by ``solve_ivp`` with the input held. A feedthrough ``D`` (or an
    ``outfcn`` that reads ``u``) sees the input applied over the last sample (ERRATA 1).

    Examples
    --------
    >>> import control
    >>> from umodel.plants import from_control
    >>> plant = from_control(control.tf([2.0], [10.0, 1.0]), u_min=[0], u_max=[1], dt=1.0)
    >>> round(float(plant.steady_state([0.5])[0]), 6)      # dc gain 2
    1.0
    """
    try:
        import control
    except ImportError as exc:
        raise ImportError("from_control needs python-control: pip install control "
                          "(or the umodel[bench] extra)") from exc
    sdt = getattr(sys, "dt", 0)
    discrete = sdt is True or (isinstance(sdt, (int, float)) and not isinstance(sdt, bool)
                               and sdt > 0)
    if discrete:
        sys_dt = 1.0 if sdt is True else float(sdt)
        if dt is not None and abs(float(dt) - sys_dt) > 1e-12 * sys_dt:
            raise DimensionError(f"dt: the system is discrete-time with dt = {sys_dt:g}, "
                                 f"got dt = {dt!r}")
        dt = sys_dt
    elif dt is None:
        raise DimensionError("dt: required for a continuous-time system (the sample time "
                             "of the zero-order hold, in seconds)")
    names = (list(getattr(sys, "output_labels", []) or []),
             list(getattr(sys, "input_labels", []) or []))
    if isinstance(sys, control.TransferFunction):
        sys = control.ss(sys)
    if isinstance(sys, control.StateSpace):
        A, B, C, D = (np.asarray(M, float) for M in (sys.A, sys.B, sys.C, sys.D))
        if not discrete:
            from scipy.linalg import expm
            n, m = B.shape
            M = np.zeros((n + m, n + m))
            M[:n, :n], M[:n, n:] = A, B
            E = expm(M * float(dt))
            A, B = E[:n, :n], E[:n, n:]
        if _vec(u_min, "u_min").size != B.shape[1]:
            raise DimensionError(f"u_min: expected {B.shape[1]} limits (the system's inputs), "
                                 f"got {_vec(u_min, 'u_min').size}")
        plant = _LinearPlant(A, B, C, D, x0, u_min, u_max, dt, *names)
        return plant
    if isinstance(sys, control.NonlinearIOSystem):
        prm = dict(getattr(sys, "params", {}) or {})
        prm.update(params or {})
        nx = sys.nstates
        upd, out = sys.updfcn, sys.outfcn
        if out is None:
            def out(t, x, u, params):
                return x
        x0v = np.zeros(nx) if x0 is None else x0
        if _vec(u_min, "u_min").size != sys.ninputs:
            raise DimensionError(f"u_min: expected {sys.ninputs} limits (the system's "
                                 f"inputs), got {_vec(u_min, 'u_min').size}")
        return FunctionPlant(upd, out, x0v, u_min, u_max, dt=dt, params=prm,
                             continuous=not discrete, output_names=names[0],
                             input_names=names[1], rtol=rtol, atol=atol,
                             kind="control-nonlinear")
    raise DimensionError(f"from_control: expected a python-control StateSpace, "
                         f"TransferFunction or NonlinearIOSystem, got {type(sys).__name__}")
