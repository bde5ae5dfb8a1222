"""Issue 7: genus-0 meshes that are not star-shaped (spherical map + Cartesian SH fit)."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

import shrs
from shrs import _core
from shrs.errors import MeshError

from conftest import REPO, shared_mesh

sys.path.insert(0, str(REPO / "scripts"))
from two_way import two_way, weld  # noqa: E402

LMAX, NU, LEVEL = 40, 1e-4, 5


def load(name: str) -> trimesh.Trimesh:
    return trimesh.load(shared_mesh(name), process=False)


def signed_face_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """det(a, b, c) per spherical triangle, by numpy (independent of the Rust count)."""
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    return np.einsum("ij,ij->i", a, np.cross(b, c))


# ---------------------------------------------------------------------------------------
# the map


@pytest.mark.parametrize("name", ["common3d__spot.obj", "igltut__bunny.off", "common3d__cheburashka.obj"])
def test_map_of_real_meshes_has_no_flipped_triangles(name):
    mesh = load(name)
    mapping = shrs.spherical_map(mesh.vertices, mesh.faces)
    assert mapping.flipped == 0
    welded = weld(mesh)
    # Recount flips with numpy on the welded mesh, and check the map is onto the sphere.
    points = mapping.welded_points
    assert np.allclose(np.linalg.norm(points, axis=1), 1.0, atol=1e-12)
    assert len(points) == len(welded.vertices)
    assert np.all(signed_face_areas(points, mapping.faces) > 0)
    # Bijective onto the sphere: the spherical triangles tile it once (total area 4π).
    a, b, c = points[mapping.faces[:, 0]], points[mapping.faces[:, 1]], points[mapping.faces[:, 2]]
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = 1 + np.einsum("ij,ij->i", a, b) + np.einsum("ij,ij->i", b, c) + np.einsum("ij,ij->i", c, a)
    solid = 2 * np.arctan2(num, den)
    assert solid.sum() == pytest.approx(4 * np.pi, rel=1e-9)
    # The area correction must improve on the near-conformal start a lot.
    assert mapping.distortion["mean_abs_log"] < 0.5 * mapping.conformal_distortion["mean_abs_log"]


# Measured, coarse to fine and relaxed: mean |log| 0.129 / 0.121 / 0.215 and p5 0.75 / 0.66 /
# 0.62 (docs/nonstar.md). Mapped at full size they were 0.050 / 0.134 / 0.679 and p5 0.83 /
# 0.70 / 0.37; before the restarted passes and the kernel untangling, cheburashka stalled
# at 3.05 / 0.003.
@pytest.mark.parametrize("name, mean_abs_log, p5", [("common3d__spot.obj", 0.16, 0.65), ("igltut__bunny.off", 0.16, 0.55),
                                                    ("common3d__cheburashka.obj", 0.3, 0.5)])
def test_area_correction_leaves_little_distortion(name, mean_abs_log, p5):
    mesh = load(name)
    mapping = shrs.spherical_map(mesh.vertices, mesh.faces)
    assert mapping.flipped == 0
    # Recomputed by numpy from the returned map, independently of the Rust summary.
    welded = np.zeros_like(mapping.welded_points)
    welded[mapping.vertex_map] = mesh.vertices
    sphere = trimesh.Trimesh(mapping.welded_points, mapping.faces, process=False).area_faces
    surface = trimesh.Trimesh(welded, mapping.faces, process=False).area_faces
    ratio = (sphere / sphere.sum()) / (surface / surface.sum())
    assert np.mean(np.abs(np.log(ratio))) < mean_abs_log
    assert np.percentile(ratio, 5) > p5
    assert mapping.passes >= 2  # the restarts are what get past the first pass's stall


def test_mobius_normalisation_puts_the_area_weighted_centre_of_mass_at_the_origin():
    mesh = load("common3d__spot.obj")
    plain = shrs.spherical_map(mesh.vertices, mesh.faces, mobius=False)
    normalised = shrs.spherical_map(mesh.vertices, mesh.faces)

    def centre(mapping):
        welded = np.zeros_like(mapping.welded_points)
        welded[mapping.vertex_map] = mesh.vertices
        area = trimesh.Trimesh(welded, mapping.faces, process=False).area_faces
        weight = np.zeros(len(welded))
        np.add.at(weight, mapping.faces.ravel(), np.repeat(area / 3, 3))
        return weight @ mapping.welded_points / weight.sum()

    before = np.linalg.norm(centre(plain))
    assert plain.mobius_shift == 0 and before > 1e-3
    assert normalised.mobius_shift == pytest.approx(before, rel=1e-6)
    assert np.linalg.norm(centre(normalised)) < 1e-9
    assert normalised.flipped == 0
    # A Möbius map preserves angles, so it is a small change to a map that is already balanced.
    assert abs(normalised.distortion["mean_abs_log"] - plain.distortion["mean_abs_log"]) < 0.02


def test_area_distortion_matches_a_numpy_computation():
    mesh = load("common3d__spot.obj")
    mapping = shrs.spherical_map(mesh.vertices, mesh.faces)
    welded = np.zeros_like(mapping.welded_points)
    welded[mapping.vertex_map] = mesh.vertices
    sphere = trimesh.Trimesh(mapping.welded_points, mapping.faces, process=False)
    surface = trimesh.Trimesh(welded, mapping.faces, process=False)
    ratio = (sphere.area_faces / sphere.area_faces.sum()) / (surface.area_faces / surface.area_faces.sum())
    p5, p95, mean_abs_log = _core.area_distortion(welded, mapping.welded_points, mapping.faces)
    assert mapping.distortion["p5"] == pytest.approx(p5)
    assert p5 == pytest.approx(np.percentile(ratio, 5), rel=1e-9)
    assert p95 == pytest.approx(np.percentile(ratio, 95), rel=1e-9)
    assert mean_abs_log == pytest.approx(np.mean(np.abs(np.log(ratio))), rel=1e-9)


def test_a_torus_is_refused_with_its_euler_characteristic():
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=16, minor_sections=8)
    with pytest.raises(MeshError, match="Euler characteristic 0"):
        shrs.fit(torus, 4, 1e-3, method="spherical-map")


def test_a_point_set_cannot_be_mapped():
    points = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(MeshError, match="needs a mesh with faces"):
        shrs.fit(points, 3, 1e-3, method="spherical-map")
    assert shrs.fit(points, 3, 1e-3, method="auto").method == "radial"


# ---------------------------------------------------------------------------------------
# the Cartesian fit


@pytest.mark.parametrize("regulariser", ["laplace-beltrami", "identity", "none"])
def test_cartesian_fit_solves_the_regularised_normal_equations(regulariser):
    mesh = trimesh.creation.icosphere(subdivisions=3)
    vertices = mesh.vertices * [2.0, 1.0, 0.5] + [0.1, -0.2, 0.3]
    lmax, nu = 6, 1e-3
    result = shrs.fit(trimesh.Trimesh(vertices, mesh.faces, process=False), lmax, nu, regulariser=regulariser,
                      method="spherical-map")
    assert result.coefficients.shape == ((lmax + 1) ** 2, 3)
    # Reference: numpy's dense solve of (AᵀA + νR) X = Aᵀ[x y z], with A the basis matrix.
    a = shrs.real_sh(result.theta, result.phi, lmax)
    degree = np.floor(np.sqrt(np.arange(a.shape[1]))).astype(int)
    penalty = {"laplace-beltrami": (degree * (degree + 1.0)) ** 2, "identity": np.ones(a.shape[1]),
               "none": np.zeros(a.shape[1])}[regulariser]
    expected = np.linalg.solve(a.T @ a + nu * np.diag(penalty), a.T @ vertices)
    assert np.allclose(result.coefficients, expected, rtol=1e-8, atol=1e-10)
    fitted = a @ expected
    distance = np.linalg.norm(vertices - fitted, axis=1)
    assert np.allclose(result.residuals, distance, atol=1e-10)
    assert result.msd == pytest.approx(distance.mean(), rel=1e-8)
    assert result.xsd == pytest.approx(distance.max(), rel=1e-8)
    assert np.allclose(result.reconstruct().vertices, fitted, atol=1e-10)


def test_an_ellipsoid_is_recovered_exactly_by_degree_one():
    # On the map of a sphere-like mesh, an affine image is linear in the directions up to
    # the map's own distortion, so a low-degree fit is already close; lmax 10 is exact to
    # well under a percent of the size.
    mesh = trimesh.creation.icosphere(subdivisions=3)
    vertices = mesh.vertices * [3.0, 1.0, 0.5]
    result = shrs.fit(trimesh.Trimesh(vertices, mesh.faces, process=False), 10, 0.0, method="spherical-map")
    assert result.msd < 0.01 * 3.0
    evaluated = result.evaluate(result.theta[:5], result.phi[:5])
    assert evaluated.shape == (5, 3)
    assert np.allclose(evaluated, vertices[:5] - result.signed_residuals[:5], atol=1e-10)


# ---------------------------------------------------------------------------------------
# method selection, persistence, CLI


def test_auto_picks_radial_for_a_star_shaped_mesh_and_the_map_otherwise():
    star = shrs.fit(load("igltut__bumpy.off"), 8, 1e-4, method="auto")
    assert star.method == "radial" and star.method_reason.startswith("auto: star-shaped")
    with warnings.catch_warnings():
        warnings.simplefilter("error", shrs.StarShapeWarning)  # the map path must not warn about star-shapedness
        spot = shrs.fit(load("common3d__spot.obj"), 8, 1e-4, method="auto")
    assert spot.method == "spherical-map" and "not star-shaped" in spot.method_reason
    assert shrs.fit(load("common3d__spot.obj"), 4, 1e-4, method="spherical-map").method_reason == "requested"
    with pytest.raises(shrs.ParameterError, match="unknown method"):
        shrs.fit(load("igltut__bumpy.off"), 4, 1e-4, method="cartesian")


def test_cartesian_remesh_carries_the_input_residual_through_the_map(tmp_path):
    mesh = load("tutte__mannequin.obj")
    result = shrs.fit(mesh, 16, 1e-4, method="spherical-map")
    out = result.remesh(subdivisions=4)
    filled = out.vertex_attributes["filled"].astype(bool)
    residual = out.vertex_attributes["residual"]
    assert np.array_equal(np.isnan(residual), filled)  # NaN exactly over the hole
    assert np.all(residual[~filled] >= 0) and residual[~filled].max() <= result.residuals.max() * (1 + 1e-12)
    # Barycentric in the face that holds each direction: exact at the map's own vertices,
    # and exact for any affine function of the point where the direction meets the face's plane.
    mapping = shrs.spherical_map(mesh.vertices, mesh.faces)
    welded = np.zeros(len(mapping.welded_points))
    welded[mapping.vertex_map] = result.residuals
    got = mapping.interpolate(welded, mapping.welded_points)
    off_rim = ~np.isin(np.arange(len(welded)), mapping.faces[mapping.original_faces:])  # rim: either face is right
    assert off_rim.sum() > 0.9 * len(welded)
    np.testing.assert_allclose(got[off_rim], welded[off_rim], rtol=0, atol=1e-12 * result.residuals.max())
    rng = np.random.default_rng(4)
    g, h = rng.normal(size=3), 0.3
    q = rng.normal(size=(500, 3))
    q /= np.linalg.norm(q, axis=1)[:, None]
    face = mapping.locate(q)
    a, b, c = (mapping.welded_points[mapping.faces[face, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    plane_point = q * (np.einsum("ij,ij->i", normal, a) / np.einsum("ij,ij->i", normal, q))[:, None]
    value = mapping.interpolate(mapping.welded_points @ g + h, q)
    inside = face < mapping.original_faces
    np.testing.assert_allclose(value[inside], (plane_point @ g + h)[inside], rtol=0, atol=1e-9)
    # A fit saved and loaded keeps what the residuals need.
    again = shrs.SHFit.load(result.save(tmp_path / "m"))
    np.testing.assert_array_equal(again.remesh(subdivisions=4).vertex_attributes["residual"], residual)


def test_auto_fits_radially_where_the_map_cannot_be_built():
    torus = trimesh.creation.torus(2.0, 0.7)  # genus 1: no bijective map to the sphere
    with pytest.raises(MeshError, match=r"Euler characteristic 0 .*\(genus 1: 1 handle"):
        shrs.fit(torus, 6, 1e-4, method="spherical-map")
    with pytest.warns(shrs.MeshQualityWarning, match="spherical map cannot be built"):
        with pytest.warns(shrs.StarShapeWarning):  # the radial fit of a torus folds, and says so
            result = shrs.fit(torus, 6, 1e-4, method="auto")
    assert result.method == "radial"
    assert "not star-shaped" in result.method_reason and "fitted radially" in result.method_reason
    # The same radial fit: compared on one thread, where fits are bitwise reproducible (on
    # two, the moment route's sums can round differently from run to run, by ~1e-11 here).
    threads = shrs.get_num_threads()
    shrs.set_num_threads(1)
    try:
        with pytest.warns(shrs.MeshQualityWarning), pytest.warns(shrs.StarShapeWarning):
            once = shrs.fit(torus, 6, 1e-4, method="auto")
        radial = shrs.fit(torus, 6, 1e-4, method="radial", star_check="ignore")
    finally:
        shrs.set_num_threads(threads)
    np.testing.assert_allclose(once.coefficients, radial.coefficients, rtol=0, atol=1e-12)


def nested_shells(inner_reversed: bool) -> trimesh.Trimesh:
    """Two concentric spheres (radii 1 and 0.5): every ray from the centre crosses twice."""
    v, f = shrs.icosphere(3)
    inner = f[:, ::-1] if inner_reversed else f
    return trimesh.Trimesh(np.vstack([v, 0.5 * v]), np.vstack([f, inner + len(v)]), process=False)


@pytest.mark.parametrize("inner_reversed", [False, True])
def test_nested_shells_are_not_star_shaped_for_auto_nor_in_a_batch(inner_reversed):
    # With both shells wound outwards no face turns its back on the centre (fold fraction 0):
    # only the rays see that the radius has two values everywhere.
    mesh = nested_shells(inner_reversed)
    with pytest.warns(shrs.StarShapeWarning, match="100.00% of 2000 rays"):
        with pytest.warns(shrs.MeshQualityWarning, match="spherical map cannot be built"):
            result = shrs.fit(mesh, 4, 1e-4, method="auto")
    assert result.method == "radial" and result.method_reason.startswith("auto: not star-shaped")
    assert "100.00% of 2000 rays" in result.method_reason and "fitted radially" in result.method_reason
    assert result.ray_multi_crossing_fraction == 1.0
    assert result.radial_fold_area_fraction == pytest.approx(0.2 if inner_reversed else 0.0, abs=1e-12)
    # A batch records instead of warning about star-shapedness: the reason and the ray figure
    # reach its result, and the fallback's warning its warnings column.
    (row,) = shrs.fit_many([mesh], 4, 1e-4, method="auto")
    assert row.status == "ok" and row.fit.method_reason == result.method_reason
    assert row.fit.ray_multi_crossing_fraction == 1.0
    assert any("spherical map cannot be built" in w for w in row.warnings)


def test_inconsistent_winding_is_not_mistaken_for_folds():
    # A sphere with ten faces wound the wrong way: "faces away from the centre" reads the
    # winding, so those faces looked like folds; the rays say the sphere is star-shaped.
    sphere = trimesh.creation.icosphere(3, radius=2.0)
    sphere.faces[:10] = sphere.faces[:10, ::-1]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = shrs.fit(sphere, 8, 1e-4)
    assert not [w for w in caught if issubclass(w.category, shrs.StarShapeWarning)]
    assert any("winding is inconsistent" in str(w.message) for w in caught if issubclass(w.category, shrs.MeshQualityWarning))
    assert result.msd < 1e-12 * 2.0  # the radius 2 is one constant term: fitted exactly
    auto = shrs.fit(sphere, 8, 1e-4, method="auto")
    assert auto.method == "radial" and "winding is inconsistent" in auto.method_reason
    # A mesh that really folds still warns, and says the winding inflates its first figure.
    spot = load("common3d__spot.obj")
    spot.faces[:20] = spot.faces[:20, ::-1]
    with pytest.warns(shrs.StarShapeWarning, match="winding is also inconsistent"):
        shrs.fit(spot, 4, 1e-4, method="radial")


def test_save_and_load_round_trip_a_cartesian_fit(tmp_path):
    result = shrs.fit(load("common3d__spot.obj"), 10, 1e-4, method="spherical-map")
    path = result.save(tmp_path / "spot")
    again = shrs.SHFit.load(path)
    assert again.method == "spherical-map" and again.is_cartesian
    assert np.array_equal(again.coefficients, result.coefficients)
    assert again.spherical_map == result.spherical_map
    assert again.method_reason == result.method_reason
    assert np.array_equal(again.remesh(subdivisions=3).vertices, result.remesh(subdivisions=3).vertices)
    assert np.array_equal(again.residuals, result.residuals)


def test_cli_reports_the_method_and_why(tmp_path):
    out = tmp_path / "spot.ply"
    run = subprocess.run([sys.executable, "-m", "shrs", "remesh", str(shared_mesh("common3d__spot.obj")), str(out),
                          "--lmax", "10", "--nu", "1e-4", "--method", "auto", "--sphere", "icosphere:3"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "method spherical-map (auto: not star-shaped" in run.stdout
    assert "0 flipped triangles" in run.stdout
    assert trimesh.load(out).is_watertight
    run = subprocess.run([sys.executable, "-m", "shrs", "fit", str(shared_mesh("common3d__spot.obj")), "--lmax", "6",
                          "--method", "spherical-map", "--nu", "1e-4", "--json"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["method"] == "spherical-map" and report["spherical_map"]["flipped"] == 0


# ---------------------------------------------------------------------------------------
# holes


def test_holes_are_capped_filled_and_marked():
    mesh = load("tutte__mannequin.obj")
    assert not mesh.is_watertight
    result = shrs.fit(mesh, 20, 1e-4, method="spherical-map")
    assert result.spherical_map["holes"] == 1 and result.spherical_map["flipped"] == 0
    assert len(result.residuals) == len(mesh.vertices)  # only the original vertices are fitted
    out = result.remesh(subdivisions=4)
    assert out.is_watertight and out.euler_number == 2
    filled = out.vertex_attributes["filled"].astype(bool)
    assert 0.01 < filled.mean() < 0.3
    # Filled vertices lie off the open surface (across its hole); the others lie on it.
    _, distance, _ = trimesh.proximity.closest_point(mesh, out.vertices)
    diagonal = np.linalg.norm(mesh.extents)
    assert np.median(distance[~filled]) < 0.005 * diagonal
    assert np.median(distance[filled]) > 5 * np.median(distance[~filled])


def _in_spherical_triangles(points, triangles, directions):
    """Brute force: which directions lie in any of the spherical triangles (and how close
    each is to a triangle's edge), as an independent reference for the Rust locator."""
    a, b, c = (points[triangles[:, i]] for i in range(3))
    sides = [directions @ np.cross(p, q).T for p, q in ((a, b), (b, c), (c, a))]
    inside = (sides[0] >= 0) & (sides[1] >= 0) & (sides[2] >= 0) & (directions @ (a + b + c).T > 0)
    margin = np.min([np.abs(side).min(axis=1) for side in sides], axis=0)
    return inside.any(axis=1), margin


@pytest.mark.parametrize("name,lmax,subdivisions", [("tutte__mannequin.obj", 20, 4), ("derived__bumpy-cube_hole.obj", 30, 5)])
def test_every_remesh_vertex_over_a_hole_is_marked_filled(name, lmax, subdivisions):
    # A hole's fan is capped from one of its own vertices, so its triangles are slivers
    # that reach far across the hole on the sphere; directions deep inside them are far
    # from all their corners. Those must be marked too (half of them were not, before the
    # locator walked across edges).
    mesh = load(name)
    result = shrs.fit(mesh, lmax, 1e-4, method="spherical-map")
    out = result.remesh(subdivisions=subdivisions)
    filled = out.vertex_attributes["filled"].astype(bool)
    vertices = shrs.icosphere(subdivisions)[0]
    directions = vertices / np.linalg.norm(vertices, axis=1)[:, None]
    fans = result.map_faces[int(result.map_original_faces):]
    want, margin = _in_spherical_triangles(result.map_points, fans, directions)
    decided = margin > 1e-12  # on a fan's edge either answer is right
    assert filled.sum() > 100
    np.testing.assert_array_equal(filled[decided], want[decided])
    # So no unmarked vertex is fill: all of them lie on the open surface (up to the fit's
    # error), where before the fix unmarked ones stood up to 17% of the diagonal off it.
    _, distance, _ = trimesh.proximity.closest_point(mesh, out.vertices)
    assert distance[~filled].max() < 0.015 * np.linalg.norm(mesh.extents)


def test_inpaint_with_the_map_is_watertight():
    out = shrs.inpaint(load("tutte__mannequin.obj"), 16, 1e-4, method="spherical-map", subdivisions=3, keep_input=False)
    assert out.is_watertight and out.euler_number == 2


# ---------------------------------------------------------------------------------------
# the targets at lmax 40 (icosphere level 5 remesh)


@pytest.fixture(scope="module")
def comparisons():
    cache = {}

    def get(name, nu=NU):
        if (name, nu) not in cache:
            mesh = load(name)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", shrs.StarShapeWarning)
                radial = shrs.fit(mesh, LMAX, nu, method="radial")
            mapped = shrs.fit(mesh, LMAX, nu, method="spherical-map")
            remesh = mapped.remesh(subdivisions=LEVEL)
            cache[name, nu] = (mapped, remesh, two_way(mesh, radial.remesh(subdivisions=LEVEL)), two_way(mesh, remesh))
        return cache[name, nu]

    return get


@pytest.mark.parametrize("name", ["common3d__spot.obj", "igltut__bunny.off"])
def test_targets_on_spot_and_bunny(comparisons, name):
    mapped, remesh, radial, ours = comparisons(name)
    assert mapped.spherical_map["flipped"] == 0
    assert ours["fwd_mean"] <= 0.003
    assert ours["rev_p95"] <= 0.015
    assert ours["crumpled"] <= 0.01
    assert remesh.is_watertight and remesh.euler_number == 2
    assert ours["rev_p95"] < radial["rev_p95"] and ours["crumpled"] < radial["crumpled"]


@pytest.mark.slow
@pytest.mark.parametrize("nu", [1e-4, 1e-3])
def test_cheburashka_beats_radial_at_lmax_40(comparisons, nu):
    # Measured rev p95 / crumpled %: at 1e-4 map 0.34 / 0.25 vs radial 3.58 / 3.40; at 1e-3
    # 0.59 / 0.05 vs 3.72 / 2.13 (docs/nonstar.md). The full-size map, before coarse to fine
    # with relaxation, had 0.62 / 2.29 and 0.94 / 0.67.
    mapped, remesh, radial, ours = comparisons("common3d__cheburashka.obj", nu)
    assert mapped.spherical_map["flipped"] == 0
    assert remesh.is_watertight and remesh.euler_number == 2
    assert ours["rev_p95"] < 0.2 * radial["rev_p95"]
    assert ours["crumpled"] < 0.25 * radial["crumpled"]


def decimated_armadillo() -> trimesh.Trimesh:
    """The armadillo cut to 15% of its faces (6,488 vertices), which CI can afford at lmax 40.

    ``agg=3`` keeps fast-simplification's output a closed genus-0 manifold; its default
    (7) leaves non-manifold edges on this mesh.
    """
    import fast_simplification

    mesh = load("igltut__armadillo.obj")
    vertices, faces = fast_simplification.simplify(mesh.vertices, mesh.faces, target_reduction=0.85, agg=3)
    out = trimesh.Trimesh(vertices, faces, process=False)
    assert out.is_watertight and out.euler_number == 2
    return out


def test_decimated_armadillo_beats_radial_at_lmax_40():
    # ν = 3e-4 minimises the map's rev p95 + crumpled over {1e-5, 1e-4, 3e-4, 1e-3} on this
    # mesh (docs/nonstar.md). Measured rev p95 / crumpled %: map 0.56 / 0.39, radial 3.31 / 7.09
    # (the full-size map had 0.72 / 0.57).
    mesh = decimated_armadillo()
    nu = 3e-4
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", shrs.StarShapeWarning)
        radial = two_way(mesh, shrs.fit(mesh, LMAX, nu, method="radial").remesh(subdivisions=LEVEL))
    mapped = shrs.fit(mesh, LMAX, nu, method="spherical-map")
    assert mapped.spherical_map["flipped"] == 0
    remesh = mapped.remesh(subdivisions=LEVEL)
    assert remesh.is_watertight and remesh.euler_number == 2
    ours = two_way(mesh, remesh)
    assert ours["rev_p95"] < 0.3 * radial["rev_p95"]
    assert ours["crumpled"] < 0.2 * radial["crumpled"]
    assert ours["fwd_mean"] < 0.5 * radial["fwd_mean"]


def test_the_full_armadillo_is_mapped_coarse_to_fine_and_beats_radial_at_lmax_40():
    # 43,243 vertices, above `coarse_to_fine_above`: the area correction runs on the mesh
    # collapsed to 1,000 vertices, and that map is relaxed on the sphere at each level as it
    # is prolonged (docs/nonstar.md, "Cost"). Measured at ν = 1e-3, fwd mean / rev p95 /
    # crumpled %: 0.14 / 0.53 / 0.11, radial 0.41 / 3.36 / 6.80 (the full-size map gave
    # 0.15 / 1.45 / 0.25). Mean |log| 0.32 and p5 0.39, against 1.08 and 0.0072 at full size.
    mesh = load("igltut__armadillo.obj")
    nu = 1e-3
    mapped = shrs.fit(mesh, LMAX, nu, method="spherical-map")
    info = mapped.spherical_map
    assert info["coarse_vertices"] == 1000
    mapping = shrs.spherical_map(mesh.vertices, mesh.faces)
    points = mapping.welded_points
    assert np.all(signed_face_areas(points, mapping.faces) > 0)
    a, b, c = points[mapping.faces[:, 0]], points[mapping.faces[:, 1]], points[mapping.faces[:, 2]]
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = 1 + np.einsum("ij,ij->i", a, b) + np.einsum("ij,ij->i", b, c) + np.einsum("ij,ij->i", c, a)
    assert (2 * np.arctan2(num, den)).sum() == pytest.approx(4 * np.pi, rel=1e-9)
    welded = np.zeros_like(points)
    welded[mapping.vertex_map] = mesh.vertices
    sphere = trimesh.Trimesh(points, mapping.faces, process=False).area_faces
    surface = trimesh.Trimesh(welded, mapping.faces, process=False).area_faces
    ratio = (sphere / sphere.sum()) / (surface / surface.sum())
    assert np.mean(np.abs(np.log(ratio))) < 0.45 and np.percentile(ratio, 5) > 0.25
    remesh = mapped.remesh(subdivisions=LEVEL)
    assert remesh.is_watertight and remesh.euler_number == 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", shrs.StarShapeWarning)
        radial = two_way(mesh, shrs.fit(mesh, LMAX, nu, method="radial").remesh(subdivisions=LEVEL))
    ours = two_way(mesh, remesh)
    assert ours["fwd_mean"] <= 0.003 and ours["rev_p95"] <= 0.01 and ours["crumpled"] <= 0.005
    assert ours["rev_p95"] < 0.5 * radial["rev_p95"] and ours["crumpled"] < 0.1 * radial["crumpled"]


def test_a_mesh_too_small_to_coarsen_is_mapped_at_full_size():
    mesh = load("igltut__bumpy.off")
    default = shrs.spherical_map(mesh.vertices, mesh.faces)
    # Asked to go coarse to fine, the bumpy sphere (1,250 vertices) cannot be halved to the
    # 1,000-vertex coarse level, so it takes the full-size passes: the very same map.
    asked = shrs.spherical_map(mesh.vertices, mesh.faces, coarse_to_fine_above=0)
    assert default.coarse_vertices == asked.coarse_vertices == 0
    assert np.array_equal(default.points, asked.points)
    with pytest.raises(shrs.errors.ParameterError, match="coarse_to_fine_above"):
        shrs.spherical_map(mesh.vertices, mesh.faces, coarse_to_fine_above=-1)


def test_the_python_example_in_docs_nonstar_runs(monkeypatch):
    shared_mesh("igltut__bunny.off")
    text = (REPO / "docs" / "nonstar.md").read_text()
    block = text.split("```python\n", 1)[1].split("```", 1)[0].replace("fit.remesh(subdivisions=5)",
                                                                          "fit.remesh(subdivisions=3)")
    monkeypatch.chdir(REPO)
    namespace: dict = {}
    exec(compile(block, "docs/nonstar.md", "exec"), namespace)
    assert namespace["fit"].method == "spherical-map" and namespace["points"].shape == (2, 3)
    assert namespace["out"].is_watertight
