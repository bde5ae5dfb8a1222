"""Sampling spheres, remeshing and inpainting."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import shrs

from conftest import shared_mesh


@pytest.mark.parametrize("subdivisions", [0, 1, 2, 3, 5])
def test_icosphere_counts_closed_outward(subdivisions):
    vertices, faces = shrs.icosphere(subdivisions)
    assert vertices.shape == (10 * 4**subdivisions + 2, 3)
    assert faces.shape == (20 * 4**subdivisions, 3)
    np.testing.assert_allclose(np.linalg.norm(vertices, axis=1), 1.0, atol=1e-15)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.euler_number == 2
    assert mesh.volume > 0  # outward winding
    normals = np.cross(*(mesh.triangles[:, 1:] - mesh.triangles[:, :1]).transpose(1, 0, 2))
    assert np.all(np.einsum("ij,ij->i", normals, mesh.triangles_center) > 0)
    # Shared vertices: no duplicates.
    assert len(np.unique(np.round(vertices, 12), axis=0)) == len(vertices)


@pytest.mark.parametrize("n_lat,n_lon", [(1, 3), (8, 16), (33, 70)])
def test_uv_sphere_counts_closed_outward_not_degenerate(n_lat, n_lon):
    vertices, faces = shrs.uv_sphere(n_lat, n_lon)
    assert len(vertices) == n_lat * n_lon + 2 and len(faces) == 2 * n_lat * n_lon
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert mesh.area_faces.min() > 1e-6 * mesh.area_faces.max()


def test_remesh_outputs_are_watertight_on_both_spheres():
    mesh = shrs.load(shared_mesh("igltut__bumpy.off"))
    fit = shrs.fit(mesh, 20, nu=1e-5)
    ico = fit.remesh("icosphere", subdivisions=4)
    uv = fit.remesh("uv", n_lat=40, n_lon=80)
    for out in (ico, uv):
        assert out.is_watertight and out.is_winding_consistent and out.euler_number == 2
        assert out.volume > 0
    assert len(ico.vertices) == 2562 and len(uv.vertices) == 40 * 80 + 2
    # The remesh lies on the fitted surface: its radii are the series' values.
    directions = (ico.vertices - fit.centre) / np.linalg.norm(ico.vertices - fit.centre, axis=1, keepdims=True)
    theta = np.arccos(np.clip(directions[:, 2], -1, 1))
    phi = np.arctan2(directions[:, 1], directions[:, 0])
    np.testing.assert_allclose(np.linalg.norm(ico.vertices - fit.centre, axis=1), fit.evaluate(theta, phi), atol=1e-12)
    assert shrs.remesh(mesh, 20, nu=1e-5, subdivisions=3).vertices.shape == (642, 3)


def _distances_to(reference, points):
    _, distance, _ = trimesh.proximity.closest_point(reference, points)
    return distance / np.linalg.norm(reference.bounds[1] - reference.bounds[0])


def test_inpainting_closes_the_cut_cap_without_ballooning():
    closed = shrs.load(shared_mesh("igltut__bumpy-cube.obj"))
    holed = shrs.load(shared_mesh("derived__bumpy-cube_hole.obj"))
    assert not holed.is_watertight
    out = shrs.inpaint(holed, lmax=40, nu=1e-5, keep_input=False)
    assert out.is_watertight and out.euler_number == 2
    distance = _distances_to(closed, out.vertices)
    assert distance.mean() <= 0.002
    assert distance.max() <= 0.05


def test_inpainting_without_regularisation_balloons():
    closed = shrs.load(shared_mesh("igltut__bumpy-cube.obj"))
    holed = shrs.load(shared_mesh("derived__bumpy-cube_hole.obj"))
    out = shrs.inpaint(holed, lmax=30, nu=0.0, subdivisions=4, keep_input=False)
    assert out.is_watertight
    assert _distances_to(closed, out.vertices).max() > 0.20


def test_demo_mesh_is_irregular_not_star_shaped_and_holed():
    mesh = shrs.demo_mesh()
    assert not mesh.is_watertight
    edges = mesh.edges_unique_length
    assert edges.max() / edges.min() > 4
    with pytest.warns(shrs.StarShapeWarning, match="not star-shaped"):
        fit = shrs.fit(mesh, 10, nu=1e-5)
    assert 0 < fit.radial_fold_fraction < 0.2


def test_per_vertex_passes_match_numpy_and_do_not_depend_on_the_thread_count():
    # Enough points for many parallel chunks; one bad value placed late, so a parallel
    # search has to report the first one, not whichever a thread finds.
    from shrs import _core

    rng = np.random.default_rng(5)
    points = rng.normal(size=(50_000, 3)) + [3.0, -1.0, 0.5]
    results = {}
    try:
        for threads in (1, 2):
            shrs.set_num_threads(threads)
            centroid = np.asarray(_core.vertex_centroid(points))
            r, theta, phi = _core.spherical_coordinates(points, centroid)
            results[threads] = (centroid, r, theta, phi)
            bad = points.copy()
            bad[[41_000, 45_000]] = np.nan
            with pytest.raises(shrs.MeshError, match="41000"):
                _core.vertex_centroid(bad)
    finally:
        shrs.set_num_threads(0)
    centroid, r, theta, phi = results[1]
    np.testing.assert_allclose(centroid, points.mean(axis=0), rtol=0, atol=1e-14 * np.abs(points).max())
    rel = points - centroid
    np.testing.assert_allclose(r, np.linalg.norm(rel, axis=1), rtol=1e-15)
    np.testing.assert_allclose(theta, np.arccos(rel[:, 2] / np.linalg.norm(rel, axis=1)), atol=1e-12)
    np.testing.assert_allclose(phi, np.arctan2(rel[:, 1], rel[:, 0]), atol=1e-15)
    for a, b in zip(results[1], results[2]):
        np.testing.assert_array_equal(a, b)
