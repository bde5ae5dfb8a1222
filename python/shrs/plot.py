"""Pictures: meshes shaded by a per-vertex value, and sweep heat maps.

matplotlib is imported lazily, with the off-screen Agg backend, so importing shrs never
needs a display.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from ._io import PathLike, atomic_path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _draw_mesh(ax, mesh, values: Optional[np.ndarray], cmap: str, max_faces: int = 60000,
               view: tuple = (15, -60), norm=None):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces)
    if len(faces) > max_faces:
        faces = faces[np.linspace(0, len(faces) - 1, max_faces).astype(int)]
    triangles = vertices[faces]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    elev, azim = np.radians(view[0]), np.radians(view[1])
    light = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    shade = 0.35 + 0.65 * np.abs(normals @ light)
    plt = _pyplot()
    if values is None:
        colours = np.column_stack([shade * 0.75, shade * 0.8, shade * 0.9, np.ones_like(shade)])
        mappable = None
    else:
        face_values = np.asarray(values)[faces].mean(axis=1)
        mappable = plt.cm.ScalarMappable(cmap=cmap, norm=norm or plt.Normalize(*_robust_range(values)))
        colours = mappable.to_rgba(face_values)
        colours[:, :3] *= (0.55 + 0.45 * shade)[:, None]
    collection = Poly3DCollection(triangles, facecolors=colours, edgecolors="none", linewidths=0)
    ax.add_collection3d(collection)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.view_init(elev=view[0], azim=view[1])
    ax.set_axis_off()
    return mappable


def _robust_range(values) -> tuple:
    values = np.asarray(values, dtype=float)
    lo, hi = float(np.min(values)), float(np.percentile(values, 99.5))
    return lo, hi if hi > lo else lo + 1e-12


def plot_meshes(meshes: Sequence[Any], path: PathLike, titles: Optional[Sequence[str]] = None,
                values: Optional[Sequence[Optional[np.ndarray]]] = None, colorbar_label: str = "residual",
                force: bool = False, view: tuple = (15, -60), suptitle: Optional[str] = None) -> None:
    """Render meshes side by side to a PNG, optionally shaded by a per-vertex value.

    Parameters
    ----------
    meshes : sequence of trimesh.Trimesh
    path : str or os.PathLike
        Output PNG, written atomically.
    titles : sequence of str, optional
    values : sequence of (n_i,) float arrays or None, optional
        Per-vertex values to colour each mesh by (with a colour bar).
    """
    plt = _pyplot()
    count = len(meshes)
    fig = plt.figure(figsize=(4.2 * count, 4.6))
    for i, mesh in enumerate(meshes):
        ax = fig.add_subplot(1, count, i + 1, projection="3d")
        shade = None if values is None else values[i]
        mappable = _draw_mesh(ax, mesh, shade, "viridis", view=view)
        if titles is not None:
            ax.set_title(titles[i], fontsize=10)
        if mappable is not None:
            fig.colorbar(mappable, ax=ax, shrink=0.6, label=colorbar_label)
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    _save_figure(fig, path, force)


def plot_residuals(fit, path: PathLike, force: bool = False, title: Optional[str] = None) -> None:
    """The reconstructed mesh shaded by per-vertex residual, with a colour bar (Figure 5).

    Parameters
    ----------
    fit : SHFit
        A fit of a mesh with faces.
    path : str or os.PathLike
        Output PNG.
    force : bool, default False
        Replace an existing file.
    title : str, optional
    """
    if fit.faces is None:
        from .errors import ParameterError

        raise ParameterError("plotting residuals needs a fit of a mesh with faces")
    mesh = fit.reconstruct()
    plot_meshes([mesh], path, titles=[title or f"residual, lmax {fit.lmax}, nu {fit.nu:g}"],
                values=[fit.residuals], force=force)


def plot_sweep(result, path: PathLike, force: bool = False, title: Optional[str] = None) -> None:
    """msd and xsd heat maps over ν (log scale, ν = 0 in its own column) × lmax (Figure 8).

    Parameters
    ----------
    result : SweepResult
        The grid to draw.
    path : str or os.PathLike
        Output PNG.
    force : bool, default False
        Replace an existing file.
    title : str, optional
    """
    plt = _pyplot()
    nus = np.asarray(result.nu, dtype=float)
    labels = ["0" if v == 0 else f"{v:.0e}" for v in nus]
    order = np.argsort(np.where(nus == 0, -np.inf, np.log10(np.where(nus > 0, nus, 1))))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, name in zip(axes, ("msd", "xsd")):
        grid = np.asarray(getattr(result, name))[:, order]
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="magma")
        ax.set_xticks(range(len(order)), [labels[i] for i in order], rotation=45)
        ax.set_yticks(range(len(result.lmax)), [str(l) for l in result.lmax])
        ax.set_xlabel("nu (log scale; 0 = least squares)")
        ax.set_ylabel("lmax")
        ax.set_title(name)
        fig.colorbar(image, ax=ax)
        for (i, j), v in np.ndenumerate(grid):
            ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7, color="white" if v < grid.mean() else "black")
    fig.suptitle(title or f"{result.regulariser} regularisation, {result.n_vertices} vertices")
    fig.tight_layout()
    _save_figure(fig, path, force)


def _save_figure(fig, path: PathLike, force: bool) -> None:
    plt = _pyplot()
    try:
        with atomic_path(path, force=force) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)
