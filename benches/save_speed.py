"""SHFit.save and SHFit.load against an uncompressed np.savez of the same arrays.

Run: python benches/save_speed.py [--vertices N] [--lmax L] [--repeats R]. A bumpy sphere of
about N vertices is fitted once; then each writer runs R times in turns (best of R, so the
shared machine's noise counts least) into a temporary folder. Prints a Markdown table.
``SHFit.save`` also fsyncs the file and its folder and renames it into place; those are in
its time, as a user pays them.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

import shrs
from _bench_common import best_of, bumpy_sphere


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vertices", type=int, default=130_000)
    parser.add_argument("--lmax", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    vertices, faces = bumpy_sphere(args.vertices)
    import trimesh

    fit = shrs.fit(trimesh.Trimesh(vertices, faces, process=False), args.lmax, nu=5e-5)
    arrays = {name: np.asarray(getattr(fit, name)) for name in fit._ARRAYS}
    arrays["faces"] = fit.faces
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder)
        rows = {
            "np.savez (uncompressed, no fsync)": lambda: np.savez(out / "plain.npz", **arrays),
            "SHFit.save (default)": lambda: fit.save(out / "fit.npz", force=True),
            "SHFit.save(compress=True)": lambda: fit.save(out / "fitz.npz", force=True, compress=True),
            "np.savez_compressed": lambda: np.savez_compressed(out / "plainz.npz", **arrays),
        }
        times = {name: best_of(args.repeats, call) for name, call in rows.items()}
        load = best_of(args.repeats, lambda: shrs.SHFit.load(out / "fit.npz"))
        loadz = best_of(args.repeats, lambda: shrs.SHFit.load(out / "fitz.npz"))
        sizes = {"SHFit.save (default)": (out / "fit.npz").stat().st_size,
                 "SHFit.save(compress=True)": (out / "fitz.npz").stat().st_size,
                 "np.savez (uncompressed, no fsync)": (out / "plain.npz").stat().st_size,
                 "np.savez_compressed": (out / "plainz.npz").stat().st_size}
    base = times["np.savez (uncompressed, no fsync)"]
    print(f"{len(vertices)} vertices, {len(faces)} faces, lmax {args.lmax}, best of {args.repeats}\n")
    print("| writer | time (s) | / np.savez | file (MB) |\n|---|---|---|---|")
    for name, seconds in times.items():
        print(f"| {name} | {seconds:.4f} | {seconds / base:.2f}× | {sizes[name] / 1e6:.1f} |")
    print(f"\nSHFit.load: {load:.4f} s (default file), {loadz:.4f} s (compressed file)")


if __name__ == "__main__":
    main()
