"""The paper's experiment grid: msd and xsd over lmax × ν (its Tables 1 and 2, Figure 8)."""

from __future__ import annotations

import csv
import io
import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from . import _core
from ._args import _centre, _mesh_arrays, _weights, check_lmax, check_nu, check_regulariser
from ._io import PathLike, atomic_path
from .errors import ParameterError, UnsolvedCellsWarning


@dataclass
class SweepResult:
    """msd and xsd of fits over a grid of degrees and regularisation weights.

    Attributes
    ----------
    lmax : (a,) int ndarray
    nu : (b,) float ndarray
    msd, xsd : (a, b) float ndarray
        ``msd[i, j]`` is the mean residual at ``lmax[i]``, ``nu[j]``.
    regulariser : str
    n_vertices : int
    """

    lmax: np.ndarray
    nu: np.ndarray
    msd: np.ndarray
    xsd: np.ndarray
    regulariser: str
    n_vertices: int
    meta: dict = field(default_factory=dict)

    def rows(self):
        """The grid as records.

        Returns
        -------
        list of dict
            One ``dict(lmax, nu, msd, xsd)`` per grid point, lmax-major.
        """
        return [
            {"lmax": int(l), "nu": float(v), "msd": float(self.msd[i, j]), "xsd": float(self.xsd[i, j])}
            for i, l in enumerate(self.lmax)
            for j, v in enumerate(self.nu)
        ]

    def to_csv(self, path: PathLike | None = None, force: bool = False) -> str:
        """The grid as CSV text (columns lmax, nu, msd, xsd); also written to ``path`` if given.

        Parameters
        ----------
        path : str or os.PathLike, optional
            Also write the text here, atomically.
        force : bool, default False
            Replace an existing file.

        Returns
        -------
        str
            The CSV text.
        """
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=["lmax", "nu", "msd", "xsd"], lineterminator="\n")
        writer.writeheader()
        for row in self.rows():
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
        text = buffer.getvalue()
        if path is not None:
            with atomic_path(path, force=force) as tmp:
                tmp.write_text(text)
        return text

    def plot(self, path: PathLike, force: bool = False, title: str | None = None) -> None:
        """msd and xsd heat maps over ν (log scale) × lmax, like the paper's Figure 8.

        Parameters
        ----------
        path : str or os.PathLike
            Output PNG.
        force : bool, default False
            Replace an existing file.
        title : str, optional
        """
        from .plot import plot_sweep

        plot_sweep(self, path, force=force, title=title)


def _parse_list(values: Any, convert, name: str):
    if isinstance(values, str):
        values = [v for v in values.split(",") if v.strip()]
    try:
        items = [convert(v) for v in np.atleast_1d(values).tolist()]
    except (TypeError, ValueError, ParameterError) as exc:
        raise ParameterError(f"{name}: {exc}") from exc
    if not items:
        raise ParameterError(f"{name} needs at least one value")
    return items


def sweep(
    mesh: Any,
    lmax: Sequence[int] = (10, 20, 40, 60),
    nu: Sequence[float] = (0.0, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3),
    regulariser: str = "laplace-beltrami",
    centre: Any = "centroid",
    weights: Any = None,
) -> SweepResult:
    """msd and xsd of radial fits over every (lmax, ν) pair.

    One assembly of the normal equations at the highest degree serves the whole grid, since
    each lower degree's system is its leading block.

    Parameters
    ----------
    mesh : trimesh.Trimesh, path or (n, 3) array_like
    lmax : sequence of int, or a comma-separated string
    nu : sequence of float, or a comma-separated string
    regulariser, centre, weights
        As for :func:`shrs.fit`.

    Returns
    -------
    SweepResult
        A cell whose system has no unique solution (an unregularised fit with fewer points
        than coefficients) is NaN; ``meta["unsolved"]`` lists those cells.

    Warns
    -----
    UnsolvedCellsWarning
        When some cells are NaN, naming them.
    """
    lmaxes = _parse_list(lmax, lambda v: check_lmax(int(v) if isinstance(v, str) else v), "lmax")
    nus = _parse_list(nu, lambda v: check_nu(float(v)), "nu")
    regulariser = check_regulariser(regulariser)
    vertices, faces, _ = _mesh_arrays(mesh)
    # In units of the mesh's size, as shrs.fit works (see there).
    unit = _core.unit_scale(vertices)
    vertices = vertices / unit
    w, _ = _weights(weights, vertices, faces)
    _core.check_memory("the normal equations of this sweep", _core.fit_bytes(len(vertices), max(lmaxes), 1))
    point = _centre(centre, vertices, faces, scale=unit)
    radii, theta, phi = _core.spherical_coordinates(vertices, point)
    msd, xsd = _core.sweep(theta, phi, radii, lmaxes, nus, regulariser, w)
    msd, xsd = msd * unit, xsd * unit
    unsolved = [(int(lmaxes[i]), float(nus[j])) for i, j in zip(*np.nonzero(np.isnan(msd)))]
    if unsolved:
        cells = ", ".join(f"(lmax {l}, nu {v:g})" for l, v in unsolved)
        warnings.warn(
            f"{len(unsolved)} of {msd.size} sweep cells have no unique fit and are NaN: {cells}; "
            f"{len(vertices)} points cannot determine that many coefficients without a penalty. "
            "Raise nu or lower lmax for them.",
            UnsolvedCellsWarning,
            stacklevel=2,
        )
    return SweepResult(
        lmax=np.asarray(lmaxes), nu=np.asarray(nus), msd=msd, xsd=xsd,
        regulariser=regulariser, n_vertices=len(vertices), meta={"unsolved": unsolved},
    )
