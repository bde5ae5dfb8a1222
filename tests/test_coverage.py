"""Issue 6: remeshed vertices carry the input residual and whether they fill a hole."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import shrs
from shrs import _core


def _ellipsoid(level=3, hole_axis=None, hole_degrees=30.0):
    vertices, faces = shrs.icosphere(level)
    if hole_axis is not None:
        axis = np.asarray(hole_axis, float) / np.linalg.norm(hole_axis)
        inside = vertices @ axis > np.cos(np.radians(hole_degrees))
        faces = faces[~inside[faces].any(axis=1)]
    x, y, z = vertices.T
    radius = 1 + 0.15 * x * y + 0.1 * z**3 + 0.05 * x**4  # radial bumps keep the icosphere's directions
    return trimesh.Trimesh(vertices=vertices * radius[:, None], faces=faces, process=False)


def test_closed_mesh_has_no_filled_vertices_and_residuals_carry_over():
    mesh = _ellipsoid(level=3)
    fit = shrs.fit(mesh, 3, 0.0, centre=[0, 0, 0])  # the bumps have degree 4: not fitted exactly
    remeshed = fit.remesh("icosphere", subdivisions=3)  # the input's own directions
    assert not remeshed.vertex_attributes["filled"].any()
    # At an input vertex the barycentric weights are one-hot, so the residual is the input's.
    np.testing.assert_allclose(remeshed.vertex_attributes["residual"], fit.residuals, rtol=1e-9, atol=1e-15)
    assert fit.residuals.max() > 1e-3  # so the check has teeth


def test_filled_marks_exactly_the_rays_through_the_hole():
    axis = np.array([1.0, -1.0, 2.0]) / np.sqrt(6)
    mesh = _ellipsoid(level=4, hole_axis=axis, hole_degrees=30.0)
    fit = shrs.fit(mesh, 8, 1e-4, centre=[0, 0, 0])
    remeshed = fit.remesh("icosphere", subdivisions=5)
    filled = remeshed.vertex_attributes["filled"].astype(bool)
    residual = remeshed.vertex_attributes["residual"]
    directions = remeshed.vertices / np.linalg.norm(remeshed.vertices, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(directions @ axis, -1, 1)))
    edge = 4.5  # about one level-4 edge, in degrees: the hole's rim is ragged by that much
    assert filled[angle < 30 - edge].all()
    assert not filled[angle > 30 + edge].any()
    assert np.isnan(residual[filled]).all() and np.isfinite(residual[~filled]).all()
    cap = (1 - np.cos(np.radians(30))) / 2  # the hole's share of all directions
    assert abs(filled.mean() - cap) < 0.015


def test_attributes_survive_ply_and_point_sets_get_none(tmp_path):
    fit = shrs.fit(_ellipsoid(level=3, hole_axis=[0, 0, 1]), 6, 1e-4, centre=[0, 0, 0])
    remeshed = fit.remesh("icosphere", subdivisions=3)
    path = shrs.save_mesh(remeshed, tmp_path / "out.ply")
    raw = trimesh.load(path, process=False).metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(raw["filled"], remeshed.vertex_attributes["filled"])
    points = shrs.fit(_ellipsoid(level=3).vertices, 4, 0.0).remesh("icosphere", subdivisions=2)
    assert "filled" not in points.vertex_attributes and "radius" in points.vertex_attributes


def test_ray_coverage_refuses_bad_input():
    vertices, faces = shrs.icosphere(1)
    with pytest.raises(shrs.MeshError, match="directions"):
        _core.ray_coverage(vertices, faces, [0.0, 0.0, 0.0], np.zeros((1, 3)), 8)
    with pytest.raises(shrs.MeshError, match="face 0"):
        _core.ray_coverage(vertices, faces + 100, [0.0, 0.0, 0.0], vertices, 8)
    with pytest.raises(shrs.ParameterError, match="neighbours"):
        _core.ray_coverage(vertices, faces, [0.0, 0.0, 0.0], vertices, 0)
