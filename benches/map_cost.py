"""The spherical map's cost against the SH fits it feeds (docs/nonstar.md, "Cost").

Times, in one run and each in a fresh process, the map at full size only
(``coarse_to_fine_above=None``, the map before coarse to fine) and with the default
coarse-to-fine route, the radial fits at lmax 40 and 60, and the spherical-map fit at lmax
40 (map included), all at ν = 1e-3. Each entry is the median of ``--repeat`` runs. Prints a
markdown table and the load average before and after.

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
if what.startswith("map"):
    m = shrs.spherical_map(mesh.vertices, mesh.faces, coarse_to_fine_above=None if what == "map-full" else 2000)
    extra = {"flipped": m.flipped, "mean_abs_log": m.distortion["mean_abs_log"], "coarse": m.coarse_vertices}
elif what.startswith("radial"):
    shrs.fit(mesh, int(what[6:]), 1e-3, method="radial", star_check="ignore")
else:
    shrs.fit(mesh, int(what[4:]), 1e-3, method="spherical-map")
print(json.dumps({"seconds": time.perf_counter() - start, **extra}))
"""

COLUMNS = ["map-full", "map", "radial40", "radial60", "smap40"]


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
    print("| mesh | map full size s | map coarse to fine s | speed-up | mean abs log full / c2f | fit radial lmax 40 s | fit radial lmax 60 s | fit spherical-map lmax 40 s (map included) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows:
        full, c2f = r["map-full"], r["map"]
        print(f"| {name.split('__')[1].rsplit('.', 1)[0]} | {full['seconds']:.2f} | {c2f['seconds']:.2f} | {full['seconds'] / c2f['seconds']:.1f}× "
              f"| {full['mean_abs_log']:.3f} / {c2f['mean_abs_log']:.3f} | {r['radial40']['seconds']:.2f} | {r['radial60']['seconds']:.2f} "
              f"| {r['smap40']['seconds']:.2f} |")


if __name__ == "__main__":
    main()
