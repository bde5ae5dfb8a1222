"""Issue 17 item 7: meshes at any finite scale fit as at scale 1 (the fit runs in units of
the mesh's size and scales back), and directions of any finite length evaluate."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

import shrs
from shrs import _core

SCALES = [1e-300, 1e-160, 1e-158, 1.0, 1e155, 1e300, 1e307]
LMAX_TRUE, LMAX_FIT = 4, 2


def known_surface():
    """An icosphere (level 3) displaced to a known degree-4 series, off the origin.

    Returns the mesh and the series' coefficients about the vertex centroid's direction
    frame (the sphere's own centre, where the series is exact)."""
    directions, faces = shrs.icosphere(3)
    rng = np.random.default_rng(17)
    k = (LMAX_TRUE + 1) ** 2
    coefficients = 0.05 * rng.standard_normal(k)
    coefficients[0] = 2.0 * np.sqrt(4 * np.pi)
    theta = np.arccos(np.clip(directions[:, 2], -1, 1))
    phi = np.arctan2(directions[:, 1], directions[:, 0])
    radii = shrs.real_sh(theta, phi, LMAX_TRUE) @ coefficients
    origin = np.array([0.3, -0.2, 0.1])
    return trimesh.Trimesh(origin + directions * radii[:, None], faces, process=False), origin, coefficients


def scaled(mesh: trimesh.Trimesh, s: float) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices * s, mesh.faces, process=False)


def fit_quietly(mesh, lmax, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return shrs.fit(mesh, lmax, **options)


def close(got, want, rtol=1e-9):
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    scale = np.abs(want).max()
    assert np.all(np.isfinite(got)), got
    assert np.abs(got - want).max() <= rtol * scale, (np.abs(got - want).max(), scale)


@pytest.mark.parametrize("s", SCALES)
def test_a_known_series_is_recovered_at_every_scale(s):
    mesh, origin, coefficients = known_surface()
    # About the series' own centre, a degree-4 fit of a degree-4 radius is exact.
    result = fit_quietly(scaled(mesh, s), LMAX_TRUE, centre=origin * s)
    close(result.coefficients / s, coefficients, 1e-12)
    assert result.xsd <= 1e-12 * 2.0 * s


@pytest.mark.parametrize("s", SCALES)
def test_every_figure_of_a_fit_equals_the_scale_one_fit_scaled(s, tmp_path):
    mesh, _, _ = known_surface()
    ref = fit_quietly(mesh, LMAX_FIT, nu=1e-4, weights="area")
    got = fit_quietly(scaled(mesh, s), LMAX_FIT, nu=1e-4, weights="area")
    # The degree-2 fit of a degree-4 surface leaves residuals of about 1e-2 of the radius.
    assert ref.msd > 1e-3 and ref.xsd > ref.msd
    close(got.centre / s, ref.centre)
    close(got.radii / s, ref.radii)
    close(got.coefficients / s, ref.coefficients)
    close(got.signed_residuals / s, ref.signed_residuals)
    close(got.residuals / s, ref.residuals)
    assert got.msd / s == pytest.approx(ref.msd, rel=1e-9) and got.xsd / s == pytest.approx(ref.xsd, rel=1e-9)
    # The figures mean what they say in the mesh's units (independently, by numpy).
    assert got.msd == pytest.approx(np.mean(got.residuals / s) * s, rel=1e-12)  # numpy's sum overflows at 1e307
    assert got.xsd == np.max(got.residuals)
    close(got.fitted_radii, got.radii - got.signed_residuals)
    assert got.radial_fold_area_fraction == ref.radial_fold_area_fraction == 0.0
    assert got.ray_multi_crossing_fraction == ref.ray_multi_crossing_fraction == 0.0
    # Evaluation, surface points, reconstruction, remesh, quality, persistence.
    theta, phi = np.array([0.1, 1.0, 2.5, np.pi]), np.array([0.0, -2.0, 1.0, 3.0])
    close(got.evaluate(theta, phi) / s, ref.evaluate(theta, phi))
    directions = np.array([[1.0, 0.0, 0.0], [0.2, -0.5, 0.8], [0.0, 0.0, -1.0]])
    close(got.surface_points(directions) / s, ref.surface_points(directions))
    close(got.reconstruct().vertices / s, ref.reconstruct().vertices)
    remesh, ref_remesh = got.remesh("icosphere", subdivisions=2), ref.remesh("icosphere", subdivisions=2)
    close(remesh.vertices / s, ref_remesh.vertices)
    close(remesh.vertex_attributes["radius"] / s, ref_remesh.vertex_attributes["radius"])
    assert np.array_equal(remesh.vertex_attributes["filled"], ref_remesh.vertex_attributes["filled"])
    close(remesh.vertex_attributes["residual"] / s, ref_remesh.vertex_attributes["residual"])
    report, ref_report = shrs.quality(scaled(mesh, s), remesh), shrs.quality(mesh, ref_remesh)
    assert report.bbox_diagonal / s == pytest.approx(ref_report.bbox_diagonal, rel=1e-12)
    for field in ("mean", "p95", "max"):
        assert getattr(report.forward, field) == pytest.approx(getattr(ref_report.forward, field), rel=1e-6)
        assert getattr(report.reverse, field) == pytest.approx(getattr(ref_report.reverse, field), rel=1e-6)
    assert report.crumpled_fraction == ref_report.crumpled_fraction
    assert report.min_angle_percentiles == pytest.approx(ref_report.min_angle_percentiles, rel=1e-9)
    star = shrs.star_shapedness(scaled(mesh, s))
    assert star == shrs.star_shapedness(mesh)
    again = shrs.SHFit.load(got.save(tmp_path / "fit"))
    assert np.array_equal(again.coefficients, got.coefficients) and again.msd == got.msd
    close(again.surface_points(directions) / s, ref.surface_points(directions))


@pytest.fixture
def one_thread():
    """Fits on one thread, where they are bitwise reproducible (on two, some routes' sums
    round differently from run to run, and the leave-one-out scores follow by ~1e-6)."""
    threads = shrs.get_num_threads()
    shrs.set_num_threads(1)
    yield
    shrs.set_num_threads(threads)


# Powers of two near 1e-300, 1e-158 and 1e307: the scaled meshes are exact, and so must be the
# fits, bit for bit.
@pytest.mark.parametrize("s", [2.0 ** -996, 2.0 ** -525, 2.0 ** 1019])
def test_automatic_nu_and_the_spherical_map_at_extreme_scales(s, one_thread):
    mesh, _, _ = known_surface()
    for rule, power in (("loo", 1), ("gcv", 2)):
        ref = fit_quietly(mesh, LMAX_FIT, nu=rule)
        got = fit_quietly(scaled(mesh, s), LMAX_FIT, nu=rule)
        assert got.nu == ref.nu and np.array_equal(got.nu_grid, ref.nu_grid)
        assert np.array_equal(got.coefficients, ref.coefficients * s)
        want = ref.nu_scores
        with np.errstate(over="ignore"):
            for _ in range(power):
                want = want * s
        # A GCV score of a mesh at 1e307 is beyond float64: inf, as the product says.
        assert np.array_equal(got.nu_scores, want)
    ref = fit_quietly(mesh, LMAX_FIT, nu=1e-3, method="spherical-map")
    got = fit_quietly(scaled(mesh, s), LMAX_FIT, nu=1e-3, method="spherical-map")
    for name in ("coefficients", "residuals", "points", "centre"):
        assert np.array_equal(getattr(got, name), getattr(ref, name) * s), name
    direction = np.array([[0.0, 1.0, 0.0]])
    close(got.surface_points(direction) / s, ref.surface_points(direction))
    close(got.remesh("icosphere", subdivisions=1).vertex_attributes["radius"] / s,
          ref.remesh("icosphere", subdivisions=1).vertex_attributes["radius"])


def test_power_of_two_scales_keep_every_bit(one_thread):
    # The unit is a power of two, so a fit in ordinary units is the plain computation on the
    # mesh's own coordinates, bit for bit (one thread: the result must not depend on chunking).
    mesh, _, _ = known_surface()
    vertices = np.ascontiguousarray(mesh.vertices * 37.0)  # unit 64, not 1
    assert _core.unit_scale(vertices) != 1.0
    result = fit_quietly(vertices, LMAX_FIT, nu=1e-4)
    centre = np.asarray(_core.vertex_centroid(vertices))
    radii, theta, phi = _core.spherical_coordinates(vertices, centre)
    plain = _core.fit_directions(theta, phi, radii.reshape(-1, 1), LMAX_FIT, 1e-4, "laplace-beltrami", None, "auto")
    assert np.array_equal(result.centre, centre) and np.array_equal(result.radii, radii)
    assert np.array_equal(result.coefficients, plain["coefficients"][:, 0])
    assert np.array_equal(result.signed_residuals, plain["residuals"][:, 0])
    assert result.msd == plain["msd"] and result.xsd == plain["xsd"]
    for k in (-700, -40, 40, 700):
        other = fit_quietly(vertices * 2.0 ** k, LMAX_FIT, nu=1e-4)
        assert np.array_equal(other.coefficients, result.coefficients * 2.0 ** k)
        assert np.array_equal(other.residuals, result.residuals * 2.0 ** k)


def test_surface_points_along_directions_of_any_finite_length():
    mesh, _, _ = known_surface()
    result = fit_quietly(mesh, LMAX_FIT)
    # Same direction, same point (to the rounding of normalising a different length).
    for tiny_or_huge, unit in (([1e-320, 0, 0], [1.0, 0, 0]), ([1e308, 1e308, 0], [1.0, 1.0, 0]),
                               ([-5e-324, 0, 5e-324], [-1.0, 0, 1.0]), ([1e-310, -3e-310, 2e-310], [1.0, -3.0, 2.0])):
        close(result.surface_points([tiny_or_huge]), result.surface_points([unit]), 1e-15)
    # Independently: the point lies along the direction at the fitted radius there.
    point = result.surface_points([[1e308, 1e308, 0]])[0]
    radius = result.evaluate(np.pi / 2, np.pi / 4)
    close(point, result.centre + radius * np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0), 1e-14)


@pytest.mark.parametrize("s", [1e-300, 1e-160, 1e155, 1e307])
def test_a_sweep_at_an_extreme_scale_equals_the_scale_one_sweep(s):
    mesh, _, _ = known_surface()
    ref, got = shrs.sweep(mesh, [1, 2], [0.0, 1e-3]), shrs.sweep(scaled(mesh, s), [1, 2], [0.0, 1e-3])
    close(got.msd / s, ref.msd)
    close(got.xsd / s, ref.xsd)


def test_meshes_whose_series_overflow_are_refused_naming_the_fix():
    mesh, _, _ = known_surface()
    # Coordinates of 5e307 are finite, but the constant coefficient (radius · √4π) is not.
    with pytest.raises(shrs.MeshError, match="too large.*scale the mesh down"):
        fit_quietly(scaled(mesh, 5e307), LMAX_FIT)
