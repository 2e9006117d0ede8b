"""The ``umodel`` command: argument parsing, dispatch, and the error policy.

Each sub-command lives in its own module of :mod:`umodel.cli` with ``add_parser(sub)``
and ``main(args) -> int``. A :class:`~umodel.errors.ConfigError` ends with exit status 2
and one line naming the key (docs/contract.md section 3); any other failure with exit status 1
and a one-line reason, or the traceback with ``--debug``.
"""

from __future__ import annotations

import _thread
import argparse
import importlib
import signal
import sys
import threading

from .. import __version__
from ..errors import ConfigError, UModelError

__all__ = ["main", "COMMANDS"]

#: sub-command modules, in the order ``umodel --help`` lists them
COMMANDS = ("simulate", "analyze", "reproduce", "realtime", "plant_server", "bench",
            "sweep", "plot_sweep")


class _Parser(argparse.ArgumentParser):
    """A usage error is one line, as every other error (docs/contract.md section 3):
    what is wrong and where the help is, exit status 2; ``--help`` prints the usage."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _parser():
    parser = _Parser(
        prog="umodel",
        description="Adaptive U-model based internal model control of nonlinear MIMO plants.")
    parser.add_argument("--version", action="version", version=f"umodel {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show tracebacks of unexpected failures")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    handlers = {}
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"umodel.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"umodel.cli.{name}":
                continue
            raise
        cmd = mod.add_parser(sub)
        cmd.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                         help="show tracebacks of unexpected failures")
        handlers[cmd.prog.split()[-1]] = mod.main
    return parser, handlers


def _interrupt_hook(previous):
    """``sys.unraisablehook`` for a command: a Ctrl-C that lands inside a callback from
    C code (llvmlite calls Python back while numba compiles or loads a kernel) cannot
    propagate there, and Python would print it as an ignored exception with a
    traceback. It is delivered again to the main thread instead, at the next point where
    it can propagate. An interrupt can also leave an LLVM object half built (llvmlite's
    ``ObjectRef.__init__`` stopped before it set its handle), whose finalizer then fails
    with an AttributeError when it is collected, a traceback about nothing the user can
    act on: that one is dropped. Anything else goes to ``previous``."""
    def hook(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            # from another thread, a moment later: raised here, it would land in this
            # hook (itself called from C) and be printed after all
            later = threading.Timer(0.01, _thread.interrupt_main)
            later.daemon = True
            later.start()
            return
        if (isinstance(unraisable.exc_value, AttributeError)
                and str(getattr(unraisable.object, "__module__", "")).startswith("llvmlite")):
            return
        previous(unraisable)
    return hook


class _SigintRecorder:
    """The SIGINT handler of a command: Python's own (it raises KeyboardInterrupt), and
    a note that it ran. A KeyboardInterrupt raised while C code runs Python code and then
    clears the error (an attribute lookup from C may) is lost without a trace, and the
    command would finish as if no Ctrl-C had come; with the note, :func:`main` still
    ends it as interrupted."""

    def __init__(self):
        self.seen = False

    def __call__(self, signum, frame):
        self.seen = True
        raise KeyboardInterrupt


def main(argv=None) -> int:
    previous = sys.unraisablehook
    sys.unraisablehook = _interrupt_hook(previous)
    recorder, old_int = _SigintRecorder(), None
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
        old_int = signal.signal(signal.SIGINT, recorder)
    code = 1
    try:
        code = _main(argv)
        if recorder.seen and code != 130:
            # the interrupt was lost on its way (the class doc): the work done is kept,
            # and the command ends as an interrupted one does
            print("umodel: interrupted", file=sys.stderr)
            code = 130
        return code
    finally:
        if old_int is not None:
            signal.signal(signal.SIGINT, old_int)
        # after an interrupt the half-built objects may be collected at the exit: the
        # hook stays for them
        if code != 130:
            sys.unraisablehook = previous


def _main(argv) -> int:
    try:
        # the sub-commands import numpy, numba and the library: a Ctrl-C while they
        # load is an interruption like any other, not a traceback
        parser, handlers = _parser()
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print("umodel: interrupted", file=sys.stderr)
        return 130
    if not args.command:
        parser.print_help()
        return 2
    debug = getattr(args, "debug", False)
    # SIGTERM (kill, a batch system's stop) ends a command as Ctrl-C does: finished work
    # is kept (a sweep's parts, a log's whole rows), one line, exit 130; the real-time
    # commands install their own handler, which also applies the safe state
    from .common import raise_keyboard_interrupt
    old_term = None
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL):
        old_term = signal.signal(signal.SIGTERM, raise_keyboard_interrupt)
    try:
        return _dispatch(handlers, args, debug)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _dispatch(handlers, args, debug) -> int:
    """Run the command under the error policy of the module docstring."""
    try:
        import numpy as np
        # a diverging run overflows on purpose until it is declared diverged; that is
        # reported in the results, not as numpy warnings
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return int(handlers[args.command](args) or 0)
    except ConfigError as exc:
        print(f"umodel {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"umodel {args.command}: interrupted", file=sys.stderr)
        return 130
    except UModelError as exc:
        if debug:
            raise
        print(f"umodel {args.command}: failed: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - the one place a traceback is turned off
        if debug:
            raise
        extra = _missing_extra(exc)
        if extra is not None:
            print(f"umodel {args.command}: failed: this needs the Python package "
                  f"'{extra[0]}': pip install 'umodel[{extra[1]}]' (in a clone of the "
                  f"repository: pip install '.[{extra[1]}]')", file=sys.stderr)
            return 1
        where = "".join(f"{n[len('umodel: '):]}; " for n in getattr(exc, "__notes__", ())
                        if isinstance(n, str) and n.startswith("umodel: "))
        print(f"umodel {args.command}: failed: {type(exc).__name__}: {exc} "
              f"({where}run with --debug for the traceback)", file=sys.stderr)
        return 1


#: optional dependencies (import name) and the extra of pyproject.toml that installs each
_EXTRAS = {"pyarrow": "sweep", "pandas": "sweep", "dask": "sweep", "distributed": "sweep",
           "serial": "realtime", "control": "bench", "padasip": "bench"}


def _missing_extra(exc: BaseException):
    """``(package, extra)`` when ``exc`` is a missing optional dependency, else None."""
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        top = exc.name.split(".")[0]
        if top in _EXTRAS:
            return top, _EXTRAS[top]
    return None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
