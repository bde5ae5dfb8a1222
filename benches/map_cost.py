"""The spherical map's cost against the SH fits it feeds (docs/nonstar.md, "Cost").

Times, in one run and each in a fresh process:

- the near-conformal map at full size (``max_iterations=0, coarse_to_fine_above=None``):
  one sparse Cholesky solve of the whole mesh and the stereographic projection, with no
  area correction. It is the core of the cheapest map the literature offers (a harmonic
  map to the plane, as in Choi, Lam & Lui's fast spherical conformal map), so it is the
  floor of any map built on a full-size solve;
- the area-corrected map at full size only (``coarse_to_fine_above=None``, the map before
  coarse to fine) and with the default coarse-to-fine route;
- the radial fits at lmax 40 and 60;
- the spherical-map fits at lmax 40 and 60, whose Cartesian fit alone (the time after the
  map, on the route the dispatcher picks) is what the map is compared with.

All fits at ν = 1e-3. Each entry is the median of ``--repeat`` runs. Prints a markdown
table and the load average before and after.

    python benches/map_cost.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

MESHES = ["common3d__spot.obj", "igltut__bunny.off", "common3d__cheburashka.obj", "igltut__armadillo.obj"]
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"

ONE = r"""
import json, sys, time, warnings
import trimesh, shrs
warnings.simplefilter("ignore")
name, what = sys.argv[1], sys.argv[2]
mesh = trimesh.load(sys.argv[3], process=False)
start = time.perf_counter()
extra = {}
if what == "conformal":
    m = shrs.spherical_map(mesh.vertices, mesh.faces, max_iterations=0, coarse_to_fine_above=None)
    extra = {"flipped": m.flipped, "mean_abs_log": m.distortion["mean_abs_log"]}
elif what.startswith("map"):
    m = shrs.spherical_map(mesh.vertices, mesh.faces, coarse_to_fine_above=None if what == "map-full" else 2000)
    extra = {"flipped": m.flipped, "mean_abs_log": m.distortion["mean_abs_log"], "coarse": m.coarse_vertices}
elif what.startswith("radial"):
    shrs.fit(mesh, int(what[6:]), 1e-3, method="radial", star_check="ignore")
else:
    fit = shrs.fit(mesh, int(what[4:]), 1e-3, method="spherical-map")
    extra = {"fit_seconds": fit.spherical_map["fit_seconds"], "solver": fit.solver}
print(json.dumps({"seconds": time.perf_counter() - start, **extra}))
"""

COLUMNS = ["conformal", "map-full", "map", "radial40", "radial60", "smap40", "smap60"]


def time_one(name: str, what: str, repeat: int) -> dict:
    runs = []
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-c", ONE, name, what, str(SHARED / name)], capture_output=True, text=True, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    runs.sort(key=lambda r: r["seconds"])
    return runs[len(runs) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    load_before = os.getloadavg()
    rows = []
    for name in MESHES:
        rows.append((name, {what: time_one(name, what, args.repeat) for what in COLUMNS}))
    print(f"load average before {load_before[0]:.2f}, after {os.getloadavg()[0]:.2f}; median of {args.repeat}, one process each")
    print()
    print("| mesh | near-conformal map, full size, no area correction s (mean abs log) | map full size s | map coarse to fine s "
          "| speed-up | mean abs log full / c2f | fit radial lmax 40 s | fit radial lmax 60 s "
          "| Cartesian fit alone lmax 40 / 60 s (route) | map coarse to fine / Cartesian fit, lmax 40 / 60 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, r in rows:
        conformal, full, c2f = r["conformal"], r["map-full"], r["map"]
        fit40, fit60 = r["smap40"], r["smap60"]
        print(f"| {name.split('__')[1].rsplit('.', 1)[0]} | {conformal['seconds']:.2f} ({conformal['mean_abs_log']:.1f}) "
              f"| {full['seconds']:.2f} | {c2f['seconds']:.2f} | {full['seconds'] / c2f['seconds']:.1f}× "
              f"| {full['mean_abs_log']:.3f} / {c2f['mean_abs_log']:.3f} | {r['radial40']['seconds']:.2f} | {r['radial60']['seconds']:.2f} "
              f"| {fit40['fit_seconds']:.3f} / {fit60['fit_seconds']:.3f} ({fit40['solver']}, {fit60['solver']}) "
              f"| {c2f['seconds'] / fit40['fit_seconds']:.1f}× / {c2f['seconds'] / fit60['fit_seconds']:.1f}× |")


if __name__ == "__main__":
    main()
