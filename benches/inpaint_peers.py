"""Hole filling against the established peers, on closed shared meshes with holes cut.

    python benches/inpaint_peers.py [--out docs/inpainting_results.json] [--cases 'NAME;NAME']

Peers (bench-only extras, not dependencies of shrs): CGAL's
``triangulate_refine_and_fair_hole`` (PyPI ``cgal``), pymeshlab's ``meshing_close_holes``
and MeshFix (``pymeshfix``). Each case cuts 1–3 caps of 10–30° (faces whose centroid lies
within the angle of an axis, seen from the box centre) out of a closed mesh, fills them
with every method, and measures against the closed original (the truth):

- fill error: distance from the fill to the truth at 5,000 points spread over the new
  faces by area (and at their vertices), mean and max, in 1e-3 of the bounding-box diagonal;
- normal deviation: angle between the new face's normal and the truth's at each sample's
  closest point, mean (degrees; a flipped face counts 180°);
- kept outside: largest distance from an input vertex to the nearest output vertex
  (0 when the input is kept), in 1e-3 of the diagonal;
- watertight, genus (from the Euler number), new faces that cross another face, time (the
  fastest of ``--repeats`` runs; CGAL's excludes reading the mesh into its polyhedron).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

REPO = Path(__file__).resolve().parents[1]
MESHES = REPO.parent / "shared" / "meshes"
sys.path.insert(0, str(REPO / "tests"))

from test_inpaint import crossing_faces, cut_holes  # noqa: E402  (one definition of both)

def box_part():
    """A CAD-like part: a 2 x 1.2 x 0.8 box, its faces subdivided, with sharp edges and corners."""
    box = trimesh.creation.box(extents=(2.0, 1.2, 0.8))
    for _ in range(4):
        box = box.subdivide()
    return trimesh.Trimesh(box.vertices, box.faces, process=False)


def spot():
    """spot (not star-shaped), its UV-seam vertices merged into one closed surface."""
    raw = trimesh.load(MESHES / "common3d__spot.obj", process=False, force="mesh")
    return trimesh.Trimesh(raw.vertices, raw.faces, process=True)


# name: (shared mesh file or a function making the closed mesh, hole axes, hole radii in degrees)
CASES = {
    "mannequin 25°": ("vhacd__mannequin.off", [(0, 1, 0)], [25]),
    "igea 20°": ("derived__igea.ply", [(0, 0, 1)], [20]),
    "bumpy-cube 30°": ("igltut__bumpy-cube.obj", [(1, 1, 1)], [30]),
    "egea 20°": ("vhacd__egea.off", [(0, 0, 1)], [20]),
    "bunny 22°": ("igltut__bunny.off", [(0, 0, 1)], [22]),
    "Max 3 holes": ("igltut__decimated-max.obj", [(0, 0, 1), (1, 0, 0), (0, 1, 0)], [12, 15, 10]),
    "egea 2 holes 10°/30°": ("vhacd__egea.off", [(1, 0, 0), (-1, 0.3, 0.2)], [10, 30]),
    "bumpy 2 holes 15°": ("igltut__bumpy.off", [(0, 0, 1), (0, 1, 0)], [15, 15]),
    "spot (not star) 2 holes": (spot, [(0, 0, 1), (1, 0.2, -0.3)], [15, 12]),
    "CAD box over edge+corner": (box_part, [(1, 0.6, 0.0), (-1, -0.6, -0.4)], [14, 14]),
}


def closed_mesh(source):
    if callable(source):
        return source()
    return trimesh.load(MESHES / source, process=False, force="mesh")


def shrs_fill(holed):
    import shrs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = shrs.inpaint(holed)
    s = out.metadata["inpaint"]["settings"]
    return out, f"{s['shape']} lmax={s['lmax']} nu_s={s['nu']:.0e}"


def cgal_fill(holed):
    from CGAL import CGAL_Polygon_mesh_processing as pmp
    from CGAL.CGAL_Polyhedron_3 import Polyhedron_3

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "in.off"
        holed.export(path, digits=17)
        poly = Polyhedron_3(str(path))
        start = time.perf_counter()
        while True:
            border = next((h for h in poly.halfedges() if h.is_border()), None)
            if border is None:
                break
            pmp.triangulate_refine_and_fair_hole(poly, border, [], [])
        elapsed = time.perf_counter() - start
        poly.write_to_file(str(Path(tmp) / "out.off"))
        out = trimesh.load(Path(tmp) / "out.off", process=False)
    # The OFF writer keeps 6 digits; its vertices come in the polyhedron's order, so the
    # exact coordinates are taken from the polyhedron itself (CGAL keeps the input exactly).
    exact = np.array([[v.point().x(), v.point().y(), v.point().z()] for v in poly.vertices()])
    out = trimesh.Trimesh(exact, out.faces, process=False)
    return out, "", elapsed


def meshlab_fill(holed):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(holed.vertices, holed.faces))
    ms.meshing_close_holes(maxholesize=100_000)
    m = ms.current_mesh()
    return trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=False), ""


def meshfix_fill(holed):
    import pymeshfix

    fix = pymeshfix.MeshFix(np.array(holed.vertices), np.array(holed.faces))
    fix.repair()
    return trimesh.Trimesh(fix.points if hasattr(fix, "points") else fix.v, fix.faces if hasattr(fix, "faces") else fix.f,
                           process=False), ""


METHODS = {"shrs": shrs_fill, "CGAL refine+fair": cgal_fill, "pymeshlab close holes": meshlab_fill,
           "MeshFix": meshfix_fill}


def new_faces(holed, out):
    """Indices of output faces that are not input faces: a face is the input's when its three
    corners are input vertices (to 1e-6 of the diagonal: a peer may reorder them, or round them to float32)
    and the input has a face on those three."""
    tolerance = 1e-6 * np.linalg.norm(holed.extents)
    distance, nearest = cKDTree(holed.vertices).query(out.vertices)
    same = np.where(distance <= tolerance, nearest, -1)
    old = {tuple(sorted(f)) for f in np.asarray(holed.faces).tolist()}
    corners = same[np.asarray(out.faces)]
    return np.array([i for i, c in enumerate(corners.tolist()) if min(c) < 0 or tuple(sorted(c)) not in old], dtype=int)


def measure(closed, holed, out, fresh, samples=5000):
    """The fill's distance and normal deviation from the truth at points spread over the new
    faces by area (seeded, so runs agree): a fill without interior vertices is measured
    over its whole surface, not at its corners, which lie on the truth."""
    diagonal = np.linalg.norm(closed.extents)
    row = {"watertight": bool(out.is_watertight), "genus": (2 - int(out.euler_number)) / 2 if out.is_watertight else None}
    if fresh.size == 0:
        row.update(fill_mean=math.nan, fill_max=math.nan, normal_deg=math.nan, crossing=0)
    else:
        fill = trimesh.Trimesh(out.vertices, out.faces[fresh], process=False)
        points, index = trimesh.sample.sample_surface(fill, samples, seed=0)
        points = np.vstack([points, out.vertices[np.unique(out.faces[fresh])]])
        index = np.concatenate([index, np.full(len(points) - len(index), -1)])
        _, distance, triangle = trimesh.proximity.closest_point(closed, points)
        row["fill_mean"], row["fill_max"] = 1e3 * distance.mean() / diagonal, 1e3 * distance.max() / diagonal
        on_face = index >= 0
        cos = np.einsum("ij,ij->i", fill.face_normals[index[on_face]], closed.face_normals[triangle[on_face]])
        row["normal_deg"] = float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())
        # Every new face is put last, so the crossing test sees them as the new ones.
        order = np.concatenate([np.setdiff1d(np.arange(len(out.faces)), fresh), fresh])
        reordered = trimesh.Trimesh(out.vertices, out.faces[order], process=False)
        row["crossing"] = int(crossing_faces(reordered, len(out.faces) - fresh.size).size)
    kept, _ = cKDTree(out.vertices).query(holed.vertices)
    row["kept_outside_max"] = 1e3 * kept.max() / diagonal
    return row


def crop(mesh, centre, axis, degrees):
    """The faces of ``mesh`` whose centroid is within ``degrees`` of ``axis`` seen from ``centre``."""
    middle = mesh.triangles_center - centre
    middle /= np.linalg.norm(middle, axis=1, keepdims=True)
    keep = middle @ (np.asarray(axis, float) / np.linalg.norm(axis)) > np.cos(np.radians(degrees))
    part = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    part.remove_unreferenced_vertices()
    return part, keep


def draw(ax, vertices, faces, error, norm, view):
    """Shaded faces, grey, or coloured by ``error`` (per face; NaN: grey) on ``norm``'s scale."""
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    triangles = vertices[faces]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    elev, azim = np.radians(view[0]), np.radians(view[1])
    light = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    shade = 0.3 + 0.7 * np.clip(normals @ light, 0, 1)
    colours = np.tile([0.78, 0.78, 0.8, 1.0], (len(faces), 1))
    new = ~np.isnan(error)
    colours[new] = plt.cm.plasma(norm(error[new]))
    colours[:, :3] *= shade[:, None]
    ax.add_collection3d(Poly3DCollection(triangles, facecolors=colours, edgecolors="none", linewidths=0))
    lo, hi = vertices[np.unique(faces)].min(axis=0), vertices[np.unique(faces)].max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.view_init(elev=view[0], azim=view[1])
    ax.set_axis_off()


def picture(name, closed, holed, outputs, axis, degrees, path):
    """The truth and each method's output around the first hole, seen along its axis; new
    faces coloured by their distance to the truth (one scale for all panels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    centre = np.asarray(closed.vertices).mean(axis=0)
    diagonal = np.linalg.norm(closed.extents)
    _, keep = crop(closed, centre, axis, 2.2 * degrees)
    panels = [("truth", np.asarray(closed.vertices), np.asarray(closed.faces)[keep], np.full(keep.sum(), np.nan))]
    for label, mesh in outputs.items():
        _, keep = crop(mesh, centre, axis, 2.2 * degrees)
        error = np.full(len(mesh.faces), np.nan)
        fresh = new_faces(holed, mesh)
        error[fresh] = 1e3 * trimesh.proximity.closest_point(closed, mesh.triangles_center[fresh])[1] / diagonal
        panels.append((label, np.asarray(mesh.vertices), np.asarray(mesh.faces)[keep], error[keep]))
    top = max(float(np.nanpercentile(e, 99)) for *_, e in panels[1:] if np.isfinite(e).any())
    norm = plt.Normalize(0, top)
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    view = (float(np.degrees(np.arcsin(a[2]))), float(np.degrees(np.arctan2(a[1], a[0]))))
    fig = plt.figure(figsize=(4.0 * len(panels), 4.4))
    for i, (label, vertices, faces, error) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        draw(ax, vertices, faces, error, norm, view)
        ax.set_title(label, fontsize=10)
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="plasma"), ax=fig.axes, shrink=0.6,
                 label="new face's distance to truth (1e-3 of diagonal)")
    fig.suptitle(name)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def markdown(results):
    """The results as a Markdown table, one row per case and method."""
    lines = ["| case | method | fill error mean / max | normal dev. | input kept (max move) | watertight, genus | "
             "new crossing faces | time (s) |", "|---|---|---|---|---|---|---|---|"]
    for r in results:
        if "error" in r:
            lines.append(f"| {r['case']} | {r['method']} | failed: {r['error'][:60]} | | | | | |")
            continue
        genus = "—" if r["genus"] is None else f"{r['genus']:g}"
        kept = "exact" if r["kept_outside_max"] < 1e-9 else f"{r['kept_outside_max']:.2g}"
        lines.append(f"| {r['case']} | {r['method']}{' (' + r['note'] + ')' if r.get('note') else ''} | "
                     f"{r['fill_mean']:.2f} / {r['fill_max']:.1f} | {r['normal_deg']:.1f}° | {kept} | "
                     f"{'yes' if r['watertight'] else 'no'}, {genus} | {r['crossing']} | {r['time_s']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=";".join(CASES), help="case names separated by ';'")
    parser.add_argument("--methods", default=";".join(METHODS), help="methods separated by ';' (default: all)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per fill; the time is the fastest")
    parser.add_argument("--out", default=str(REPO / "docs" / "inpainting_results.json"))
    parser.add_argument("--pictures", default=None, help="write pictures of these cases' fills (names separated by ';')")
    parser.add_argument("--picture-dir", default=str(REPO / "docs" / "images"))
    args = parser.parse_args(argv)
    drawn = set(args.pictures.split(";")) if args.pictures else set()
    results = []
    for name in args.cases.split(";"):
        source, axes, degrees = CASES[name]
        closed = closed_mesh(source)
        holed = cut_holes(closed, axes, degrees)
        outputs = {}
        for method in args.methods.split(";"):
            fill = METHODS[method]
            elapsed = math.inf
            try:
                # The fastest of a few runs: on a shared machine one run's time is mostly
                # the other jobs' (the 10-30 ms fills varied 3x from run to run).
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    got = fill(holed)
                    elapsed = min(elapsed, got[2] if len(got) > 2 else time.perf_counter() - start)
            except Exception as exc:  # a peer that fails is a result too
                results.append({"case": name, "method": method, "error": f"{type(exc).__name__}: {exc}"})
                print(f"{name:24s} {method:22s} failed: {exc}", flush=True)
                continue
            out, note = got[0], got[1]
            row = {"case": name, "method": method, "note": note, "time_s": elapsed,
                   **measure(closed, holed, out, new_faces(holed, out))}
            results.append(row)
            if name in drawn and method in ("shrs", "CGAL refine+fair", "pymeshlab close holes"):
                outputs[method] = out
            print(f"{name:24s} {method:22s} fill {row['fill_mean']:7.2f} / {row['fill_max']:7.2f}  normal "
                  f"{row['normal_deg']:5.1f}°  kept {row['kept_outside_max']:.2g}  wt={row['watertight']} "
                  f"g={row['genus']} x={row['crossing']}  {elapsed:6.2f}s  {note}", flush=True)
        if outputs:
            slug = "".join(ch if ch.isalnum() else "-" for ch in name.split()[0].lower())
            picture(name, closed, holed, outputs, axes[0], degrees[0], Path(args.picture_dir) / f"inpaint_{slug}.png")
    Path(args.out).write_text(json.dumps(results, indent=1))
    Path(args.out).with_suffix(".md").write_text(markdown(results))
    ours = {r["case"]: r for r in results if r["method"] == "shrs" and "error" not in r}
    cgal = {r["case"]: r for r in results if r["method"] == "CGAL refine+fair" and "error" not in r}
    both = [c for c in ours if c in cgal]
    if both:
        ratio = [ours[c]["fill_mean"] / cgal[c]["fill_mean"] for c in both]
        print(f"fill error vs CGAL: geo-mean {math.exp(np.mean(np.log(ratio))):.2f}x, worst {max(ratio):.2f}x; "
              f"normals {sum(ours[c]['normal_deg'] <= cgal[c]['normal_deg'] for c in both)}/{len(both)} cases <= CGAL; "
              f"time geo-mean {math.exp(np.mean([math.log(ours[c]['time_s'] / cgal[c]['time_s']) for c in both])):.2f}x")


if __name__ == "__main__":
    main()
