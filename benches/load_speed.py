"""shrs.load against trimesh.load_mesh(process=False) on a 130k-vertex mesh in four formats.

Run: python benches/load_speed.py [--vertices N] [--repeats R]. Prints a Markdown table of
times and ratios measured in one run (best of R, so the shared machine's noise counts
least), after checking that both readers return the same arrays.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import trimesh

import shrs
from _bench_common import best_of, bumpy_sphere


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vertices", type=int, default=130_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    mesh = trimesh.Trimesh(*bumpy_sphere(args.vertices), process=False)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for label, name, options in [
            ("OBJ", "m.obj", {}),
            ("ASCII OFF", "m.off", {}),
            ("binary PLY", "m.ply", {"encoding": "binary"}),
            ("binary STL", "m.stl", {}),
        ]:
            path = Path(folder) / name
            mesh.export(path, **options)
            ours, theirs = shrs.load(path), trimesh.load_mesh(path, process=False)
            same = np.array_equal(ours.vertices, theirs.vertices) and np.array_equal(ours.faces, theirs.faces)
            t_ours = best_of(args.repeats, lambda: shrs.load(path))
            t_theirs = best_of(args.repeats, lambda: trimesh.load_mesh(path, process=False))
            rows.append((label, len(ours.vertices), len(ours.faces), t_ours, t_theirs, same))
    print(f"| format | vertices | faces | shrs.load (s) | trimesh (s) | trimesh / shrs | same arrays |")
    print("|---|---|---|---|---|---|---|")
    for label, nv, nf, t_ours, t_theirs, same in rows:
        print(f"| {label} | {nv} | {nf} | {t_ours:.3f} | {t_theirs:.3f} | {t_theirs / t_ours:.1f}× | {'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
