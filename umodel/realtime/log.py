"""The crash-safe CSV log of the real-time loop: one row per sample.

Rows are formatted into memory and handed to the operating system with one ``write``
call of whole rows at least every ``flush_interval`` seconds (100 ms by default), so
after the process is killed (even with SIGKILL) every flushed row is in the file and the
file is valid CSV up to its last complete row. The writer never buffers a partial row in
a place the kernel could see.

A *provisional* log (``provisional=True``) is written to a new hidden file beside its path
(``.NAME.XXXXXXXX.part``, created exclusively) until :meth:`CsvLogWriter.commit` renames
it onto the path, replacing what was there; :meth:`CsvLogWriter.discard` removes it
instead, and the path is left as it was (a run refused at start loses nothing of the
user's). :meth:`close` commits a provisional log that was neither committed nor
discarded.
"""

from __future__ import annotations

import math
import os
import tempfile
import time

__all__ = ["CsvLogWriter"]


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int):
        return str(v)
    if v is None or not math.isfinite(v):
        return "nan"
    return "%.9g" % v


class CsvLogWriter:
    """Append rows to a CSV file, flushed at least every ``flush_interval`` seconds.

    Parameters
    ----------
    path : str or Path
        Created or truncated (a provisional log: replaced at :meth:`commit`).
    columns : sequence of str
        The header.
    flush_interval : float
        Longest time a row waits in memory, seconds.
    provisional : bool
        Write beside ``path`` until :meth:`commit` (see the module docstring).
    """

    def __init__(self, path, columns, flush_interval: float = 0.1,
                 provisional: bool = False):
        self.path = str(path)
        self.columns = list(columns)
        self.flush_interval = float(flush_interval)
        if provisional:
            folder, name = os.path.split(os.path.abspath(self.path))
            self._fd, self._tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".part",
                                                   dir=folder)
            os.fchmod(self._fd, 0o644 & ~_umask())
        else:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self._tmp = None
        self._rows: list[str] = [",".join(self.columns) + "\n"]
        self._last_flush = -math.inf
        self.rows_written = 0
        self.flush()

    @property
    def committed(self) -> bool:
        """Whether the rows are at :attr:`path` (always, unless provisional)."""
        return self._tmp is None

    def commit(self) -> None:
        """Move a provisional log onto its path (replacing a file there). Idempotent."""
        if self._tmp is not None:
            self.flush()
            os.replace(self._tmp, self.path)
            self._tmp = None

    def discard(self) -> None:
        """Close and remove a provisional log that was not committed; the path is left
        untouched. A committed log is closed and kept."""
        tmp, self._tmp = self._tmp, None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if tmp is not None:
            os.unlink(tmp)

    def add(self, values) -> None:
        """Queue one row (same length as the header); flush if the interval has passed."""
        self._rows.append(",".join(_fmt(v) for v in values) + "\n")
        self.rows_written += 1
        if time.perf_counter() - self._last_flush >= self.flush_interval:
            self.flush()

    def flush(self) -> None:
        if self._fd is None:
            return
        if self._rows:
            data = "".join(self._rows).encode()
            self._rows.clear()
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
        self._last_flush = time.perf_counter()

    def close(self) -> None:
        """Flush, sync and close; a provisional log is committed first."""
        if self._fd is not None:
            self.commit()
            self.flush()
            try:
                os.fsync(self._fd)
            except OSError:
                pass
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
