"""Where numba caches umodel's compiled code, and what its cache entries are keyed on.

It goes under one user cache folder, :func:`user_cache_root`: ``$UMODEL_CACHE_DIR``, or
``$XDG_CACHE_HOME/umodel``, or ``~/.cache/umodel``. numba's compiled code goes to its
``numba`` subfolder (:func:`numba_cache`), unless ``$NUMBA_CACHE_DIR`` is set, which wins.

Why not numba's default, a ``__pycache__`` folder beside each source file: in an
installed package that is inside ``site-packages``, in files pip knows nothing about.
``pip uninstall`` (and the reinstall of ``pip install -e .`` over ``pip install .``) then
leaves a folder ``site-packages/umodel`` holding only those files, an empty namespace
package that hides the new install (``ImportError: cannot import name '__version__'``).
"""

from __future__ import annotations

import functools
import hashlib
import os
from contextlib import contextmanager
from pathlib import Path

__all__ = ["user_cache_root", "numba_cache_dir", "numba_cache", "kernel_opt", "KERNEL_OPT",
           "install_kernel_locator", "sources_stamp"]

#: LLVM optimisation level at which umodel compiles its kernels (numba's ``NUMBA_OPT``,
#: whose default is 3). Level 1 compiles a cold start about 15% faster with the same
#: step cost and the same numbers (docs/performance.md, "Compile time",
#: ``benchmarks/fast_path.py --opt 3 2 1 0``); level 0 is not used: numba cannot cache
#: the kernels it gives ("uses dynamic globals") and their step is 15 times slower.
KERNEL_OPT = 1


def user_cache_root() -> Path:
    """``$UMODEL_CACHE_DIR``, else ``$XDG_CACHE_HOME/umodel``, else ``~/.cache/umodel``."""
    env = os.environ.get("UMODEL_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "umodel"


def numba_cache_dir() -> Path:
    """The folder of numba's cache of umodel's kernels (when ``$NUMBA_CACHE_DIR`` is not
    set)."""
    return user_cache_root() / "numba"


@contextmanager
def numba_cache():
    """Functions decorated with ``cache=True`` inside this block cache in
    :func:`numba_cache_dir` (numba fixes a function's cache folder when it is decorated);
    numba's setting is restored after it, so that other code's functions are not moved.
    ``$NUMBA_CACHE_DIR`` set by the user wins; without numba, nothing happens. A folder
    that cannot be created makes numba fall back to its default."""
    try:
        from numba.core import config
    except ImportError:                     # the kernels then run as plain Python
        yield
        return
    if config.CACHE_DIR:                    # the user's (or an outer block's) choice
        yield
        return
    old = config.CACHE_DIR
    config.CACHE_DIR = str(numba_cache_dir())
    try:
        yield
    finally:
        config.CACHE_DIR = old


@contextmanager
def kernel_opt():
    """Kernels compiled inside this block are optimised at :data:`KERNEL_OPT`; numba's
    setting is restored after it, so that other code's functions keep theirs.
    ``$NUMBA_OPT`` set by the user wins; without numba, nothing happens.

    numba's disk cache does not record the level: a kernel cached at one level is
    loaded as it is at another (the numbers are the same at every level, tested).
    """
    try:
        from numba.core import config
    except ImportError:                     # the kernels then run as plain Python
        yield
        return
    if os.environ.get("NUMBA_OPT"):
        yield
        return
    old = config.OPT
    config.OPT = type(old)(KERNEL_OPT)      # numba's _OptLevel, an int subclass
    try:
        yield
    finally:
        config.OPT = old


@functools.lru_cache(maxsize=None)
def _file_digest(path: str, mtime: float, size: int) -> bytes:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).digest()


def sources_stamp(paths) -> str:
    """A digest of the contents of all ``paths`` (each file read again only when its
    modification time or size changed)."""
    h = hashlib.sha256()
    for path in paths:
        st = os.stat(path)
        h.update(os.path.basename(path).encode())
        h.update(_file_digest(path, st.st_mtime, st.st_size))
    return h.hexdigest()


def install_kernel_locator(folder, files, depends=()) -> None:
    """Make numba cache the functions of ``folder/files`` in :func:`numba_cache_dir`
    (or ``$NUMBA_CACHE_DIR``), keyed on the contents of all those files together, and of
    the files ``depends`` (paths) whose compiled functions they call.

    numba keys a cached function on its own source file, but its cached code includes
    the code of every compiled function it calls and the value of every global constant
    it reads, which may come from other files: with the kernels split over several
    modules, an edit of one would leave its callers' cached code stale. This locator
    (numba's ``UserProvidedCacheLocator`` with another source stamp, placed first in
    numba's list of locators) claims only the functions of those files, so other code
    is cached as numba would. Installing it twice does nothing; without numba, nothing
    happens."""
    try:
        from numba.core import caching, config
    except ImportError:                     # the kernels then run as plain Python
        return
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")
    base = (getattr(caching, "UserProvidedCacheLocator", None)
            or getattr(caching, "_UserProvidedCacheLocator"))
    folder = os.path.abspath(str(folder))
    names = frozenset(files)
    if any(getattr(c, "umodel_folder", None) == folder for c in impl._locator_classes):
        return
    paths = tuple(os.path.join(folder, f) for f in sorted(names)) + tuple(
        os.path.abspath(str(d)) for d in depends)

    class KernelLocator(base):
        umodel_folder = folder
        umodel_paths = paths

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            root = config.CACHE_DIR or str(numba_cache_dir())
            self._cache_path = os.path.join(root, self.get_suitable_cache_subpath(py_file))

        @classmethod
        def from_function(cls, py_func, py_file):
            path = os.path.abspath(py_file)
            if os.path.dirname(path) != folder or os.path.basename(path) not in names:
                return None
            # the source-file mixin's constructor (numba's own ignores CACHE_DIR unset)
            return super(base, cls).from_function(py_func, py_file)

        def get_source_stamp(self):
            return sources_stamp(paths)

    impl._locator_classes.insert(0, KernelLocator)
