"""What every plant offers the simulator, the real-time loop and the sweeps.

A plant is a description plus functions of an explicit state::

    state = plant.initial_state()
    y     = plant.output(state)        # y°(t), noise-free
    state = plant.step(state, u)       # apply u(t), held for one sample -> time t+1
    plant.release(state)               # the run is over (frees an FMU; no-op by default)

By ERRATA item 1, ``u(t)`` first acts on ``y(t+1)``: ``output`` never depends on the
input being chosen, so there is no algebraic loop.

Writing a plant
---------------
Subclass :class:`Plant` and set, in ``__init__`` or as dataclass fields:

``p``, ``m``
    numbers of outputs and inputs;
``u_min``, ``u_max``
    actuator limits, float arrays of length ``m`` with ``u_min < u_max``;
``dt``
    sample time in seconds (default 1.0, for plants defined in discrete time);
``output_names``, ``input_names``
    optional names, used in logs and figures.

and implement :meth:`~Plant.initial_state`, :meth:`~Plant.output` and :meth:`~Plant.step`.

**Who clips.** Every driver (the simulator, the real-time loop, the sweeps) hands
:meth:`~Plant.step` an input already clipped to ``[u_min, u_max]``, and records that
clipped input; a plant may clip again (:meth:`Plant.clip`) but need not.

**Pure state.** ``step`` returns the next state and should leave its argument alone, so
that a state can be kept and stepped twice (the steady-state search, the tuner and the
sweeps rely on it only through :meth:`initial_state`, which must give a fresh state on
every call). A plant whose state is a handle on something outside Python (an FMU) may
advance it in place and return it; it then frees it in :meth:`release`, which every
driver calls on every exit path.

**Steady state.** :meth:`steady_state` maps a constant input to the output it holds.
Plants with a closed form override it; every other plant gets it by simulation: the input
is held from :meth:`initial_state` until the output settles, and a plant that does not
settle raises :class:`~umodel.errors.UnreachableError` saying so. It is what the
``reachable-steps`` reference, the PID tuner's operating points and the static decoupler
are built on.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from ..errors import DimensionError, UnreachableError

__all__ = ["Plant", "checked_output", "recursion_stable", "recursion_steady_state",
           "simulated_steady_state", "checked_plant"]

#: the steady-state search by simulation: at most this many samples ...
SETTLE_MAX_STEPS = 20000
#: ... until the output moves less than ``SETTLE_RTOL * (1 + |y|)`` over a window of
#: ``SETTLE_WINDOW`` samples, twice in a row
SETTLE_RTOL = 1e-7
SETTLE_WINDOW = 50


def recursion_stable(a: np.ndarray) -> bool:
    """Whether ``y(t) = sum_k a[k] y(t-1-k) + w`` is stable (companion spectral radius < 1).

    ``a`` is (na, p, p); no lags is stable.
    """
    a = np.asarray(a, float)
    if a.shape[0] == 0:
        return True
    na, p = a.shape[0], a.shape[1]
    comp = np.zeros((na * p, na * p))
    comp[:p, :] = np.hstack(list(a))
    comp[p:, :-p] = np.eye((na - 1) * p)
    return bool(np.max(np.abs(np.linalg.eigvals(comp))) < 1.0)


def recursion_steady_state(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Steady state ``(I - sum_k a[k])^{-1} w`` of the output recursion (``w`` a vector or
    a matrix of columns); :class:`UnreachableError` if ``I - sum a`` is singular."""
    a = np.asarray(a, float)
    p = np.shape(w)[0]
    A = np.eye(p) - (a.sum(axis=0) if a.shape[0] else 0.0)
    try:
        return np.linalg.solve(A, w)
    except np.linalg.LinAlgError:
        raise UnreachableError("plant: I - sum(a) is singular, no steady state")


def checked_output(plant, state, when) -> np.ndarray:
    """``plant.output(state)`` as a new float array of ``p`` numbers (a number or a
    0-d array for ``p = 1``, a list or an array of another number type are taken),
    refused with one line naming the plant and ``when`` (a string, e.g. "at sample 37",
    or a function that makes it, called only then) when it is not ``p`` numbers: a plant
    whose output changes size during a run breaks the Plant protocol, and numpy's own
    message about it would name nothing the user wrote. The copy keeps a plant that
    returns a view of a state it advances in place from changing the output later."""
    raw = plant.output(state)
    try:
        y = np.array(raw, dtype=float)
    except (TypeError, ValueError):
        y = None
    if y is not None and y.ndim <= 1 and y.size == plant.p:
        return y.reshape(plant.p)
    what = ("not an array of numbers" if y is None else f"of shape {y.shape}")
    when = when() if callable(when) else when
    raise DimensionError(f"{plant.kind}: the plant's output {when} is {what}; the Plant "
                         f"protocol asks for p = {plant.p} number{'s' * (plant.p != 1)}")


def simulated_steady_state(plant, u, max_steps: int = SETTLE_MAX_STEPS,
                           rtol: float = SETTLE_RTOL, window: int = SETTLE_WINDOW):
    """The output a constant input ``u`` holds, found by simulating the plant.

    ``u`` (clipped to the limits) is held from :meth:`Plant.initial_state`; the output
    is taken as settled when it moved less than ``rtol * (1 + |y|)`` (per output) over
    each of the last two windows of ``window`` samples.

    Raises
    ------
    UnreachableError
        The output did not settle within ``max_steps`` samples, or left the finite
        numbers.
    """
    u = plant.clip(u)
    state = plant.initial_state()
    try:
        y = checked_output(plant, state, "at its initial state")
        marks = [y]
        for t in range(1, max_steps + 1):
            state = plant.step(state, u)
            y = checked_output(plant, state, lambda: (
                f"after {t} sample{'s' * (t != 1)} of the constant input "
                f"{np.round(u, 6).tolist()}"))
            if not np.all(np.isfinite(y)):
                raise UnreachableError(f"{plant.kind}: the output is not finite after "
                                       f"{t} sample{'s' * (t != 1)} at the constant input "
                                       f"{np.round(u, 6).tolist()}: no steady state")
            if t % window == 0:
                marks.append(y)
                if len(marks) >= 3:
                    tol = rtol * (1.0 + np.abs(y))
                    if (np.all(np.abs(marks[-1] - marks[-2]) <= tol)
                            and np.all(np.abs(marks[-2] - marks[-3]) <= tol)):
                        return y
    finally:
        plant.release(state)
    raise UnreachableError(
        f"{plant.kind}: the output did not settle within {max_steps} samples "
        f"({max_steps * plant.dt:g} s) at the constant input {np.round(u, 6).tolist()} "
        f"(it still moved by {np.max(np.abs(marks[-1] - marks[-2])):.3g} in the last "
        f"{window} samples): no steady state to build on")


def checked_plant(plant):
    """``plant``, checked against the protocol, its limits made float arrays in place.

    Every driver calls it first, so that a subclass may write ``u_min = [0, 0]``.

    Raises
    ------
    DimensionError
        ``p`` or ``m`` not an int >= 1, or limits that are not ``m`` finite numbers with
        ``u_min < u_max``.
    """
    for name in ("p", "m"):
        v = getattr(plant, name, None)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise DimensionError(f"plant: {name} must be an int >= 1, got {v!r}")
    lims = []
    for name in ("u_min", "u_max"):
        raw = getattr(plant, name, None)
        try:
            v = np.asarray(raw, float).reshape(-1)
        except (TypeError, ValueError):
            v = np.array([])
        if v.shape != (plant.m,) or not np.all(np.isfinite(v)):
            raise DimensionError(f"plant: {name} must be {plant.m} finite numbers (m = "
                                 f"{plant.m}), got {raw!r}")
        lims.append(v)
    if not np.all(lims[0] < lims[1]):
        i = int(np.flatnonzero(~(lims[0] < lims[1]))[0])
        raise DimensionError(f"plant: u_min[{i}] = {lims[0][i]} must be < u_max[{i}] = "
                             f"{lims[1][i]}")
    for name, v in zip(("u_min", "u_max"), lims):
        if not (isinstance(getattr(plant, name), np.ndarray)
                and getattr(plant, name).dtype == float):
            object.__setattr__(plant, name, v)
    return plant


class Plant(ABC):
    """Abstract plant with ``p`` outputs, ``m`` inputs and actuator limits.

    See the module documentation for what a subclass sets and implements.

    Examples
    --------
    A first-order lag with a saturating valve, ``y(t+1) = 0.9 y(t) + 0.1 tanh(2 u(t))``:

    >>> import numpy as np
    >>> from umodel import Plant
    >>> class Lag(Plant):
    ...     p, m = 1, 1
    ...     u_min, u_max = np.array([-1.0]), np.array([1.0])
    ...     def initial_state(self):
    ...         return np.zeros(1)
    ...     def output(self, state):
    ...         return state.copy()
    ...     def step(self, state, u):
    ...         return 0.9 * state + 0.1 * np.tanh(2 * u)
    >>> np.round(Lag().steady_state([0.5]), 4)      # tanh(1), found by simulation
    array([0.7616])
    """

    #: configuration name (``[plant] type``)
    kind: str = "plant"
    #: sample time in seconds (1.0 for plants defined in discrete time)
    dt: float = 1.0
    #: names and units of the signals, for logs and figures
    output_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()

    p: int
    m: int
    u_min: np.ndarray
    u_max: np.ndarray

    @abstractmethod
    def initial_state(self) -> Any:
        """State at time 0: the plant at rest under :meth:`rest_input`."""

    @abstractmethod
    def output(self, state) -> np.ndarray:
        """Noise-free output ``y°(t)`` of the state at time ``t``."""

    @abstractmethod
    def step(self, state, u: np.ndarray):
        """State at ``t+1`` after ``u(t)`` (clipped to the limits) acted for one sample."""

    @property
    def output_resolution(self) -> np.ndarray:
        """Quantisation step of each output reading (0 for exact outputs)."""
        return np.zeros(self.p)

    def rest_input(self) -> np.ndarray:
        """Input the plant rests at before the run: 0 where inside the limits, else mid-range."""
        lo, hi = np.asarray(self.u_min, float), np.asarray(self.u_max, float)
        return np.where((lo <= 0) & (hi >= 0), 0.0, 0.5 * (lo + hi))

    def clip(self, u) -> np.ndarray:
        """``u`` clipped to ``[u_min, u_max]``, as a float array."""
        return np.clip(np.asarray(u, float), np.asarray(self.u_min, float),
                       np.asarray(self.u_max, float))

    def release(self, state) -> None:
        """The run that ``state`` belongs to is over: free what it holds (default: nothing).

        Drivers call it on every exit path, errors and interrupts included."""

    def steady_state(self, u: np.ndarray) -> np.ndarray:
        """Output held at steady state by a constant input ``u``.

        By simulation (:func:`simulated_steady_state`) unless a subclass has a closed form.
        """
        return simulated_steady_state(self, u)

    def reachable_levels(self, rng: np.random.Generator, n: int,
                         margin: float = 0.1) -> np.ndarray:
        """``n`` output levels that some input inside the limits holds at steady state.

        Inputs are drawn uniformly in the limits shrunk by ``margin`` of the range on each
        side, so that every level is reachable with room to spare (ERRATA item 11).
        """
        u_min, u_max = np.asarray(self.u_min, float), np.asarray(self.u_max, float)
        span = u_max - u_min
        lo, hi = u_min + margin * span, u_max - margin * span
        return np.array([self.steady_state(rng.uniform(lo, hi)) for _ in range(n)])

    def output_names_or_default(self) -> tuple[str, ...]:
        return self.output_names or tuple(f"y{i + 1}" for i in range(self.p))

    def input_names_or_default(self) -> tuple[str, ...]:
        return self.input_names or tuple(f"u{i + 1}" for i in range(self.m))
