"""Typed errors of :mod:`umodel`.

Every error a user can cause is a subclass of :class:`UModelError`; the command line
turns :class:`ConfigError` into exit status 2 and the others into exit status 1.
"""

from __future__ import annotations

__all__ = ["UModelError", "ConfigError", "ParameterError", "DimensionError",
           "ConvergenceError", "DivergenceError", "UnreachableError", "numbers"]


class UModelError(Exception):
    """Base class of every error raised on purpose by umodel."""


class ConfigError(UModelError, ValueError):
    """A configuration value is wrong.

    Parameters
    ----------
    path : str
        Dotted key path of the offending value, e.g. ``"plant.b[0]"``.
    message : str
        What was expected and what was found.
    """

    def __init__(self, path: str, message: str):
        self.path = path
        self.detail = message
        super().__init__(f"{path}: {message}" if path else message)


class ParameterError(UModelError, ValueError):
    """A library parameter has a value outside its documented type or bounds.

    Parameters
    ----------
    name : str
        ``Owner.field`` of the parameter, e.g. ``"IMCConfig.degree"``; the configuration
        layer maps it to the key path of a run file (``controller.degree``).
    message : str
        What was expected and what was found.
    """

    def __init__(self, name: str, message: str):
        self.name = name
        self.detail = message
        super().__init__(f"{name}: {message}")


class DimensionError(UModelError, ValueError):
    """Arrays handed to a function have shapes that do not fit together."""


class ConvergenceError(UModelError, RuntimeError):
    """An iterative method failed in a way that cannot be recovered."""


class DivergenceError(UModelError, RuntimeError):
    """A closed loop produced non-finite or unbounded signals or parameters."""


class UnreachableError(UModelError, ValueError):
    """A requested target cannot be reached inside the plant's limits."""


def numbers(n: int, what: str = "numbers") -> str:
    """A count for a message: ``"1 number"``, ``"3 numbers"`` (``what`` is plural; its
    last letter is dropped for one)."""
    return f"{n} {what[:-1] if n == 1 else what}"
