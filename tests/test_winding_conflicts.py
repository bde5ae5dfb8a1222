"""The winding check behind the star-shape figures, in Rust since issue 18 (np.unique over
every directed edge took 0.9 s of a 130k-vertex fit), against numpy's count."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from shrs import _core
from shrs._fit import winding_conflicts
from shrs.errors import MeshError


def numpy_count(faces):
    edges = np.asarray(faces, dtype=np.int64)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    return len(edges) - len(np.unique(edges, axis=0))


@pytest.mark.parametrize("flipped_fraction", [0.0, 0.01, 0.3, 1.0])
def test_count_matches_numpy_with_faces_flipped_and_repeated(flipped_fraction):
    faces = trimesh.creation.icosphere(subdivisions=4).faces.copy()
    rng = np.random.default_rng(int(flipped_fraction * 100))
    flip = rng.random(len(faces)) < flipped_fraction
    faces[flip] = faces[flip][:, ::-1]
    faces = np.vstack([faces, faces[rng.integers(0, len(faces), 7)]])
    expected = numpy_count(faces)
    assert winding_conflicts(faces) == expected
    if flipped_fraction == 0.0:
        assert expected == 21  # only the seven repeated faces


def test_empty_and_bad_faces():
    assert winding_conflicts(np.zeros((0, 3), dtype=np.int64)) == 0
    with pytest.raises(MeshError, match="face 1"):
        _core.winding_conflicts(np.array([[0, 1, 2], [0, -1, 2]], dtype=np.int64))
