"""Cartesian SH fits over a spherical parametrisation, for meshes that are not star-shaped.

The radial fit describes a surface as ``r(θ, φ)`` along rays from a centre, which only
works when every ray meets the surface once. Here every vertex instead gets a direction
``u_i`` from a bijective, area-balanced map of the mesh onto the unit sphere
(:func:`spherical_map`, computed in Rust), and x, y and z are each fitted as an SH series
over those directions from one factorisation with three right-hand sides. See
``docs/nonstar.md``.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Optional, Union

import numpy as np

from . import _core
from .errors import MeshError, StarShapeWarning

METHODS = ("radial", "spherical-map", "auto")


@dataclass
class SphericalMap:
    """A map of a genus-0 mesh onto the unit sphere (see :func:`spherical_map`).

    Attributes
    ----------
    points : (n, 3) float ndarray
        Unit vector of each input vertex (vertices at the same position share one).
    flipped : int
        Triangles whose orientation is reversed on the sphere; 0 for a bijective map.
    distortion, conformal_distortion : dict
        ``p5``, ``p95`` and ``mean_abs_log`` of the per-face ratio of sphere-area share to
        mesh-area share, for the returned map and for the first (near-conformal) map.
    holes : int
        Boundary loops capped (by fans, without new vertices) before mapping.
    welded_points : (w, 3) float ndarray
        Unit vectors of the welded vertices.
    faces : (f, 3) int ndarray
        The closed welded mesh the map is defined on: input faces, then hole fillers.
    original_faces : int
        ``faces[original_faces:]`` are hole fillers.
    vertex_map : (n,) int ndarray
        Welded index of each input vertex.
    iterations, best_iteration : int
        Area-correction steps run over all passes, and the one returned.
    passes : int
        Planar passes run (each later one restarts from the previous pass's best map).
    mobius_shift : float
        Distance of the area-weighted centre of mass of the mapped vertices from the
        origin before the Möbius normalisation moved it there; 0 if it was not applied.
    coarse_vertices : int
        Vertices of the coarse level a coarse-to-fine map was prolonged from; 0 if the mesh
        was mapped at full size. For a coarse-to-fine map, ``conformal_distortion``,
        ``iterations``, ``best_iteration`` and ``passes`` describe the coarse level.
    seconds : float
        Wall time.
    """

    points: np.ndarray
    flipped: int
    distortion: dict
    conformal_distortion: dict
    holes: int
    welded_points: np.ndarray
    faces: np.ndarray
    original_faces: int
    vertex_map: np.ndarray
    iterations: int
    best_iteration: int
    passes: int = 1
    mobius_shift: float = 0.0
    coarse_vertices: int = 0
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """The scalar facts of the map.

        Returns
        -------
        dict
            ``flipped``, ``holes``, ``distortion``, ``conformal_distortion``,
            ``iterations``, ``best_iteration``, ``passes``, ``mobius_shift``,
            ``coarse_vertices`` and ``seconds``; JSON-serialisable.
        """
        return {
            "flipped": int(self.flipped), "holes": int(self.holes), "distortion": dict(self.distortion),
            "conformal_distortion": dict(self.conformal_distortion), "iterations": int(self.iterations),
            "best_iteration": int(self.best_iteration), "passes": int(self.passes),
            "mobius_shift": float(self.mobius_shift), "coarse_vertices": int(self.coarse_vertices),
            "seconds": float(self.seconds),
        }

    def locate(self, directions: np.ndarray) -> np.ndarray:
        """The face of :attr:`faces` whose spherical triangle holds each direction.

        Parameters
        ----------
        directions : (V, 3) float ndarray
            Directions on the sphere (any non-zero length).

        Returns
        -------
        (V,) int ndarray
            Indices into :attr:`faces`; ``>= original_faces`` for a hole filler.
        """
        return np.asarray(_core.locate_on_sphere(self.welded_points, self.faces,
                                                 np.ascontiguousarray(directions, dtype=np.float64)), dtype=np.int64)

    def filled(self, directions: np.ndarray) -> np.ndarray:
        """Whether directions fall in the spherical triangles of hole fillers.

        Parameters
        ----------
        directions : (V, 3) float ndarray
            As for :meth:`locate`.

        Returns
        -------
        (V,) bool ndarray
        """
        if self.original_faces >= len(self.faces):
            return np.zeros(len(directions), dtype=bool)
        return self.locate(directions) >= self.original_faces

    def interpolate(self, values: np.ndarray, directions: np.ndarray, face: Optional[np.ndarray] = None) -> np.ndarray:
        """Per-vertex ``values`` at ``directions``, barycentric in the face holding each.

        The weights are those of the direction's central projection onto the face's plane,
        so a direction at a corner gets that corner's value exactly.

        Parameters
        ----------
        values : (w,) float ndarray
            One value per welded vertex (:attr:`welded_points`).
        directions : (V, 3) float ndarray
        face : (V,) int ndarray, optional
            :meth:`locate` of ``directions``, if already known.

        Returns
        -------
        (V,) float ndarray
            NaN where the direction falls in a hole filler.
        """
        q = np.asarray(directions, dtype=np.float64)
        if face is None:
            face = self.locate(q)
        a, b, c = (self.welded_points[self.faces[face, i]] for i in range(3))
        weights = np.stack([np.einsum("ij,ij->i", q, np.cross(b, c)), np.einsum("ij,ij->i", q, np.cross(c, a)),
                            np.einsum("ij,ij->i", q, np.cross(a, b))], axis=1)
        total = weights.sum(axis=1, keepdims=True)
        weights /= np.where(total > 0, total, 1.0)
        out = np.einsum("ij,ij->i", weights, np.asarray(values, dtype=np.float64)[self.faces[face]])
        out[face >= self.original_faces] = np.nan
        return out


#: Peak bytes of :func:`spherical_map` (coarse to fine, the default), measured as peak
#: resident memory over an idle import on icospheres of 10,242 to 163,842 vertices: a fixed
#: part for the coarse mesh's map and about 830 bytes per vertex for the finer levels'
#: Laplacians, solves and relaxation.
_MAP_FIXED_BYTES = 16 << 20
_MAP_BYTES_PER_VERTEX = 830


def map_bytes(n_vertices: int) -> int:
    """Bytes :func:`spherical_map` needs at its peak for a mesh of ``n_vertices`` vertices:
    what it checks against the memory budget (``SHRS_MAX_MEMORY``) before it starts."""
    return _MAP_FIXED_BYTES + _MAP_BYTES_PER_VERTEX * int(n_vertices)


def spherical_map(vertices: np.ndarray, faces: np.ndarray, max_iterations: int = 150,
                  mobius: bool = True, coarse_to_fine_above: Optional[int] = 2000) -> SphericalMap:
    """Map a genus-0 mesh (holes allowed) bijectively onto the unit sphere with balanced area.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    faces : (m, 3) int ndarray
        Consistently oriented triangles. Vertices with identical coordinates (texture
        seams) are welded first; boundary loops are capped by fans.
    max_iterations : int, default 150
        Area-correction steps over all passes; 0 gives the near-conformal starting map.
    mobius : bool, default True
        Finish with a Möbius normalisation that puts the area-weighted centre of mass of
        the mapped vertices at the origin (skipped if it would fold a triangle).
    coarse_to_fine_above : int or None, default 2000
        Meshes with more (welded) vertices are mapped coarse to fine: the area correction
        runs on the mesh collapsed to 1,000 vertices, and that map is prolonged to the full
        mesh level by level (3,000, 9,000, ... vertices), each level relaxed on the sphere
        without folding a face (docs/nonstar.md, step 7). Much faster on large meshes, and
        on the large meshes measured also less distorted; ``None`` maps at full size only.

    Returns
    -------
    SphericalMap

    Raises
    ------
    MeshError
        The mesh is not one manifold genus-0 surface once its holes are capped, or it has
        vertices in no face.
    """
    if faces is None or len(faces) == 0:
        raise MeshError("the spherical map needs a mesh with faces; a point set can only be fitted radially")
    _core.check_memory("the spherical map", map_bytes(len(vertices)))
    start = time.perf_counter()
    out = _core.spherical_map(np.ascontiguousarray(vertices, dtype=np.float64),
                              np.ascontiguousarray(faces, dtype=np.int64), max_iterations=int(max_iterations),
                              mobius=bool(mobius),
                              coarse_to_fine_above=_coarse_threshold(coarse_to_fine_above))
    seconds = time.perf_counter() - start
    return SphericalMap(
        points=out["points"], flipped=int(out["flipped"]), distortion=dict(out["distortion"]),
        conformal_distortion=dict(out["conformal_distortion"]), holes=int(out["holes"]),
        welded_points=out["welded_points"], faces=out["faces"], original_faces=int(out["original_faces"]),
        vertex_map=out["vertex_map"], iterations=int(out["iterations"]), best_iteration=int(out["best_iteration"]),
        passes=int(out["passes"]), mobius_shift=float(out["mobius_shift"]),
        coarse_vertices=int(out["coarse_vertices"]), seconds=seconds,
    )


def _coarse_threshold(value: Optional[int]) -> int:
    if value is None:
        return 2**63 - 1
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        from .errors import ParameterError

        raise ParameterError(f"coarse_to_fine_above={value!r} must be a vertex count >= 0, or None to map at full size only")
    return int(value)


def directions_to_angles(directions: np.ndarray):
    """(θ, φ) of (n, 3) unit vectors: polar angle from +z and azimuth from +x."""
    d = np.asarray(directions, dtype=np.float64)
    theta = np.arctan2(np.hypot(d[:, 0], d[:, 1]), d[:, 2])
    phi = np.arctan2(d[:, 1], d[:, 0])
    return np.ascontiguousarray(theta), np.ascontiguousarray(phi)


def check_method(method: Any) -> str:
    """Return ``method`` if it is one of :data:`METHODS`, or raise :class:`ParameterError`."""
    if not isinstance(method, str) or method not in METHODS:
        from .errors import ParameterError

        raise ParameterError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    return method


def choose_method(method: str, faces: Optional[np.ndarray], fold_area: float, tolerance: float,
                  crossing: Optional[float] = None, winding_inconsistent: bool = False):
    """(method, reason) for ``fit(method=...)``.

    ``fold_area`` is the share of the area facing away from the centre, ``crossing`` (when
    measured) the share of rays from the centre that cross the surface more than once. Either
    above ``tolerance`` means not star-shaped: folds show where a ray re-enters through a face
    turned inwards, the rays also catch surfaces without such faces (nested shells). Where the
    faces' winding is inconsistent the fold share means nothing and the rays alone decide.
    """
    if check_method(method) != "auto":
        return method, "requested"
    if faces is None:
        return "radial", "auto: a point set has no faces to map onto the sphere, so the radial fit is the only choice"
    rays = "" if crossing is None else (f"{100 * crossing:.2f}% of 2000 rays from the centre cross the surface more "
                                        f"than once (tolerance {100 * tolerance:g}%)")
    if winding_inconsistent and crossing is not None:
        share = f"the faces' winding is inconsistent, so by rays: {rays}"
        if crossing <= tolerance:
            return "radial", f"auto: star-shaped about its centre: {share}"
        return "spherical-map", f"auto: not star-shaped about its centre: {share}"
    share = f"{100 * fold_area:.2f}% of the surface area faces away from the centre (tolerance {100 * tolerance:g}%)"
    if rays:
        share = f"{share} and {rays}"
    crossing_bad = crossing is not None and crossing > tolerance
    if fold_area <= tolerance and not crossing_bad:
        return "radial", f"auto: star-shaped about its centre: {share}"
    why = ("rays cross the surface more than once (nested shells, or folds wound outwards)" if fold_area <= tolerance
           else "rays would cross the surface more than once")
    return "spherical-map", f"auto: not star-shaped about its centre: {share}, so {why}"


def fit_cartesian(vertices: np.ndarray, faces: np.ndarray, lmax: int, nu: Union[float, str], regulariser: str,
                  point_weights: Optional[np.ndarray], mapping: Optional[SphericalMap] = None, solver: str = "auto"):
    """Fit x, y, z over a spherical map; returns (map, fit dict from the core, seconds of the fit).

    A rule name for ``nu`` ("loo", "gcv", "lcurve") chooses one ν for all three coordinates:
    they share the influence matrix, and the scores sum their residuals.
    """
    if mapping is None:
        mapping = spherical_map(vertices, faces)
    if mapping.flipped:
        warnings.warn(
            f"the spherical map has {mapping.flipped} flipped triangle(s), so it is not bijective there and the "
            "fitted surface may fold; repair thin or degenerate triangles in the input",
            StarShapeWarning,
            stacklevel=4,
        )
    theta, phi = directions_to_angles(mapping.points)
    start = time.perf_counter()
    points = np.ascontiguousarray(vertices, dtype=np.float64)
    if isinstance(nu, str):
        result = _core.fit_auto_nu(theta, phi, points, lmax, regulariser, nu, 30, point_weights)
    else:
        result = _core.fit_directions(theta, phi, points, lmax, nu, regulariser, point_weights, solver)
    return mapping, result, theta, phi, time.perf_counter() - start


def cartesian_points(coefficients: np.ndarray, lmax: int, directions: Any) -> np.ndarray:
    """(V, 3) surface points of a Cartesian fit at (V, 3) directions on the sphere."""
    d = np.ascontiguousarray(directions, dtype=np.float64)
    theta, phi = directions_to_angles(d)
    return _core.synthesize(theta, phi, np.ascontiguousarray(coefficients), lmax)
