"""A built-in example: a mesh shrs makes itself, and the main job run on it."""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path
from typing import Optional

import numpy as np

from ._fit import fit, icosphere
from ._inpaint import inpaint
from ._io import PathLike, atomic_path, output_target, save_mesh
from .errors import MeshFileError, OutputExistsError, StarShapeWarning


def demo_mesh(subdivisions: int = 5, hole_degrees: float = 28.0, seed: int = 7):
    """A bumpy closed-then-cut surface that looks like real scan data.

    It is sampled irregularly (about 8× denser near +z than near −z), has a leaning bump
    whose overhang makes it not quite star-shaped about its centroid, and has one hole.

    Parameters
    ----------
    subdivisions : int, default 5
        Icosphere level the sampling starts from.
    hole_degrees : float, default 28
        Angular radius of the hole.
    seed : int, default 7
        Seed of the small random jitter.

    Returns
    -------
    trimesh.Trimesh
    """
    import trimesh

    unit, faces = icosphere(subdivisions)
    rng = np.random.default_rng(seed)
    # A smooth bijection of the sphere that crowds points towards +z.
    warped = unit + 0.55 * np.array([0.0, 0.0, 1.0])
    warped /= np.linalg.norm(warped, axis=1, keepdims=True)
    jitter = rng.normal(scale=0.002, size=warped.shape)
    warped = warped + jitter - np.einsum("ij,ij->i", jitter, warped)[:, None] * warped
    warped /= np.linalg.norm(warped, axis=1, keepdims=True)
    x, y, z = warped.T
    radius = 1.0 + 0.12 * x * y + 0.08 * (3 * z**2 - 1) + 0.05 * np.sin(5 * np.arctan2(y, x)) * (1 - z**2)
    points = radius[:, None] * warped
    # A bump that leans sideways: its far side overhangs, so some rays cross it twice.
    bump_axis = np.array([1.0, 0.3, 0.2]) / np.linalg.norm([1.0, 0.3, 0.2])
    lean = np.cross(bump_axis, [0.0, 0.0, 1.0])
    lean /= np.linalg.norm(lean)
    closeness = np.exp(-np.sum((warped - bump_axis) ** 2, axis=1) / 0.03)
    points += closeness[:, None] * (0.45 * bump_axis + 0.4 * lean)
    hole_axis = np.array([-0.3, -0.8, -0.5]) / np.linalg.norm([-0.3, -0.8, -0.5])
    centroid_dirs = warped[faces].mean(axis=1)
    centroid_dirs /= np.linalg.norm(centroid_dirs, axis=1, keepdims=True)
    keep = centroid_dirs @ hole_axis < np.cos(np.radians(hole_degrees))
    mesh = trimesh.Trimesh(vertices=points + np.array([0.3, -0.2, 0.5]), faces=faces[keep], process=False)
    mesh.remove_unreferenced_vertices()
    mesh.metadata["name"] = "shrs demo mesh"
    return mesh


def _output_folder(out: Path) -> Path:
    """``out``, created if missing; a typed error naming the fix if it cannot be a folder."""
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out}: is a file, not a folder; choose a folder path for the demo's outputs")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:  # a parent is a file
        raise MeshFileError(f"cannot create folder {out}: a part of the path is a file, not a folder; "
                            "choose another folder path") from exc
    except OSError as exc:
        raise MeshFileError(f"cannot create folder {out}: {exc.strerror or exc}; choose a folder you can write to") from exc
    return out


_OUTPUTS = ("demo_input.ply", "demo_reconstructed.ply", "demo_remeshed.ply", "demo_inpainted.ply", "demo_fit.npz",
            "demo.png", "report.json")


def run_demo(outdir: Optional[PathLike] = None, lmax: int = 24, nu: float = 1e-5, force: bool = True,
             quiet: bool = False) -> dict:
    """Fit, report, remesh and inpaint the demo mesh; write the meshes and a picture.

    Parameters
    ----------
    outdir : str or os.PathLike, optional
        Output folder (default ``./shrs-demo``), created if missing.
    lmax, nu : int, float
        Fit degree and Laplace–Beltrami weight.
    force : bool, default True
        Replace earlier demo outputs (``shrs demo`` passes its ``--force``, default off).
        Without it, existing outputs are refused before any work.
    quiet : bool, default False
        Print nothing.

    Returns
    -------
    dict
        The report that is also written to ``report.json``.

    Raises
    ------
    OutputExistsError
        If ``outdir`` is an existing file, or holds earlier outputs and ``force`` is False.
    MeshFileError
        If ``outdir`` cannot be created (a parent is a file, no permission, ...).
    """
    from .plot import plot_meshes

    out = _output_folder(Path("shrs-demo" if outdir is None else outdir))
    # Before the work: an earlier demo's outputs are refused without force, all named at once.
    existing = [name for name in _OUTPUTS if (out / name).exists() or (out / name).is_symlink()]
    if existing and not force:
        raise OutputExistsError(f"{out}: already holds {', '.join(existing)} from an earlier demo; "
                                "pass --force (force=True) to replace them, or choose another folder")
    for name in _OUTPUTS:
        output_target(out / name, force=force)
    say = (lambda *a: None) if quiet else print
    mesh = demo_mesh()
    say(f"demo mesh: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, watertight={mesh.is_watertight}")
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", StarShapeWarning)
        result = fit(mesh, lmax, nu)
    for w in caught:
        say(f"warning: {w.message}")
    say(
        f"fit: lmax {lmax}, nu {nu:g}, k {result.n_coefficients}, msd {result.msd:.5g}, xsd {result.xsd:.5g}, "
        f"{result.seconds:.3f} s; faces turned from the centre: {100 * result.radial_fold_fraction:.2f}%"
    )
    reconstructed = result.reconstruct()
    remeshed = result.remesh("icosphere", subdivisions=5)
    closed = inpaint(mesh, lmax, nu, star_check="ignore")
    seconds = time.perf_counter() - start
    paths = {
        "input": save_mesh(mesh, out / "demo_input.ply", force=force),
        "reconstructed": save_mesh(reconstructed, out / "demo_reconstructed.ply", force=force),
        "remeshed": save_mesh(remeshed, out / "demo_remeshed.ply", force=force),
        "inpainted": save_mesh(closed, out / "demo_inpainted.ply", force=force),
        "fit": result.save(out / "demo_fit.npz", force=force),
    }
    picture = out / "demo.png"
    plot_meshes(
        [reconstructed, remeshed, closed],
        picture,
        titles=["fit on input faces, by residual", "icosphere remesh (level 5)", "inpainted (watertight)"],
        values=[result.residuals, None, None],
        force=force,
        view=(-20, -110),
    )
    paths["picture"] = picture
    report = {
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "lmax": lmax,
        "nu": nu,
        "k": result.n_coefficients,
        "msd": result.msd,
        "xsd": result.xsd,
        "radial_fold_fraction": result.radial_fold_fraction,
        "inpainted_watertight": bool(closed.is_watertight),
        "seconds": seconds,
        "outputs": {k: str(v) for k, v in paths.items()},
    }
    with atomic_path(out / "report.json", force=force) as tmp:
        tmp.write_text(json.dumps(report, indent=2))
    say(f"inpainted: {len(closed.vertices)} vertices, watertight={closed.is_watertight}")
    say(f"wrote {', '.join(str(p) for p in paths.values())}")
    return report
