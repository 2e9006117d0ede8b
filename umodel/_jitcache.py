"""Where numba caches umodel's compiled code, and where the generated kernels live.

Both go under one user cache folder, :func:`user_cache_root`: ``$UMODEL_CACHE_DIR``, or
``$XDG_CACHE_HOME/umodel``, or ``~/.cache/umodel``. numba's compiled code goes to its
``numba`` subfolder (:func:`numba_cache`), unless ``$NUMBA_CACHE_DIR`` is set, which wins.

Why not numba's default, a ``__pycache__`` folder beside each source file: in an
installed package that is inside ``site-packages``, in files pip knows nothing about.
``pip uninstall`` (and the reinstall of ``pip install -e .`` over ``pip install .``) then
leaves a folder ``site-packages/umodel`` holding only those files, an empty namespace
package that hides the new install (``ImportError: cannot import name '__version__'``).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

__all__ = ["user_cache_root", "numba_cache_dir", "numba_cache", "kernel_opt", "KERNEL_OPT"]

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
