"""What polling for interrupts and the fork-aware pool cost (issue 17 items 2-4; docs/benchmarks.md).

Times a few fits whose phases are now cut into pieces with a poll between them, and a
run of small calls (each now starts a helper thread and checks the environment). Run it
with two builds alternately to compare, e.g. `python benches/runtime_overhead.py`.
"""

from __future__ import annotations

import time

import numpy as np

import shrs


def fibonacci(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    a = np.pi * (1 + 5 ** 0.5) * i
    return np.c_[1.2 * r * np.cos(a), r * np.sin(a), 0.9 * z]


def best_of(runs: int, work) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return min(times)


CASES = {
    # row assembly in column panels, then the blocked Cholesky in flop-sized chunks (k = 2,601)
    "normal-equations, 6,000 points, lmax 50": (
        lambda p=fibonacci(6000): shrs.fit(p, 50, nu=1e-6, solver="normal-equations"), 1),
    # the kernel matrix filled in groups of columns, then the blocked factorisation (n = 4,000)
    "kernel-form, 4,000 points, lmax 200": (
        lambda p=fibonacci(4000): shrs.fit(p, 200, nu=1e-4, solver="kernel-form"), 2),
    # the Gram matrix from moments in groups of orders
    "gram-moments, 4,096 points, lmax 60": (
        lambda p=fibonacci(4096): shrs.fit(p, 60, nu=1e-4, solver="gram-moments"), 2),
    # the eigendecomposition on its own thread (k = 1,681)
    "nu=gcv, 3,000 points, lmax 40": (lambda p=fibonacci(3000): shrs.fit(p, 40, nu="gcv"), 1),
    # per-call overhead: 300 small fits
    "300 fits of 400 points at lmax 4": (
        lambda p=fibonacci(400): [shrs.fit(p, 4, nu=1e-4) for _ in range(300)], 3),
}

if __name__ == "__main__":
    print("threads", shrs.get_num_threads(), "shrs at", shrs.__file__)
    for name, (work, runs) in CASES.items():
        print(f"{name}: {best_of(runs, work):.3f} s", flush=True)
