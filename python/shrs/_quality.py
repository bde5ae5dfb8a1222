"""How good is a remesh? Two-way surface distances, crumpling, triangle shape, topology,
and how far an input is from star-shaped about a centre."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Optional

import numpy as np

from . import _core
from ._args import _centre, _mesh_arrays, no_faces_error
from .errors import MeshError

#: Triangles with a smallest angle below this many degrees count as slivers.
SLIVER_DEGREES = 20.0
#: Directions the star-shapedness diagnostic casts rays along.
STAR_RAYS = 2000


@dataclass
class DistanceSummary:
    """One-way distances from a mesh's vertices to another surface, over the original's
    bounding-box diagonal.

    Attributes
    ----------
    mean, p95, max : float
    """

    mean: float
    p95: float
    max: float

    @classmethod
    def of(cls, distances: np.ndarray, scale: float) -> "DistanceSummary":
        d = np.asarray(distances) / scale
        return cls(float(d.mean()), float(np.percentile(d, 95)), float(d.max()))


@dataclass
class QualityReport:
    """What :func:`quality` measures. Every distance is over the original's bounding-box diagonal.

    Attributes
    ----------
    forward : DistanceSummary
        Remesh vertices → original surface (closest point). Its ``max`` is the spike measure.
    reverse : DistanceSummary
        Original vertices → remesh surface: catches lost features (an ear) that ``forward``
        cannot see.
    crumpled_fraction : float
        Share of remesh faces whose normal points against the original's face normal at the
        point nearest the face centroid.
    min_angle_percentiles : dict
        The remesh's per-triangle smallest angle in degrees at the 1st, 5th, 50th percentile
        (keys ``"p1"``, ``"p5"``, ``"p50"``) and its minimum (``"min"``).
    sliver_fraction : float
        Share of remesh triangles with a smallest angle below 20°.
    watertight, manifold : bool
        Of the remesh: every edge shared by exactly two faces; consistently wound faces and
        no edge shared by more than two.
    genus : int or None
        Of the remesh, from its Euler characteristic (None unless watertight with one component).
    nonpositive_radius_count : int or None
        Remesh vertices whose fitted radius is ≤ 0 (a fold through the centre); None when the
        remesh does not carry ``vertex_attributes["signed_radius"]`` (shrs remeshes do).
    bbox_diagonal : float
        The original's bounding-box diagonal, the unit of the distances.
    """

    forward: DistanceSummary
    reverse: DistanceSummary
    crumpled_fraction: float
    min_angle_percentiles: dict
    sliver_fraction: float
    watertight: bool
    manifold: bool
    genus: Optional[int]
    nonpositive_radius_count: Optional[int]
    bbox_diagonal: float

    def to_dict(self) -> dict:
        """The report as plain nested dicts.

        Returns
        -------
        dict
            JSON-ready: every field, with the distance summaries as dicts.
        """
        return asdict(self)

    def summary(self) -> str:
        """The report as a few human-readable lines.

        Returns
        -------
        str
            Distances both ways, crumpled share, triangle quality and topology.
        """
        f, r = self.forward, self.reverse
        lines = [
            f"distance remesh->original / diag: mean {f.mean:.3g}  p95 {f.p95:.3g}  max {f.max:.3g}",
            f"distance original->remesh / diag: mean {r.mean:.3g}  p95 {r.p95:.3g}  max {r.max:.3g}",
            f"crumpled faces {100 * self.crumpled_fraction:.2f}%  "
            f"min angle p1 {self.min_angle_percentiles['p1']:.1f} deg, median {self.min_angle_percentiles['p50']:.1f} deg, "
            f"below {SLIVER_DEGREES:g} deg {100 * self.sliver_fraction:.2f}%",
            f"watertight {self.watertight}  manifold {self.manifold}  genus {self.genus}"
            + ("" if self.nonpositive_radius_count is None else f"  radius <= 0 at {self.nonpositive_radius_count} vertices"),
        ]
        return "\n".join(lines)


def _faces_of(mesh: Any, what: str, needs: Optional[str] = None):
    vertices, faces, source = _mesh_arrays(mesh)
    if faces is None:
        raise no_faces_error(source, needs or f"quality needs two triangle meshes (the {what} mesh has none)")
    return vertices, faces, source


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    t = vertices[faces]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def min_angles(vertices: Any, faces: Any) -> np.ndarray:
    """Each triangle's smallest interior angle in degrees.

    Parameters
    ----------
    vertices : (V, 3) array_like of float
    faces : (F, 3) array_like of int

    Returns
    -------
    (F,) float ndarray
        0 for degenerate triangles.
    """
    t = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    angles = []
    for i in range(3):
        u = t[:, (i + 1) % 3] - t[:, i]
        v = t[:, (i + 2) % 3] - t[:, i]
        cos = np.einsum("ij,ij->i", u, v) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-300)
        angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    smallest = np.min(angles, axis=0)
    degenerate = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) == 0
    smallest[degenerate] = 0.0
    return smallest


def _topology(vertices: np.ndarray, faces: np.ndarray):
    """(watertight, manifold, genus) from the edge structure."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    watertight = bool(np.all(counts == 2))
    manifold = bool(np.all(counts <= 2) and mesh.is_winding_consistent)
    genus = None
    if watertight and len(mesh.split(only_watertight=False)) == 1:
        genus = int((2 - mesh.euler_number) // 2)
    return watertight, manifold, genus


#: Peak bytes of :func:`quality` per face, measured (peak resident memory over an idle
#: import, icosphere pairs of 20,480 to 327,680 faces each way): while the distances are
#: measured, about 430 per original face (its BVH, the triangle, centroid and normal arrays,
#: the reverse queries) and 90 per remesh face; while the remesh's topology is read
#: (trimesh's edges, their sort and unique, its face adjacency for the components), about
#: 820 per remesh face with 90 per original face still held.
_REPORT_BYTES_PER_ORIGINAL_FACE = (430, 90)
_REPORT_BYTES_PER_REMESH_FACE = (90, 820)


def report_bytes(original_faces: int, remesh_faces: int) -> int:
    """Bytes :func:`quality` needs at its peak for meshes of these face counts.

    The figure it checks against the memory budget (``SHRS_MAX_MEMORY``) before it builds
    anything; the CLI's ``--report`` checks it before the fit.
    """
    return max(o * int(original_faces) + r * int(remesh_faces)
               for o, r in zip(_REPORT_BYTES_PER_ORIGINAL_FACE, _REPORT_BYTES_PER_REMESH_FACE))


def quality(original: Any, remeshed: Any) -> QualityReport:
    """Measure a remesh against the surface it approximates.

    Works for any two triangle meshes (the remesh need not come from shrs).

    Parameters
    ----------
    original : trimesh.Trimesh, str or os.PathLike
        The reference surface.
    remeshed : trimesh.Trimesh, str or os.PathLike
        The approximation. If it has ``vertex_attributes["signed_radius"]`` (as
        :meth:`SHFit.remesh` sets), radii ≤ 0 are counted.

    Returns
    -------
    QualityReport
    """
    ov, of, _ = _faces_of(original, "original")
    rv, rf, source = _faces_of(remeshed, "remeshed")
    _core.check_memory("the quality report", report_bytes(len(of), len(rf)))
    # Both in units of the original's size (an exact power of two): every figure is a ratio or
    # an angle, and the squares inside them would under- or overflow at 1e-160 or 1e155.
    unit = _core.unit_scale(ov)
    ov, rv = np.ascontiguousarray(ov / unit), np.ascontiguousarray(rv / unit)
    scale = float(np.linalg.norm(ov.max(axis=0) - ov.min(axis=0)))
    if not scale > 0:
        raise MeshError("the original mesh has a zero bounding box, so relative distances are undefined")
    forward, _, _ = _core.closest_points(ov, of, rv)
    reverse, _, _ = _core.closest_points(rv, rf, ov)
    centroids = np.ascontiguousarray(rv[rf].mean(axis=1))
    _, nearest_face, _ = _core.closest_points(ov, of, centroids)
    alignment = np.einsum("ij,ij->i", _face_normals(rv, rf), _face_normals(ov, of)[nearest_face])
    crumpled = float(np.mean(alignment < 0))
    angles = min_angles(rv, rf)
    watertight, manifold, genus = _topology(rv, rf)
    signed = getattr(source, "vertex_attributes", {}).get("signed_radius") if source is not None else None
    return QualityReport(
        forward=DistanceSummary.of(forward, scale),
        reverse=DistanceSummary.of(reverse, scale),
        crumpled_fraction=crumpled,
        min_angle_percentiles={
            "min": float(angles.min()),
            "p1": float(np.percentile(angles, 1)),
            "p5": float(np.percentile(angles, 5)),
            "p50": float(np.percentile(angles, 50)),
        },
        sliver_fraction=float(np.mean(angles < SLIVER_DEGREES)),
        watertight=watertight,
        manifold=manifold,
        genus=genus,
        nonpositive_radius_count=None if signed is None else int(np.sum(np.asarray(signed) <= 0)),
        bbox_diagonal=scale * unit,
    )


@dataclass
class StarShapedness:
    """How far a mesh is from star-shaped about a centre.

    Attributes
    ----------
    fold_face_fraction, fold_area_fraction : float
        Share of faces (by count, by area) whose orientation flips under radial projection.
    multi_crossing_fraction : float
        Share of ``rays`` directions from the centre whose ray crosses the surface more
        than once (0 for a star-shaped mesh).
    no_crossing_fraction : float
        Share whose ray never meets the surface (through a hole of an open mesh).
    rays : int
        Directions cast (near-uniform Fibonacci directions).
    """

    fold_face_fraction: float
    fold_area_fraction: float
    multi_crossing_fraction: float
    no_crossing_fraction: float
    rays: int


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit directions on a Fibonacci spiral."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (3 - np.sqrt(5)) * np.arange(n)
    s = np.sqrt(1 - z * z)
    return np.column_stack([s * np.cos(phi), s * np.sin(phi), z])


def star_shapedness(mesh: Any, centre: Any = "centroid", rays: int = STAR_RAYS) -> StarShapedness:
    """Star-shapedness diagnostic of a mesh about ``centre``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, str or os.PathLike
    centre : {"centroid", "area"}, (3,) array_like of float, or None
        As for :func:`shrs.fit`: the vertex mean (default; also ``None``), the
        area-weighted surface centroid, or a point.
    rays : int, default 2000

    Returns
    -------
    StarShapedness

    Raises
    ------
    ParameterError
        If ``centre`` is none of those.
    MeshError
        If the mesh has no faces.
    """
    vertices, faces, _ = _faces_of(mesh, "input", needs="star-shapedness needs a mesh with faces")
    unit = _core.unit_scale(vertices)  # as fit measures it: the shares are scale-free, the determinants not
    vertices = np.ascontiguousarray(vertices / unit)
    point = _centre("centroid" if centre is None else centre, vertices, faces, warn=False, scale=unit)
    return _star_arrays(vertices, faces, point, rays)


def _star_arrays(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray, rays: int = STAR_RAYS) -> StarShapedness:
    fold_faces, fold_area = _core.radial_folds(vertices, faces, [float(c) for c in centre])
    counts = _core.ray_crossings(vertices, faces, [float(c) for c in centre], fibonacci_sphere(rays))
    return StarShapedness(
        fold_face_fraction=float(fold_faces),
        fold_area_fraction=float(fold_area),
        multi_crossing_fraction=float(np.mean(counts > 1)),
        no_crossing_fraction=float(np.mean(counts == 0)),
        rays=int(rays),
    )
