"""A plant from an FMU: an FMI 2.0 co-simulation model exported by Modelica, Simulink,
Dymola, OpenModelica, AMESim or any other FMI tool, run through FMPy.

    >>> from umodel.plants import FMUPlant                        # doctest: +SKIP
    >>> plant = FMUPlant("tank.fmu", inputs=["v1", "v2"], outputs=["h1", "h2"],
    ...                  u_min=[0, 0], u_max=[10, 10], dt=5.0, start={"h1": 12.0})

One sample of the plant is one FMI communication step of ``dt`` seconds: the inputs are
set to ``u(t)`` (held over the step, a zero-order hold), ``fmi2DoStep`` integrates the
model with the FMU's own solver, and the outputs are read at ``t + dt``.

**State.** The state of a run is an :class:`FMUInstance`, a handle on one instance of the
FMU: :meth:`FMUPlant.step` advances it in place and returns it, so a state cannot be
kept and stepped twice (the pure-state contract of :mod:`umodel.plants.base` does not
hold; nothing in umodel needs it beyond :meth:`FMUPlant.initial_state`, which gives a
fresh instance on every call). :meth:`FMUPlant.release` terminates and frees the
instance; every driver calls it on every exit path, and an instance nobody released is
freed when it is garbage collected.

FMPy is an optional dependency: ``pip install 'umodel[fmu]'``.
"""

from __future__ import annotations

import collections
import itertools
import math
import shutil
import tempfile
import weakref
import zipfile
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ParameterError, UModelError, numbers
from .base import Plant

__all__ = ["FMUPlant", "FMUInstance", "FMUError"]

#: the name an error about the FMU file carries (``umodel.config`` maps it to ``plant.path``)
_PATH = "FMUPlant.path"


class FMUError(UModelError, RuntimeError):
    """An FMU failed while it ran (an FMI call returned error, fatal or discard)."""


def _fmpy():
    """The FMPy modules umodel uses, or one line saying how to install them."""
    try:
        import fmpy
        import fmpy.fmi2
        import fmpy.model_description  # noqa: F401
    except ImportError:
        raise UModelError("an FMU plant needs the Python package 'fmpy': pip install "
                          "'umodel[fmu]' (in a clone of the repository: pip install "
                          "'.[fmu]')") from None
    return fmpy


# ------------------------------------------------------------------ FMU log messages
# the FMU's own messages (fmi2CallbackLogger) are kept per instance, for the error they
# explain, rather than printed on stdout (which carries the JSON of the command line)
_LOG: dict[bytes, collections.deque] = {}
_CALLBACKS = None
_NAMES = itertools.count(1)


def _log_message(env, instance_name, status, category, message):
    q = _LOG.get(instance_name)
    if q is not None and status >= 1:            # warning, discard, error, fatal
        q.append((message or b"").decode("utf-8", "replace").strip())


def _callbacks():
    """One set of FMI 2.0 callbacks for every instance (kept alive by this module)."""
    global _CALLBACKS
    if _CALLBACKS is None:
        fmpy = _fmpy()
        from ctypes import byref
        from fmpy import fmi2
        cb = fmi2.fmi2CallbackFunctions()
        cb.logger = fmi2.fmi2CallbackLoggerTYPE(_log_message)
        cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmpy.free)
        try:
            # formats the printf-style message in C (ctypes cannot pass the varargs)
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:  # noqa: BLE001 - then the messages stay unformatted
            pass
        _CALLBACKS = cb
    return _CALLBACKS


def _free(slave, flags: dict, name: bytes) -> None:
    """Terminate (if it ran) and free one FMU instance; never raises."""
    try:
        if flags.get("initialised") and not flags.get("failed"):
            try:
                slave.fmi2Terminate(slave.component)
            except Exception:  # noqa: BLE001 - freeing goes on regardless
                pass
        if slave.component is not None:
            slave.fmi2FreeInstance(slave.component)
            slave.component = None
    except Exception:  # noqa: BLE001
        pass
    finally:
        try:
            slave.freeLibrary()
        except Exception:  # noqa: BLE001
            pass
        _LOG.pop(name, None)


class FMUInstance:
    """One running instance of an FMU: the state of a run of :class:`FMUPlant`.

    Advanced in place by :meth:`FMUPlant.step`. ``samples`` is the number of
    communication steps done (the FMU is at time ``samples * dt``); ``released`` says
    whether it was freed.
    """

    def __init__(self, plant: "FMUPlant"):
        from ctypes import c_double, c_uint
        from fmpy.fmi2 import FMU2Slave

        self.plant = plant        # keeps the extracted FMU on disk while the instance runs
        self.samples = 0
        self.name = f"umodel-{plant.model_name}-{next(_NAMES)}".encode()
        self._messages = collections.deque(maxlen=8)
        _LOG[self.name] = self._messages
        self._flags = {"initialised": False, "failed": False}
        m, p = plant.m, plant.p
        self._in_vr = (c_uint * m)(*plant._input_refs)
        self._out_vr = (c_uint * p)(*plant._output_refs)
        self._in_buf = (c_double * m)()
        self._out_buf = (c_double * p)()
        self._u = np.ctypeslib.as_array(self._in_buf)
        self._y = np.ctypeslib.as_array(self._out_buf)
        try:
            self.slave = FMU2Slave(guid=plant._guid, unzipDirectory=str(plant._unzipdir),
                                   modelIdentifier=plant._model_identifier,
                                   instanceName=self.name.decode())
        except Exception as exc:  # noqa: BLE001 - FMPy raises plain exceptions
            _LOG.pop(self.name, None)
            raise FMUError(f"fmu '{plant.model_name}': cannot load its binary: {exc}") \
                from None
        self._finalizer = weakref.finalize(self, _free, self.slave, self._flags, self.name)

    @property
    def released(self) -> bool:
        return not self._finalizer.alive

    def release(self) -> None:
        """Terminate and free the instance (once; later calls do nothing)."""
        self._finalizer()

    def fail(self, what: str, exc: BaseException) -> FMUError:
        """The error of a failed FMI call, with the FMU's last message."""
        self._flags["failed"] = True
        note = f": {self._messages[-1]}" if self._messages else ""
        status = getattr(exc, "status", None)
        label = {1: "warning", 2: "discard", 3: "error", 4: "fatal"}.get(status, None)
        said = f"returned {label}" if label else f"failed ({exc})"
        return FMUError(f"fmu '{self.plant.model_name}': {what} {said}{note}")


class FMUPlant(Plant):
    """An FMI 2.0 co-simulation FMU as a plant, its variables chosen by name.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file (FMI 2.0, co-simulation, with a binary for this platform).
    inputs : list of str
        Names of the FMU's input variables driven by ``u`` (``m`` of them, in order).
    outputs : list of str
        Names of the Real variables read as ``y`` (``p`` of them, in order): outputs or
        any other variable the FMU exposes.
    u_min, u_max : array_like, length ``m``
        Actuator limits, ``u_min < u_max``.
    dt : float
        Communication step (sample time) in seconds.
    start : mapping of str to float, optional
        Start values set before initialisation (parameters, initial states, inputs).

    Raises
    ------
    ParameterError
        Named for the argument: the file is missing or is not an FMI 2.0 co-simulation
        FMU (``FMUPlant.path``); a name the FMU does not have or that cannot be used
        (``FMUPlant.inputs[i]``, ``FMUPlant.outputs[i]``, ``FMUPlant.start.NAME``); bad
        limits (``FMUPlant.u_min``) or ``FMUPlant.dt``.
    UModelError
        FMPy is not installed.

    Notes
    -----
    The FMU is extracted once, when the plant is made, into a temporary folder removed
    with the plant. Each run (:meth:`initial_state`) instantiates it anew: ``fmi2Instantiate``,
    ``fmi2SetupExperiment`` at t = 0, the ``start`` values, the inputs at
    :meth:`~umodel.plants.base.Plant.rest_input` (unless ``start`` gives them), then
    initialisation. The initial state is therefore the FMU's own initialisation under
    those values. Output names and input names are the variable names.

    Examples
    --------
    See ``examples/fmu/`` and ``docs/fmu.md``.
    """

    kind = "fmu"

    def __init__(self, path, inputs: Iterable[str], outputs: Iterable[str], u_min, u_max,
                 dt: float, start: Mapping[str, float] | None = None):
        fmpy = _fmpy()
        self.path = Path(path)
        md = _read_description(self.path, fmpy)
        self.model_name = md.modelName or md.coSimulation.modelIdentifier
        self._guid = md.guid
        self._model_identifier = md.coSimulation.modelIdentifier
        variables = {v.name: v for v in md.modelVariables}

        self.input_names = _names(inputs, "FMUPlant.inputs")
        self.output_names = _names(outputs, "FMUPlant.outputs")
        for i, name in enumerate(self.input_names):
            _check_variable(variables, name, f"FMUPlant.inputs[{i}]", as_input=True)
        for i, name in enumerate(self.output_names):
            _check_variable(variables, name, f"FMUPlant.outputs[{i}]", as_input=False)
        self._input_refs = [variables[n].valueReference for n in self.input_names]
        self._output_refs = [variables[n].valueReference for n in self.output_names]
        self.m, self.p = len(self.input_names), len(self.output_names)

        self.u_min = _limit(u_min, "FMUPlant.u_min", self.m)
        self.u_max = _limit(u_max, "FMUPlant.u_max", self.m)
        bad = np.flatnonzero(self.u_min >= self.u_max)
        if bad.size:
            i = int(bad[0])
            raise ParameterError("FMUPlant.u_min", f"u_min[{i}] = {self.u_min[i]:g} must be < "
                                                   f"u_max[{i}] = {self.u_max[i]:g}")
        if (isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating))
                or not math.isfinite(dt) or dt <= 0):
            raise ParameterError("FMUPlant.dt", f"expected a communication step > 0 in seconds, "
                                                f"got {dt!r}")
        self.dt = float(dt)
        self.start = _start_values(start, variables)

        unzipdir = Path(tempfile.mkdtemp(prefix="umodel-fmu-"))
        self._cleanup = weakref.finalize(self, shutil.rmtree, str(unzipdir), True)
        try:
            fmpy.extract(str(self.path), str(unzipdir))
        except Exception as exc:  # noqa: BLE001 - a broken archive
            self._cleanup()
            raise ParameterError(_PATH, f"cannot extract the FMU {self.path}: {exc}")
        self._unzipdir = unzipdir

    # ------------------------------------------------------------ the plant protocol
    def initial_state(self) -> FMUInstance:
        """A new, initialised instance of the FMU at time 0 (see the class notes)."""
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

        inst = FMUInstance(self)
        s = inst.slave
        what = "fmi2Instantiate"
        try:
            s.instantiate(callbacks=_callbacks())
            what = "fmi2SetupExperiment"
            s.setupExperiment(startTime=0.0)
            what = "setting the start values"
            values = dict(self.start)
            for name, vr, u in zip(self.input_names, self._input_refs, self.rest_input()):
                values.setdefault(name, ("Real", vr, float(u)))
            for kind, vr, value in values.values():
                refs = (fmi2ValueReference * 1)(vr)
                if kind == "Real":
                    s.fmi2SetReal(s.component, refs, 1, (fmi2Real * 1)(value))
                elif kind == "Integer":
                    s.fmi2SetInteger(s.component, refs, 1, (fmi2Integer * 1)(int(value)))
                else:
                    s.fmi2SetBoolean(s.component, refs, 1, (fmi2Boolean * 1)(int(bool(value))))
            what = "fmi2EnterInitializationMode"
            s.enterInitializationMode()
            inst._flags["initialised"] = True
            what = "fmi2ExitInitializationMode"
            s.exitInitializationMode()
        except Exception as exc:
            err = inst.fail(what, exc)
            inst.release()
            raise err from None
        return inst

    def output(self, state: FMUInstance) -> np.ndarray:
        """The variables ``outputs`` at the instance's current time (``fmi2GetReal``)."""
        s = state.slave
        if state.released:
            raise FMUError(f"fmu '{self.model_name}': the instance was released")
        try:
            s.fmi2GetReal(s.component, state._out_vr, self.p, state._out_buf)
        except Exception as exc:
            raise state.fail(f"fmi2GetReal at t = {state.samples * self.dt:g} s",
                             exc) from None
        return state._y.copy()

    def step(self, state: FMUInstance, u: np.ndarray) -> FMUInstance:
        """Set the inputs to ``u`` and do one communication step of ``dt`` (in place)."""
        s = state.slave
        if state.released:
            raise FMUError(f"fmu '{self.model_name}': the instance was released")
        state._u[:] = u
        t = state.samples * self.dt
        try:
            s.fmi2SetReal(s.component, state._in_vr, self.m, state._in_buf)
            s.fmi2DoStep(s.component, t, self.dt, 1)
        except Exception as exc:
            raise state.fail(f"fmi2DoStep from t = {t:g} s", exc) from None
        state.samples += 1
        return state

    def release(self, state) -> None:
        """Terminate and free the instance ``state`` (``fmi2Terminate``, ``fmi2FreeInstance``)."""
        if isinstance(state, FMUInstance):
            state.release()

    def __reduce__(self):
        # the extracted folder and the instances belong to one process: a copy (a sweep
        # worker) extracts the FMU again
        start = {k: v[2] for k, v in self.start.items()}
        return (FMUPlant, (str(self.path.resolve()), list(self.input_names),
                           list(self.output_names), self.u_min.copy(), self.u_max.copy(),
                           self.dt, start))

    def __repr__(self) -> str:
        return (f"FMUPlant({str(self.path)!r}, inputs={list(self.input_names)}, "
                f"outputs={list(self.output_names)}, dt={self.dt:g})")


# ------------------------------------------------------------------------ checks
def _read_description(path: Path, fmpy):
    """The model description of an FMI 2.0 co-simulation FMU with a binary for here."""
    if not path.is_file():
        raise ParameterError(_PATH, f"no FMU file at {path}" if not path.exists()
                          else f"{path} is not a file")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError) as exc:
        raise ParameterError(_PATH, f"{path} is not an FMU (an FMU is a ZIP archive: {exc})")
    if "modelDescription.xml" not in names:
        raise ParameterError(_PATH, f"{path} is not an FMU (no modelDescription.xml)")
    version = _fmi_version(path)
    if version != "2.0":
        raise ParameterError(_PATH, f"{path} is an FMI {version or '(unknown)'} FMU; umodel "
                                    f"runs FMI 2.0 co-simulation FMUs (export as FMI 2.0 "
                                    f"Co-Simulation)")
    try:
        md = fmpy.read_model_description(str(path), validate=False)
    except Exception as exc:  # noqa: BLE001 - FMPy raises plain exceptions
        raise ParameterError(_PATH, f"cannot read the model description of {path}: {exc}")
    if md.coSimulation is None:
        raise ParameterError(_PATH, f"{path} is a model-exchange FMU; umodel runs "
                                    f"co-simulation FMUs (export as FMI 2.0 Co-Simulation, "
                                    f"which ships the tool's solver)")
    lib = f"binaries/{fmpy.platform}/{md.coSimulation.modelIdentifier}" \
          f"{fmpy.sharedLibraryExtension}"
    if lib not in names:
        have = sorted({n.split("/")[1] for n in names
                       if n.startswith("binaries/") and n.count("/") >= 2})
        raise ParameterError(_PATH, f"{path} has no binary for this platform ({lib} is "
                                    f"missing; it has binaries for: "
                                    f"{', '.join(have) or 'none'})")
    return md


def _fmi_version(path: Path) -> str | None:
    """The ``fmiVersion`` attribute of the model description (read before FMPy, which
    rejects some versions with a bare exception)."""
    import xml.etree.ElementTree as ET
    try:
        with zipfile.ZipFile(path) as zf, zf.open("modelDescription.xml") as f:
            for _, elem in ET.iterparse(f, events=("start",)):
                return elem.get("fmiVersion")
    except ET.ParseError as exc:
        raise ParameterError(_PATH, f"{path}: modelDescription.xml is not valid XML ({exc})")
    return None


def _names(value, key: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Iterable):
        raise ParameterError(key, f"expected a list of variable names, got {value!r}")
    names = list(value)
    if not names:
        raise ParameterError(key, "expected at least one variable name")
    for i, n in enumerate(names):
        if not isinstance(n, str) or not n:
            raise ParameterError(f"{key}[{i}]", f"expected a variable name, got {n!r}")
        if n in names[:i]:
            raise ParameterError(f"{key}[{i}]", f"variable '{n}' is listed twice")
    return tuple(names)


def _check_variable(variables: dict, name: str, where: str, as_input: bool) -> None:
    v = variables.get(name)
    if v is None:
        role = "input" if as_input else "output"
        same = sorted(k for k, x in variables.items() if x.causality == role)
        raise ParameterError(where, f"the FMU has no variable '{name}' (its {role}s: "
                                    f"{', '.join(same) or 'none'})")
    if v.type != "Real":
        raise ParameterError(where, f"variable '{name}' is of type {v.type}; umodel reads "
                                    f"and writes Real variables")
    if as_input and not (v.causality == "input"
                         or (v.causality == "parameter" and v.variability == "tunable")):
        raise ParameterError(where, f"variable '{name}' has causality '{v.causality}' "
                                    f"({v.variability}); an input must have causality "
                                    f"'input' (or be a tunable parameter)")


def _limit(value, key: str, m: int) -> np.ndarray:
    try:
        a = np.asarray(value, float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(key, f"expected {numbers(m)}, got {value!r}") from None
    if a.size != m:
        raise ParameterError(key, f"expected {numbers(m)} (one per input), got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(key, "expected finite numbers")
    return a


def _start_values(start, variables: dict) -> dict[str, tuple[str, int, Any]]:
    """``{name: (type, value reference, value)}`` of the start values, checked."""
    if start is None:
        return {}
    if not isinstance(start, Mapping):
        raise ParameterError("FMUPlant.start", f"expected a mapping of variable names to "
                                               f"values, got {start!r}")
    out = {}
    for name, value in start.items():
        where = f"FMUPlant.start.{name}"
        v = variables.get(name)
        if v is None:
            raise ParameterError(where, f"the FMU has no variable '{name}'")
        if v.variability == "constant" or not (
                v.causality in ("parameter", "input")
                or v.initial in ("exact", "approx")):
            raise ParameterError(where, f"variable '{name}' ({v.causality}, "
                                        f"{v.variability}, initial = {v.initial}) takes no "
                                        f"start value")
        if v.type not in ("Real", "Integer", "Boolean"):
            raise ParameterError(where, f"variable '{name}' is of type {v.type}; start "
                                        f"values are numbers")
        if isinstance(value, bool) != (v.type == "Boolean") or not isinstance(
                value, (bool, int, float, np.integer, np.floating)):
            raise ParameterError(where, f"expected a {v.type.lower()} value for '{name}', "
                                        f"got {value!r}")
        if v.type == "Integer" and float(value) != int(value):
            raise ParameterError(where, f"expected an integer for '{name}', got {value!r}")
        if not math.isfinite(float(value)):
            raise ParameterError(where, f"expected a finite number, got {value!r}")
        out[name] = (v.type, v.valueReference, float(value) if v.type == "Real" else value)
    return out
