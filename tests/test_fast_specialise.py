"""The kernels specialised on one model shape (``FastIMC(..., specialise=True)``,
:mod:`umodel.fast.specialise`) against the generic kernels: the same numbers bit for bit,
compiled once per shape, cached, and a safe fallback."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from umodel.config import build, parse_config
from umodel.fast import FastIMC, simulate_fast
from umodel.fast import kernels as K

HEAT_EXCHANGER = {"steps": 800, "seed": 1, "plant": {"type": "heat-exchanger"},
                  "reference": {"type": "reachable-steps", "hold": 200}}


def _cfg(base):
    return parse_config(copy.deepcopy(base))


def test_specialised_kernels_match_the_generic_ones_bit_for_bit():
    """The kernels specialised on the heat exchanger's shape (sizes as constants) do the
    same operations in the same order: the whole closed loop, parameters and flags
    included, is the generic kernels' bit for bit, and so is a batch."""
    from umodel.fast import simulate_batch
    cfg = _cfg(HEAT_EXCHANGER)
    runs = []
    for specialise in (False, True):
        b = build(cfg)
        ctrl = FastIMC.from_reference(b.controller, specialise=specialise)
        runs.append(simulate_fast(b.plant, ctrl, b.reference, b.noise, cfg.steps, b.warmup))
        assert (ctrl._step is K.imc_step) != specialise
    gen, spec = runs
    for name in ("output", "inputs", "model_output", "target", "parameters", "eta"):
        assert np.array_equal(getattr(gen, name), getattr(spec, name), equal_nan=True), name
    for k in gen.flags:
        assert np.array_equal(gen.flags[k], spec.flags[k]), k
    assert gen.flags["unreachable"].sum() > 20       # the search and its probes ran
    builds = [build(cfg.with_overrides(seed=s)) for s in (1, 2)]
    batch = simulate_batch([x.plant for x in builds],
                           [FastIMC.from_reference(x.controller, specialise=True)
                            for x in builds],
                           [x.reference for x in builds], [x.noise for x in builds],
                           cfg.steps, [x.warmup for x in builds])
    assert np.array_equal(batch[0].inputs, gen.inputs)


def test_specialised_step_compiles_the_kernels_below_it_on_literal_sizes():
    """The specialised step calls the step core with its shape as numbers, which numba
    types as literals all the way down: the core and the inverse below it are compiled
    once more for that shape (the sizes are compile-time constants there), and not
    again for another controller of the same shape."""
    from numba import types
    from umodel.fast import newton, specialise, step
    b = build(_cfg(HEAT_EXCHANGER))
    ctrl = FastIMC.from_reference(b.controller, specialise=True)
    ctrl.step(b.plant.output(b.plant.initial_state()), b.reference[1])
    model = b.controller.model
    shape = (model.p, model.m, model.degree, model.n_features0, model.n_features)
    lit = tuple(types.literal(v) for v in shape)

    def compiled(kernel):
        """The signatures of ``kernel`` compiled here or found in its disk cache (a
        specialised step loaded from the cache does not compile the kernels below it)."""
        sigs = list(kernel.signatures)
        try:
            sigs += [key[0] for key in kernel._cache._cache_file._load_index()]
        except AttributeError:      # no disk cache (numba internals moved)
            pass
        return [tuple(sig) for sig in sigs]

    assert any(sig[4:9] == lit for sig in compiled(step.step_s))
    assert any(sig[2:5] == lit[:3] for sig in compiled(newton._newton))
    assert specialise.step_for(*shape) is ctrl._step
    # the step calls the inverse specialised on the same shape, through its address
    assert ctrl._solve == newton.solve_address(specialise.solve_for(*shape[:3]))
    assert ctrl._solve != newton.solve_address()
    assert FastIMC.from_reference(build(_cfg(HEAT_EXCHANGER)).controller,
                                  specialise=True)._step is ctrl._step


def test_specialise_falls_back_to_the_generic_kernels_when_the_cache_is_unusable(
        tmp_path, monkeypatch):
    """A cache directory that cannot be created: a RuntimeWarning, and the generic
    kernels run (nothing else breaks)."""
    from numba.core import config
    from umodel.fast import newton, specialise
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("UMODEL_CACHE_DIR", str(blocker / "cache"))
    monkeypatch.setattr(config, "CACHE_DIR", "")
    monkeypatch.setattr(specialise, "_MADE", {})
    monkeypatch.setattr(specialise, "_MADE_SOLVE", {})
    with pytest.warns(RuntimeWarning, match="generic kernels"):
        assert specialise.step_for(1, 1, 2, 3, 5) is K.imc_step
    assert specialise.solve_for(1, 1, 2) is newton.solve_s


def test_pickled_specialised_controller_keeps_its_kernels():
    import pickle
    b = build(_cfg(HEAT_EXCHANGER))
    c = FastIMC.from_reference(b.controller, specialise=True)
    d = pickle.loads(pickle.dumps(c))
    assert d.specialised and d._step is c._step and d._step is not K.imc_step
