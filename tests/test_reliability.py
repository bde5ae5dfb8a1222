"""Issue 3 (reliability): every bad input gets a typed error or a warned, documented
behaviour; no panic reaches Python; the CLI fails in one line with its exit code; outputs
are atomic; Ctrl-C stops a long fit; threads agree with serial calls.

Each test here is a row of the table in docs/reliability.md.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import trimesh

import shrs
from shrs import _core
from shrs.errors import (
    EXIT_CODES,
    InternalError,
    MemoryLimitError,
    MeshError,
    MeshFileError,
    MeshQualityWarning,
    NotStarShapedError,
    OutputExistsError,
    ParameterError,
    ShrsError,
    SolveError,
    StarShapeWarning,
)

from conftest import REPO, assert_one_line_error, fibonacci_directions, shared_mesh


def ellipsoid(subdivisions: int = 2, axes=(1.3, 1.0, 0.8)) -> trimesh.Trimesh:
    vertices, faces = shrs.icosphere(subdivisions)
    return trimesh.Trimesh(vertices * np.asarray(axes), faces, process=False)


def write_mesh(path: Path, mesh: trimesh.Trimesh) -> Path:
    shrs.save_mesh(mesh, path, force=True)
    return path


# ---------------------------------------------------------------------------------------
# meshes


@pytest.mark.parametrize("points, needle", [
    (ellipsoid().vertices + 0.5j, "complex numbers"),
    (ellipsoid().vertices.astype(str), "strings"),
    (np.array(ellipsoid().vertices, dtype=object).astype(str).astype(object), "str values"),
    (ellipsoid().vertices > 0, "booleans"),
    (42, "got int 42"),
])
def test_coordinates_that_are_not_real_numbers_are_refused(points, needle):
    # numpy would drop the imaginary parts (with a ComplexWarning) or parse the strings.
    with pytest.raises(MeshError, match=needle):
        shrs.fit(points, 2, 1e-3)
    with pytest.raises(ParameterError, match="real numbers"):
        shrs.fit(ellipsoid(), 2, weights=np.ones(len(ellipsoid().vertices)) + 0j)


def test_empty_inputs_are_mesh_errors():
    for empty in (np.zeros((0, 3)), trimesh.Trimesh()):
        with pytest.raises(MeshError, match="empty"):
            shrs.fit(empty, 2)


def test_fewer_points_than_coefficients_without_regularisation():
    theta, phi = fibonacci_directions(10)
    points = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    with pytest.raises(SolveError, match=r"10 points cannot determine 25 coefficients \(lmax 4\).*at most 2"):
        shrs.fit(points, 4, nu=0.0)
    # the suggested fixes both work
    assert shrs.fit(points, 2, nu=0.0).n_coefficients == 9
    assert np.all(np.isfinite(shrs.fit(points, 4, nu=1e-3).coefficients))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates_name_the_vertex(bad):
    mesh = ellipsoid()
    vertices = mesh.vertices.copy()
    vertices[17, 1] = bad
    for source in (vertices, trimesh.Trimesh(vertices, mesh.faces, process=False)):
        with pytest.raises(MeshError, match="non-finite value .* at index 17"):
            shrs.fit(source, 3)


def test_coordinates_too_large_for_their_distance_are_mesh_errors():
    points = ellipsoid().vertices * 1e308
    with pytest.raises(MeshError, match="too large"):
        shrs.fit(points, 2, centre=[0.0, 0.0, 0.0])


@pytest.mark.parametrize("vertex", [-1, 162, 10**9])
def test_bad_face_indices_name_face_and_vertex(vertex):
    mesh = ellipsoid()
    faces = mesh.faces.copy()
    faces[5, 1] = vertex
    with pytest.raises(MeshError, match=rf"face 5 refers to vertex {vertex}, but the mesh has only 162 vertices"):
        shrs.fit(trimesh.Trimesh(mesh.vertices, faces, process=False), 3)


def test_bad_face_index_in_a_file_is_a_mesh_file_error(tmp_path):
    path = tmp_path / "bad.off"
    path.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 1 7\n")
    with pytest.raises(MeshFileError, match="bad.off"):
        shrs.fit(path, 1)


def test_polygon_faces_are_triangulated_on_load(tmp_path):
    # Documented: trimesh fans polygons into triangles; shrs only ever sees triangles.
    path = tmp_path / "pentagon.off"
    path.write_text("OFF\n5 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 1.5 0\n5 0 1 2 4 3\n")
    mesh = shrs.load(path)
    assert mesh.faces.shape == (3, 3)
    assert mesh.area == pytest.approx(1.25)


def test_non_triangular_face_arrays_are_refused():
    vertices = ellipsoid().vertices
    with pytest.raises(ParameterError, match=r"shape \(n, 3\)"):
        _core.validate_mesh(vertices, np.zeros((4, 4), dtype=np.int64))


def test_degenerate_faces_warn_and_do_not_change_the_fit():
    mesh = ellipsoid()
    # a repeated corner and a collinear triple (vertex 0, a midpoint-free line: 0, 0, 5)
    extra = np.array([[0, 0, 5], [3, 3, 3]])
    dirty = trimesh.Trimesh(mesh.vertices, np.vstack([mesh.faces, extra]), process=False)
    for weights in (None, "area"):
        clean_fit = shrs.fit(mesh, 6, nu=1e-4, weights=weights)
        with pytest.warns(MeshQualityWarning, match="2 degenerate face"):
            dirty_fit = shrs.fit(dirty, 6, nu=1e-4, weights=weights)
        np.testing.assert_allclose(dirty_fit.coefficients, clean_fit.coefficients, rtol=0, atol=1e-13)
        assert dirty_fit.radial_fold_area_fraction == clean_fit.radial_fold_area_fraction


def test_duplicate_vertices_warn_and_count_twice_in_an_unweighted_fit():
    mesh = ellipsoid(axes=(1.4, 1.0, 0.7))
    vertices = np.vstack([mesh.vertices, mesh.vertices[[7]]])
    with pytest.warns(MeshQualityWarning, match="1 vertex/vertices repeat"):
        duplicated = shrs.fit(vertices, 5)
    # Independent reference: weighted least squares with weight 2 on that direction.
    weights = np.ones(len(mesh.vertices))
    weights[7] = 2.0
    centre = vertices.mean(axis=0)
    rel = mesh.vertices - centre
    r = np.linalg.norm(rel, axis=1)
    theta, phi = np.arccos(rel[:, 2] / r), np.arctan2(rel[:, 1], rel[:, 0])
    basis = shrs.real_sh(theta, phi, 5)
    sw = np.sqrt(weights)[:, None]
    reference, *_ = np.linalg.lstsq(basis * sw, r * sw[:, 0], rcond=None)
    np.testing.assert_allclose(duplicated.coefficients, reference, atol=1e-11)


def test_duplicate_vertices_do_not_warn_with_area_weights_and_merge_on_load(tmp_path):
    mesh = ellipsoid()
    # split every face's corners (an unmerged STL): area weights sum back to the merged ones
    split = trimesh.Trimesh(mesh.vertices[mesh.faces].reshape(-1, 3), np.arange(3 * len(mesh.faces)).reshape(-1, 3),
                            process=False)
    merged = shrs.fit(mesh, 4, weights="area")
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshQualityWarning)
        # every copy carries its own share of the area, so nothing is over-weighted (nu = 0
        # makes the fit independent of the weights' overall scale)
        unmerged = shrs.fit(split, 4, weights="area")
    np.testing.assert_allclose(unmerged.coefficients, merged.coefficients, atol=1e-12)
    path = write_mesh(tmp_path / "split.stl", split)
    assert len(shrs.load(path).vertices) == 3 * len(mesh.faces)
    assert len(shrs.load(path, merge_vertices=True).vertices) == len(mesh.vertices)


def test_vertices_on_no_face_warn_and_lose_their_area_weight():
    mesh = ellipsoid()
    stray = np.vstack([mesh.vertices, [[0.1, 0.2, 1.5]]])
    with_stray = trimesh.Trimesh(stray, mesh.faces, process=False)
    with pytest.warns(MeshQualityWarning, match="1 vertex/vertices belong to no face and get zero weight"):
        weighted = shrs.fit(with_stray, 4, weights="area")
    np.testing.assert_allclose(weighted.coefficients, shrs.fit(mesh, 4, weights="area", centre=stray.mean(axis=0))
                               .coefficients, atol=1e-12)
    with pytest.warns(MeshQualityWarning, match="are fitted as plain points"):
        shrs.fit(with_stray, 4)


def test_a_vertex_at_the_centre_is_named():
    vertices = np.vstack([ellipsoid().vertices, [[0.0, 0.0, 0.0]]])
    with pytest.raises(MeshError, match="vertex 162 lies at the centre"):
        shrs.fit(vertices, 3, centre=[0.0, 0.0, 0.0])


def test_an_explicit_centre_outside_the_mesh_warns_and_can_be_an_error():
    mesh = ellipsoid()
    with pytest.warns(StarShapeWarning, match="outside the mesh's bounding box"):
        result = shrs.fit(mesh, 2, nu=1e-3, centre=[3.0, 0.0, 0.0])
    assert result.radial_fold_area_fraction > 0.2
    with pytest.warns(StarShapeWarning), pytest.raises(NotStarShapedError, match="not star-shaped"):
        shrs.fit(mesh, 2, nu=1e-3, centre=[3.0, 0.0, 0.0], star_check="error")


def _flipped_area_fraction(vertices, faces, centre):
    a, b, c = (vertices[faces[:, i]] - centre for i in range(3))
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    sign = -1.0 if det.sum() < 0 else 1.0
    return area[sign * det < 0].sum() / area.sum()


def _numpy_defects(vertices, faces):
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    longest = np.max([np.sum((b - a) ** 2, 1), np.sum((c - b) ** 2, 1), np.sum((a - c) ** 2, 1)], axis=0)
    doubled = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    degenerate = int(np.sum(repeated | (doubled <= 1e-12 * longest)))
    duplicate = len(vertices) - len(np.unique(vertices + 0.0, axis=0))
    unreferenced = len(vertices) - len(np.unique(faces))
    return degenerate, duplicate, unreferenced


def test_one_face_pass_counts_defects_and_folds_as_numpy_does_on_any_thread_count():
    # 20,480 faces (several parallel chunks), coordinates rounded to single precision
    # (their low mantissa bits are zero, which a weak hash of the positions would
    # crowd), jittered by about an edge length so some faces fold, with duplicates,
    # degenerate faces and unreferenced vertices added.
    sphere = trimesh.creation.icosphere(5)
    rng = np.random.default_rng(7)
    vertices = sphere.vertices + rng.normal(scale=0.02, size=sphere.vertices.shape)
    vertices = np.vstack([vertices, vertices[rng.integers(0, len(vertices), 300)], rng.normal(size=(5, 3))])
    vertices = vertices.astype(np.float32).astype(np.float64)
    faces = np.vstack([sphere.faces, [[0, 0, 1], [2, 3, 3]], sphere.faces[:40] + 0]).astype(np.int64)
    faces[-40:, 2] = faces[-40:, 1]
    centre = vertices[: len(sphere.vertices)].mean(axis=0)
    expected = _numpy_defects(vertices, faces)
    assert expected[0] == 42 and expected[1] >= 250 and expected[2] >= 300
    folds = _flipped_area_fraction(vertices, faces, centre)
    assert folds > 0.001
    before = _core.get_num_threads()
    try:
        results = []
        for threads in (1, 2):
            shrs.set_num_threads(threads)
            survey = _core.mesh_survey(vertices, faces, centre)
            assert survey[:3] == expected
            assert survey[4] == pytest.approx(folds, rel=1e-12)
            # Bit for bit the separate passes.
            assert survey[3:] == _core.radial_folds(vertices, faces, centre)
            assert survey[:3] == _core.mesh_defects(vertices, faces)
            results.append(survey)
        assert results[0] == results[1]
    finally:
        shrs.set_num_threads(before)


def test_a_mesh_far_from_star_shaped_warns_with_the_measured_fraction():
    path = shared_mesh("common3d__spot.obj")
    mesh = shrs.load(path)
    expected = _flipped_area_fraction(np.asarray(mesh.vertices), np.asarray(mesh.faces), mesh.vertices.mean(axis=0))
    assert expected > 0.05
    with pytest.warns(StarShapeWarning, match=rf"\({100 * expected:.2f}% of its area\) face away"):
        result = shrs.fit(mesh, 4, nu=1e-4)
    assert result.radial_fold_area_fraction == pytest.approx(expected, rel=1e-9)
    with pytest.raises(NotStarShapedError, match=rf"{100 * expected:.2f}% of its area"):
        shrs.fit(mesh, 4, nu=1e-4, star_check="error")


# ---------------------------------------------------------------------------------------
# files


def test_missing_file(tmp_path):
    with pytest.raises(MeshFileError, match="no such file") as info:
        shrs.load(tmp_path / "nothing.obj")
    assert isinstance(info.value, OSError)


def test_directory_and_unknown_extension(tmp_path):
    folder = tmp_path / "folder.obj"
    folder.mkdir()
    with pytest.raises(MeshFileError, match="is a directory, not a mesh file"):
        shrs.load(folder)
    other = tmp_path / "points.xyz"
    other.write_text("0 0 0\n")
    with pytest.raises(MeshFileError, match=r"unknown mesh file type '\.xyz'"):
        shrs.load(other)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root reads any file")
def test_unreadable_file(tmp_path):
    path = write_mesh(tmp_path / "locked.ply", ellipsoid())
    path.chmod(0)
    try:
        with pytest.raises(MeshFileError, match="cannot read"):
            shrs.load(path)
    finally:
        path.chmod(0o600)


def test_unreadable_file_even_as_root(tmp_path, monkeypatch):
    """Root reads mode-0 files, so the refusal the OS would give is injected instead."""
    import builtins

    path = write_mesh(tmp_path / "locked.ply", ellipsoid())
    real_open = builtins.open

    def refusing_open(file, *args, **kwargs):
        if str(file) == str(path):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", refusing_open)
    with pytest.raises(MeshFileError, match="cannot read it .Permission denied"):
        shrs.load(path)


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".off", ".stl"])
def test_truncated_files(tmp_path, suffix):
    full = write_mesh(tmp_path / f"full{suffix}", ellipsoid())
    data = full.read_bytes()
    for cut in (0, 40, len(data) // 3):
        path = tmp_path / f"cut{cut}{suffix}"
        path.write_bytes(data[:cut])
        try:
            mesh = shrs.load(path)
        except MeshFileError as error:
            assert path.name in str(error)
        else:
            # An OBJ (no declared counts) cut at a line boundary is still a valid, smaller
            # mesh; then every face must be in range, which the fit re-checks.
            assert len(mesh.vertices) < 162 or len(mesh.faces) < 320
            try:
                shrs.fit(mesh, 1, nu=1e-3, star_check="ignore")
            except ShrsError:
                pass


@pytest.mark.parametrize("suffix,export", [(".off", {}), (".ply", {"encoding": "ascii"})])
def test_a_text_file_cut_inside_its_face_list_is_refused_not_shrunk(tmp_path, suffix, export):
    full = tmp_path / f"full{suffix}"
    ellipsoid().export(full, **export)
    lines = full.read_text().splitlines()
    cut = tmp_path / f"cut{suffix}"
    cut.write_text("\n".join(lines[:-30]) + "\n")
    assert len(shrs.load(full).faces) == 320
    with pytest.raises(MeshFileError, match=r"cut\.\w+: the header declares 162 vertices and 320 faces.*290 faces"):
        shrs.load(cut)


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".off", ".stl", ".glb"])
def test_binary_garbage(tmp_path, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(np.random.default_rng(3).bytes(4096))
    with pytest.raises(MeshFileError, match=f"garbage{suffix}"):
        shrs.load(path)


# ---------------------------------------------------------------------------------------
# parameters


@pytest.mark.parametrize("lmax", [-1, 2.5, "3", None, True, np.float64(np.nan), 10**30])
def test_bad_lmax(lmax):
    with pytest.raises(ParameterError, match="lmax"):
        shrs.fit(ellipsoid(), lmax)


def test_integral_float_lmax_is_accepted():
    assert shrs.fit(ellipsoid(), 3.0).lmax == 3


def _bytes_in(message: str):
    units = {"B": 1, "KiB": 2**10, "MiB": 2**20, "GiB": 2**30, "TiB": 2**40, "PiB": 2**50}
    return [float(v) * units[u] for v, u in re.findall(r"([\d.]+) (B|KiB|MiB|GiB|TiB|PiB)\b", message)]


def test_lmax_too_large_for_memory_states_both_numbers(monkeypatch):
    monkeypatch.setenv("SHRS_MAX_MEMORY", "64M")
    lmax = 100
    with pytest.raises(MemoryLimitError, match="SHRS_MAX_MEMORY") as info:
        shrs.fit(ellipsoid(), lmax, nu=1e-3, solver="normal-equations")
    requested, available = _bytes_in(str(info.value))
    k = (lmax + 1) ** 2
    assert requested >= 2 * 8 * k * k  # at least the Gram matrix and its factor
    assert available == 64 * 2**20
    assert isinstance(info.value, MemoryError)


def test_memory_is_checked_before_allocating():
    # A request this large would abort the process if anything tried to allocate it.
    with pytest.raises(MemoryLimitError, match="needs about .*TiB but only"):
        shrs.fit(ellipsoid(), 2000, nu=1e-3, solver="normal-equations")


def test_the_memory_check_prices_the_route_the_fit_takes(monkeypatch):
    # 162 points, lmax 100, nu > 0: the kernel form needs an n x n matrix, not k x k, so a
    # budget far below the normal equations' 1.6 GB is enough, and the fit matches them.
    k = 101**2
    assert shrs._core.fit_bytes(162, 100, 1, 1e-3, "laplace-beltrami", "normal-equations") >= 2 * 8 * k * k
    monkeypatch.setenv("SHRS_MAX_MEMORY", "64M")
    small = shrs.fit(ellipsoid(), 100, nu=1e-3)
    assert small.solver == "kernel-form"
    monkeypatch.delenv("SHRS_MAX_MEMORY")
    dense = shrs.fit(ellipsoid(), 100, nu=1e-3, solver="normal-equations")
    np.testing.assert_allclose(small.coefficients, dense.coefficients, rtol=1e-7, atol=1e-9 * abs(dense.coefficients[0]))


@pytest.mark.parametrize("nu", [-1e-9, float("nan"), float("inf"), "0.1", None])
def test_bad_nu(nu):
    with pytest.raises(ParameterError, match="nu"):
        shrs.fit(ellipsoid(), 2, nu=nu)


@pytest.mark.parametrize("regulariser, lmax, nu", [("laplace-beltrami", 8, 1.7e308), ("laplace-beltrami", 40, 1e295),
                                                   ("identity", 4, 1.7e308)])
def test_a_nu_whose_penalty_overflows_says_lower_nu_not_raise_it(regulariser, lmax, nu):
    # nu·R overflowed to inf, the Cholesky factorisation failed, and the message said "raise nu".
    with pytest.raises(ParameterError, match=r"nu = .* is too large: .*overflows.*lower nu") as info:
        shrs.fit(ellipsoid(), lmax, nu=nu, regulariser=regulariser)
    assert "raise nu" not in str(info.value)
    # refused before any work in a batch too, once
    with pytest.raises(ParameterError, match="too large"):
        shrs.fit_many([ellipsoid()], lmax, nu, regulariser=regulariser)
    # the largest accepted nu still fits: every weighed coefficient is 0 (to double precision)
    top = (lmax * (lmax + 1)) ** 2 if regulariser == "laplace-beltrami" else 1
    result = shrs.fit(ellipsoid(), lmax, nu=1e300 / top, regulariser=regulariser)
    weighed = result.coefficients[1:] if regulariser == "laplace-beltrami" else result.coefficients
    assert np.all(np.abs(weighed) < 1e-250)


@pytest.mark.parametrize("regulariser", ["tikhonov", "", None, ["none"]])
def test_unknown_regulariser(regulariser):
    with pytest.raises(ParameterError, match="unknown regulariser"):
        shrs.fit(ellipsoid(), 2, regulariser=regulariser)


@pytest.mark.parametrize("subdivisions", [-1, 1.5, "2", 15, 10**20])
def test_bad_icosphere_levels(subdivisions):
    with pytest.raises(ParameterError, match="subdivisions"):
        shrs.icosphere(subdivisions)


def test_icosphere_too_large_for_memory(monkeypatch):
    monkeypatch.setenv("SHRS_MAX_MEMORY", "32M")
    with pytest.raises(MemoryLimitError) as info:
        shrs.icosphere(9)
    requested, available = _bytes_in(str(info.value))
    assert requested >= (10 * 4**9 + 2) * 24 and available == 32 * 2**20


@pytest.mark.parametrize("n_lat, n_lon", [(0, 8), (8, 2), (10**6, 10**6), (10**20, 3), (2.5, 8)])
def test_bad_uv_spheres(n_lat, n_lon):
    with pytest.raises(ParameterError):
        shrs.uv_sphere(n_lat, n_lon)


@pytest.mark.parametrize("sphere, arguments, needle", [
    ("icosphere", {"n_lat": 8}, "n_lat and n_lon size a UV sphere"),
    ("icosphere", {"n_lon": 16, "subdivisions": 2}, "n_lat and n_lon size a UV sphere"),
    ("uv", {"subdivisions": 3}, "subdivisions sizes an icosphere"),
    ("cube", {}, "unknown sphere"),
])
def test_remesh_refuses_the_other_spheres_arguments(sphere, arguments, needle):
    # They were silently ignored: icosphere with n_lat=8 gave the level-4 icosphere.
    result = shrs.fit(ellipsoid(), 3, 1e-3)
    with pytest.raises(ParameterError, match=needle):
        result.remesh(sphere, **arguments)
    with pytest.raises(ParameterError, match=needle):
        shrs.remesh(ellipsoid(), 3, 1e-3, sphere=sphere, **arguments)
    assert len(result.remesh("uv", n_lat=8, n_lon=16).vertices) == 8 * 16 + 2
    assert len(result.remesh("icosphere").vertices) == 10 * 4**4 + 2


def test_bad_thread_counts():
    for threads in (-1, 10**6, 1.5):
        with pytest.raises(ParameterError, match="threads"):
            shrs.set_num_threads(threads)


def test_non_finite_directions_are_refused():
    # The basis at given angles is not a mesh either: a bad angle is a parameter.
    with pytest.raises(ParameterError, match=r"evaluation angles must be finite, but direction 1 is theta=nan"):
        shrs.real_sh([0.1, np.nan], [0.0, 0.0], 3)
    result = shrs.fit(ellipsoid(), 3)
    # evaluating a fit is not fitting: a bad angle is a parameter (test_io_errors.py)
    with pytest.raises(ParameterError, match=r"evaluation angles must be finite.*phi=inf"):
        result.evaluate(0.5, np.inf)


def test_bad_centre_and_weights():
    mesh = ellipsoid()
    for centre in ("middle", [0.0, 0.0], [0.0, np.nan, 0.0], [1e400, 0, 0], [1j, 0, 0], ["0", "0", "0"]):
        with pytest.raises(ParameterError, match="centre"):
            shrs.fit(mesh, 2, centre=centre)
    with pytest.raises(ParameterError, match="weights"):
        shrs.fit(mesh, 2, weights=np.ones(5))
    weights = np.ones(len(mesh.vertices))
    weights[3] = -1
    with pytest.raises(MeshError, match="weight 3 is negative"):
        shrs.fit(mesh, 2, weights=weights)


# ---------------------------------------------------------------------------------------
# ill-conditioning and non-finite results


def test_cholesky_failure_names_the_pivot_and_suggests_nu():
    # Every point in one direction: rank 1, so some pivot after the first fails.
    points = np.outer(np.linspace(1.0, 2.0, 50), [0.3, 0.2, 0.9])
    with pytest.raises(SolveError, match=r"Cholesky failed at pivot (\d+) of 16 \(degree l = \d\).*raise nu") as info:
        shrs.fit(points, 3, centre=[0.0, 0.0, 0.0])
    pivot = int(re.search(r"pivot (\d+)", str(info.value)).group(1))
    assert 1 <= pivot < 16
    assert isinstance(info.value, np.linalg.LinAlgError)
    fixed = shrs.fit(points, 3, nu=1e-2, regulariser="identity", centre=[0.0, 0.0, 0.0])
    assert np.all(np.isfinite(fixed.coefficients))


def test_non_finite_results_are_caught_before_they_are_returned():
    theta, phi = fibonacci_directions(200)
    with pytest.raises(SolveError, match="non-finite value"):
        _core.fit_directions(theta, phi, np.full((200, 1), 1e308), 3, 0.0, "none")


def test_panelled_assembly_recovers_a_known_series():
    # lmax 40 (k = 1681) splits every block's Gram update into many column panels.
    lmax = 40
    k = (lmax + 1) ** 2
    rng = np.random.default_rng(7)
    truth = rng.normal(scale=1e-2, size=k)
    truth[0] = 10.0
    theta, phi = fibonacci_directions(6000, jitter=0.01)
    radii = shrs.real_sh(theta, phi, lmax) @ truth
    result = _core.fit_directions(theta, phi, radii.reshape(-1, 1), lmax, 0.0, "none")
    np.testing.assert_allclose(result["coefficients"][:, 0], truth, atol=1e-9)


# ---------------------------------------------------------------------------------------
# panics


def test_a_rust_panic_is_an_internal_error():
    with pytest.raises(InternalError, match="deliberate test panic") as info:
        _core._panic_for_test()
    assert isinstance(info.value, RuntimeError)
    # the module still works afterwards
    assert shrs.icosphere(1)[0].shape == (42, 3)


def test_a_contained_panic_prints_nothing_and_says_where():
    script = "from shrs import _core\ntry:\n    _core._panic_for_test()\nexcept Exception as e:\n    print(type(e).__name__, e)"
    env = {k: v for k, v in os.environ.items() if k != "RUST_BACKTRACE"}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0 and done.stderr == ""
    assert re.match(r"InternalError internal error in shrs: deliberate test panic \(at src/python/mod\.rs:\d+\)",
                    done.stdout), done.stdout


HOSTILE_CALLS = textwrap.dedent(
    """
    import numpy as np
    from shrs import _core
    from shrs.errors import ShrsError
    z = np.zeros(1)
    calls = [
        lambda: _core.synthesize(z, z, np.zeros((0, 1)), 2**32 - 1),   # (lmax+1)^2 wraps to 0
        lambda: _core.radial_surface(np.zeros(0), 2**32 - 1, [0, 0, 0], np.ones((1, 3))),
        lambda: _core.real_sh(z, z, 2**40),
        lambda: _core.fit_directions(z, z, np.ones((1, 1)), 2**32 - 1, 0.0, "none"),
        lambda: _core.sweep(z, z, np.ones(1), [2**32 - 1], [0.0], "none"),
        lambda: _core.sweep(z, z, np.ones(1), [], [], "none"),
        lambda: _core.icosphere(2**40),
        lambda: _core.uv_sphere(2**63, 2**63),
        lambda: _core.uv_sphere(60000, 60000),
        lambda: _core.spherical_coordinates(np.full((2, 3), 1e308), [-1e308, 0, 0]),
        lambda: _core.fit_directions(z, z, np.ones((1, 0)), 1, 0.0, "none"),
        lambda: _core._panic_for_test(),
    ]
    for call in calls:
        try:
            call()
        except ShrsError as error:
            print(type(error).__name__)
    print("fit bytes", _core.fit_bytes(10, 2**32 - 1, 1))
    """
)


def test_hostile_sizes_give_typed_errors_not_aborts():
    env = dict(os.environ, SHRS_MAX_MEMORY="4G", RUST_BACKTRACE="0")
    done = subprocess.run([sys.executable, "-c", HOSTILE_CALLS], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    names = done.stdout.split()
    assert names.count("ParameterError") == 9 and names.count("MemoryLimitError") == 1, done.stdout
    assert "MeshError" in names and "InternalError" in names
    assert f"fit bytes {2**64 - 1}" in done.stdout


# ---------------------------------------------------------------------------------------
# the command line


def shrs_cli(*args, env=None, timeout=120):
    full_env = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "shrs", *map(str, args)], capture_output=True, text=True,
                          env=full_env, timeout=timeout)


@pytest.fixture(scope="module")
def cli_mesh(tmp_path_factory):
    return write_mesh(tmp_path_factory.mktemp("cli") / "ellipsoid.ply", ellipsoid())


def test_cli_exit_codes_are_the_documented_ones():
    assert {cls.__name__: code for cls, code in EXIT_CODES.items()} == {
        "OutputExistsError": 7, "NotStarShapedError": 3, "MeshFileError": 3, "MeshError": 3,
        "ParameterError": 4, "SolveError": 5, "MemoryLimitError": 6, "BatchError": 8, "InternalError": 70,
        "ShrsError": 1,
    }


def test_cli_mesh_and_file_errors_exit_3(tmp_path, cli_mesh):
    line = assert_one_line_error(shrs_cli("fit", tmp_path / "missing.ply", "--lmax", 2), 3)
    assert "no such file" in line
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"\x00\xff" * 500)
    assert_one_line_error(shrs_cli("fit", garbage, "--lmax", 2), 3)
    line = assert_one_line_error(shrs_cli("fit", cli_mesh, "--lmax", 2, "--centre", "5,0,0", "--nu", "1e-3",
                                          "--star-check", "error"), 3)
    assert "not star-shaped" in line


def test_cli_parameter_errors_exit_4(cli_mesh):
    assert "lmax must be >= 0" in assert_one_line_error(shrs_cli("fit", cli_mesh, "--lmax", -1), 4)
    assert "unknown regulariser" in assert_one_line_error(shrs_cli("fit", cli_mesh, "--lmax", 2, "--regulariser", "x"), 4)
    assert "nu must be finite" in assert_one_line_error(shrs_cli("fit", cli_mesh, "--lmax", 2, "--nu", "nan"), 4)


def test_cli_solve_error_exits_5(cli_mesh):
    line = assert_one_line_error(shrs_cli("fit", cli_mesh, "--lmax", 20), 5)
    assert "raise nu" in line


def test_cli_memory_error_exits_6(cli_mesh):
    line = assert_one_line_error(shrs_cli("fit", cli_mesh, "--lmax", 200, "--nu", "1e-3", "--solver", "normal-equations",
                                          env={"SHRS_MAX_MEMORY": "100M"}), 6)
    assert "100.0 MiB" in line and "SHRS_MAX_MEMORY" in line


def test_cli_refuses_to_overwrite(tmp_path, cli_mesh):
    out = tmp_path / "out.ply"
    out.write_bytes(b"precious")
    line = assert_one_line_error(shrs_cli("remesh", cli_mesh, out, "--lmax", 2, "--sphere", "icosphere:1"), 7)
    assert "--force" in line
    assert out.read_bytes() == b"precious"
    line = assert_one_line_error(shrs_cli("remesh", cli_mesh, cli_mesh, "--lmax", 2, "--force"), 7)
    assert "input file" in line
    npz = tmp_path / "fit.npz"
    npz.write_bytes(b"old")
    assert_one_line_error(shrs_cli("fit", cli_mesh, "--lmax", 2, "-o", npz), 7)
    assert npz.read_bytes() == b"old"
    before = cli_mesh.read_bytes()
    for flag in ("--csv", "--plot"):
        line = assert_one_line_error(shrs_cli("sweep", cli_mesh, "--lmax", 2, "--nu", 0, flag, cli_mesh, "--force"), 7)
        assert "input file" in line
    assert cli_mesh.read_bytes() == before
    done = shrs_cli("remesh", cli_mesh, out, "--lmax", 2, "--sphere", "icosphere:1", "--force")
    assert done.returncode == 0, done.stderr
    assert len(shrs.load(out).vertices) == 42


def test_cli_usage_errors_are_one_line_exit_2(cli_mesh):
    assert_one_line_error(shrs_cli(), 2)
    assert "--lmax" in assert_one_line_error(shrs_cli("fit", cli_mesh), 2)
    assert_one_line_error(shrs_cli("remesh", cli_mesh, "x.ply", "--lmax", 2, "--sphere", "cube"), 2)


INTERNAL = textwrap.dedent(
    """
    import sys
    import shrs._fit, shrs.cli
    from shrs.errors import InternalError
    def broken(*args, **kwargs):
        raise {error}
    shrs._fit.fit = broken
    sys.exit(shrs.cli.main(sys.argv[1:]))
    """
)


@pytest.mark.parametrize("error", ['InternalError("invariant broken")', 'ZeroDivisionError("oops")'])
def test_cli_internal_errors_exit_70_and_debug_shows_the_traceback(cli_mesh, error):
    script = INTERNAL.format(error=error)
    done = subprocess.run([sys.executable, "-c", script, "fit", str(cli_mesh), "--lmax", "2"],
                          capture_output=True, text=True, timeout=120)
    line = assert_one_line_error(done, 70)
    assert ("invariant broken" in line) or ("ZeroDivisionError" in line and "--debug" in line)
    debug = subprocess.run([sys.executable, "-c", script, "fit", str(cli_mesh), "--lmax", "2", "--debug"],
                           capture_output=True, text=True, timeout=120)
    assert debug.returncode != 0 and "Traceback (most recent call last)" in debug.stderr


def test_cli_debug_shows_the_traceback_of_a_user_error(tmp_path):
    done = shrs_cli("fit", tmp_path / "missing.ply", "--lmax", 2, "--debug")
    assert done.returncode == 1
    assert "Traceback (most recent call last)" in done.stderr and "MeshFileError" in done.stderr


def test_cli_warnings_are_one_line_each(cli_mesh):
    done = shrs_cli("fit", cli_mesh, "--lmax", 2, "--centre", "5,0,0", "--nu", "1e-3")
    assert done.returncode == 0
    warnings_ = done.stderr.strip().splitlines()
    assert warnings_ and all(w.startswith("shrs: warning: ") for w in warnings_)


# ---------------------------------------------------------------------------------------
# nothing lost: atomic outputs


def _listing(folder: Path):
    return sorted(p.name for p in folder.iterdir())


def test_failed_writes_leave_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    mesh = ellipsoid()
    target = write_mesh(tmp_path / "mesh.ply", mesh)
    before = target.read_bytes()

    def half_then_fail(self, path, file_type=None, **kwargs):
        Path(path).write_bytes(b"ply\nhalf")
        raise OSError("disk full")

    monkeypatch.setattr(trimesh.Trimesh, "export", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        shrs.save_mesh(mesh, target, force=True)
    assert target.read_bytes() == before and _listing(tmp_path) == ["mesh.ply"]


def test_fit_save_plot_and_csv_are_atomic(tmp_path, monkeypatch):
    import matplotlib.figure

    result = shrs.fit(ellipsoid(), 3)
    paths = {"fit.npz": result.save(tmp_path / "fit.npz")}
    from shrs.plot import plot_residuals

    plot_residuals(result, tmp_path / "res.png")
    sweep = shrs.sweep(ellipsoid(), lmax=[2, 3], nu=[0.0, 1e-3])
    sweep.to_csv(tmp_path / "grid.csv")
    originals = {name: (tmp_path / name).read_bytes() for name in _listing(tmp_path)}
    assert set(originals) == {"fit.npz", "res.png", "grid.csv"} and paths

    def fail(*args, **kwargs):
        target = args[1] if len(args) > 1 else args[0]
        if hasattr(target, "write"):
            target.write(b"partial")
        else:
            Path(target).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", fail)
    monkeypatch.setattr(np, "savez_compressed", fail)
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, path, **kw: fail(path))
    monkeypatch.setattr(Path, "write_text", lambda self, text, *a, **k: fail(self))
    for action in (lambda: result.save(tmp_path / "fit.npz", force=True),
                   lambda: result.save(tmp_path / "fit.npz", force=True, compress=True),
                   lambda: plot_residuals(result, tmp_path / "res.png", force=True),
                   lambda: sweep.to_csv(tmp_path / "grid.csv", force=True)):
        with pytest.raises(OSError, match="disk full"):
            action()
    assert {name: (tmp_path / name).read_bytes() for name in _listing(tmp_path)} == originals


def test_api_refuses_existing_outputs_and_the_input(tmp_path):
    mesh_path = write_mesh(tmp_path / "in.ply", ellipsoid())
    result = shrs.fit(ellipsoid(), 2)
    sweep = shrs.sweep(ellipsoid(), lmax=[1, 2], nu=[1e-3])
    from shrs.plot import plot_residuals

    writers = {"fit.npz": result.save, "res.png": lambda p: plot_residuals(result, p),
               "grid.csv": sweep.to_csv, "grid.png": sweep.plot}
    for name, write in writers.items():
        (tmp_path / name).write_bytes(b"keep me")
        with pytest.raises(OutputExistsError, match="already exists"):
            write(tmp_path / name)
        assert (tmp_path / name).read_bytes() == b"keep me"
    with pytest.raises(OutputExistsError, match="already exists"):
        shrs.save_mesh(ellipsoid(), mesh_path)
    with pytest.raises(OutputExistsError, match="input file"):
        shrs.save_mesh(ellipsoid(), mesh_path, force=True, protect=(mesh_path,))


KILL_SCRIPT_LEVEL = 7  # 163,842 vertices: the PLY write takes a noticeable share of the run


def test_killing_a_large_remesh_leaves_no_partial_output(tmp_path):
    source = write_mesh(tmp_path / "in.ply", ellipsoid(3))
    reference = tmp_path / "reference.ply"
    args = ["remesh", source, None, "--lmax", 10, "--nu", "1e-4", "--sphere", f"icosphere:{KILL_SCRIPT_LEVEL}"]
    start = time.monotonic()
    done = shrs_cli(*[reference if a is None else a for a in args])
    duration = time.monotonic() - start
    assert done.returncode == 0, done.stderr
    expected = shrs.load(reference)
    rng = np.random.default_rng(2024)
    outcomes = []
    for trial in range(6):
        out = tmp_path / f"out{trial}.ply"
        # Half the kills land late, where the file is being written.
        delay = rng.uniform(0.2, 1.0) * duration if trial % 2 else rng.uniform(0.7, 1.1) * duration
        process = subprocess.Popen([sys.executable, "-m", "shrs", *[str(out if a is None else a) for a in args]],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)
        if out.exists():
            written = shrs.load(out)  # a partial PLY would fail to load or come up short
            assert written.vertices.shape == (10 * 4**KILL_SCRIPT_LEVEL + 2, 3), f"trial {trial}: incomplete"
            np.testing.assert_array_equal(written.faces, expected.faces)
            np.testing.assert_allclose(written.vertices, expected.vertices, rtol=0, atol=1e-12)
            outcomes.append("complete")
        else:
            outcomes.append("absent")
        # a killed run may leave only its hidden temporary file, never a partial output
        for leftover in tmp_path.glob(f".out{trial}.ply.*"):
            assert leftover.name.endswith(".tmp.ply")
            leftover.unlink()
    assert len(outcomes) == 6
    print("kill outcomes", outcomes)


SIGNALS = {
    "SIGINT": (signal.SIGINT, 130, "shrs: error: interrupted; no output was written"),
    # what a batch scheduler sends at its time limit
    "SIGTERM": (signal.SIGTERM, 143, "shrs: error: terminated (SIGTERM); no output was written"),
}

# Each long phase (docs/reliability.md, "Interruption latency"): the uv-sphere mesh size,
# the fit's arguments, and when the signal lands. Each run would take from tens of seconds
# to minutes, so the signal lands inside Rust, in the named phase.
LONG_PHASES = {
    # ~60k points at lmax 80 by the row assembly (the dispatcher's CG route would finish
    # this fit in seconds)
    "assembly": (245, ["--lmax", "80", "--nu", "1e-6", "--solver", "normal-equations"], 2.0),
    # 4,096 points at lmax 60: a quick assembly, then the 3,720² eigendecomposition
    "nu-eigendecomposition": (64, ["--lmax", "60", "--nu", "gcv"], 4.0),
    # 4,096 points at lmax 100 (fewer points than coefficients): the kernel's 4,096²
    # eigendecomposition
    "nu-kernel-eigendecomposition": (64, ["--lmax", "100", "--nu", "lcurve"], 4.0),
    # 8,100 points at lmax 1000: filling the 8,100² kernel matrix
    "kernel-form-fill": (90, ["--lmax", "1000", "--nu", "1e-4", "--solver", "kernel-form"], 3.0),
    # 12,100 points at lmax 60: a short fill, then the blocked factorisation of the 12,100²
    # kernel (about 6e11 flops: several seconds even on an idle machine; 8,100 points ended
    # before the signal there)
    "kernel-form-factorisation": (110, ["--lmax", "60", "--nu", "1e-4", "--solver", "kernel-form"], 4.0),
    # 4,096 points at lmax 60: the eigendecomposition, then the leave-one-out rows
    "nu-loo": (64, ["--lmax", "60", "--nu", "loo"], 4.0),
    # 4,096 points at lmax 100: the moments in a moment, then the lmax⁵ Gram assembly
    "gram-moments": (64, ["--lmax", "100", "--nu", "1e-4", "--solver", "gram-moments"], 2.5),
    # 16,384 points at lmax 250: conjugate-gradient iterations (the whole fit takes about
    # 4 s in-process on an idle machine, so a signal at 4 s could come after it)
    "pcg": (128, ["--lmax", "250", "--nu", "1e-6", "--solver", "pcg"], 2.0),
    # the armadillo subdivided once (173k vertices): the spherical map's relaxation, which
    # polls from inside the pool (the plain armadillo's map is over in about a second)
    "spherical-map": (("subdivided", "igltut__armadillo.obj"), ["--lmax", "10", "--method", "spherical-map"], 3.0),
}


@pytest.mark.parametrize(
    "phase,signame",
    [("assembly", "SIGINT"), ("assembly", "SIGTERM")]
    + [(phase, "SIGINT" if i % 2 else "SIGTERM") for i, phase in enumerate(list(LONG_PHASES)[1:])],
)
def test_a_signal_stops_a_long_fit_promptly_with_no_output(tmp_path, phase, signame):
    signum, code, last_line = SIGNALS[signame]
    size, arguments, delay = LONG_PHASES[phase]
    if isinstance(size, tuple):
        mesh_path = str(tmp_path / "big.ply")
        make_mesh = (f"mesh = trimesh.load({str(shared_mesh(size[1]))!r}, process=False).subdivide(); "
                     f"shrs.save_mesh(mesh, {mesh_path!r}, force=True)")
    elif isinstance(size, str):
        mesh_path = str(shared_mesh(size))
        make_mesh = ""
    else:
        mesh_path = str(tmp_path / "big.ply")
        make_mesh = (f"vertices, faces = shrs.uv_sphere({size}, {size}); "
                     "mesh = trimesh.Trimesh(vertices * [1.2, 1.0, 0.9], faces, process=False); "
                     f"shrs.save_mesh(mesh, {mesh_path!r}, force=True)")
    script = textwrap.dedent(
        f"""
        import sys, numpy as np, shrs, shrs.cli, trimesh
        {make_mesh}
        print("READY", flush=True)
        sys.exit(shrs.cli.main(["fit", {mesh_path!r}, *{arguments!r},
                               "-o", {str(tmp_path / 'big-fit.npz')!r}]))
        """
    )
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    assert process.stdout.readline().strip() == "READY"
    time.sleep(delay)
    if process.poll() is not None and phase == "spherical-map":
        # The map lasts about 0.3 s on the subdivided armadillo on an idle machine (seconds
        # under load): shorter than any phase that needs a poll.
        pytest.skip("the spherical map finished before the signal")
    assert process.poll() is None, "the fit finished before the signal: make it longer"
    sent = time.monotonic()
    process.send_signal(signum)
    try:
        process.wait(timeout=60)
    except subprocess.TimeoutExpired:
        process.kill()
        raise AssertionError(f"the fit did not stop within 60 s of signal {signum}")
    latency = time.monotonic() - sent
    stderr = process.stderr.read()
    if process.returncode == 0 and phase == "spherical-map":
        # The map and the fit after it ended between the check above and the signal.
        pytest.skip("the spherical map finished before the signal arrived")
    assert process.returncode == code, stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1] == last_line
    assert not (tmp_path / "big-fit.npz").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left
    print(f"{phase}: signal {signum} latency {latency:.2f} s")
    # Not a speed test: SLURM kills 30 s (KillWait) after SIGTERM, and the unpolled phases
    # took 16 to 31 s (issue 17). Each phase polls every fraction of a second of work, so a
    # third of KillWait holds even on a machine shared by several builds; the measured
    # figures are in docs/reliability.md.
    assert latency < 10.0, f"{phase}: {latency:.1f} s from the signal to the exit"


# ---------------------------------------------------------------------------------------
# concurrency


def test_threads_give_the_same_results_as_serial_calls():
    meshes = [ellipsoid(3, axes=(1.0 + 0.1 * i, 1.0, 0.8)) for i in range(4)]
    jobs = [(mesh, lmax, nu) for mesh in meshes for lmax, nu in ((6, 0.0), (12, 1e-4))]

    def run(job):
        mesh, lmax, nu = job
        result = shrs.fit(mesh, lmax, nu=nu, weights="area")
        remeshed = result.remesh(subdivisions=3)
        return result.coefficients, result.signed_residuals, np.asarray(remeshed.vertices)

    serial = [run(job) for job in jobs]
    with ThreadPoolExecutor(max_workers=4) as pool:
        threaded = list(pool.map(run, jobs * 2))
    for i, outputs in enumerate(threaded):
        for got, want in zip(outputs, serial[i % len(jobs)]):
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


def test_a_sweep_keeps_its_solvable_cells_when_one_has_too_few_points(tmp_path):
    mesh = ellipsoid()  # 162 vertices: lmax 13 has 196 coefficients
    with pytest.warns(shrs.UnsolvedCellsWarning, match=r"1 of 4 sweep cells.*\(lmax 13, nu 0\)"):
        grid = shrs.sweep(mesh, lmax=[4, 13], nu=[0.0, 1e-3])
    assert grid.meta["unsolved"] == [(13, 0.0)]
    assert np.isnan(grid.msd[1, 0]) and np.isnan(grid.xsd[1, 0])
    for i, lmax in enumerate((4, 13)):
        for j, nu in enumerate((0.0, 1e-3)):
            if (i, j) != (1, 0):
                single = shrs.fit(mesh, lmax, nu)
                assert grid.msd[i, j] == pytest.approx(single.msd, rel=1e-9)
                assert grid.xsd[i, j] == pytest.approx(single.xsd, rel=1e-9)
    with pytest.raises(shrs.SolveError, match="lower lmax|raise"):
        shrs.fit(mesh, 13, 0.0)
    assert "nan" in grid.to_csv(tmp_path / "grid.csv")
    grid.plot(tmp_path / "grid.png")
    assert (tmp_path / "grid.png").stat().st_size > 0
