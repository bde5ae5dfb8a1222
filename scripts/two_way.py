"""Two-way distances and folds between a mesh and its remesh (tests and scripts only).

A remesh can stay close to the surface while leaving out whole ears and legs, which a
one-way distance does not see, so a comparison reports three things:

- fwd: distance from the remesh vertices to the original surface;
- rev: distance from the original vertices to the remesh surface;
- crumpled: share of remesh faces whose normal points against the original surface's
  normal at the nearest point (taken at the face centroid).

Distances are divided by the original's bounding-box diagonal.

TODO(after the `paper` branch merges): replace trimesh.proximity.closest_point with the
Rust closest-point kernel of ``shrs.quality``; trimesh's is pure numpy and slow.
"""

from __future__ import annotations

import numpy as np
import trimesh


def weld(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh with vertices at identical positions merged (OBJ texture seams)."""
    unique, inverse = np.unique(np.asarray(mesh.vertices), axis=0, return_inverse=True)
    return trimesh.Trimesh(unique, inverse.ravel()[np.asarray(mesh.faces)], process=False)


def two_way(original: trimesh.Trimesh, remeshed: trimesh.Trimesh) -> dict:
    """fwd/rev mean, p95, max (fractions of the bbox diagonal) and the crumpled share."""
    original = weld(original)
    diagonal = float(np.linalg.norm(original.bounds[1] - original.bounds[0]))
    _, fwd, _ = trimesh.proximity.closest_point(original, remeshed.vertices)
    _, rev, _ = trimesh.proximity.closest_point(remeshed, original.vertices)
    centroids = remeshed.triangles_center
    _, _, nearest = trimesh.proximity.closest_point(original, centroids)
    opposed = np.einsum("ij,ij->i", remeshed.face_normals, original.face_normals[nearest]) < 0
    out = {"crumpled": float(opposed.mean())}
    for name, d in (("fwd", fwd / diagonal), ("rev", rev / diagonal)):
        out[f"{name}_mean"] = float(d.mean())
        out[f"{name}_p95"] = float(np.percentile(d, 95))
        out[f"{name}_max"] = float(d.max())
    return out
