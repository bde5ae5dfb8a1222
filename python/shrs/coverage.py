"""Per-vertex attributes of remeshed surfaces: which vertices fill holes, and the input residual there.

The rule (the kernel is ``shrs._core.ray_coverage``, see ``src/coverage.rs``): a remeshed
vertex along direction ``u`` from the fit's centre is *covered* when the ray along ``u``
meets an input triangle, and *filled* when it meets none, i.e. it sits over a hole and
only the fit put it there. A covered vertex takes the input residual interpolated
barycentrically at the first hit; a filled one gets NaN.
"""

from __future__ import annotations

from typing import Any, Dict

import numpy as np

from . import _core


def input_vertices(fit: Any) -> np.ndarray:
    """The input vertices, rebuilt from the fit's spherical coordinates.

    Parameters
    ----------
    fit : SHFit

    Returns
    -------
    (n, 3) float ndarray
    """
    st = np.sin(fit.theta)
    directions = np.column_stack([st * np.cos(fit.phi), st * np.sin(fit.phi), np.cos(fit.theta)])
    return fit.centre + fit.radii[:, None] * directions


def remesh_attributes(fit: Any, directions: np.ndarray, neighbours: int = 8) -> Dict[str, np.ndarray]:
    """``filled`` and ``residual`` for remeshed vertices along ``directions``.

    Parameters
    ----------
    fit : SHFit
        A fit of a mesh (with faces); a fit of a point set or one made from coefficients
        alone has no triangles to cover anything, and gets no attributes.
    directions : (V, 3) array_like of float
        The remeshed vertices' directions from ``fit.centre``.
    neighbours : int, default 8
        Nearest input vertices whose faces are tested per ray.

    Returns
    -------
    dict
        ``"filled"``: (V,) uint8, 1 where no input face meets the ray; ``"residual"``:
        (V,) float, ``|fitted r − r|`` interpolated from the input, NaN where filled.
        Empty when the fit has no faces.
    """
    if fit.faces is None or len(fit.faces) == 0 or len(fit.radii) == 0:
        return {}
    directions = np.ascontiguousarray(directions, dtype=np.float64)
    faces = np.ascontiguousarray(fit.faces, dtype=np.int64)
    # In units of the mesh's size, as the fit was made: the ray tests' determinants are cubes.
    points = input_vertices(fit)
    unit = _core.unit_scale(points)
    face, weights = _core.ray_coverage(np.ascontiguousarray(points / unit), faces,
                                       np.asarray(fit.centre, dtype=np.float64) / unit, directions, int(neighbours))
    filled = face < 0
    corners = faces[np.where(filled, 0, face)]
    residual = np.einsum("ij,ij->i", weights, np.asarray(fit.residuals)[corners])
    residual[filled] = np.nan
    return {"filled": filled.astype(np.uint8), "residual": residual}
