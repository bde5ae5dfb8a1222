"""What users call, against the bare fit of the same points (issue 18's ratios).

Run: python benches/pipeline_speed.py [--vertices N] [--repeats R]. A bumpy sphere of about
N vertices with a polar cap cut out (a hole of about 15°) is built once; each call then runs
R times in turns, best of R, in one process so the ratios compare. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import trimesh

import shrs
from _bench_common import best_of


def holed_bumpy_sphere(n_vertices: int) -> trimesh.Trimesh:
    n_lat = max(8, int(np.sqrt(n_vertices / 2)))
    vertices, faces = shrs.uv_sphere(n_lat, 2 * n_lat)
    rng = np.random.default_rng(0)
    u = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    bumps = 0.1 * u[:, 0] * u[:, 1] + 0.05 * np.sin(3 * u[:, 2]) + 0.002 * rng.standard_normal(len(u))
    vertices = vertices * (1.0 + bumps)[:, None]
    # The hole: drop every face with a corner within 15° of the north pole.
    near_pole = u[:, 2] > np.cos(np.radians(15))
    mesh = trimesh.Trimesh(vertices, faces[~near_pole[faces].any(axis=1)], process=False)
    mesh.remove_unreferenced_vertices()
    return mesh


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vertices", type=int, default=130_000)
    parser.add_argument("--lmax", type=int, default=60)
    parser.add_argument("--nu", type=float, default=5e-5)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    mesh = holed_bumpy_sphere(args.vertices)
    points = np.asarray(mesh.vertices)
    fitted = shrs.fit(mesh, args.lmax, nu=args.nu)
    calls = {
        "shrs.fit(points) (the reference)": lambda: shrs.fit(points, args.lmax, nu=args.nu),
        "shrs.fit(mesh)": lambda: shrs.fit(mesh, args.lmax, nu=args.nu),
        'fit.remesh("icosphere", subdivisions=6)': lambda: fitted.remesh("icosphere", subdivisions=6),
        "shrs.inpaint(mesh, lmax, nu)": lambda: shrs.inpaint(mesh, args.lmax, args.nu),
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        times = {name: best_of(args.repeats, call) for name, call in calls.items()}
    base = times["shrs.fit(points) (the reference)"]
    print(f"{len(mesh.vertices)} vertices, {len(mesh.faces)} faces, lmax {args.lmax}, nu {args.nu}, "
          f"{shrs.get_num_threads()} threads, best of {args.repeats}\n")
    print("| call | time (s) | / bare fit |\n|---|---|---|")
    for name, seconds in times.items():
        print(f"| `{name}` | {seconds:.3f} | {seconds / base:.2f}× |")


if __name__ == "__main__":
    main()
