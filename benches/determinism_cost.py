"""Cost of the deterministic reductions (issue 17, item 5): times the routes whose
reductions changed, for whichever shrs build this Python imports, one line of JSON.

To compare two builds in one run (the machine is shared: only ratios of one run mean
anything), give the folders that hold each build's ``shrs`` package; the builds take turns,
one round each, in fresh processes, and the ratios after/before are printed:

    python benches/determinism_cost.py --compare BEFORE_DIR AFTER_DIR --rounds 5

Without ``--compare`` it times the ``shrs`` this Python imports.

Each case is timed warm (one untimed call first), median of ``--rounds`` calls, on the
pool's default size (``SHRS_NUM_THREADS`` or one per core).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

import shrs


def cloud(n, seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    r = 1 + 0.2 * v[:, 0] ** 2 + 0.1 * v[:, 1] * v[:, 2] + 0.02 * np.sin(9 * v[:, 2])
    return v * r[:, None]


def cases():
    big, mid, few = cloud(163_842, 1), cloud(20_000, 2), cloud(2_000, 3)
    theta = np.arccos(np.clip(big[:, 2] / np.linalg.norm(big, axis=1), -1, 1))
    phi = np.arctan2(big[:, 1], big[:, 0])
    values = np.ascontiguousarray(np.linalg.norm(big, axis=1)[:, None])
    return {
        # The exact batched adjoint's moments (lmax 10 -> degree 20).
        "gram-moments lmax 10, 20,000 pts": lambda: shrs.fit(mid, 10, nu=1e-4, solver="gram-moments"),
        # The fast adjoint: spread + torus, at degree 120 for the moments.
        "pcg lmax 60, 163,842 pts": lambda: shrs.fit(big, 60, nu=5e-5, solver="pcg"),
        "adjoint lmax 100, 163,842 pts": lambda: shrs._core.adjoint(theta, phi, values, 100, 1e-10),
        # faer's GEMM and Cholesky.
        "normal-equations lmax 20, 20,000 pts": lambda: shrs.fit(mid, 20, nu=1e-4, solver="normal-equations"),
        "kernel-form lmax 60, 2,000 pts": lambda: shrs.fit(few, 60, nu=1e-3, solver="kernel-form"),
    }


def time_here(rounds):
    out = {"threads": shrs.get_num_threads()}
    for name, run in cases().items():
        run()
        times = []
        for _ in range(rounds):
            start = time.perf_counter()
            run()
            times.append(time.perf_counter() - start)
        out[name] = float(np.median(times))
    return out


def compare(before, after, rounds):
    runs = {"before": [], "after": []}
    for _ in range(rounds):
        for label, path in (("before", before), ("after", after)):
            env = dict(os.environ, PYTHONPATH=os.path.abspath(path))
            done = subprocess.run([sys.executable, __file__, "--rounds", "1"], env=env, check=True, capture_output=True, text=True)
            runs[label].append(json.loads(done.stdout))
    names = [k for k in runs["before"][0] if k != "threads"]
    out = {"threads": runs["after"][0]["threads"], "rounds": rounds}
    for name in names:
        b = float(np.median([r[name] for r in runs["before"]]))
        a = float(np.median([r[name] for r in runs["after"]]))
        out[name] = {"before_s": round(b, 4), "after_s": round(a, 4), "ratio": round(a / b, 3)}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--compare", nargs=2, metavar=("BEFORE_DIR", "AFTER_DIR"))
    args = parser.parse_args()
    if args.compare:
        print(json.dumps(compare(*args.compare, args.rounds), indent=1))
    else:
        print(json.dumps(time_here(args.rounds)))


if __name__ == "__main__":
    main()
