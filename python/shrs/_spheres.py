"""Sphere meshes (icosphere, UV sphere) and the real SH basis at given angles."""

from __future__ import annotations

from typing import Any, Optional

import numpy as np

from . import _core
from ._args import _float_array, check_lmax, check_sphere_args, check_subdivisions, check_uv
from .errors import ParameterError


# ---------------------------------------------------------------------------------------
# spheres, basis, workflows


def icosphere(subdivisions: int):
    """A unit icosphere: an icosahedron subdivided ``subdivisions`` times.

    Parameters
    ----------
    subdivisions : int
        Level ``s >= 0``.

    Returns
    -------
    vertices : (10·4^s + 2, 3) float ndarray
        Unit vectors.
    faces : (20·4^s, 3) int ndarray
        Counter-clockwise seen from outside (outward normals).
    """
    return _core.icosphere(check_subdivisions(subdivisions))


def uv_sphere(n_lat: int, n_lon: int):
    """A unit UV sphere with ``n_lat`` rings of ``n_lon`` points plus two poles.

    Parameters
    ----------
    n_lat : int
        Rings of latitude, ``>= 1``.
    n_lon : int
        Points per ring, ``>= 3``.

    Returns
    -------
    vertices : (n_lat·n_lon + 2, 3) float ndarray
    faces : (2·n_lat·n_lon, 3) int ndarray
        Outward winding, no degenerate triangles.
    """
    return _core.uv_sphere(*check_uv(n_lat, n_lon))


def sphere_mesh(sphere: str = "icosphere", subdivisions: Optional[int] = None, n_lat: Optional[int] = None,
                n_lon: Optional[int] = None):
    """(vertices, faces) of the named sampling sphere; see :meth:`SHFit.remesh`."""
    spec = check_sphere_args(sphere, subdivisions, n_lat, n_lon)
    if spec["sphere"] == "icosphere":
        return icosphere(spec["subdivisions"])
    return uv_sphere(spec["n_lat"], spec["n_lon"])


def real_sh(theta: Any, phi: Any, lmax: int) -> np.ndarray:
    """The real orthonormal SH basis matrix.

    Parameters
    ----------
    theta, phi : (n,) array_like of float
        Polar angle and azimuth in radians.
    lmax : int
        Highest degree.

    Returns
    -------
    (n, (lmax + 1)²) float ndarray
        ``A[i, l² + l + m] = Y_lm(θ_i, φ_i)``.
    """
    lmax = check_lmax(lmax)
    t = _float_array(theta, "theta", 1)
    p = _float_array(phi, "phi", 1)
    if t.shape != p.shape:
        raise ParameterError(f"theta and phi must have the same shape, got {t.shape} and {p.shape}")
    _check_angles(t, p)
    return _core.real_sh(t, p, lmax)


def auto_subdivisions(n_vertices: int, cap: int = 7) -> int:
    """The smallest icosphere level with at least ``n_vertices`` vertices (at most ``cap``)."""
    level = 0
    while 10 * 4**level + 2 < n_vertices and level < cap:
        level += 1
    return level


def _check_angles(theta: np.ndarray, phi: np.ndarray) -> None:
    finite = np.isfinite(theta) & np.isfinite(phi)
    if not finite.all():
        i = int(np.argmin(finite))
        raise ParameterError(
            f"the evaluation angles must be finite, but direction {i} is theta={float(theta[i])}, phi={float(phi[i])}; "
            "pass finite theta and phi in radians"
        )
