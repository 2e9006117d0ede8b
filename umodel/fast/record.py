"""The named state records of the kernels: one declaration, every index derived from it.

A compiled controller lives in two flat arrays, a plant in two more:

``I`` (int64)
    the fields of :data:`CONTROLLER_INTS` (sizes, settings, scalar state, the flags of
    the last step), then the offset in ``S`` of every block of :data:`CONTROLLER_BLOCKS`;
``S`` (float64)
    the scalars of :data:`CONTROLLER_FLOATS`, then the blocks, each of the size its
    declaration gives in terms of the model's dimensions (:class:`Dims`);
``PI`` / ``PS``
    the same for a plant: :data:`PLANT_INTS`, then the offsets of :data:`PLANT_BLOCKS`
    (whose sizes are those of the plant's arrays).

The kernels index these arrays by names made here from the declarations, once, at
import: ``I_<FIELD>`` and ``F_<FIELD>`` (the position of a field in ``I`` and ``S``),
``O_<BLOCK>`` (the position in ``I`` of a block's offset: the block starts at
``S[I[O_<BLOCK>]]``), ``Q_<FIELD>`` and ``Q_O_<BLOCK>`` for a plant. numba reads them
as compile-time constants. The offsets themselves are computed by :func:`offsets`
when a controller is packed (:mod:`umodel.fast.layout`), so no kernel and no test
writes out offset arithmetic. Flat arrays and not a typed record (a tuple of arrays
or a ``structref``): see docs/performance.md, "The state record".
"""

from __future__ import annotations

from typing import NamedTuple

from .constants import GRID_CANDIDATES, GRID_MAX_INPUTS, grid_size

# ------------------------------------------------------------ the declarations
#: the int fields of a controller, in the order of ``I``
CONTROLLER_INTS = (
    # model dimensions (Eq. 14-15) and settings
    ("p", "outputs"), ("m", "inputs"), ("deg", "degree M of the input powers"),
    ("n0", "features of phi_0"), ("n", "features of phi"), ("na", "output lags of A_0"),
    ("nb", "input lags of A_0"), ("nah", "rows of the output history (na, at least 1)"),
    ("nbh", "rows of the input history (nb, at least 1)"),
    ("has_arx", "A_0 has its ARX part"), ("has_rbf", "A_0 has its RBF part"),
    ("k", "RBF centres"), ("est", "estimator code (EST_*)"),
    ("remedy", "singular remedy code (REM_*)"), ("maxit", "Newton iterations at most"),
    ("restarts", "restarts of the inverse on or off"),
    ("nexc", "samples of start-up excitation"), ("exchold", "samples per excitation level"),
    ("measured", "the regressor takes measured outputs"),
    ("nlev", "excitation levels drawn"), ("rcool", "restart cooldown setting"),
    ("probe_after", "unreachable samples before probing (0: never)"),
    ("sup", "the supervisor is on (S1-S3)"), ("sup_after", "SupervisorOptions.after"),
    ("sup_steps", "SupervisorOptions.steps"), ("nrex", "re-excitation levels drawn"),
    # scalar state
    ("t", "samples taken"), ("has_phi", "a regressor was built"),
    ("has_yh", "the output history was filled"), ("diverged", "declared diverged"),
    ("has_linv", "the 'previous' remedy holds an inverse"),
    ("exc_idx", "next excitation level"), ("has_exc", "an excitation level is held"),
    ("cooldown", "searches left to skip"), ("stuck", "unreachable samples in a row"),
    ("rex_idx", "re-excitation levels taken"), ("has_rnow", "r(t) was handed over"),
    # the receding horizon (umodel.fast.horizon; 0 without one, hz_at -1)
    ("hz_cap", "N of the horizon (0: no horizon)"), ("hz_on", "the horizon plans now"),
    ("hz_at", "sample of the supervisor's hand-over to it (S4; -1: none)"),
    ("hz_moves", "HorizonOptions.moves"), ("hz_maxit", "HorizonOptions.max_iter"),
    ("hz_rate", "rate bounds on"), ("hz_have", "a plan is held"),
    ("hz_nref", "rows of reference preview given"),
    ("hz_solve", "machine address of the one-step inverse the horizon calls (this "
     "process's, set by FastIMC)"),
    # the flags of the last step (umodel.control.imc.StepInfo)
    ("updated", ""), ("exciting", ""), ("singular", ""), ("unreachable", ""),
    ("at_limit", ""), ("rejected", ""), ("reexciting", ""),
)

#: the float scalars at the head of ``S``
CONTROLLER_FLOATS = (
    ("lr", "learning rate (RLS: forgetting factor)"), ("trace_cap", "RLS trace cap"),
    ("tol", "Newton tolerance"), ("reg", "regularisation"),
    ("scond", "singular condition number"), ("maxstep", "trust region, share of a range"),
    ("alpha", "feedback filter"), ("rbfw", "RBF width"), ("band", "excitation band"),
    ("out_eta", "eta of the last step"), ("probe_amp", "probe amplitude"),
    ("yscale", "max |y| measured so far"), ("divf", "DIVERGENCE_FACTOR"),
    ("p0", "RLS P(0) = p0 I"), ("sup_tol", "SupervisorOptions.tolerance"),
    ("hz_lam", "move_weight lambda of (H1)"), ("hz_tol", "HorizonOptions.tol"),
    ("hz_rex", "re-excitations when the plan was last kept"),
)


class Dims(NamedTuple):
    """The dimensions the block sizes are written in (:func:`dims_of`)."""

    p: int
    m: int
    deg: int
    n0: int
    n: int
    nah: int
    nbh: int
    k: int
    nlev: int
    rls: bool
    nrex: int = 0
    hz: int = 0

    @property
    def q(self) -> int:
        """``max(p, m)``: the size of the inverse's square scratch."""
        return max(self.p, self.m)

    @property
    def grid(self) -> tuple:
        """``(G, G^m)`` of the inverse's grid search, ``(0, 0)`` past its input count."""
        if self.m > GRID_MAX_INPUTS:
            return 0, 0
        g = int(grid_size(self.m))
        return g, g ** self.m


#: the blocks of ``S`` after the float scalars: (name, size, meaning)
CONTROLLER_BLOCKS = (
    # the controller's state
    ("theta", lambda d: d.p * d.n, "Theta (p x n, row-major)"),
    ("P", lambda d: d.n * d.n if d.rls else 1, "RLS P (n x n)"),
    ("phi", lambda d: d.n, "regressor of the last step"),
    ("phi0", lambda d: d.n0, "phi_0 of the last step"),
    ("ymn", lambda d: d.p, "model output predicted for the next sample"),
    ("df", lambda d: d.p, "filtered model error"),
    ("ylo", lambda d: d.p, "least output seen"), ("yhi", lambda d: d.p, "largest output"),
    ("noff", lambda d: d.p, "RBF output offset"), ("nscl", lambda d: d.p, "RBF output scale"),
    ("yh", lambda d: d.nah * d.p, "output history (nah x p)"),
    ("uh", lambda d: d.nbh * d.m, "input history (nbh x m)"),
    ("uprev", lambda d: d.m, "last input"),
    ("linv", lambda d: d.m * d.p, "the 'previous' remedy's inverse (m x p)"),
    ("lev", lambda d: (d.nlev + d.nrex) * d.m, "excitation levels: the start-up's, then "
     "the supervisor's pool ((nlev + nrex) x m)"),
    ("sup", lambda d: 4, "supervisor state [streak, eps_ref, remaining, reexcitations]"),
    ("uprev2", lambda d: d.m, "U(t-2)"), ("rnow", lambda d: d.p, "r(t)"),
    ("exccur", lambda d: d.m, "excitation level held"),
    ("umin", lambda d: d.m, "lower input limits"), ("umax", lambda d: d.m, "upper limits"),
    ("span", lambda d: d.m, "umax - umin"),
    ("cent", lambda d: max(d.k, 1) * d.p, "RBF centres (k x p)"),
    ("hz_plan", lambda d: d.hz * d.m, "the horizon's last plan U(t..t+N-1) (N x m)"),
    ("hz_ref", lambda d: d.hz * d.p, "reference preview r(t+1..t+N) (N x p)"),
    ("hz_rmax", lambda d: d.m if d.hz else 0, "u_rate_max per input"),
    # the record of the last step
    ("out_u", lambda d: d.m, "U(t)"), ("out_ym", lambda d: d.p, "y_m(t)"),
    ("out_e", lambda d: d.p, "model error"), ("out_mu", lambda d: d.p, "rates"),
    ("out_yp", lambda d: d.p, "|y'|"), ("out_tg", lambda d: d.p, "E(t+1)"),
    # scratch of the step
    ("theta_new", lambda d: d.p * d.n, "Theta candidate"),
    ("pphi", lambda d: d.n, "P phi"), ("jy", lambda d: d.p * d.m, "F'(U(t-1))"),
    ("phi0_new", lambda d: d.n0, "phi_0 of this step"), ("c", lambda d: d.p, "Theta_0 phi_0"),
    ("target", lambda d: d.p, "E(t+1) of the inverse"), ("u_new", lambda d: d.m, "U(t)"),
    ("gain", lambda d: d.n, "RLS gain"),
    # scratch of the inverse (umodel.fast.newton): vectors of q, matrices q x q
    ("n_u", lambda d: d.q, "iterate"), ("n_f", lambda d: d.q, "F(u) - E"),
    ("n_fn", lambda d: d.q, "F at the trial point"), ("n_un", lambda d: d.q, "trial point"),
    ("n_step", lambda d: d.q, "Newton step"), ("n_start", lambda d: d.q, "restart point"),
    ("n_s", lambda d: d.q, "singular values"), ("n_rhs", lambda d: d.q, "J' F"),
    ("n_j", lambda d: d.q * d.q, "Jacobian"), ("n_jt", lambda d: d.q * d.q, "its transpose"),
    ("n_su", lambda d: d.q * d.q, "SVD U"), ("n_sv", lambda d: d.q * d.q, "SVD V"),
    ("n_g", lambda d: d.q * d.q, "J'J + lambda I, or the LU scratch"),
    ("n_c", lambda d: d.p, "c of the model solved"), ("n_e", lambda d: d.p, "its target"),
    ("n_a", lambda d: d.deg * d.p * d.m, "A_j[r, i] at (j p + r) m + i"),
    ("n_lead", lambda d: d.q, "input of the leading restart probe"),
    # scratch of the grid search (umodel.fast.grid), empty past GRID_MAX_INPUTS inputs
    ("g_cand", lambda d: GRID_CANDIDATES * d.m if d.grid[0] else 0, "candidates"),
    ("g_p", lambda d: d.p * d.m * d.grid[0], "P[r, i, g] at (r m + i) G + g"),
    ("g_x", lambda d: d.m * d.grid[0], "grid points x[i, g]"),
    ("g_res", lambda d: d.grid[1], "squared residual of each point"),
    ("g_rmin", lambda d: d.grid[1] // d.grid[0] if d.grid[0] else 0, "row minima"),
    ("g_xj", lambda d: d.m * d.grid[0], "powers x[i, g]^j"),
)

#: the int fields of a plant, in the order of ``PI``
PLANT_INTS = (("kind", "PLANT_*"), ("p", "outputs"), ("m", "inputs"),
              ("na", "output lags"), ("nb", "input lags (Hammerstein)"),
              ("k", "polynomial terms (Hammerstein)"), ("deg", "degree (U-model plant)"))

#: the blocks of ``PS`` (sizes: the plant's arrays)
PLANT_BLOCKS = (("a", "A_k"), ("b", "B_k (Hammerstein)"), ("poly", "x(u) coefficients"),
                ("c0", "c_0 (U-model plant)"), ("C", "C_j (U-model plant)"),
                ("umin", "lower limits"), ("umax", "upper limits"),
                ("ypast", "past outputs"), ("xh", "past x(u) or the last input"),
                ("work", "scratch"))

# estimator, remedy and plant codes
EST_LMS, EST_NLMS, EST_EQ38, EST_EQ36, EST_RLS = range(5)
REM_PINV, REM_PREVIOUS, REM_REGULARIZE = range(3)
PLANT_HAMMERSTEIN, PLANT_UMODEL = range(2)


# ------------------------------------------------------------- derived names
def _indices() -> dict:
    """``I_*``, ``O_*``, ``F_*``, ``Q_*``, ``Q_O_*`` and the sizes of the headers."""
    out = {}
    for i, (name, _) in enumerate(CONTROLLER_INTS):
        out["I_" + name.upper()] = i
    base = len(CONTROLLER_INTS)
    for i, (name, _, _) in enumerate(CONTROLLER_BLOCKS):
        out["O_" + name.upper()] = base + i
    out["I_SIZE"] = base + len(CONTROLLER_BLOCKS)
    for i, (name, _) in enumerate(CONTROLLER_FLOATS):
        out["F_" + name.upper()] = i
    out["F_SIZE"] = len(CONTROLLER_FLOATS)
    for i, (name, _) in enumerate(PLANT_INTS):
        out["Q_" + name.upper()] = i
    for i, (name, _) in enumerate(PLANT_BLOCKS):
        out["Q_O_" + name.upper()] = len(PLANT_INTS) + i
    out["Q_SIZE"] = len(PLANT_INTS) + len(PLANT_BLOCKS)
    return out


INDICES = _indices()
globals().update(INDICES)

__all__ = ["CONTROLLER_INTS", "CONTROLLER_FLOATS", "CONTROLLER_BLOCKS", "PLANT_INTS",
           "PLANT_BLOCKS", "Dims", "offsets", "INDICES", "EST_LMS", "EST_NLMS", "EST_EQ38",
           "EST_EQ36", "EST_RLS", "REM_PINV", "REM_PREVIOUS", "REM_REGULARIZE",
           "PLANT_HAMMERSTEIN", "PLANT_UMODEL", "INT_INDEX", "FLOAT_INDEX", "BLOCK_SLOT",
           "PLANT_INT_INDEX", "PLANT_BLOCK_SLOT", "block", *INDICES]


def offsets(dims: Dims) -> tuple:
    """``({block: (offset, size)}, total length of S)`` of a controller of ``dims``."""
    out, o = {}, len(CONTROLLER_FLOATS)
    for name, size, _ in CONTROLLER_BLOCKS:
        k = int(size(dims))
        out[name] = (o, k)
        o += k
    return out, o


#: position in ``I`` of each int field, in ``S`` of each float field, and in ``I`` of
#: each block's offset, by declared name (for the Python side: packing and views)
INT_INDEX = {name: i for i, (name, _) in enumerate(CONTROLLER_INTS)}
FLOAT_INDEX = {name: i for i, (name, _) in enumerate(CONTROLLER_FLOATS)}
BLOCK_SLOT = {name: len(CONTROLLER_INTS) + i
              for i, (name, _, _) in enumerate(CONTROLLER_BLOCKS)}
PLANT_INT_INDEX = {name: i for i, (name, _) in enumerate(PLANT_INTS)}
PLANT_BLOCK_SLOT = {name: len(PLANT_INTS) + i for i, (name, _) in enumerate(PLANT_BLOCKS)}


def block(S, I, name: str, size: int, shape=None):
    """The view of block ``name`` of a packed controller (``size`` entries, reshaped to
    ``shape`` if given)."""
    o = int(I[BLOCK_SLOT[name]])
    v = S[o:o + size]
    return v if shape is None else v.reshape(shape)
