"""Fits against known series, numpy solves of the same equations, and the paper's trends."""

from __future__ import annotations

import numpy as np
import pytest

import shrs

from conftest import fibonacci_directions, shared_mesh
from test_basis import scipy_real_sh


def directions_to_points(theta, phi, radii, centre=(0.0, 0.0, 0.0)):
    st = np.sin(theta)
    return np.asarray(centre) + radii[:, None] * np.column_stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)])


def penalty(lmax, regulariser):
    l = np.repeat(np.arange(lmax + 1), 2 * np.arange(lmax + 1) + 1)
    return {"laplace-beltrami": (l * (l + 1.0)) ** 2, "identity": np.ones_like(l, float), "none": np.zeros_like(l, float)}[regulariser]


def known_series(lmax, seed=0, scale=0.05):
    rng = np.random.default_rng(seed)
    k = (lmax + 1) ** 2
    coefficients = rng.normal(scale=scale, size=k) / (1 + np.repeat(np.arange(lmax + 1), 2 * np.arange(lmax + 1) + 1))
    coefficients[0] = 3.0 * np.sqrt(4 * np.pi)
    return coefficients


def test_recovers_a_degree_12_series_from_irregular_samples():
    lmax = 12
    truth = known_series(lmax, seed=4)
    theta, phi = fibonacci_directions(2500, jitter=0.08, seed=2)
    # Irregular: keep a random two thirds, denser in the north.
    rng = np.random.default_rng(5)
    keep = rng.random(len(theta)) < np.where(np.cos(theta) > 0, 0.9, 0.4)
    theta, phi = theta[keep], phi[keep]
    radii = scipy_real_sh(theta, phi, lmax) @ truth
    points = directions_to_points(theta, phi, radii)
    fit = shrs.fit(points, lmax, nu=0.0, centre=[0.0, 0.0, 0.0])
    np.testing.assert_allclose(fit.coefficients, truth, rtol=0, atol=1e-9)
    assert fit.msd < 1e-10
    assert fit.xsd < 1e-9
    assert fit.coefficients.shape == ((lmax + 1) ** 2,)
    # evaluate() is the fitted series: it reproduces the radii anywhere.
    t2, p2 = fibonacci_directions(50, jitter=0.3, seed=9)
    np.testing.assert_allclose(fit.evaluate(t2, p2), scipy_real_sh(t2, p2, lmax) @ truth, atol=1e-9)


@pytest.mark.parametrize("regulariser", ["laplace-beltrami", "identity", "none"])
@pytest.mark.parametrize("nu", [0.0, 3e-4])
@pytest.mark.parametrize("weighted", [False, True])
def test_equals_numpy_solve_of_the_same_normal_equations(regulariser, nu, weighted):
    lmax = 14
    theta, phi = fibonacci_directions(900, jitter=0.1, seed=7)
    rng = np.random.default_rng(8)
    radii = 2.0 + 0.3 * np.cos(3 * theta) * np.sin(2 * phi) + rng.normal(scale=0.02, size=len(theta))
    weights = rng.uniform(0.2, 3.0, size=len(theta)) if weighted else None
    points = directions_to_points(theta, phi, radii)
    fit = shrs.fit(points, lmax, nu=nu, regulariser=regulariser, centre=[0.0, 0.0, 0.0], weights=weights)

    a = scipy_real_sh(theta, phi, lmax)
    w = np.ones(len(theta)) if weights is None else weights
    lhs = a.T @ (w[:, None] * a) + nu * np.diag(penalty(lmax, regulariser))
    x = np.linalg.solve(lhs, a.T @ (w * radii))
    np.testing.assert_allclose(fit.coefficients, x, rtol=1e-8, atol=1e-8 * np.abs(x).max())
    residual = radii - a @ x
    np.testing.assert_allclose(fit.signed_residuals, residual, atol=1e-8)
    assert fit.msd == pytest.approx(np.abs(residual).mean(), rel=1e-7)
    assert fit.xsd == pytest.approx(np.abs(residual).max(), rel=1e-7)


def test_area_centre_and_area_weights_are_the_surface_quantities():
    import trimesh

    # A squashed, shifted sphere whose vertices crowd one side: area and vertex means differ.
    vertices, faces = shrs.icosphere(3)
    crowded = vertices + 0.5 * np.array([1.0, 0.0, 0.0])
    crowded /= np.linalg.norm(crowded, axis=1, keepdims=True)
    mesh = trimesh.Trimesh(vertices=crowded * [1.0, 1.0, 0.6] + [0.2, 0, 0], faces=faces, process=False)
    area_centre = (mesh.triangles_center * mesh.area_faces[:, None]).sum(0) / mesh.area
    assert np.linalg.norm(area_centre - mesh.vertices.mean(0)) > 0.05
    weighted = shrs.fit(mesh, 6, centre="area", weights="area")
    np.testing.assert_allclose(weighted.centre, area_centre, atol=1e-12)
    assert weighted.weights == "area"
    # weights="area" is the same fit as explicit barycentric areas (scale does not matter).
    vertex_area = np.zeros(len(mesh.vertices))
    np.add.at(vertex_area, mesh.faces.ravel(), np.repeat(mesh.area_faces / 3, 3))
    explicit = shrs.fit(mesh, 6, centre="area", weights=7.0 * vertex_area)
    np.testing.assert_allclose(weighted.coefficients, explicit.coefficients, rtol=1e-10, atol=1e-12)
    assert not np.allclose(weighted.coefficients, shrs.fit(mesh, 6, centre="area").coefficients, atol=1e-6)


def test_underdetermined_without_regularisation_names_the_fix():
    theta, phi = fibonacci_directions(30)
    points = directions_to_points(theta, phi, np.ones(30))
    with pytest.raises(shrs.SolveError, match=r"raise nu above 0 or lower lmax to at most 4"):
        shrs.fit(points, 6, nu=0.0, centre=[0, 0, 0])
    assert shrs.fit(points, 6, nu=1e-3, centre=[0, 0, 0]).lmax == 6


def test_reconstruct_keeps_faces_and_moves_vertices_to_fitted_radii():
    mesh = shrs.load(shared_mesh("igltut__bumpy.off"))
    fit = shrs.fit(mesh, 16, nu=1e-6)
    rebuilt = fit.reconstruct()
    np.testing.assert_array_equal(rebuilt.faces, mesh.faces)
    moved = np.linalg.norm(rebuilt.vertices - mesh.vertices, axis=1)
    np.testing.assert_allclose(moved, fit.residuals, atol=1e-9)
    np.testing.assert_allclose(rebuilt.vertex_attributes["residual"], fit.residuals)


def test_save_and_load_round_trip_every_field(tmp_path):
    mesh = shrs.load(shared_mesh("igltut__bumpy.off"))
    fit = shrs.fit(mesh, 10, nu=2e-5, regulariser="identity", centre="area")
    path = fit.save(tmp_path / "fit.npz")
    back = shrs.SHFit.load(path)
    for name in shrs.SHFit._ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(fit, name))
    for name in shrs.SHFit._SCALARS:
        want = getattr(fit, name)
        if isinstance(want, float) and np.isnan(want):
            assert np.isnan(getattr(back, name)), name
        else:
            assert getattr(back, name) == want, name
    np.testing.assert_array_equal(back.faces, fit.faces)
    assert back.metadata["file_path"] == fit.metadata["file_path"]
    theta, phi = fibonacci_directions(40, jitter=0.2)
    np.testing.assert_array_equal(back.evaluate(theta, phi), fit.evaluate(theta, phi))


def test_paper_trends_on_the_closed_mannequin():
    mesh = shrs.load(shared_mesh("vhacd__mannequin.off"))
    # Table 1: at nu = 0, msd falls as lmax rises.
    table1 = shrs.sweep(mesh, lmax=[10, 20, 40, 60], nu=[0.0])
    assert np.all(np.diff(table1.msd[:, 0]) < 0), table1.msd[:, 0]
    # Table 2: nu weighs R against AᵀA, whose diagonal grows like n/(4π); the radii's
    # units cancel. The paper's mannequin had 1,693 vertices, so its nu grid is scaled by
    # n/1693 to ask for the same relative smoothing here.
    paper_nu = np.array([5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3])
    table2 = shrs.sweep(mesh, lmax=[20, 40, 60], nu=paper_nu * len(mesh.vertices) / 1693)
    for row in table2.msd[1:]:  # lmax 40 and 60: msd rises with nu at every step
        assert np.all(np.diff(row) > 0), row
    assert table2.msd[0, -1] > table2.msd[0].min()  # lmax 20: rises once nu is large enough
    # The sweep equals separate fits.
    single = shrs.fit(mesh, 40, nu=table2.nu[2], star_check="ignore")
    assert single.msd == pytest.approx(table2.msd[1, 2], rel=1e-9)
    assert single.xsd == pytest.approx(table2.xsd[1, 2], rel=1e-9)


def test_bad_faces_in_a_trimesh_name_the_face_and_vertex():
    import trimesh

    mesh = trimesh.Trimesh(vertices=np.eye(3), faces=np.array([[0, 1, 2], [0, 2, 7]]), process=False, validate=False)
    with pytest.raises(shrs.MeshError, match=r"face 1 refers to vertex 7, but the mesh has only 3 vertices"):
        shrs.fit(mesh, 0)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".off", ".stl"])
def test_load_keeps_vertices_as_written_and_merges_only_when_asked(tmp_path, suffix):
    import trimesh

    vertices, faces = shrs.icosphere(1)
    # Split the mesh into one triangle soup: every face has its own three vertices.
    soup = trimesh.Trimesh(vertices=vertices[faces].reshape(-1, 3), faces=np.arange(3 * len(faces)).reshape(-1, 3), process=False)
    path = tmp_path / f"soup{suffix}"
    soup.export(path)
    loaded = shrs.load(path)
    assert len(loaded.vertices) == 3 * len(faces)
    np.testing.assert_allclose(loaded.vertices, soup.vertices, atol=1e-6)
    merged = shrs.load(path, merge_vertices=True)
    assert len(merged.vertices) == len(vertices)
