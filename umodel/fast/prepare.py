"""Compile (or load from the disk cache) only the kernels a run needs, saying so.

Each entry point has one explicit signature (the array types every caller in umodel
passes), so :func:`prepare` knows before compiling whether numba's disk cache holds it
(:func:`is_cached`). A kernel that must be compiled is announced with one line,
"compiling the controller kernels once, about N s" (the receding horizon's kernel or the
PID loop's, compiled alone, are named as such), and, on a terminal, an elapsed-time
counter until it is done; a cached start prints nothing.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from .._jitcache import kernel_opt

__all__ = ["prepare", "is_cached", "compile_lock", "SIGNATURES", "COMPILE_ESTIMATE_S"]

#: about how long each entry point takes to compile on the 2-core VM of
#: docs/performance.md (a first use with an empty cache, ``benchmarks/fast_path.py
#: --cold``); the loops call the controller step (:data:`NEEDS`), compiled on its own,
#: so their own share is small
COMPILE_ESTIMATE_S = {"closed_loop": 4, "imc_step": 10, "solve_s": 13, "pid_loop": 4,
                      "horizon_s": 14}

#: entry points that a second process may compile while this one compiles the others
#: (with two CPUs or more): the inverse is called through its address, so nothing of it
#: is compiled into the step or the loops, and the two halves of a cold start are
#: independent; this process then loads it from the disk cache
SIDE = ("solve_s",)

#: how long this process waits for the helper after its own half (a helper that takes
#: longer is stopped and this process compiles the inverse itself)
HELPER_TIMEOUT_S = 600


def _signatures():
    from numba import types as T
    f1, f2, f3 = (T.Array(T.float64, k, "C") for k in (1, 2, 3))
    i1, i2 = (T.Array(T.int64, k, "C") for k in (1, 2))
    i8, f8, b1 = T.int64, T.float64, T.boolean
    step = T.FunctionType(i8(f1, i1, f1, f1, i8))  # imc_step, called through its address
    from .newton import solve_signature
    return {
        "solve_s": solve_signature(),
        "horizon_s": solve_signature(),      # the inverse and the plan (fast/horizon.py)
        "imc_step": (f1, i1, f1, f1, i8),
        "closed_loop": (step, i8, f1, i1, f1, i1, f2, f2, i8, f8, b1, f2, f2, f2, f2, f2, f2, f1,
                        f2, i2, f3, f2),
        "pid_loop": (f1, f8, f1, i1, f1, f1, f2, f2, i8, f8, f2, f2, f2),
    }


SIGNATURES: dict = {}

#: the entry points each one calls at run time (the loop takes the controller step, and
#: the step the inverse, through an address, so each is compiled, or loaded, on its own)
NEEDS = {"imc_step": ("solve_s",), "closed_loop": ("solve_s", "imc_step")}


def _with_needs(names):
    out = []
    for n in names:
        for k in NEEDS.get(n, ()) + (n,):
            if k not in out:
                out.append(k)
    return out


def _dispatcher(name):
    if name == "pid_loop":
        from .pid_kernels import pid_loop
        return pid_loop
    if name == "solve_s":
        from .newton import solve_s
        return solve_s
    if name == "horizon_s":
        from .horizon import horizon_solve_s
        return horizon_solve_s
    from . import kernels
    return getattr(kernels, name)


def is_cached(name: str) -> bool:
    """Whether numba's disk cache (or this process) already holds the entry point
    ``name`` for its signature (:data:`SIGNATURES`)."""
    disp = _dispatcher(name)
    if not hasattr(disp, "compile"):          # NUMBA_DISABLE_JIT=1: plain Python
        return True
    if not SIGNATURES:
        SIGNATURES.update(_signatures())
    return holds(disp, SIGNATURES[name])


def holds(disp, sig) -> bool:
    """Whether this process or numba's disk cache holds the dispatcher ``disp`` compiled
    for the signature ``sig``."""
    if tuple(sig) in disp.overloads:
        return True
    cache = getattr(disp, "_cache", None)
    try:
        key = cache._index_key(sig, disp.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - numba internals moved: assume a compile
        return False


def compile_entry(name: str):
    """The compiled entry point ``name`` for its signature (from the cache if there)."""
    disp = _dispatcher(name)
    if not hasattr(disp, "compile"):
        return disp
    if not SIGNATURES:
        SIGNATURES.update(_signatures())
    with kernel_opt():
        return disp.compile(SIGNATURES[name])


def prepare(names, notify=None, stream=None) -> float:
    """Compile or load the entry points ``names``; returns the seconds spent compiling.

    When one of them is not in the disk cache, ``notify`` (if given) gets the line
    "compiling the controller kernels once, about N s" (or the horizon's or the PID
    loop's kernel, when that is all there is to compile), and a terminal ``stream``
    (stderr by default) shows the seconds elapsed until it is done. The compile holds
    :func:`compile_lock`: a process that finds another compiling waits (and says so),
    then loads what that one compiled.
    """
    names = _with_needs(names)
    todo = [n for n in names if not is_cached(n)]
    if not todo:
        return _prepare(names, todo, notify, stream)
    with compile_lock(notify):
        # another process may have compiled them while this one waited
        return _prepare(names, [n for n in todo if not is_cached(n)], notify, stream)


def _prepare(names, todo, notify, stream) -> float:
    if not todo:
        for n in names:
            compile_entry(n)
        return 0.0
    stream = sys.stderr if stream is None else stream
    side = [n for n in todo if n in SIDE] if len(todo) > 1 and _cpus() > 1 else []
    # the estimate: the longer of the two halves when a second process takes the inverse
    about = max(sum(COMPILE_ESTIMATE_S.get(n, 10) for n in side),
                sum(COMPILE_ESTIMATE_S.get(n, 10) for n in todo if n not in side))
    if notify:
        what = {("horizon_s",): "the receding horizon's kernel",
                ("pid_loop",): "the PID loop's kernel"}.get(tuple(todo),
                                                             "the controller kernels")
        notify(f"compiling {what} once, about {about} s (cached for later runs)")
    ticker = _Ticker(stream, about) if notify and _isatty(stream) else None
    t0 = time.perf_counter()
    helper = _start_helper(side) if side else None
    try:
        for n in names:
            if helper is None or n not in side:
                compile_entry(n)
        if helper is not None:
            try:
                helper.wait(timeout=HELPER_TIMEOUT_S)
            except subprocess.TimeoutExpired:   # stuck: this process compiles it below
                helper.kill()
                helper.wait()
        for n in side:        # loaded from the cache the helper filled (else compiled)
            compile_entry(n)
    finally:
        if helper is not None and helper.poll() is None:   # interrupted
            helper.kill()
            helper.wait()
        if ticker:
            ticker.stop()
    return time.perf_counter() - t0


_LOCK_DEPTH = threading.local()


@contextmanager
def compile_lock(notify=None):
    """Hold the kernel cache's compile lock (``umodel-compile.lock`` in numba's cache
    folder of the kernels) while compiling into it: of several processes that start at
    once with an empty cache (a sweep's workers, test processes, two terminals), one
    compiles and the others wait and then load its kernels, instead of each compiling
    the same ones on the same cores. The lock is the operating system's (``flock``): a
    process that ends, killed or not, releases it. A process that has to wait says so
    through ``notify``. Nested use in one thread holds it once; where the folder or
    ``fcntl`` is missing, nothing is locked."""
    depth = getattr(_LOCK_DEPTH, "n", 0)
    if depth or os.environ.get("UMODEL_COMPILE_LOCK") == "held":
        # nested, or a helper process (_start_helper) whose parent holds it
        _LOCK_DEPTH.n = depth + 1
        try:
            yield
        finally:
            _LOCK_DEPTH.n -= 1
        return
    fh = None
    try:
        import fcntl
        from .._jitcache import numba_cache_dir
        folder = Path(_CACHE_DIR or os.environ.get("NUMBA_CACHE_DIR") or numba_cache_dir())
        folder.mkdir(parents=True, exist_ok=True)
        fh = open(folder / "umodel-compile.lock", "a")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if notify:
                notify("waiting for another umodel process that is compiling the kernels "
                       "into the same cache")
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
    except (ImportError, OSError):
        if fh is not None:
            fh.close()
        fh = None
    except BaseException:                # Ctrl-C while waiting: nothing held, file closed
        if fh is not None:
            fh.close()
        raise
    _LOCK_DEPTH.n = 1
    try:
        yield
    finally:
        _LOCK_DEPTH.n = 0
        if fh is not None:
            fh.close()                   # closing the file releases the lock


#: numba's cache folder while umodel's kernels were decorated (:func:`note_cache_dir`):
#: the helper compiles into this one, whatever the environment says now
_CACHE_DIR: str | None = None


def note_cache_dir() -> None:
    """Remember numba's cache folder of the kernels (called while they are decorated,
    inside :func:`umodel._jitcache.numba_cache`)."""
    global _CACHE_DIR
    try:
        from numba.core import config
    except ImportError:                     # pragma: no cover - numba is a dependency
        return
    _CACHE_DIR = config.CACHE_DIR or None


def _cpus() -> int:
    """The CPUs this process may use; 1 when ``$UMODEL_COMPILE_HELPER`` is ``0`` (or
    ``false``, ``no``, ``off``: no second process, for a machine shared with other jobs
    or a profile of the whole compile in one process)."""
    if os.environ.get("UMODEL_COMPILE_HELPER", "").strip().lower() in ("0", "false", "no",
                                                                       "off"):
        return 1
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


_HELPER = """\
import os, sys, threading, time
root, parent = sys.argv[1], int(sys.argv[2])
if root:
    sys.path.insert(0, root)


def watch():                 # the parent gone (killed): stop, do not compile for nobody
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(1)


threading.Thread(target=watch, daemon=True).start()
from umodel.fast.prepare import compile_entry
for name in sys.argv[3:]:
    if name.startswith("solve_for:"):    # the inverse specialised on a shape p,m,deg
        from umodel.fast.newton import solve_address
        from umodel.fast.specialise import solve_for
        solve_address(solve_for(*map(int, name.split(":")[1].split(","))))
    else:
        compile_entry(name)
"""


def _umodel_root() -> str:
    """The folder holding this umodel package, for the helper's ``sys.path``; empty when
    it is a site-packages folder (already on every interpreter's path, and putting it
    first could hide the standard library behind a package of the same name)."""
    import site
    root = str(Path(__file__).resolve().parents[2])
    sites = list(site.getsitepackages()) + [site.getusersitepackages()]
    return "" if any(os.path.realpath(d) == root for d in sites) else root


def specialised_inverse_helper(p: int, m: int, deg: int):
    """A second process that compiles the inverse specialised on ``(p, m, deg)``
    (:func:`umodel.fast.specialise.solve_for`) into the disk cache while this one
    compiles the specialised step, or None: with one CPU, under ``NUMBA_DISABLE_JIT``,
    or when the cache already holds it. The caller waits for it
    (:func:`wait_helper`) and then loads the inverse from the cache."""
    from .newton import solve_signature
    from .specialise import solve_for
    disp = solve_for(p, m, deg)
    if _cpus() < 2 or not hasattr(disp, "compile") or holds(disp, solve_signature()):
        return None
    return _start_helper([f"solve_for:{int(p)},{int(m)},{int(deg)}"])


def wait_helper(helper, stop: bool = False) -> None:
    """Wait for a helper of :func:`_start_helper` (at most :data:`HELPER_TIMEOUT_S`, then
    it is stopped and this process compiles what it did not); stop it if this process
    is interrupted while waiting, or at once with ``stop``."""
    if helper is None:
        return
    try:
        if not stop:
            helper.wait(timeout=HELPER_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pass
    finally:
        if helper.poll() is None:
            helper.kill()
            helper.wait()


def _start_helper(names):
    """A second Python process that compiles the entry points ``names`` into the same
    disk cache, or None when it cannot start; whatever it does not finish, this process
    compiles itself. It runs this umodel (its folder first on ``sys.path``, and ``-P``:
    not the current folder, where a ``umodel`` or ``numba`` folder would be taken
    instead), in numba's cache folder of this process's kernels, and stops when this
    process is gone."""
    env = dict(os.environ)
    if _CACHE_DIR:
        env["NUMBA_CACHE_DIR"] = _CACHE_DIR
    env["UMODEL_COMPILE_LOCK"] = "held"      # by this process, for the helper's compiles
    try:
        return subprocess.Popen([sys.executable, "-P", "-c", _HELPER, _umodel_root(),
                                 str(os.getpid()), *names], env=env,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except (OSError, TypeError, ValueError):    # no interpreter to start (embedded)
        return None


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


class _Ticker:
    """``  compiling: 7 s of about 15 s`` rewritten in place every half second."""

    def __init__(self, stream, about):
        self.stream, self.about, self.t0 = stream, about, time.perf_counter()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._done.wait(0.5):
            s = time.perf_counter() - self.t0
            self.stream.write(f"\r  compiling: {s:.0f} s of about {self.about} s ")
            self.stream.flush()

    def stop(self):
        self._done.set()
        self._thread.join()
        s = time.perf_counter() - self.t0
        self.stream.write(f"\r  compiled in {s:.0f} s{' ' * 20}\n")
        self.stream.flush()
