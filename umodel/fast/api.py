"""The compiled fast path seen from Python: a controller, a simulator, batches, configs."""

from __future__ import annotations

import copy
import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .._jitcache import kernel_opt
from ..control.imc import DIVERGENCE_FACTOR, StepInfo, UModelIMC
from ..control.imc import hands_over as sup_hands_over
from ..errors import DimensionError, ParameterError
from ..simulation.closed_loop import SimulationResult
from ..simulation.metrics import tracking_metrics
from . import record as R
from .layout import (grow_controller, pack_controller, pack_plant, supports_controller,
                     supports_plant)
from .prepare import (compile_entry, compile_lock, specialised_inverse_helper,
                      wait_helper)
from .newton import solve_address
from .specialise import SIZE_FIELDS, solve_for, step_for
from .specialise import is_cached as specialised_is_cached
from .step import imc_step

#: the hand-over sample packed for a live hand-over until its watch fires (never reached)
_NEVER = 2 ** 62

__all__ = ["FastIMC", "simulate_fast", "simulate_batch", "batch_key", "supports",
           "FLAG_NAMES"]

#: order of the flag columns written by :func:`umodel.fast.loops.closed_loop`; the last,
#: the supervisor's, is in a run's flags only when the supervisor is on (as
#: ``UModelIMC.extra_flags``)
FLAG_NAMES = ("exciting", "singular", "unreachable", "at_limit", "rejected", "updated",
              "reexciting")


class FastIMC:
    """The adaptive U-model IMC of :class:`~umodel.control.imc.UModelIMC`, compiled.

    Same constructor and the same ``step(y, r_next) -> (u, info)``; the state lives in
    two preallocated arrays and one step is one call of the compiled
    :func:`~umodel.fast.step.imc_step`.

    Parameters
    ----------
    model, config, u_min, u_max, rng, u_rest, theta0
        As :class:`~umodel.control.imc.UModelIMC`. The excitation levels are drawn from
        ``rng`` at construction (see :mod:`umodel.fast.layout`).
    info : bool
        ``True``: ``step`` returns a :class:`~umodel.control.imc.StepInfo` (about 2 us);
        ``False``: it returns ``None`` (for fixed-rate loops; the same values stay
        readable in :attr:`last`).
    specialise : bool
        Run the step specialised on this model's shape (:mod:`umodel.fast.specialise`:
        the sizes as compile-time constants, a third faster, the same numbers bit for
        bit; a compile of about 20 s on the first use of a shape, cached on disk).
    handover_at : int, optional
        The sample at which the supervisor hands this controller over to the receding
        horizon (S4), as found in an earlier run of it
        (:func:`umodel.control.supervisor.handover_at`; :func:`umodel.engine.simulate`
        runs a controller again with it). Without it (or ``live_handover``) a compiled
        controller with the supervisor stays on the one-step inverse.
    handover_model : (UModel, replayed state), optional
        The longer model it goes on with at ``handover_at`` (S6;
        :func:`umodel.control.imc.handover_model` on the earlier run's record).
    live_handover : bool
        Watch for the hand-over sample by sample, around the compiled step, as
        :class:`UModelIMC` does (S4-S6 in Python; for a live loop, which has no earlier
        run: ``umodel realtime``). About 14 us a sample until the hand-over
        (``benchmarks/live_handover_step.py``).

    With a horizon (``config.horizon.horizon > 1``, or ``handover_at``) the step calls
    the compiled receding horizon of :mod:`umodel.fast.horizon` in place of the inverse,
    and takes reference preview (:meth:`set_preview`), as :class:`UModelIMC`.
    """

    def __init__(self, model, config, u_min, u_max, rng, u_rest=None, theta0=None,
                 info: bool = True, specialise: bool = False, handover_at=None,
                 handover_model=None, live_handover: bool = False):
        if handover_model is not None and handover_at is None:
            raise ParameterError("FastIMC.handover_model", "needs handover_at")
        if live_handover and (handover_at is not None or not sup_hands_over(config)):
            raise ParameterError("FastIMC.live_handover", "for a controller that may hand "
                                 "over (umodel.control.imc.hands_over), without "
                                 "handover_at")
        self.live_handover = bool(live_handover)
        self.model = model
        self._model0 = model
        self._growth = handover_model
        self._grown = False
        self.config = config
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        self.handover_sample = None if handover_at is None else int(handover_at)
        self._args = (rng, copy.deepcopy(rng.bit_generator.state), u_rest, theta0)
        self._S, self._I = pack_controller(model, config, u_min, u_max, rng, u_rest, theta0,
                                           self._packed_handover())
        self._init_live()
        self._with_info = bool(info)
        self.specialised = bool(specialise)
        self._specialise0 = self.specialised
        self.n_excitation = int(self._I[R.I_NEXC])
        self._kernels()
        self._views()
        self._bind()

    def reset(self) -> None:
        """Back to the state of construction (the excitation levels drawn again from the
        rewound generator), as :meth:`UModelIMC.reset`."""
        rng, state, u_rest, theta0 = self._args
        rng.bit_generator.state = copy.deepcopy(state)
        if self.live_handover:
            self.handover_sample, self._growth = None, None
        S, I = pack_controller(self._model0, self.config, self.u_min, self.u_max, rng,
                               u_rest, theta0, self._packed_handover())
        self._init_live()
        if self._grown or self.live_handover:    # back to the configured model's record
            self.model, self._grown = self._model0, False
            self.specialised = self._specialise0
            self._S, self._I = S, I
            self._kernels()
            self._views()
            self._bind()
            return
        self._S[:], self._I[:] = S, I
        if self._I[R.I_HZ_CAP]:
            self._I[R.I_HZ_SOLVE] = self._one_step

    def _packed_handover(self):
        """The hand-over sample packed in the record: the known one, or for a live
        hand-over one never reached (room for the horizon; the watch sets the sample)."""
        return _NEVER if self.live_handover and self.handover_sample is None \
            else self.handover_sample

    def _init_live(self):
        """The live hand-over's state (S4-S6 watched here, around the compiled step, as
        ``UModelIMC.step`` does; the kernels take the sample)."""
        self._live = None
        if not self.live_handover:
            return
        from ..control.imc import handover_grows
        from ..control.supervisor import HandoverData, HandoverWatch
        sup = self.config.supervisor
        watch = HandoverWatch.of(sup, self.u_min, self.u_max)
        data = (HandoverData(self.u_rest) if handover_grows(self.config, self._model0)
                else None)
        # [watch, S6 data, r(t), the last inverse's target out of reach, S1's scale,
        #  the last input was an excitation (UModelIMC._prev_exciting, True at first)]
        self._live = [watch, data, None, False, None, True]

    def _live_before(self, y):
        """Sample ``t`` before the kernel's step: record ``y(t)``, and hand over now if the
        watch says so (``UModelIMC.step``: after S3, which the kernel runs, before the
        estimation)."""
        live = self._live
        watch, data, r_now, unreach, y_range, prev_exciting = live
        I = self._I
        t = int(I[R.I_T])
        if data is not None:
            data.add_output(y)
        if t < self.n_excitation or not self.supervised:
            return
        if prev_exciting:                    # the last input was an excitation
            watch.pause()
            return
        m, p = self.model.m, self.model.p
        if y_range is None:                  # the start-up's output range (S1), as it ended
            from ..control.supervisor import output_range
            S = self._S
            live[4] = y_range = output_range(R.block(S, I, "ylo", p),
                                             R.block(S, I, "yhi", p))
        if watch.observe(y, r_now, y_range, self._uprev, self._uprev2, unreach):
            self._live = None
            self.handover_sample = t
            I[R.I_HZ_AT] = t
            if data is not None:
                from ..control.imc import handover_model
                self._growth = handover_model(self.config, self.model,
                                              *data.window(p, m))
                if self._growth is not None:
                    self._grow()
                    return
            self._bind()

    def _live_after(self, y, r_next, u):
        """Sample ``t`` after the kernel's step: what the next sample's watch needs."""
        live = self._live
        if live is None:
            return
        data = live[1]
        live[5] = bool(self._I[R.I_EXCITING])
        if self._I[R.I_REJECTED]:            # S6 takes the data after the gap
            if data is not None:
                data.restart(u)
            return
        live[2] = np.array(r_next, float)
        live[3] = bool(self._I[R.I_UNREACHABLE])
        if data is not None:
            data.add_input(u)

    def _kernels(self):
        """The step this controller runs: the generic one, or the one specialised on its
        shape."""
        if self.specialised:
            shape = tuple(int(self._I[R.INT_INDEX[k]]) for k in SIZE_FIELDS)
            self._step = step_for(*shape)
            if not specialised_is_cached(*shape):    # a first use compiles them here
                with compile_lock():
                    # the inverse in a second process while this one compiles the step
                    helper = specialised_inverse_helper(*shape[:3])
                    try:
                        _entry_point(self._step)
                    except BaseException:            # Ctrl-C: the helper stops now
                        wait_helper(helper, stop=True)
                        raise
                    wait_helper(helper)
            # loaded from the cache the helper filled (a compile of its own, under the
            # lock, if the helper did not finish)
            self._solve = solve_address(solve_for(*shape[:3]))
        else:
            self._step = imc_step
            self._solve = solve_address()
        self._link()

    def _link(self):
        """With a horizon: the inverse followed by the plan in place of the inverse
        alone, the plan calling the inverse at the address kept in the record (this
        process's; set again after :meth:`reset` and unpickling)."""
        if self._I[R.I_HZ_CAP]:
            from .horizon import horizon_solve_s
            self._one_step = self._solve
            self._I[R.I_HZ_SOLVE] = self._one_step
            self._solve = solve_address(horizon_solve_s)

    _VIEWS = ("_theta", "_phi", "_u", "_uprev", "_ym", "_e", "_mu", "_yp", "_tg", "_uprev2")

    def _views(self):
        """Named views of the blocks of ``S`` (a copied or unpickled controller gets
        its own, of its own ``S``)."""
        S, I = self._S, self._I
        p, m, n = self.model.p, self.model.m, self.model.n_features
        self._theta = R.block(S, I, "theta", p * n, (p, n))
        self._phi = R.block(S, I, "phi", n)
        self._u = R.block(S, I, "out_u", m)
        self._uprev = R.block(S, I, "uprev", m)
        self._ym = R.block(S, I, "out_ym", p)
        self._e = R.block(S, I, "out_e", p)
        self._mu = R.block(S, I, "out_mu", p)
        self._yp = R.block(S, I, "out_yp", p)
        self._tg = R.block(S, I, "out_tg", p)
        self._uprev2 = R.block(S, I, "uprev2", m)

    def _bind(self):
        """Put a closure over the state arrays in front of :meth:`step`: the same call
        without the attribute and global look-ups, straight into the compiled entry
        point of :func:`~umodel.fast.step.imc_step` (:func:`_entry_point`), about
        0.2 us of a step."""
        # (a dtype instance: numpy converts np.float64, a type, on every call)
        kernel, S, I, out, asc, f64 = (_entry_point(self._step), self._S, self._I, self._u,
                                       np.ascontiguousarray, np.dtype(np.float64))
        solve = self._solve
        copy, shape_error = out.copy, self._shape_error
        # the entry point unboxes any array as 1-D: more dimensions would overrun it
        if self._with_info:
            def step(y, r_next):
                yv, rv = asc(y, f64), asc(r_next, f64)
                if yv.ndim != 1 or rv.ndim != 1 or kernel(S, I, yv, rv, solve):
                    raise shape_error(y, r_next)
                return copy(), self.last
        else:
            def step(y, r_next):
                yv, rv = asc(y, f64), asc(r_next, f64)
                if yv.ndim != 1 or rv.ndim != 1 or kernel(S, I, yv, rv, solve):
                    raise shape_error(y, r_next)
                return copy(), None
        if self._live is not None:
            fast, before, after = step, self._live_before, self._live_after

            isfinite = math.isfinite

            def step(y, r_next):
                yv = np.asarray(y, float)
                if all(map(isfinite, yv.reshape(-1).tolist())):
                    before(yv)
                if self.step is not step:       # handed over: the rebound step
                    return self.step(y, r_next)
                u, info = fast(y, r_next)
                after(yv, r_next, u)
                return u, info
        elif self._growth is not None and not self._grown:
            fast, at = step, self.handover_sample

            def step(y, r_next):
                if I[R.I_T] == at:          # S6 at the hand-over, then the step
                    self._grow()
                    return self.step(y, r_next)
                return fast(y, r_next)
        step.__doc__ = FastIMC.step.__doc__
        self.step = step

    def _grow(self):
        """S6 at the hand-over: go on with the longer model of ``handover_model``
        (:func:`umodel.fast.layout.grow_controller`), on the generic step (a specialised
        one is for the configured model's shape)."""
        model, state = self._growth
        self._S, self._I = grow_controller(self._S, self._I, model, self.config, state)
        self.model, self._grown = model, True
        self.specialised = False
        self._kernels()
        self._views()
        self._bind()

    def _shape_error(self, y, r_next) -> DimensionError:
        p = self.model.p
        return DimensionError(f"step(y, r_next) takes {p} outputs and {p} references, got "
                              f"y of shape {np.shape(y)} and r_next of shape "
                              f"{np.shape(r_next)}")

    def __getstate__(self):
        state = self.__dict__.copy()
        # the closure, the step and the views are rebuilt over the copied state (pickle
        # would copy the views apart from S; a specialised step is made anew, or loaded
        # from the disk cache, in another process)
        # (the inverse's address is this process's: it is looked up again)
        for name in ("step", "_step", "_solve", "_one_step") + self._VIEWS:
            state.pop(name, None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.__dict__.setdefault("specialised", False)
        self._kernels()
        self._views()
        self._bind()

    @property
    def kernel(self) -> str:
        """Which step runs: ``"imc_step"``, or ``"imc_step specialised on (p, m, deg, n0,
        n) = (...)"``."""
        if self._step is imc_step:
            return "imc_step"
        shape = tuple(int(self._I[R.INT_INDEX[k]]) for k in SIZE_FIELDS)
        return f"imc_step specialised on ({', '.join(SIZE_FIELDS)}) = {shape}"

    @property
    def with_info(self) -> bool:
        """Whether :meth:`step` builds a :class:`~umodel.control.imc.StepInfo`."""
        return self._with_info

    @with_info.setter
    def with_info(self, value: bool):
        self._with_info = bool(value)
        if hasattr(self, "_u"):
            self._bind()

    def reference_twin(self) -> UModelIMC:
        """A fresh :class:`UModelIMC` of the same model, settings, limits and random
        generator state as this controller at construction (for the Python engine)."""
        rng, state, u_rest, theta0 = self._args
        twin = copy.deepcopy(rng)
        twin.bit_generator.state = copy.deepcopy(state)
        return UModelIMC(self._model0, self.config, self.u_min, self.u_max, twin,
                         u_rest=u_rest, theta0=theta0)

    @classmethod
    def from_reference(cls, ctrl: UModelIMC, info: bool = True,
                       specialise: bool = False, handover_at=None,
                       live_handover: bool = False) -> "FastIMC":
        """The compiled twin of a fresh :class:`UModelIMC` (same model, settings, rng)."""
        if ctrl.t != 0:
            raise ParameterError("FastIMC.from_reference.ctrl",
                                 f"only a fresh controller (t = 0) can be copied, got t = "
                                 f"{ctrl.t}")
        return cls(ctrl.model, ctrl.config, ctrl.u_min, ctrl.u_max, ctrl.rng,
                   u_rest=ctrl.u_prev, theta0=ctrl.theta, info=info, specialise=specialise,
                   handover_at=handover_at, live_handover=live_handover)

    # ------------------------------------------------------------------ state
    @property
    def theta(self) -> np.ndarray:
        """Current parameters ``Theta^(t)`` (p x n), a view of the live state."""
        return self._theta

    @property
    def t(self) -> int:
        return int(self._I[R.I_T])

    @property
    def diverged(self) -> bool:
        return bool(self._I[R.I_DIVERGED])

    @property
    def exciting(self) -> bool:
        """Open loop now: the start-up excitation or a supervisor's re-excitation."""
        return self.t < self.n_excitation or (self.supervised and self.remaining > 0)

    @property
    def supervised(self) -> bool:
        """The supervisor is on (:mod:`umodel.control.supervisor`)."""
        return bool(self._I[R.I_SUP])

    @property
    def reexcitations(self) -> int:
        """The supervisor's interventions so far (S3)."""
        return int(R.block(self._S, self._I, "sup", 4)[3])

    @property
    def remaining(self) -> int:
        """Samples of re-excitation still to come."""
        return int(R.block(self._S, self._I, "sup", 4)[2])

    @property
    def extra_flags(self) -> tuple:
        """Per-sample flags beyond the standard ones, as ``UModelIMC.extra_flags``."""
        return ("reexciting",) if self.supervised else ()

    def run_info(self) -> dict:
        """What the supervisor and the horizon did, as ``UModelIMC.run_info``
        (``reexcitations``, ``horizon``, ``handover_at``)."""
        out = {"reexcitations": self.reexcitations} if self.supervised else {}
        I = self._I
        # handed over: from the hand-over sample on (the plan itself starts at the first
        # sample after it that is not a re-excitation)
        handed = I[R.I_HZ_AT] >= 0 and I[R.I_T] > I[R.I_HZ_AT]
        if I[R.I_HZ_ON] or handed:
            out["horizon"] = int(I[R.I_HZ_CAP])
        if handed:
            out["handover_at"] = int(I[R.I_HZ_AT])
        if self._grown:
            from ..control.structure import describe
            out["structure"] = describe(self.model)
        return out

    @property
    def preview_length(self) -> int:
        """Reference samples ahead the controller uses: the horizon's ``N``, 0 without
        one (as ``UModelIMC.preview_length``)."""
        return int(self._I[R.I_HZ_CAP])

    def set_preview(self, r_future) -> None:
        """The reference ``r(t+1), ..., r(t+N)`` for the next :meth:`step` (H2), as
        ``UModelIMC.set_preview``; without it the horizon holds ``r(t+1)``."""
        N, p = int(self._I[R.I_HZ_CAP]), self.model.p
        if not N:
            return
        r = np.asarray(r_future, float)
        if r.ndim != 2 or r.shape[0] < 1:
            self._I[R.I_HZ_NREF] = 0
            return
        if r.shape[1] != p:
            raise DimensionError(f"set_preview: expected rows of {p} references, got "
                                 f"shape {r.shape}")
        k = min(r.shape[0], N)
        R.block(self._S, self._I, "hz_ref", N * p)[:k * p] = r[:k].reshape(-1)
        self._I[R.I_HZ_NREF] = k

    def with_handover(self, at: int, handover_model=None) -> "FastIMC":
        """A fresh copy of this controller as constructed (its random generator rewound)
        that hands over to the receding horizon at sample ``at`` (S4), going on there with
        ``handover_model``, ``(model, replayed state)``, when given (S6;
        :func:`umodel.control.imc.handover_model`)."""
        rng, state, u_rest, theta0 = self._args
        twin = copy.deepcopy(rng)
        twin.bit_generator.state = copy.deepcopy(state)
        return FastIMC(self._model0, self.config, self.u_min, self.u_max, twin, u_rest,
                       theta0, info=self._with_info, specialise=self._specialise0,
                       handover_at=at, handover_model=handover_model)

    @property
    def u_rest(self) -> np.ndarray:
        """The input before the first sample (``UModelIMC``'s first ``u_prev``)."""
        u_rest = self._args[2]
        return (0.5 * (self.u_min + self.u_max) if u_rest is None
                else np.clip(np.asarray(u_rest, float), self.u_min, self.u_max))

    @property
    def u_prev(self) -> np.ndarray:
        return self._uprev.copy()

    @property
    def regressor(self):
        """``phi(t)`` built at the last step (None before the first), as UModelIMC."""
        return self._phi if self._I[R.I_HAS_PHI] else None

    @property
    def last(self) -> StepInfo:
        """What the last step saw and did."""
        I = self._I
        return StepInfo(self._ym.copy(), self._e.copy(), self._mu.copy(),
                        float(self._S[R.F_OUT_ETA]), self._yp.copy(), self._tg.copy(),
                        bool(I[R.I_UPDATED]), bool(I[R.I_EXCITING]), bool(I[R.I_SINGULAR]),
                        bool(I[R.I_UNREACHABLE]), bool(I[R.I_AT_LIMIT]),
                        bool(I[R.I_REJECTED]), bool(I[R.I_REEXCITING]))

    # ------------------------------------------------------------------- step
    def step(self, y, r_next):
        """Take ``y(t)`` and ``r(t+1)``; return ``U(t)`` and the step record (or None)."""
        # (instances call the closure of _bind, which does the same)
        yv = np.ascontiguousarray(y, np.float64)
        rv = np.ascontiguousarray(r_next, np.float64)
        if yv.ndim != 1 or rv.ndim != 1 or self._step(self._S, self._I, yv, rv,
                                                                  self._solve):
            raise self._shape_error(y, r_next)
        if self._with_info:
            return self._u.copy(), self.last
        return self._u.copy(), None


_ENTRY: dict = {}


def _entry_point(dispatcher=imc_step):
    """The step ``dispatcher`` (:func:`~umodel.fast.step.imc_step` or one specialised on
    a shape, :func:`~umodel.fast.specialise.step_for`) compiled for C-contiguous 1-D
    arrays (float64 ``S``, ``y``, ``r_next``; int64 ``I``): its native entry point, which skips the dispatcher's matching of argument
    types (about 0.1 us). The entry point does not check types, so every caller passes
    arrays made by ``np.ascontiguousarray(x, np.float64)`` (1-D for a scalar or a vector;
    the kernel checks the length). Under ``NUMBA_DISABLE_JIT=1`` it is the plain
    function."""
    if dispatcher not in _ENTRY:
        kernel, keep = dispatcher, None
        if hasattr(dispatcher, "compile"):
            from numba import types
            f1 = types.Array(types.float64, 1, "C")
            sig = (f1, types.Array(types.int64, 1, "C"), f1, f1, types.int64)
            with compile_lock(), kernel_opt():
                kernel = dispatcher.compile(sig)
            keep = dispatcher.overloads[sig]   # the compiled library stays alive with it
        _ENTRY[dispatcher] = (kernel, keep)
    return _ENTRY[dispatcher][0]


def supports(plant, controller_config) -> bool:
    """Whether the compiled closed loop covers this plant and IMC configuration."""
    return supports_plant(plant) and supports_controller(controller_config)


def _result(plant, reference, steps, warmup, n_done, diverged_at, seconds, rec, TH, PHI,
            controller):
    Y0, Y, U, YM, E, MU, ETA, YP, FL = rec
    sl = slice(0, n_done)
    ref = reference[:steps][sl]
    metrics = tracking_metrics(ref, Y0[sl], U[sl], plant.u_min, plant.u_max, warmup,
                               plant.dt)
    names = FLAG_NAMES if controller.supervised else FLAG_NAMES[:-1]
    flags = {k: FL[sl, i].astype(bool) for i, k in enumerate(names)}
    return SimulationResult(steps_requested=steps,
        time=np.arange(n_done) * plant.dt, reference=ref, output=Y0[sl], measured=Y[sl],
        inputs=U[sl], model_output=YM[sl], target=E[sl], mu=MU[sl], eta=ETA[sl],
        yprime=YP[sl], parameters=None if TH is None else TH[sl],
        regressors=None if PHI is None else PHI[sl], flags=flags, tracking=metrics,
        diverged=diverged_at >= 0, diverged_at=None if diverged_at < 0 else int(diverged_at),
        seconds=seconds, dt=plant.dt, output_names=plant.output_names_or_default(),
        input_names=plant.input_names_or_default(), info=controller.run_info())


def _extend_reference(reference, steps):
    reference = np.asarray(reference, float)
    steps = len(reference) - 1 if steps is None else steps
    if reference.shape[0] < steps + 1:
        reference = np.vstack([reference,
                               reference[-1:].repeat(steps + 1 - len(reference), 0)])
    return np.ascontiguousarray(reference), steps


def _records(shape_lead, p, m):
    nan = np.nan
    return (np.full(shape_lead + (p,), nan), np.full(shape_lead + (p,), nan),
            np.full(shape_lead + (m,), nan), np.full(shape_lead + (p,), nan),
            np.full(shape_lead + (p,), nan), np.full(shape_lead + (p,), nan),
            np.full(shape_lead, nan), np.full(shape_lead + (p,), nan),
            np.zeros(shape_lead + (len(FLAG_NAMES),), np.int64))


def simulate_fast(plant, controller, reference, noise=None, steps=None, warmup: int = 0,
                  record_parameters: bool = True) -> SimulationResult:
    """:func:`umodel.simulation.simulate`, compiled end to end.

    Parameters
    ----------
    plant : HammersteinPlant or UModelPlant
    controller : FastIMC or UModelIMC
        A fresh controller (``t = 0``); a :class:`UModelIMC` is copied with
        :meth:`FastIMC.from_reference`. It is advanced by the run (its state is the
        controller's state after the last sample).
    reference, noise, steps, warmup, record_parameters
        As :func:`~umodel.simulation.simulate`.
    """
    if not supports_plant(plant):
        raise ParameterError("simulate_fast.plant",
                             f"no compiled form of {type(plant).__name__}")
    if isinstance(controller, UModelIMC):
        controller = FastIMC.from_reference(controller)
    if not isinstance(controller, FastIMC):
        raise ParameterError("simulate_fast.controller",
                             f"expected a FastIMC or UModelIMC, got "
                             f"{type(controller).__name__}")
    if controller.live_handover:
        raise ParameterError("simulate_fast.controller", "a live hand-over is watched "
                             "sample by sample, in Python: run it with "
                             "umodel.simulation.simulate (umodel.engine.simulate does)")
    reference, steps = _extend_reference(reference, steps)
    p, m = plant.p, plant.m
    v = (np.zeros((steps, p)) if noise is None
         else np.ascontiguousarray(np.asarray(noise, float)[:steps]))
    PS, PI = pack_plant(plant)
    rec = _records((steps,), p, m)
    # S6: a controller whose model grows at its hand-over runs in two calls, the model's
    # parameters of both sizes not recorded (as the Python loop: the structure changed)
    at = (controller.handover_sample if controller._growth is not None
          and not controller._grown and controller.t == 0 else None)
    if at is not None and not 0 < at < steps:
        at = None
    record_parameters = record_parameters and at is None
    n = controller.model.n_features
    if record_parameters:
        TH = np.full((steps, p, n), np.nan)
        PHI = np.full((steps, n), np.nan)
    else:
        TH, PHI = np.empty((1, 1, 1)), np.empty((1, 1))
    bound = DIVERGENCE_FACTOR * (1.0 + float(np.max(np.abs(reference))))
    loop = compile_entry("closed_loop")
    t0 = time.perf_counter()
    if at is None:
        n_done, diverged_at = loop(controller._step, controller._solve, controller._S,
                                   controller._I, PS, PI, reference, v, steps, bound,
                                   record_parameters, *rec, TH, PHI)
    else:
        n_done, diverged_at = loop(controller._step, controller._solve, controller._S,
                                   controller._I, PS, PI, reference, v, at, bound, False,
                                   *rec, TH, PHI)
        if n_done == at and diverged_at < 0:
            controller._grow()
            n2, d2 = loop(controller._step, controller._solve, controller._S,
                          controller._I, PS, PI, reference[at:], v[at:], steps - at, bound,
                          False, *[r[at:] for r in rec], TH, PHI)
            n_done, diverged_at = at + n2, (at + d2 if d2 >= 0 else -1)
    seconds = time.perf_counter() - t0
    if record_parameters and not np.any(rec[-1][:int(n_done), 4] == 0):
        PHI = None  # phi never built (every sample rejected), as the reference
    return _result(plant, reference, steps, warmup, int(n_done), int(diverged_at), seconds,
                   rec, TH if record_parameters else None, PHI if record_parameters else None,
                   controller)


def simulate_batch(plants, controllers, references, noises=None, steps=None, warmups=0):
    """Many independent closed loops, advanced in parallel.

    All runs must share the structure (plant class and sizes, U-model layout, number of
    samples); parameters, learning rates, noise, seeds and references may differ. Each
    run is one call of the compiled :func:`~umodel.fast.loops.closed_loop`, which
    releases the GIL, so a pool of ``numba.get_num_threads()`` threads (the cores, or
    ``NUMBA_NUM_THREADS``) runs them side by side; no kernel of its own to compile.

    Returns
    -------
    list of SimulationResult
        One per run, without parameter records; ``seconds`` is the whole batch's time.
    """
    R = len(plants)
    if R == 0:
        return []
    ctrls = [FastIMC.from_reference(c) if isinstance(c, UModelIMC) else c
             for c in controllers]
    if any(c.live_handover for c in ctrls):
        raise ParameterError("simulate_batch.controllers", "a live hand-over is watched "
                             "sample by sample, in Python: run it with "
                             "umodel.simulation.simulate")
    if any(c._growth is not None and not c._grown for c in ctrls):
        # a model that grows at its hand-over (S6) runs in two calls: one by one
        noises = [None] * R if noises is None else noises
        warm = warmups if np.ndim(warmups) else [warmups] * R
        return [simulate_fast(plants[k], ctrls[k], references[k], noises[k], steps,
                              int(warm[k]), record_parameters=False) for k in range(R)]
    refs = []
    for r in references:
        ref, st = _extend_reference(r, steps)
        refs.append(ref)
        steps = st
    # (whole: the horizon's preview reads past r(steps), as the reference's loop does)
    refs = [np.ascontiguousarray(ref) for ref in refs]
    p, m = plants[0].p, plants[0].m
    packed = [pack_plant(pl) for pl in plants]
    shapes = {(c._S.size, ps.size, pl.p, pl.m) for c, (ps, _), pl in zip(ctrls, packed,
                                                                        plants)}
    if len(shapes) != 1:
        raise DimensionError("simulate_batch: runs of one batch must share plant and model "
                             "structure")
    if noises is None:
        noises = [None] * R
    v = [np.zeros((steps, p)) if x is None
         else np.ascontiguousarray(np.asarray(x, float)[:steps]) for x in noises]
    bound = [DIVERGENCE_FACTOR * (1.0 + float(np.max(np.abs(x)))) for x in refs]
    rec = _records((R, steps), p, m)
    n_done = np.zeros(R, np.int64)
    div = np.zeros(R, np.int64)
    TH, PHI = np.empty((1, 1, 1)), np.empty((1, 1))        # no parameter record
    loop = compile_entry("closed_loop")
    # each run advances its controller's own state; a controller given more than once
    # runs each time from the state it has now, on a copy (the last copy is its state
    # after the batch)
    states, seen = [], set()
    for c in ctrls:
        fresh = id(c._S) not in seen
        seen.add(id(c._S))
        states.append((c._S, c._I) if fresh else (c._S.copy(), c._I.copy()))

    def run(k):
        c, (S, I) = ctrls[k], states[k]
        n_done[k], div[k] = loop(c._step, c._solve, S, I, packed[k][0], packed[k][1],
                                 refs[k], v[k], steps, bound[k], False,
                                 *(x[k] for x in rec), TH, PHI)

    t0 = time.perf_counter()
    workers = max(1, min(R, _threads()))
    if workers == 1:
        for k in range(R):
            run(k)
    else:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(run, range(R)))
    seconds = time.perf_counter() - t0
    for c, (S, I) in zip(ctrls, states):
        if S is not c._S:
            c._S[:], c._I[:] = S, I
    warmups = np.broadcast_to(np.asarray(warmups), (R,))
    return [_result(plants[k], refs[k], steps, int(warmups[k]), int(n_done[k]), int(div[k]),
                    seconds, tuple(x[k] for x in rec), None, None, ctrls[k])
            for k in range(R)]


def _threads() -> int:
    """numba's thread count (``numba.set_num_threads``, ``NUMBA_NUM_THREADS``)."""
    import numba
    return int(numba.get_num_threads())


def batch_key(plant, controller: "FastIMC") -> tuple:
    """Runs with equal keys can share one :func:`simulate_batch` call (plant class and
    sizes, controller state layout)."""
    PS, _ = pack_plant(plant)
    return (type(plant).__name__, plant.p, plant.m, controller._S.size, PS.size)
