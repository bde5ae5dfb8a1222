"""Radial vs spherical-map fits on four non-star-shaped genus-0 meshes (docs/nonstar.md).

Run from the repository root:  python scripts/nonstar_table.py [--quick]
Writes docs/nonstar_results.json, docs/nonstar_table.md and docs/images/nonstar_*.png.
Distances come from trimesh's closest-point queries (see scripts/two_way.py).

ν is chosen per mesh: at lmax 40 both methods are fitted at every ν of NU_GRID, and the
table uses, for both, the ν that minimises the spherical map's rev p95 + crumpled share.
The whole sweep goes into the second table, so radial's own best ν can be read off too.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
import shrs  # noqa: E402
from shrs import _core  # noqa: E402
from two_way import two_way  # noqa: E402

# The last entry is the armadillo cut to 15% of its faces, the size the CI test uses.
MESHES = ["common3d__spot.obj", "igltut__bunny.off", "common3d__cheburashka.obj", "igltut__armadillo.obj",
          "igltut__armadillo.obj@0.15"]
NU_GRID = [1e-5, 1e-4, 3e-4, 1e-3]
SWEEP_LMAX = 40
LEVEL = 5


def load(name: str) -> trimesh.Trimesh:
    """A shared mesh; ``name@share`` is it decimated to that share of its faces."""
    path, _, share = name.partition("@")
    mesh = trimesh.load(REPO.parent / "shared" / "meshes" / path, process=False)
    if not share:
        return mesh
    import fast_simplification

    # agg=3 keeps the output a closed genus-0 manifold (the default 7 does not, here).
    vertices, faces = fast_simplification.simplify(mesh.vertices, mesh.faces, target_reduction=1 - float(share), agg=3)
    return trimesh.Trimesh(vertices, faces, process=False)


def label(name: str) -> str:
    path, _, share = name.partition("@")
    return path.split("__")[1].split(".")[0] + (f"-{round(100 * float(share))}pct" if share else "")


def radial_parametrisation(mesh: trimesh.Trimesh, result) -> dict:
    """Flips and area distortion of the radial projection about the fit's centre."""
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    directions = vertices - result.centre
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    p5, p95, mean_abs_log = _core.area_distortion(vertices, np.ascontiguousarray(directions), faces)
    return {"flipped": int(_core.flipped_faces(np.ascontiguousarray(directions), faces)),
            "distortion": {"p5": p5, "p95": p95, "mean_abs_log": mean_abs_log}, "seconds": 0.0}


def one(name: str, mesh: trimesh.Trimesh, lmax: int, nu: float, method: str, images: Path = None) -> dict:
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", shrs.StarShapeWarning)
        result = shrs.fit(mesh, lmax, nu, method=method)
    total = time.perf_counter() - start
    if method == "radial":
        param = radial_parametrisation(mesh, result)
        fit_seconds = result.seconds
    else:
        param = result.spherical_map
        fit_seconds = param["fit_seconds"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", shrs.StarShapeWarning)
        remesh = result.remesh(subdivisions=LEVEL)
    metrics = two_way(mesh, remesh)
    row = {"mesh": name, "n": len(mesh.vertices), "lmax": lmax, "nu": nu, "method": method,
           "flipped": param["flipped"], "distortion": param["distortion"],
           "map_seconds": param["seconds"], "fit_seconds": fit_seconds, "total_seconds": total,
           "passes": param.get("passes", 0), "watertight": bool(remesh.is_watertight),
           "genus0": bool(remesh.euler_number == 2), **metrics}
    print(json.dumps(row), flush=True)
    if images is not None:
        picture(remesh, images / f"nonstar_{label(name)}_{method}.png", f"{label(name)} {method} lmax {lmax} nu {nu:g}")
    return row


def score(row: dict) -> float:
    return row["rev_p95"] + row["crumpled"]


def run(names, lmaxes, images: Path):
    rows, sweep = [], []
    for name in names:
        mesh = load(name)
        here = [one(name, mesh, SWEEP_LMAX, nu, method) for nu in NU_GRID for method in ("radial", "spherical-map")]
        for r in here:
            r["sweep"] = True
        sweep += here
        nu = min((r for r in here if r["method"] == "spherical-map"), key=score)["nu"]
        for lmax in lmaxes:
            for method in ("radial", "spherical-map"):
                row = one(name, mesh, lmax, nu, method, images if lmax == SWEEP_LMAX else None)
                row["sweep"] = False
                rows.append(row)
    return rows + sweep


def picture(mesh: trimesh.Trimesh, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v, f = mesh.vertices, mesh.faces
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    shade = np.clip(mesh.face_normals @ light, 0, 1) * 0.8 + 0.2
    fig = plt.figure(figsize=(4, 4), dpi=110)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(v[f], facecolors=plt.cm.Greys_r(shade * 0.9)[:, :3], linewidths=0))
    lo, hi = v.min(0), v.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r), ax.set_ylim(c[1] - r, c[1] + r), ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_axis_off()
    ax.view_init(elev=15, azim=-60)
    ax.set_title(title, fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def table(rows) -> str:
    lines = ["| mesh | n | lmax | ν | method | flipped | area p5 | area p95 | mean abs log | fwd mean % | fwd p95 % "
             "| fwd max % | rev mean % | rev p95 % | rev max % | crumpled % | map s | fit s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r["distortion"]
        lines.append(
            f"| {label(r['mesh'])} | {r['n']} | {r['lmax']} | {r['nu']:g} | {r['method']} | {r['flipped']} | "
            f"{d['p5']:.3g} | {d['p95']:.3g} | "
            f"{d['mean_abs_log']:.3g} | {100 * r['fwd_mean']:.3f} | {100 * r['fwd_p95']:.3f} | {100 * r['fwd_max']:.2f} | "
            f"{100 * r['rev_mean']:.3f} | {100 * r['rev_p95']:.3f} | {100 * r['rev_max']:.2f} | "
            f"{100 * r['crumpled']:.2f} | {r['map_seconds']:.2f} | {r['fit_seconds']:.2f} |")
    return "\n".join(lines) + "\n"


def sweep_table(rows) -> str:
    lines = [f"| mesh | ν | radial rev p95 % | radial crumpled % | map rev p95 % | map crumpled % | chosen |",
             "|---|---|---|---|---|---|---|"]
    chosen = {(r["mesh"], r["nu"]) for r in rows if not r["sweep"]}
    for name in dict.fromkeys(r["mesh"] for r in rows):
        for nu in NU_GRID:
            pair = {r["method"]: r for r in rows if r["sweep"] and r["mesh"] == name and r["nu"] == nu}
            if len(pair) < 2:
                continue
            a, b = pair["radial"], pair["spherical-map"]
            lines.append(f"| {label(name)} | {nu:g} | {100 * a['rev_p95']:.3f} | {100 * a['crumpled']:.2f} | "
                         f"{100 * b['rev_p95']:.3f} | {100 * b['crumpled']:.2f} | {'yes' if (name, nu) in chosen else ''} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="spot and bunny at lmax 40 only")
    parser.add_argument("--meshes", nargs="*", default=None)
    args = parser.parse_args()
    names = args.meshes or (MESHES[:2] if args.quick else MESHES)
    lmaxes = [40] if args.quick else [20, 40, 60]
    docs = REPO / "docs"
    rows = run(names, lmaxes, docs / "images")
    results = docs / "nonstar_results.json"
    previous = json.loads(results.read_text()) if results.exists() and args.meshes else []
    keep = [{"sweep": False, **r} for r in previous if r["mesh"] not in names]
    rows = keep + rows
    rows.sort(key=lambda r: (MESHES.index(r["mesh"]) if r["mesh"] in MESHES else 99, r["sweep"], r["lmax"], r["nu"],
                             r["method"] != "radial"))
    results.write_text(json.dumps(rows, indent=1))
    (docs / "nonstar_table.md").write_text(
        "At the chosen ν (see the second table):\n\n" + table([r for r in rows if not r["sweep"]])
        + f"\nν sweep at lmax {SWEEP_LMAX}:\n\n" + sweep_table(rows))


if __name__ == "__main__":
    main()
