"""The cost of a call from Python with the state as flat arrays or as a tuple of arrays.

    PYTHONPATH=$PWD python benchmarks/record_call.py [--blocks 59]

The compiled controller keeps its state in two flat arrays (``umodel.fast.record``);
the alternative, one array per block in a ``namedtuple``, makes every call from Python
type and unbox each array. Both functions here read four numbers and return; the time
per call (best of five) is the price of the state's shape alone.
"""

from __future__ import annotations

import argparse
import time
from collections import namedtuple

import numpy as np
from numba import njit


def _best(f, args, n):
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            f(*args)
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", type=int, default=57,
                    help="blocks of the record (umodel.fast.record: 57)")
    a = ap.parse_args(argv)
    rec_t = namedtuple("Rec", [f"b{i}" for i in range(a.blocks)])

    @njit
    def flat(S, I, y, r):
        return S[0] + I[0] + y[0] + r[0]

    @njit
    def record(R, y, r):
        return R[0][0] + R[-1][0] + y[0] + r[0]

    S, I, y, r = np.zeros(400), np.zeros(120, np.int64), np.zeros(2), np.zeros(2)
    R = rec_t(*[np.zeros(4) for _ in range(a.blocks)])
    flat(S, I, y, r)
    record(R, y, r)
    print(f"flat arrays S, I, y, r:            {_best(flat, (S, I, y, r), 100000):.2f} us a call")
    print(f"namedtuple of {a.blocks} arrays, y, r: "
          f"{_best(record, (R, y, r), 10000):.2f} us a call")


if __name__ == "__main__":
    main()
