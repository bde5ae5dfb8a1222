"""The conjugate-gradient route against shrs' direct routes and the peers, in one run.

Run from the repository root after ``pip install .[bench]``:

    env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python benches/pcg_routes.py [--skip-slow]

For each of issue #4's fit cases it times ``solver="pcg"``, the direct route ``"auto"``
took before the CG route existed (``gram-moments`` for many points, ``kernel-form`` for
n ≤ k), the numpy normal equations and ducc0's unregularised LSMR fit, checks that every
exact method agrees with the CG coefficients (1e-9 relative; ducc0 1e-7 against shrs'
ν = 0 fit), and prints a markdown table with CG's iterations. ``--skip-slow`` leaves out
the direct routes and numpy where one run takes more than about 20 s here.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import compare as C  # noqa: E402
import shrs  # noqa: E402

ROWS = []


def timed(fn, repeat=3):
    return C.median_time(fn, repeat=repeat, budget=10.0)


def row(case, method, seconds, note=""):
    ROWS.append((case, method, seconds, note))
    print(f"  {method:<34} {seconds:9.3f} s  {note}", flush=True)


def compare_routes(case, fit, direct, numpy_run=None, ducc_data=None, slow=False, skip_slow=False):
    """`fit(solver)` returns an SHFit; `direct` names the old best route."""
    print(case, flush=True)
    t_pcg, result = timed(lambda: fit("pcg"))
    info = result.solver_info
    row(case, "shrs pcg", t_pcg, f"{info['iterations']} iterations, error bound {info['error_bound']:.1e}")
    reference = result.coefficients
    scale = np.abs(reference).max()
    times = {"pcg": t_pcg}
    if not (slow and skip_slow):
        t, other = timed(lambda: fit(direct), repeat=1)
        diff = np.abs(other.coefficients - reference).max() / scale
        row(case, f"shrs {direct}", t, f"difference {diff:.1e}" + ("" if diff <= 1e-9 else " DISAGREES"))
        times[direct] = t
        if numpy_run is not None:
            t, x = timed(numpy_run, repeat=1)
            diff = np.abs(x - reference).max() / scale
            row(case, "numpy normal equations", t, f"difference {diff:.1e}" + ("" if diff <= 1e-9 else " DISAGREES"))
            times["numpy"] = t
    if ducc_data is not None and C.ducc0 is not None:
        th, ph, radii, lmax, plain = ducc_data
        t, (x, istop, iterations) = timed(lambda: C.ducc_fit(th, ph, radii, lmax))
        diff = np.abs(x - plain.coefficients).max() / np.abs(plain.coefficients).max()
        row(case, "ducc0 LSMR (ν = 0)", t, f"{iterations} iterations, istop {istop}, difference to shrs ν = 0 {diff:.1e}")
        times["ducc0"] = t
    return times, result


def directions_case(level, lmax, nu, direct, numpy_peer, slow, skip_slow, ducc_peer=True):
    theta, phi = C.irregular_directions(level)
    points = C.points_of(theta, phi)

    def fit(solver, nu=nu):
        return C.shrs_fit(points, lmax, nu, solver=solver)

    probe = fit("pcg")
    th, ph, radii = probe.theta, probe.phi, probe.radii
    numpy_run = (lambda: C.numpy_fit(th, ph, radii, lmax, nu)) if numpy_peer else None
    case = f"fit ν = {nu:g}, lmax {lmax}, {len(theta):,} irregular directions"
    ducc_data = None
    if ducc_peer:
        plain = fit("pcg", 0.0) if nu > 0 else probe
        ducc_data = (th, ph, radii, lmax, plain)
    return compare_routes(case, fit, direct, numpy_run, ducc_data, slow, skip_slow)


def mesh_case(name, lmax, nu, direct, slow, skip_slow, mesh=None):
    mesh = mesh if mesh is not None else shrs.load(C.MESHES / name)

    def fit(solver):
        return shrs.fit(mesh, lmax, nu=nu, star_check="ignore", solver=solver)

    probe = fit("pcg")
    th, ph, radii = probe.theta, probe.phi, probe.radii
    case = f"fit lmax {lmax}, ν {nu:g}, {name} ({len(radii):,})"
    return compare_routes(case, fit, direct, lambda: C.numpy_fit(th, ph, radii, lmax, nu), None, slow, skip_slow)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-slow", action="store_true")
    args = parser.parse_args()
    shrs.set_num_threads(C.THREADS)
    load = os.getloadavg()
    print(f"load average at start {load[0]:.1f}", flush=True)
    s = args.skip_slow
    big, _ = directions_case(7, 60, 0.0, "gram-moments", False, False, s)
    mid, _ = directions_case(6, 100, 5e-5, "gram-moments", False, True, s)
    # ν = 0 is ill-posed at n ≈ k (ducc0 does not converge there; see fast-fits.md).
    square, _ = directions_case(5, 100, 5e-5, "kernel-form", True, True, s, ducc_peer=False)
    man, _ = mesh_case("vhacd__mannequin.off", 60, 5e-5, "gram-moments", False, s)
    bunny, _ = mesh_case("igltut__bunny.off", 100, 5e-5, "kernel-form", False, s)
    igea, _ = mesh_case("derived__igea.ply", 60, 5e-5, "gram-moments", True, s)
    import trimesh

    mesh = shrs.load(C.MESHES / "derived__igea.ply")
    v, f = trimesh.remesh.subdivide(mesh.vertices, mesh.faces)
    fine, _ = mesh_case("igea subdivided", 60, 5e-5, "gram-moments", True, True, trimesh.Trimesh(v, f, process=False))
    end = os.getloadavg()
    print(f"\nload average at end {end[0]:.1f}\n")

    def ratio(a, b):
        return a / b if a and b else float("nan")

    print("| case | method | seconds | note |\n|---|---|---|---|")
    for case, method, seconds, note in ROWS:
        print(f"| {case} | {method} | {seconds:.3f} | {note} |")
    print("\n| target | measured |\n|---|---|")
    print(f"| ν = 0, lmax 60, 163,842: ≤ 2× ducc0 | {ratio(big['pcg'], big.get('ducc0')):.1f}× ducc0 |")
    print(f"| ν = 5e-5, lmax 100, 40,962: ≤ 3× ducc0 (ν = 0) | {ratio(mid['pcg'], mid.get('ducc0')):.1f}× ducc0 |")
    print(f"| n ≈ k, lmax 100: ≥ 20× numpy | {ratio(square.get('numpy'), square['pcg']):.1f}× |")
    print(f"| mannequin lmax 60: ≥ 10× numpy | {ratio(man.get('numpy'), man['pcg']):.1f}× |")
    print(f"| bunny lmax 100: ≥ 10× numpy | {ratio(bunny.get('numpy'), bunny['pcg']):.1f}× |")
    print(f"| igea lmax 60: ≥ 50× numpy | {ratio(igea.get('numpy'), igea['pcg']):.1f}× |")
    print(f"| igea subdivided: ≤ 2.5× the 134k time | {ratio(fine['pcg'], igea['pcg']):.2f}× |")
    for name, t in [("n ≈ k", square), ("40,962 lmax 100", mid), ("163,842 lmax 60", big), ("mannequin", man), ("bunny", bunny), ("igea", igea), ("igea subdivided", fine)]:
        others = {k: v for k, v in t.items() if k not in ("pcg", "numpy", "ducc0")}
        for k, v in others.items():
            print(f"| {name}: pcg vs {k} | {ratio(v, t['pcg']):.1f}× faster |")


if __name__ == "__main__":
    main()
