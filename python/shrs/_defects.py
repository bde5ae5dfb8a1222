"""Warnings for mesh defects that shrs fits through rather than refuses.

The radial fit samples the surface at the vertices, so these defects do not break it, but
each changes what the fit means; see docs/reliability.md.
"""

from __future__ import annotations

import warnings
from typing import Optional

import numpy as np

from . import _core
from .errors import MeshQualityWarning


def warn_mesh_defects(vertices: np.ndarray, faces: Optional[np.ndarray], weights_kind: str,
                      stacklevel: int = 3) -> tuple:
    """Warn about degenerate faces, duplicate and unreferenced vertices.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    faces : (m, 3) int ndarray or None
    weights_kind : str
        ``"none"``, ``"area"`` or ``"custom"``: duplicates only skew unweighted fits, and
        unreferenced vertices only lose weight under area weights.

    Returns
    -------
    tuple of int
        (degenerate faces, duplicate vertices, unreferenced vertices).
    """
    face_array = faces if faces is not None else np.zeros((0, 3), dtype=np.int64)
    counts = tuple(_core.mesh_defects(vertices, face_array))
    warn_defect_counts(counts, weights_kind, stacklevel + 1)
    return counts


def warn_defect_counts(counts: tuple, weights_kind: str, stacklevel: int) -> None:
    """Warn about defects counted by ``_core.mesh_defects`` or ``_core.mesh_survey``.

    Parameters
    ----------
    counts : tuple of int
        (degenerate faces, duplicate vertices, unreferenced vertices).
    weights_kind : str
        As for :func:`warn_mesh_defects`.
    stacklevel : int
        Passed to :func:`warnings.warn`.
    """
    degenerate, duplicate, unreferenced = counts
    problems = []
    if degenerate:
        problems.append(
            f"{degenerate} degenerate face(s) with zero area: they carry no area weight and no orientation "
            "for the star-shape check; the fit itself uses vertices and is otherwise unaffected"
        )
    if duplicate and weights_kind == "none":
        problems.append(
            f"{duplicate} vertex/vertices repeat the position of another: each copy counts as a sample, "
            'over-weighting those points; merge them (merge_vertices=True, --merge-vertices) or use weights="area"'
        )
    if unreferenced:
        effect = "get zero weight" if weights_kind == "area" else "are fitted as plain points"
        problems.append(f"{unreferenced} vertex/vertices belong to no face and {effect}")
    if problems:
        warnings.warn("mesh quality: " + "; ".join(problems), MeshQualityWarning, stacklevel=stacklevel)
