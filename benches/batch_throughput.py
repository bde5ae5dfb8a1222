"""Batch throughput: meshes per second of `shrs.run_batch` locally and on a 2-worker Dask LocalCluster.

    python benches/batch_throughput.py [--meshes 200] [--lmax 20] [--repeats 1]

Generates N bumpy closed meshes of 5,002 vertices (a 50 × 100 UV sphere with random
radial bumps) as PLY files in a temporary folder, then times the same batch (load, fit,
write the .npz fit, the sidecar and both tables; no remesh) four ways, one after another
in this one run so the ratios are comparable:

- in-process: one mesh at a time, each fit on all Rust threads;
- a local process pool of 2 workers, one Rust thread each;
- a Dask LocalCluster of 2 single-threaded worker processes (started before the clock);
- fit_many over the same meshes already in memory, in-process (no file I/O).

Prints a Markdown table; docs/benchmarks.md records one run.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

import shrs
from shrs.batch import run_batch


def make_meshes(folder: Path, count: int, seed: int = 0):
    unit, faces = shrs.uv_sphere(50, 100)
    rng = np.random.default_rng(seed)
    meshes = []
    for i in range(count):
        x, y, z = unit.T
        a = rng.normal(scale=0.08, size=6)
        radius = 1 + a[0] * x * y + a[1] * (3 * z**2 - 1) + a[2] * x**3 + a[3] * np.sin(4 * y) * z + 0.02 * a[4] * np.cos(9 * x)
        mesh = trimesh.Trimesh(unit * radius[:, None] * [1.3, 1.0, 0.85], faces, process=False)
        mesh.export(folder / f"mesh_{i:04d}.ply")
        meshes.append(mesh)
    return meshes


def timed(label, work, count, rows):
    start = time.perf_counter()
    outcome = work()
    seconds = time.perf_counter() - start
    rows.append((label, seconds, count / seconds))
    print(f"{label}: {seconds:.2f} s, {count / seconds:.1f} meshes/s", flush=True)
    return outcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=int, default=200)
    parser.add_argument("--lmax", type=int, default=20)
    parser.add_argument("--nu", type=float, default=1e-4)
    args = parser.parse_args()
    from distributed import Client, LocalCluster

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "in"
        folder.mkdir()
        meshes = make_meshes(folder, args.meshes)
        common = dict(lmax=args.lmax, nu=args.nu, progress=False, table="csv", force=True)
        summary = timed("run_batch, in-process (Rust threads on all cores)",
                        lambda: run_batch([folder], Path(tmp) / "a", **common), args.meshes, rows)
        assert summary.fitted == args.meshes
        summary = timed("run_batch, workers=2 (process pool, pool start included)",
                        lambda: run_batch([folder], Path(tmp) / "b", workers=2, **common), args.meshes, rows)
        assert summary.fitted == args.meshes
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
                Client(cluster) as client:
            client.run(lambda: __import__("shrs").set_num_threads(1))
            run_batch([folder], Path(tmp) / "warm", executor=client, **dict(common, lmax=2))  # import shrs on workers
            summary = timed("run_batch, Dask LocalCluster, 2 workers x 1 thread",
                            lambda: run_batch([folder], Path(tmp) / "c", executor=client, **common), args.meshes, rows)
            assert summary.fitted == args.meshes
        timed("fit_many over in-memory meshes, in-process",
              lambda: sum(r.ok for r in shrs.fit_many(meshes, args.lmax, args.nu, progress=False)), args.meshes, rows)
    print()
    print(f"{args.meshes} meshes of 5,002 vertices, lmax {args.lmax}, nu {args.nu:g}; "
          f"{os.cpu_count()} cores, Python {platform.python_version()}, shrs {shrs.__version__}")
    print()
    print("| route | wall time | meshes/s | vs in-process |")
    print("|---|---|---|---|")
    base = rows[0][1]
    for label, seconds, rate in rows:
        print(f"| {label} | {seconds:.1f} s | {rate:.1f} | {base / seconds:.2f}x |")


if __name__ == "__main__":
    main()
