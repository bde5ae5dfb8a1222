"""Quality report and star-shapedness diagnostic (issue 5), against brute force, trimesh and
closed forms."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

import shrs
from shrs import _core

from conftest import shared_mesh


def _sphere(level, radius=1.0):
    v, f = shrs.icosphere(level)
    return trimesh.Trimesh(vertices=radius * v, faces=f, process=False)


def _brute_closest(vertices, faces, queries):
    """Closest distances by projecting onto every triangle (vectorised, small meshes only)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    best = np.full(len(queries), np.inf)
    # Sample each triangle densely in barycentric coordinates; exact enough for 1e-3 checks
    # is not good enough here, so use trimesh's exact per-triangle routine instead.
    for start in range(0, len(queries), 64):
        q = queries[start:start + 64]
        points = trimesh.triangles.closest_point(
            np.repeat(np.stack([a, b, c], axis=1)[None], len(q), axis=0).reshape(-1, 3, 3),
            np.repeat(q, len(faces), axis=0),
        )
        d = np.linalg.norm(points - np.repeat(q, len(faces), axis=0), axis=1).reshape(len(q), -1)
        best[start:start + 64] = d.min(axis=1)
    return best


def test_closest_points_match_brute_force_and_trimesh():
    mesh = shrs.load(shared_mesh("igltut__bumpy.off"))
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    rng = np.random.default_rng(1)
    lo, hi = v.min(axis=0), v.max(axis=0)
    queries = rng.uniform(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), size=(300, 3))
    distances, face, points = _core.closest_points(v, f, queries)
    np.testing.assert_allclose(distances, _brute_closest(v, f, queries[:]), rtol=1e-9, atol=1e-12)
    _, ref_distance, _ = trimesh.proximity.closest_point(mesh, queries)
    np.testing.assert_allclose(distances, ref_distance, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(points - queries, axis=1), distances, rtol=1e-12)


def test_ray_crossings_match_trimesh_on_a_non_star_mesh():
    mesh = shrs.load(shared_mesh("common3d__cheburashka.obj"))
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    centre = v.mean(axis=0)
    from shrs._quality import fibonacci_sphere

    directions = fibonacci_sphere(150)
    counts = _core.ray_crossings(v, f, list(centre), directions)
    _, rays, _ = mesh.ray.intersects_location(np.repeat(centre[None], len(directions), axis=0), directions,
                                              multiple_hits=True)
    reference = np.bincount(rays, minlength=len(directions))
    np.testing.assert_array_equal(counts, reference)
    assert counts.max() >= 3 and counts.min() >= 1


def test_star_shapedness_figures():
    star = shrs.star_shapedness(shrs.load(shared_mesh("igltut__bumpy.off")), [0.0, 0.0, 0.0])
    assert star.multi_crossing_fraction == 0 and star.no_crossing_fraction == 0 and star.fold_area_fraction == 0
    mesh = shrs.load(shared_mesh("common3d__cheburashka.obj"))
    cheb = shrs.star_shapedness(mesh, np.asarray(mesh.vertices).mean(axis=0))
    assert cheb.rays == 2000 and 0.02 < cheb.multi_crossing_fraction < 0.5
    with pytest.warns(shrs.StarShapeWarning, match=r"of 2000 rays from the centre cross the surface more than once"):
        fit = shrs.fit(mesh, 4)
    assert fit.ray_multi_crossing_fraction == pytest.approx(cheb.multi_crossing_fraction)


def test_quality_of_concentric_spheres_is_their_gap():
    inner, outer = _sphere(5, 1.0), _sphere(5, 1.2)
    report = shrs.quality(inner, outer)
    diagonal = 2 * np.sqrt(3)  # of the unit sphere's bounding box (icosphere vertices reach ±1)
    assert report.bbox_diagonal == pytest.approx(diagonal, rel=1e-3)
    # The faceting of a level-5 icosphere moves the surface inwards by at most ~1e-3.
    for summary in (report.forward, report.reverse):
        assert summary.mean == pytest.approx(0.2 / diagonal, rel=1e-2)
        assert summary.p95 == pytest.approx(0.2 / diagonal, rel=1e-2)
    assert report.crumpled_fraction == 0
    assert report.watertight and report.manifold and report.genus == 0
    assert report.min_angle_percentiles["min"] > 45
    assert report.sliver_fraction == 0
    assert report.nonpositive_radius_count is None


def test_quality_sees_a_lost_feature_only_in_reverse_and_counts_crumpled_faces():
    sphere = _sphere(4)
    bumped = sphere.copy()
    top = np.argmax(bumped.vertices[:, 2])
    bumped.vertices[top] *= 3.0  # a thin spike (an "ear") the sphere does not have
    report = shrs.quality(bumped, sphere)
    assert report.reverse.max > 5 * report.forward.max
    inverted = trimesh.Trimesh(vertices=sphere.vertices, faces=sphere.faces[:, ::-1], process=False)
    assert shrs.quality(sphere, inverted).crumpled_fraction == 1.0


def test_triangle_quality_and_topology_of_known_meshes():
    # Right isosceles triangles: smallest angle exactly 45 degrees.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    np.testing.assert_allclose(shrs._quality.min_angles(v, f), [45.0, 45.0])
    torus = trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=12)
    report = shrs.quality(torus, torus)
    assert report.watertight and report.genus == 1 and report.forward.max < 1e-12
    open_mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    report = shrs.quality(open_mesh, open_mesh)
    assert not report.watertight and report.genus is None


def test_remesh_reports_folds_through_the_centre():
    mesh = _sphere(3)
    fit = shrs.fit(mesh, 2)
    remeshed = fit.remesh(subdivisions=2)
    assert shrs.quality(mesh, remeshed).nonpositive_radius_count == 0
    fit.coefficients[:] = 0
    fit.coefficients[2] = 1.0  # r ∝ cos θ − ε: <= 0 exactly where z <= 0 on this sphere
    fit.coefficients[0] = -1e-3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", shrs.StarShapeWarning)
        folded = fit.remesh(subdivisions=2)
    count = shrs.quality(mesh, folded).nonpositive_radius_count
    assert count == int(np.sum(np.asarray(shrs.icosphere(2)[0])[:, 2] <= 0))


def test_quality_needs_faces():
    with pytest.raises(shrs.MeshError, match="no faces"):
        shrs.quality(np.zeros((4, 3)) + np.arange(4)[:, None], _sphere(1))


def test_cli_remesh_report(tmp_path, capsys):
    from shrs.cli import main

    out = tmp_path / "out.ply"
    code = main(["remesh", str(shared_mesh("igltut__bumpy.off")), str(out), "--lmax", "10", "--nu", "1e-5",
                 "--sphere", "icosphere:3", "--report"])
    assert code == 0
    text = capsys.readouterr().out
    assert "original->remesh" in text and "crumpled" in text and "genus 0" in text


def test_cli_pictures(tmp_path):
    from shrs.cli import main

    mesh = str(shared_mesh("igltut__bumpy.off"))
    residuals = tmp_path / "res.png"
    assert main(["fit", mesh, "--lmax", "6", "--plot", str(residuals)]) == 0
    remeshes = tmp_path / "remeshes.png"
    assert main(["plot", mesh, str(remeshes), "--lmax", "4", "--kind", "remesh", "--lmax-list", "2,4",
                 "--subdivisions", "2"]) == 0
    side = tmp_path / "side.png"
    assert main(["remesh", mesh, str(tmp_path / "o.obj"), "--lmax", "4", "--sphere", "icosphere:2", "--plot", str(side)]) == 0
    for path in (residuals, remeshes, side):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # An existing picture is refused before any work, with the usual exit code.
    assert main(["plot", mesh, str(remeshes), "--lmax", "4"]) == 7
