"""Helpers shared by sub-commands: JSON output, logs, human summaries."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from pathlib import Path


from ..errors import ConfigError
from ..simulation.export import to_jsonable

__all__ = ["to_jsonable", "print_json", "write_log", "LOG_FORMATS", "check_output_path",
           "replaced_atomically"]

LOG_FORMATS = (".csv", ".parquet", ".mat", ".npz", ".json")


def print_json(obj, stream=None):
    stream = stream or sys.stdout
    stream.write(json.dumps(to_jsonable(obj), allow_nan=False) + "\n")
    stream.flush()


def check_output_path(path: str, option: str, suffixes=None):
    """Refuse an output path whose folder does not exist, whose format is unknown, or
    that cannot be written; nothing at ``path`` or beside it is changed.

    Output files are written to a temporary file of their own in the same folder and
    renamed over ``path`` when complete (:func:`replaced_atomically`): an existing file
    is either left as it was or replaced whole.
    """
    p = Path(path)
    if not str(path):
        raise ConfigError(option, "expected a file name, got ''")
    if not p.parent.exists():
        raise ConfigError(option, f"folder {str(p.parent)!r} does not exist")
    if suffixes and p.suffix.lower() not in suffixes:
        raise ConfigError(option, f"expected a file ending in one of {', '.join(suffixes)}, "
                                  f"got {p.name!r}")
    if p.is_dir():
        raise ConfigError(option, f"{str(p)!r} is a folder")
    if p.exists() and not p.is_file():
        raise ConfigError(option, f"{str(p)!r} exists and is not a regular file")
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(option, f"cannot write {str(p)!r} (permission denied)")
    try:     # a probe of this process's own, never a name a user's file could have
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=p.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(option, f"cannot write in {str(p.parent)!r}: {exc.strerror or exc}")
    return p


@contextlib.contextmanager
def replaced_atomically(path: str | Path):
    """Yield a temporary path in ``path``'s folder (same file ending) to write to; when
    the block ends normally it is renamed over ``path``, else removed. So an existing
    ``path`` is replaced whole or not at all, and no other file is touched."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=p.suffix, dir=p.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()


def enter_realtime(command: str, rt_priority: int | None):
    """Prepare a real-time process: tight timer slack, ``SCHED_FIFO`` at ``rt_priority``
    if asked (a warning, not an error, where the system refuses), and SIGTERM raised as
    KeyboardInterrupt so that the safe state and the log's close run. Returns the old
    SIGTERM handler, to be restored by the caller."""
    import signal

    from ..realtime import request_realtime_priority, tighten_timer_slack
    tighten_timer_slack()
    if rt_priority is not None:
        if not 1 <= rt_priority <= 99:
            raise ConfigError("--rt-priority", f"expected 1-99, got {rt_priority}")
        why = request_realtime_priority(rt_priority)
        if why:
            print(f"umodel {command}: warning: no real-time priority ({why}); "
                  f"running under the normal scheduler", file=sys.stderr)

    return signal.signal(signal.SIGTERM, raise_keyboard_interrupt)


def raise_keyboard_interrupt(signum, frame):
    """A SIGTERM handler: stop the way Ctrl-C does (KeyboardInterrupt)."""
    raise KeyboardInterrupt


def write_log(result, path: str | Path):
    """Write the sampled signals of a run; the format follows the file ending
    (:func:`umodel.simulation.export.save`)."""
    from ..simulation.export import save
    save(result, path)
