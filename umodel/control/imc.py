"""Adaptive U-model internal model control (paper Fig. 1, ERRATA item 2).

One call of :meth:`UModelIMC.step` per sample, after ``y(t)`` is measured:

1. **Estimate** (Eq. 17): the regressor ``phi(t-1)`` that predicted ``y(t)`` and the
   a-priori error ``e(t) = y(t) - Theta(t) phi(t-1)`` update ``Theta`` with the selected
   rule (LMS, NLMS, Eq. 38, Eq. 36, or RLS).
2. **Model error**: ``d(t) = y(t) - y_m(t)``, passed through a first-order filter
   ``d_f(t) = d_f(t-1) + alpha (d(t) - d_f(t-1))`` (``alpha = 1``: unfiltered, the paper).
3. **Controller input**: ``E(t+1) = r(t+1) - d_f(t)`` (ERRATA item 2).
4. **Inverse** (Eq. 7-12): ``U(t)`` with ``Y_m(t+1)(U) = E(t+1)``, by Newton-Raphson (or
   the SISO polynomial roots), inside the actuator limits.

Two choices where the paper is silent (ERRATA, "Silent in the paper"):

**Start-up.** The parameters start at zero (``Theta(0) = 0``), where the Jacobian is zero
and Newton cannot move. For the first ``excitation_steps`` samples the loop is therefore
open: the input is a random staircase, levels uniform in the central ``excitation_band``
of the limits, each held ``excitation_hold`` samples, which excites every power of ``u``
and every lag while the estimator learns. Then the IMC loop closes, warm started from
the last excitation input. The rules whose rate needs the model's derivative ``y'``
(``eq38``, ``eq36``) take ``y' = 1`` while the loop is open (ERRATA 8) and the model's
own ``y'`` (Eq. 37) from the first closed-loop sample on.

**Which outputs build ``A_0``.** With ``regressor_outputs = "filtered"`` (default) the
past outputs in ``A_0`` are ``y^(t) = y_m(t) + d_f(t)``: the model's output corrected by
the filtered model error, a complementary filter that takes the slow part from the
measurement and the fast part from the model, so measurement noise barely enters the
regressor. ``"measured"`` uses the raw ``y(t)`` as the paper does. During excitation the
measured outputs are always used (the model is not yet worth anything).

Three layers extend the loop, each in its own module: ``structure`` and ``horizon`` off
by default, the ``supervisor`` on (compiled in :mod:`umodel.fast` as well):

* ``structure = "select"`` (:mod:`umodel.control.structure`): at the end of the start-up
  the degree, the lags and the ``A_0`` features (with monomials of past outputs) are
  chosen by held-out one-step prediction error on the excitation data; the estimator is
  replayed over that data with the chosen structure, and the loop closes on it.
* ``horizon = N > 1`` (:mod:`umodel.control.horizon`): the input is the first of ``N``
  chosen against ``N`` predicted outputs, the reference previewed where known
  (:meth:`UModelIMC.set_preview`; without preview ``r(t+1)`` is held); the one-step
  inverse's input is one of its starts.
* ``supervisor`` (:mod:`umodel.control.supervisor`): a persisting tracking error while
  the loop is stuck starts a short re-excitation and re-opens the RLS covariance (S1-S3);
  a one-step inverse that keeps an input on a limit with the error persisting, or that
  chatters, hands over to the receding horizon, ``N = supervisor.handover``, for the
  rest of the run (S4, S5; with RLS, :func:`hands_over`).

On a target the model holds out of reach, the inverse returns the input of least
residual within the limits (the closest reachable output, a best-effort input), and
the loop goes on; with the supervisor (on by default), a loop that stays stuck there
is re-excited.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import DimensionError, ParameterError
from ..estimation import (LMSState, RLSState, eta_of, lms_update, make_rate, rls_update)
from ..inversion import NewtonOptions, NewtonSolver, roots_inverse
from ..model import A0Spec, Normalisation, UModel
from ..params import MAX_STEPS, check_fields, param
from .horizon import HorizonOptions, HorizonSolver, UModelPredictor
from .structure import describe, grow_input_lags, grows, replay
from .supervisor import (HANDOVER_GUARD, HANDOVER_MOVE_WEIGHT, HandoverData, HandoverWatch,
                         Supervisor, SupervisorOptions, output_range)

__all__ = ["IMCConfig", "UModelIMC", "StepInfo", "hands_over", "handover_grows",
           "handover_choice", "handover_model"]

ESTIMATORS = ("lms", "nlms", "eq38", "eq36", "rls")

#: the one divergence factor of umodel: the controller declares divergence when
#: ``|y_m| > DIVERGENCE_FACTOR (1 + max |y|)``, and a simulated run stops when the plant's
#: ``|y°| > DIVERGENCE_FACTOR (1 + max |r|)`` (:func:`umodel.simulation.simulate`, and the
#: compiled kernels, which read it from the packed state)
DIVERGENCE_FACTOR = 1e6


@dataclass(frozen=True)
class IMCConfig:
    """Settings of the adaptive U-model IMC controller (``[controller]`` of a run file).

    Each field's type, default, bounds and documentation are declared once
    (:func:`umodel.params.param`); the run-file reader and the key table of
    docs/configuration.md are made from them.
    """

    degree: int = param(3, doc="`M`, degree of the U-model in `U(t-1)` (Eq. 4)",
                        min=1, max=12)
    a0: A0Spec = field(default_factory=A0Spec)
    """Structure of ``A_0`` (Eq. 14)."""
    estimator: str = param("rls", doc="the update rule (Eq. 17, 36, 38): constant-rate "
                           "LMS, normalised LMS, the paper's Eq. 38 rule, the rule "
                           "consistent with Eq. 36, or recursive least squares",
                           choices=ESTIMATORS)
    learning_rate: float | None = param(
        None, kind=float, optional=True, min=0.0, strict_min=True,
        doc="`lms`: mu [0.05]; `nlms`: multiple of eta [0.5]; `eq38`/`eq36`: multiple of "
            "the bound [0.95 / 0.5]; `rls`: forgetting factor, at most 1 [0.999]")
    rls_p0: float = param(1e3, doc="RLS initial covariance `P = p0 I`, also the cap on "
                          "`trace(P)/n`", min=0.0, strict_min=True)
    inverse: str = param("newton", doc="`newton` (Eq. 12), `roots` (SISO only: the real "
                         "polynomial root nearest the previous input), or `coincidence` "
                         "(Newton on the output `N` samples ahead with the input held, `N` "
                         "> 1 only where the model shows an inverse response; ARX `A_0`)",
                         choices=("newton", "roots", "coincidence"))
    newton: NewtonOptions = field(default_factory=NewtonOptions)
    """Newton-Raphson settings."""
    excitation_steps: int | None = param(
        None, kind=int, optional=True, min=0,
        doc="open-loop start-up samples; default `clip(3 n, 30, 300)` (`n` parameters per "
            "output), kept within the first hold of a step reference", max=MAX_STEPS)
    excitation_hold: int = param(4, doc="samples each start-up level is held", min=1,
                                 max=MAX_STEPS)
    excitation_band: float = param(0.8, doc="start-up levels are uniform in this central "
                                   "fraction of each input's range", min=0.0,
                                   strict_min=True, max=1.0)
    feedback_filter: float = param(0.1, doc="`alpha` of the model-error filter; 1.0 feeds "
                                   "the model error back unfiltered (the paper)", min=0.0,
                                   strict_min=True, max=1.0)
    regressor_outputs: str = param("filtered", doc="past outputs in `A_0`: `filtered` "
                                   "(`y_m + d_f`) or `measured` (the paper)",
                                   choices=("filtered", "measured"))
    probe_after: int = param(0, doc="samples in a row with the target out of reach after "
                             "which the input is probed by a square wave (0: never)", min=0,
                             max=MAX_STEPS)
    probe_amplitude: float = param(0.02, doc="probing amplitude, as a fraction of each "
                                   "input's range", min=0.0, max=0.5)
    horizon: HorizonOptions = field(default_factory=HorizonOptions)
    """Receding-horizon settings; ``horizon.horizon = 1`` is the one-step inverse."""
    supervisor: SupervisorOptions = field(default_factory=SupervisorOptions)
    """Supervisor settings (on by default)."""
    structure: str = param("fixed", doc="`fixed` (the configured structure) or `select` "
                           "(degree, lags and `A_0` features chosen from the start-up data "
                           "by held-out prediction error)", choices=("fixed", "select"))

    def __post_init__(self):
        check_fields(self)
        if self.learning_rate is None:
            object.__setattr__(self, "learning_rate", DEFAULT_RATES[self.estimator])
        if self.estimator == "rls" and not 0 < self.learning_rate <= 1:
            raise ParameterError("IMCConfig.learning_rate", f"rls forgetting factor must be "
                                                            f"in (0, 1], got "
                                                            f"{self.learning_rate}")


def handover_grows(config: IMCConfig, model: UModel) -> bool:
    """Whether S6 of :mod:`umodel.control.supervisor` may grow ``model`` at the
    hand-over: ``handover_lags`` beyond its input lags, and a plain ARX ``A_0``."""
    return config.supervisor.handover_lags > model.a0.nb and grows(model)


def handover_choice(config: IMCConfig, model: UModel, Y, U, u_before, norm):
    """The longer model S6 of :mod:`umodel.control.supervisor` goes on with at the
    hand-over, chosen on the data ``Y`` (``y(t0..t)``), ``U`` (``U(t0..t-1)``) and the
    input before them, as a :class:`~umodel.control.structure.StructureChoice`; ``None``
    when the model stays."""
    if not handover_grows(config, model):
        return None
    choice = grow_input_lags(model, np.asarray(Y, float), np.asarray(U, float),
                             np.asarray(u_before, float), norm,
                             config.supervisor.handover_lags, HANDOVER_GUARD)
    return None if choice.model == model else choice


def handover_model(config: IMCConfig, model: UModel, Y, U, u_before, norm=None):
    """S6 for a recorded run (the compiled engine, :mod:`umodel.engine`): ``(model,
    replayed state)`` of :func:`handover_choice` and
    :func:`~umodel.control.structure.replay` on the same data, or ``None``."""
    norm = Normalisation.identity(model.p) if norm is None else norm
    choice = handover_choice(config, model, Y, U, u_before, norm)
    if choice is None:
        return None
    rate = None if config.estimator == "rls" else make_rate(config.estimator,
                                                            config.learning_rate)
    return choice.model, replay(choice.model, np.asarray(Y, float), np.asarray(U, float),
                                np.asarray(u_before, float), norm, config.estimator,
                                config.learning_rate, config.rls_p0, rate,
                                config.feedback_filter)


def hands_over(config: IMCConfig) -> bool:
    """Whether a controller of these settings may hand over to the receding horizon (S4
    of :mod:`umodel.control.supervisor`): the supervisor on with ``handover > 0``, the
    one-step inverse (``horizon = 1``, not ``coincidence``), and RLS (the paper's LMS
    loops, whose rates Sections 4-5 bound for the one-step inverse, stay that loop)."""
    sup = config.supervisor
    return (sup.enabled and sup.handover > 0 and config.horizon.horizon == 1
            and config.inverse != "coincidence" and config.estimator == "rls")


def require_excitation(estimator: str, excitation_steps: int | None):
    """The y' rules (eq38, eq36) from ``Theta(0) = 0`` need a start-up excitation: their
    rate needs the model's derivative, which is 0 there (UModelIMC.step)."""
    if excitation_steps == 0 and estimator in ("eq38", "eq36"):
        raise ParameterError("IMCConfig.excitation_steps",
                             f"expected an int >= 1 with estimator {estimator!r}: its rate "
                             f"needs the model's derivative y', which is 0 at the initial "
                             f"parameters Theta(0) = 0")


def default_excitation_steps(n: int) -> int:
    """Default start-up excitation length: ``clip(3 n, 30, 300)`` samples for ``n``
    parameters per output row."""
    return int(np.clip(3 * n, 30, 300))


#: default ``learning_rate`` of each estimator
DEFAULT_RATES = {"lms": 0.05, "nlms": 0.5, "eq38": 0.95, "eq36": 0.5, "rls": 0.999}


@dataclass
class StepInfo:
    """What one controller step saw and did (for logs and the analysis)."""

    y_model: np.ndarray
    """``y_m(t)``, the model's a-priori prediction of the measured ``y(t)``."""
    error: np.ndarray
    """A-priori error ``e(t) = y(t) - y_m(t)``."""
    mu: np.ndarray
    """Learning rate used per output (NaN for RLS or when no update ran)."""
    eta: float
    """``1 / ||phi(t-1)||^2`` (Eq. 25)."""
    yprime: np.ndarray
    """Per-row ``|y'|`` of the model at ``U(t-1)`` (Eq. 37)."""
    target: np.ndarray
    """``E(t+1)``, the controller input."""
    updated: bool
    exciting: bool
    singular: bool
    unreachable: bool
    at_limit: bool
    rejected: bool
    """The measurement was not finite and was ignored."""
    reexciting: bool = False
    """The supervisor's re-excitation chose the input."""


class UModelIMC:
    """Adaptive MIMO U-model IMC (Fig. 1) with online estimation and Newton inverse.

    Parameters
    ----------
    model : UModel
        Structure of the internal model.
    config : IMCConfig
    u_min, u_max : (m,) arrays
        Actuator limits.
    rng : numpy.random.Generator
        Randomness for the start-up excitation.
    u_rest : (m,) array, optional
        Input applied before the first sample (default: mid-range).
    theta0 : (p, n) array, optional
        Initial parameters ``Theta(0)`` (default zero).
    """

    def __init__(self, model: UModel, config: IMCConfig, u_min, u_max,
                 rng: np.random.Generator, u_rest=None, theta0=None):
        self.model = model
        self._model0 = model              # the configured structure (reset goes back to it)
        self.config = config
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        if self.u_min.shape != (model.m,) or self.u_max.shape != (model.m,):
            raise DimensionError(f"u_min, u_max: expected {model.m} limits each, got "
                                 f"{self.u_min.shape} and {self.u_max.shape}")
        if config.inverse == "roots" and (model.p, model.m) != (1, 1):
            raise ParameterError("IMCConfig.inverse", "'roots' is for SISO models only")
        if config.inverse == "coincidence" and (not model.a0.has_arx or model.a0.has_rbf):
            raise ParameterError("IMCConfig.inverse", "'coincidence' needs an ARX A_0 "
                                                      "without RBF features")
        self.rng = rng
        self._rng_state = copy.deepcopy(rng.bit_generator.state)
        self._theta0 = None if theta0 is None else np.array(theta0, float)
        self._u_rest = None if u_rest is None else np.asarray(u_rest, float)
        self._init_state()

    def _init_state(self):
        """The state of construction (used by :meth:`reset`)."""
        self.model = self._model0
        model, config = self.model, self.config
        theta0, u_rest = self._theta0, self._u_rest
        n = model.n_features
        self.n_excitation = (config.excitation_steps if config.excitation_steps is not None
                             else default_excitation_steps(n))
        if config.structure == "select" and config.excitation_steps is None:
            from .structure import select_length
            self.n_excitation = select_length(model.p, model.m)
        if theta0 is None:
            require_excitation(config.estimator, self.n_excitation)
        theta = model.zeros() if theta0 is None else np.array(theta0, float)
        if config.estimator == "rls":
            self._est = RLSState.initial(theta, config.rls_p0)
            self._rate = None
        else:
            self._est = LMSState(theta)
            self._rate = make_rate(config.estimator, config.learning_rate)
        self.solver = NewtonSolver(self.u_min, self.u_max, config.newton)
        self.u_prev = (0.5 * (self.u_min + self.u_max) if u_rest is None
                       else np.clip(np.asarray(u_rest, float), self.u_min, self.u_max))
        na, nb = max(model.a0.na, 1), max(model.a0.nb, 1)
        self._y_hist = None
        self._na = na
        self._u_hist = np.tile(self.u_prev, (nb, 1))
        self._phi_prev = None
        self._phi0_prev = None
        self._ym_next = np.zeros(model.p)
        self._d_f = np.zeros(model.p)
        self._y_lo = np.full(model.p, np.inf)
        self._y_hi = np.full(model.p, -np.inf)
        self.norm = Normalisation.identity(model.p)
        self._exc_level = None
        self._stuck = 0
        self._y_scale = 0.0
        self.t = 0
        self.diverged = False
        self._init_layers()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state of construction: zero (or the given) parameters, the start-up
        excitation again, and the random generator rewound, so that the run repeats."""
        self.rng.bit_generator.state = copy.deepcopy(self._rng_state)
        self._init_state()

    @property
    def regressor(self) -> np.ndarray | None:
        """``phi(t)``, the regressor built at the last step to predict ``y(t+1)``
        (Eq. 15); ``None`` before the first step."""
        return self._phi_prev

    @property
    def theta(self) -> np.ndarray:
        """Current parameter estimate ``Theta^(t)`` (p x n)."""
        return self._est.theta

    @property
    def exciting(self) -> bool:
        """Open loop now: the start-up excitation or a supervisor's re-excitation."""
        return self.t < self.n_excitation or (self._supervisor is not None
                                              and self._supervisor.active)

    # --------------------------------------------- optional layers (module doc)
    def _init_layers(self):
        cfg, m = self.config, self.model.m
        self._u_rest0 = self.u_prev.copy()
        self._u_prev2 = self.u_prev.copy()
        self._r_now = None
        self._preview = None
        self._horizon = None
        if cfg.horizon.horizon > 1:
            rate = cfg.horizon.u_rate_max
            if rate is not None and len(rate) not in (1, m):
                raise ParameterError("HorizonOptions.u_rate_max", f"expected 1 or {m} numbers")
            self._horizon = HorizonSolver(self.u_min, self.u_max, cfg.horizon,
                                          cfg.newton.max_step)
        self._supervisor = (Supervisor(cfg.supervisor, self.u_min, self.u_max)
                            if cfg.supervisor.enabled else None)
        self._watch = None
        self.handover_at = None
        self._ho_data = None
        self._grown = False
        self._unreachable_prev = False        # the inverse held U(t-1)'s target out of reach
        if hands_over(cfg):
            self._watch = HandoverWatch.of(cfg.supervisor, self.u_min, self.u_max)
            if handover_grows(cfg, self.model):
                self._ho_data = HandoverData(self.u_prev)                        # S6
        self._prev_exciting = True
        self._structure_pending = cfg.structure == "select"
        self.structure_choice = None
        self._rec_y, self._rec_u = [], []
        self._held_steps = 0
        self._held_left = 0
        self._held_sum = 0

    @property
    def preview_length(self) -> int:
        """Reference samples ahead the controller uses (``N``; 0 without a horizon; the
        hand-over's ``N`` while the supervisor may hand over, S4)."""
        if self._horizon is not None:
            return self._horizon.options.horizon
        return self.config.supervisor.handover if self._watch is not None else 0

    def set_preview(self, r_future) -> None:
        """The reference ``r(t+1), ..., r(t+N)`` for the next :meth:`step` (H2); without
        it the horizon holds ``r(t+1)``."""
        self._preview = np.asarray(r_future, float)

    @property
    def extra_flags(self) -> tuple:
        """Per-sample flags beyond the standard ones, for the run's log."""
        return ("reexciting",) if self._supervisor is not None else ()

    def run_info(self) -> dict:
        """What the optional layers did, for the run's summary (``reexcitations``,
        ``structure``)."""
        out = {}
        if self._supervisor is not None:
            out["reexcitations"] = int(self._supervisor.reexcitations)
        if self.config.structure == "select" or self._grown:
            out["structure"] = describe(self.model)
        if self._horizon is not None:
            out["horizon"] = int(self._horizon.options.horizon)
        if self.handover_at is not None:
            out["handover_at"] = int(self.handover_at)
        if self.config.inverse == "coincidence":
            closed = max(self.t - self.n_excitation, 1)
            out["coincidence"] = {"held_fraction": self._held_steps / closed,
                                  "mean_point": self._held_sum / closed}
        return out

    def _y_range(self) -> np.ndarray:
        return output_range(self._y_lo, self._y_hi)

    def _select_structure(self, y):
        """End of the start-up: choose the structure (T1) and replay the estimator."""
        from .structure import candidate_models, select_structure
        self._structure_pending = False
        Y = np.array(self._rec_y + [y])
        U = np.array(self._rec_u)
        if U.shape[0] < 4:
            return
        half = np.maximum(0.5 * (self._y_hi - self._y_lo), 1e-6 * (1 + np.abs(y)))
        norm = Normalisation(0.5 * (self._y_hi + self._y_lo), half)
        model = self.model
        choice = select_structure(Y, U, self._u_rest0, norm,
                                  candidate_models(model.p, model.m), fixed=model)
        self.structure_choice = choice
        self._adopt(choice.model, Y, U, self._u_rest0, norm)

    def _adopt(self, model, Y, U, u_rest, norm):
        """Go on with the structure ``model``: the estimator replayed over the data ``Y``,
        ``U`` (:func:`umodel.control.structure.replay`), as if ``model`` had run them."""
        cfg = self.config
        new = replay(model, Y, U, u_rest, norm, cfg.estimator, cfg.learning_rate,
                     cfg.rls_p0, self._rate, cfg.feedback_filter)
        self.model, self.norm = model, norm
        self._est, self._phi_prev, self._ym_next, self._d_f, self._y_hist, \
            self._u_hist = new
        self._phi0_prev = self._phi_prev[:self.model.n_features0]
        self._na = self._y_hist.shape[0]

    def _reopen(self):
        """The supervisor's intervention (S3): re-open the RLS covariance."""
        if isinstance(self._est, RLSState):
            n = self._est.theta.shape[1]
            self._est = RLSState(self._est.theta, self.config.rls_p0 * np.eye(n),
                                 self._est.trace_cap)
        if self._horizon is not None:
            self._horizon.reset()

    def _hand_over(self):
        """S4: the receding horizon from this sample on (``N = handover``), after S6 has
        chosen the model's input lags from the data of the run."""
        cfg = self.config
        data, self._ho_data = self._ho_data, None
        if data is not None:
            Y, U, u_rest = data.window(self.model.p, self.model.m)
            choice = handover_choice(cfg, self.model, Y, U, u_rest, self.norm)       # S6
            if choice is not None:
                self.structure_choice = choice
                self._adopt(choice.model, Y, U, u_rest, self.norm)
                self._grown = True
        opts = replace(cfg.horizon, horizon=cfg.supervisor.handover,
                       move_weight=HANDOVER_MOVE_WEIGHT)
        self._horizon = HorizonSolver(self.u_min, self.u_max, opts, cfg.newton.max_step)
        self._watch = None
        self.handover_at = self.t

    def _plan(self, target, r_next, u_seed):
        """The receding-horizon input (H1-H4), from the one-step inverse's ``u_seed``."""
        N = self._horizon.options.horizon
        pv = self._preview
        if pv is not None and pv.ndim == 2 and pv.shape[0] >= 1:
            r = pv[:N]
            if r.shape[0] < N:
                r = np.vstack([r, np.tile(r[-1], (N - r.shape[0], 1))])
        else:
            r = np.tile(r_next, (N, 1))
        targets = r - self._d_f[None, :]
        pred = UModelPredictor(self.model, self.theta, self.norm, self._y_hist,
                               self._u_hist, self._d_f)
        # a diverging model's prediction can overflow in a trial plan, which the solver
        # rejects (its cost is not lower); a plan that is not finite at all is not used
        with np.errstate(over="ignore", invalid="ignore"):
            res = self._horizon.solve(pred, targets, self.u_prev, self._y_range(),
                                      seed=u_seed)
        return res.u if np.all(np.isfinite(res.u)) else u_seed

    # ------------------------------------------------------------------- step
    def step(self, y: np.ndarray, r_next: np.ndarray) -> tuple[np.ndarray, StepInfo]:
        """Take ``y(t)`` and ``r(t+1)``; return ``U(t)`` and what the step did."""
        cfg, model = self.config, self.model
        y = np.asarray(y, float)
        r_next = np.asarray(r_next, float)
        nan_p = np.full(model.p, np.nan)
        if not np.all(np.isfinite(y)):
            return self._reject()
        if self._ho_data is not None:
            self._ho_data.add_output(y)
        startup = self.t < self.n_excitation
        if self._structure_pending:
            if startup:
                self._rec_y.append(y.copy())
            else:
                self._select_structure(y)
                model = self.model
        reexciting = False
        if self._supervisor is not None and not startup:
            y_range = self._y_range()          # S1's scale, for both tests below
            reopened = self._r_now is not None and self._supervisor.observe(
                y, self._r_now, y_range, self.u_prev, self._u_prev2)
            if reopened:
                self._reopen()
            reexciting = self._supervisor.active
            if self._watch is not None:
                if self._prev_exciting:
                    self._watch.pause()
                elif self._watch.observe(y, self._r_now, y_range, self.u_prev,
                                         self._u_prev2, self._unreachable_prev):
                    self._hand_over()
                    model = self.model
                    if reopened:          # S3 on this sample re-opens the grown model's
                        self._reopen()    # P too (the compiled step grows, then S3)
        self._r_now = r_next.copy()
        exciting = startup or reexciting
        if startup:
            self._y_lo = np.minimum(self._y_lo, y)
            self._y_hi = np.maximum(self._y_hi, y)
            if model.a0.has_rbf:
                half = np.maximum(0.5 * (self._y_hi - self._y_lo), 1e-6 * (1 + np.abs(y)))
                self.norm = Normalisation(0.5 * (self._y_hi + self._y_lo), half)

        # 1. estimation (Eq. 17) with the regressor that predicted y(t)
        # the first sample has no prediction: take it as its own (no model error, and
        # the filtered past outputs of A_0 start from the measurement)
        y_m = self._ym_next if self._phi_prev is not None else y.copy()
        e = y - y_m
        mu, eta, yprime, updated = nan_p, np.nan, nan_p, False
        if self._phi_prev is not None:
            phi = self._phi_prev
            eta = eta_of(phi)
            _, A = model.split(self.theta, self._phi0_prev)
            yprime = np.linalg.norm(model.jacobian(A, self.u_prev), axis=1)
            if cfg.estimator == "rls":
                new = rls_update(self._est, phi, e, cfg.learning_rate)
            else:
                # the y' rules (eq38, eq36) take y' = 1 during the start-up excitation
                # (ERRATA 8's exact mean-value factor): the model's own derivative is
                # that of a model not yet identified, zero at Theta(0) = 0, where eq38
                # would never update (mu = 0) and eq36 would take mu = 2e6 eta
                mu = self._rate(eta, np.ones_like(yprime) if exciting else yprime)
                new = lms_update(self._est, phi, e, mu)
            if np.all(np.isfinite(new.theta)):
                self._est, updated = new, True
            else:
                self.diverged = True  # the update is rejected: no NaN in the model

        # 2. model error, filtered (the IMC feedback path)
        d = y - y_m
        alpha = cfg.feedback_filter
        self._d_f = self._d_f + alpha * (d - self._d_f)
        if exciting or cfg.regressor_outputs == "measured":
            y_reg = y
        else:
            y_reg = y_m + self._d_f

        # past data for A_0 (Eq. 14)
        if self._y_hist is None:
            self._y_hist = np.tile(y_reg, (self._na, 1))
        else:
            self._y_hist = np.vstack([y_reg[None, :], self._y_hist[:-1]])
        self._u_hist = np.vstack([self.u_prev[None, :], self._u_hist[:-1]])
        phi0 = model.features0(self._y_hist, self._u_hist, self.norm)

        # 3.-4. controller input and inverse (Eq. 7-12)
        target = r_next - self._d_f
        singular = unreachable = False
        if exciting:
            u = self._excitation()
        else:
            c, A = model.split(self.theta, phi0)
            if cfg.inverse == "roots":
                u0, exact = roots_inverse(c[0], A[:, 0, 0], target[0], self.u_prev[0],
                                          self.u_min[0], self.u_max[0])
                u = np.array([u0])
                unreachable = not exact
            else:
                if cfg.inverse == "coincidence":
                    c, A = self._held_polynomial(c, A)
                res = self.solver.solve(c, A, target, self.u_prev)
                u, singular, unreachable = res.u, res.singular, not res.converged
            if not np.all(np.isfinite(u)):
                u, self.diverged = self.u_prev.copy(), True
            if self._horizon is not None and np.all(np.isfinite(u)):
                u = self._plan(target, r_next, u)
            self._stuck = self._stuck + 1 if unreachable else 0
            if cfg.probe_after and self._stuck >= cfg.probe_after:
                u = self._probe(u)
        at_limit = bool(np.any((u <= self.u_min) | (u >= self.u_max)))
        phi_next = model.regressor(phi0, u)
        self._ym_next = model.output(self.theta, phi_next)
        # a model whose prediction leaves the scale of everything measured has diverged
        # (an LMS rate past its bound grows the parameters geometrically, long before
        # they overflow)
        self._y_scale = max(self._y_scale, float(np.max(np.abs(y))))
        if not np.all(np.abs(self._ym_next) <= DIVERGENCE_FACTOR * (1.0 + self._y_scale)):
            self.diverged = True
        self._phi_prev, self._phi0_prev = phi_next, phi0
        if self._structure_pending and startup:
            self._rec_u.append(u.copy())
        if self._ho_data is not None:
            self._ho_data.add_input(u)
        if reexciting:
            self._supervisor.tick()
        self._u_prev2 = self.u_prev
        self.u_prev = u
        self._unreachable_prev = unreachable
        self._prev_exciting = exciting
        self.t += 1
        return u.copy(), StepInfo(y_m, e, mu, eta, yprime, target, updated, exciting,
                                  singular, unreachable, at_limit, False, reexciting)

    def _held_polynomial(self, c, A):
        """The polynomial of the held-input inverse (:mod:`umodel.control.coincidence`,
        C1-C3) in place of Eq. 7's ``(c, A)``; Eq. 7's for a model whose ``A_0`` is not
        plain ARX (e.g. one with output monomials chosen by ``structure``)."""
        from .coincidence import held_inverse_polynomial
        model = self.model
        if type(model) is not UModel:
            return c, A
        from . import coincidence as co
        gate = co.GATE == "inverse-response" or (co.GATE == "sticky"
                                                 and self._held_left <= 0)
        c, A, N = held_inverse_polynomial(self.theta, model.p, model.m, model.degree,
                                          model.a0.na, model.a0.nb, self._y_hist,
                                          self._u_hist, self._d_f, self.u_prev, gate=gate)
        if N > 1 and gate:
            self._held_left = co.STICKY
        self._held_left -= 1
        self._held_steps += N > 1
        self._held_sum += N
        return c, A

    def _reject(self) -> tuple[np.ndarray, StepInfo]:
        """A missing or non-finite reading: hold the input, leave the parameters alone.

        The model still advances one sample, with its own prediction (plus the filtered
        model error) standing in for the missing output, so that the next measurement is
        compared with a prediction of *that* sample, not of this one.
        """
        model = self.model
        nan_p = np.full(model.p, np.nan)
        y_m = self._ym_next.copy()
        if self._phi_prev is not None:
            y_fill = y_m + self._d_f
            self._y_hist = np.vstack([y_fill[None, :], self._y_hist[:-1]])
            self._u_hist = np.vstack([self.u_prev[None, :], self._u_hist[:-1]])
            phi0 = model.features0(self._y_hist, self._u_hist, self.norm)
            phi_next = model.regressor(phi0, self.u_prev)
            self._ym_next = model.output(self.theta, phi_next)
            self._phi_prev, self._phi0_prev = phi_next, phi0
        if self._ho_data is not None:        # S6 takes the data after the gap
            self._ho_data.restart(self.u_prev)
        exciting = self.exciting
        self._prev_exciting = exciting
        self.t += 1
        return self.u_prev.copy(), StepInfo(y_m, nan_p, nan_p, np.nan, nan_p, nan_p, False,
                                            exciting, False, False, False, True)

    def _probe(self, u: np.ndarray) -> np.ndarray:
        """``u`` plus a square wave, period ``2 (2 + k)`` samples on input ``k`` (deterministic,
        different per input so that the slopes can be told apart), clipped to the limits."""
        k = np.arange(self.model.m)
        sign = np.where((self._stuck // (2 + k)) % 2 == 0, 1.0, -1.0)
        span = self.u_max - self.u_min
        return np.clip(u + self.config.probe_amplitude * span * sign, self.u_min, self.u_max)

    def _excitation(self) -> np.ndarray:
        """Random staircase in the central band of the limits (start-up, see module doc)."""
        cfg = self.config
        if self._exc_level is None or self.t % cfg.excitation_hold == 0:
            mid = 0.5 * (self.u_min + self.u_max)
            half = 0.5 * cfg.excitation_band * (self.u_max - self.u_min)
            if self.t < self.n_excitation:
                self._exc_level = self.rng.uniform(mid - half, mid + half)
            else:   # a re-excitation (S3): the supervisor's pool of levels
                self._exc_level = self._supervisor.level(self.rng, mid - half, mid + half,
                                                         cfg.excitation_hold)
        return self._exc_level.copy()
