"""Where a first use's compile time goes: each kernel's share, from an empty cache.

    UMODEL_CACHE_DIR=$(mktemp -d) python benchmarks/compile_profile.py
    UMODEL_CACHE_DIR=$(mktemp -d) python benchmarks/compile_profile.py closed_loop --json

Compiles the entry points named (default: ``imc_step``, the controller step) through
:func:`umodel.fast.prepare.prepare`, as a command's first use does, and reads numba's
compile events (``numba.core.event``): for each kernel the seconds from the start to the
end of its compile, which include the kernels it calls (numba compiles a callee while
typing its caller) and the final optimisation and code generation of the whole library
the kernel links. ``llvm_s`` is the time spent in LLVM (optimisation and machine code),
``cpu_s`` the process CPU time of the whole compile. Run it with an empty
``UMODEL_CACHE_DIR``: from a filled cache it measures a load.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import sys
import time
from collections import defaultdict


def profile(names):
    from numba.core import event
    prepare = importlib.import_module("umodel.fast.prepare")
    with contextlib.ExitStack() as stack:
        comp = stack.enter_context(event.install_recorder("numba:compile"))
        llvm = stack.enter_context(event.install_recorder("numba:llvm_lock"))
        t0 = time.process_time()
        prepare.prepare(list(names))
        cpu = time.process_time() - t0
    starts, spans = {}, defaultdict(float)
    for ts, ev in comp.buffer:
        disp = ev.data.get("dispatcher")
        name = getattr(getattr(disp, "py_func", None), "__qualname__", None)
        if name is None or name.startswith("ol_") or "<locals>" in name:
            continue
        key = (id(disp), str(ev.data.get("args")))
        if ev.is_start:
            starts[key] = ts
        elif key in starts:
            spans[name] += ts - starts.pop(key)
    llvm_s, start = 0.0, None
    for ts, ev in llvm.buffer:
        if ev.is_start:
            start = ts
        elif start is not None:
            llvm_s, start = llvm_s + ts - start, None
    return {"cpu_s": cpu, "llvm_s": llvm_s,
            "kernels": dict(sorted(spans.items(), key=lambda kv: -kv[1]))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("names", nargs="*", default=["imc_step"],
                    help="entry points of umodel.fast.prepare (default: imc_step)")
    ap.add_argument("--json", action="store_true", help="print JSON")
    a = ap.parse_args(argv)
    out = profile(a.names)
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"compile: {out['cpu_s']:.1f} s CPU, of which {out['llvm_s']:.1f} s in LLVM")
    print("| kernel | seconds, callees included |\n|---|---|")
    for k, v in out["kernels"].items():
        if v >= 0.1:
            print(f"| `{k}` | {v:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
