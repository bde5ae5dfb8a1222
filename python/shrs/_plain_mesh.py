"""A mesh as plain arrays, for the command line's paths that need no trimesh.

``import trimesh`` takes about a second (it pulls in scipy.spatial and networkx), longer than
a whole 10k-vertex fit, remesh and write. ``shrs inpaint`` and ``shrs batch`` read meshes
with the Rust readers and write PLY themselves, so they carry the arrays in a
:class:`PlainMesh` and import trimesh only for a format they cannot write. Every public
function still returns a ``trimesh.Trimesh`` (:meth:`PlainMesh.to_trimesh`).
"""

from __future__ import annotations

import sys
from typing import Any, Dict, Optional

import numpy as np


def is_trimesh(value: Any) -> bool:
    """Whether ``value`` is a ``trimesh.Trimesh``, without importing trimesh to find out.

    Nothing can be a Trimesh before trimesh has been imported, so the check is free then.
    """
    module = sys.modules.get("trimesh")
    return module is not None and isinstance(value, module.Trimesh)


class PlainMesh:
    """Vertices, faces and the per-vertex and per-face attributes shrs writes; no processing.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    faces : (m, 3) int ndarray
    metadata : dict, optional
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, metadata: Optional[Dict[str, Any]] = None):
        self.vertices = vertices
        self.faces = faces
        self.vertex_attributes: Dict[str, np.ndarray] = {}
        self.face_attributes: Dict[str, np.ndarray] = {}
        self.metadata: Dict[str, Any] = {} if metadata is None else metadata

    @property
    def is_watertight(self) -> bool:
        """trimesh's rule: every edge, corners sorted, is shared by exactly two faces."""
        faces = np.asarray(self.faces, dtype=np.int64)
        if len(faces) == 0:
            return True  # as trimesh says: no edge is unshared
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        key = edges[:, 0] * (int(edges.max()) + 1) + edges[:, 1]
        _, counts = np.unique(key, return_counts=True)
        return bool(np.all(counts == 2))

    def to_trimesh(self):
        """The same mesh as a ``trimesh.Trimesh`` (``process=False``), attributes and metadata kept."""
        import trimesh

        mesh = trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False, validate=False)
        mesh.vertex_attributes.update(self.vertex_attributes)
        mesh.face_attributes.update(self.face_attributes)
        mesh.metadata.update(self.metadata)
        return mesh

    def ply_bytes(self) -> bytes:
        """Binary little-endian PLY, byte for byte what ``to_trimesh().export(file_type="ply")`` writes.

        trimesh (5.x) writes float32 positions, faces as a uchar count and three int32
        indices, then each 1-D attribute as a property of its own type, in insertion order.
        tests/test_plain_mesh.py holds the two writers to the same bytes.
        """
        header = ["ply\nformat binary_little_endian 1.0\ncomment https://github.com/mikedh/trimesh\n",
                  f"element vertex {len(self.vertices)}\nproperty float x\nproperty float y\nproperty float z\n"]
        vertex_dtype = [("vertex", "<f4", (3,))]
        vertex_attributes = {k: np.asarray(v) for k, v in self.vertex_attributes.items()
                             if hasattr(v, "__len__") and len(v) == len(self.vertices)}
        face_attributes = {k: np.asarray(v) for k, v in self.face_attributes.items()}
        _describe(vertex_attributes, header, vertex_dtype)
        header.append(f"element face {len(self.faces)}\nproperty list uchar int vertex_indices\n")
        face_dtype = [("count", "<u1"), ("index", "<i4", (3,))]
        _describe(face_attributes, header, face_dtype)
        header.append("end_header\n")
        vertices = np.zeros(len(self.vertices), dtype=vertex_dtype)
        vertices["vertex"] = self.vertices
        for name, data in vertex_attributes.items():
            vertices[name] = data
        faces = np.zeros(len(self.faces), dtype=face_dtype)
        faces["count"] = 3
        faces["index"] = self.faces
        for name, data in face_attributes.items():
            faces[name] = data
        return "".join(header).encode("utf-8") + vertices.tobytes() + faces.tobytes()


#: trimesh's names for numpy's types in PLY headers.
_PLY_TYPES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "i8": "int64", "u4": "uint",
              "u8": "uint64", "f4": "float", "f2": "float16", "f8": "double"}


def _describe(attributes: Dict[str, np.ndarray], header: list, dtype: list) -> None:
    for name, data in attributes.items():
        if data.ndim != 1 or data.dtype.names is not None or data.dtype.str[1:] not in _PLY_TYPES:
            raise ValueError(f"attribute {name!r}: PlainMesh writes 1-D numeric attributes only")
        header.append(f"property {_PLY_TYPES[data.dtype.str[1:]]} {name}\n")
        dtype.append((name, data.dtype.newbyteorder("<")))
