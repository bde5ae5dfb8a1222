"""Property-based tests of the fit's invariants (hypothesis).

The example count comes from a hypothesis profile chosen by ``HYPOTHESIS_PROFILE``:
``ci`` (the default: 25 examples per property, derandomised so CI is reproducible),
``dev`` (200, random) or ``long`` (5,000, random) for longer campaigns; see
docs/reliability.md.
"""

from __future__ import annotations

import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import shrs

from conftest import fibonacci_directions

_COMMON = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", max_examples=25, derandomize=True, **_COMMON)
settings.register_profile("dev", max_examples=200, **_COMMON)
settings.register_profile("long", max_examples=5000, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

SQRT_4PI = np.sqrt(4 * np.pi)

lmaxes = st.integers(min_value=0, max_value=8)
regularisers = st.sampled_from(["laplace-beltrami", "identity", "none"])
nus = st.one_of(st.just(0.0), st.floats(min_value=1e-7, max_value=1e-1))
seeds = st.integers(min_value=0, max_value=2**32 - 1)
counts = st.integers(min_value=200, max_value=500)


def unit_vectors(theta, phi):
    return np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def star_surface(n: int, seed: int, bumpiness: float = 0.15):
    """(n, 3) points of a random star-shaped surface about the origin, from a degree-4
    series with a dominant constant term, at jittered near-uniform directions."""
    rng = np.random.default_rng(seed)
    theta, phi = fibonacci_directions(n, jitter=0.02, seed=seed)
    coefficients = rng.normal(scale=bumpiness / 5, size=25)
    coefficients[0] = SQRT_4PI
    radii = shrs.real_sh(theta, phi, 4) @ coefficients
    assert radii.min() > 0
    return radii[:, None] * unit_vectors(theta, phi)


@given(radius=st.floats(min_value=1e-3, max_value=1e3), centre=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
       lmax=lmaxes, nu=nus, regulariser=regularisers, n=counts, seed=seeds)
def test_a_sphere_fits_to_its_constant_term(radius, centre, lmax, nu, regulariser, n, seed):
    if regulariser == "identity":
        # Ridge shrinks the constant term too (by an amount that depends on the sampling);
        # the Laplace–Beltrami penalty never touches it, so there the identity is exact.
        nu = 0.0
    theta, phi = fibonacci_directions(n, jitter=0.05, seed=seed)
    points = np.asarray(centre) + radius * unit_vectors(theta, phi)
    result = shrs.fit(points, lmax, nu=nu, regulariser=regulariser, centre=centre)
    expected = np.zeros((lmax + 1) ** 2)
    expected[0] = radius * SQRT_4PI
    np.testing.assert_allclose(result.coefficients, expected, rtol=0, atol=1e-9 * radius)


@given(scale=st.floats(min_value=1e-3, max_value=1e3), lmax=lmaxes, nu=nus, regulariser=regularisers, n=counts,
       seed=seeds)
def test_scaling_the_mesh_scales_the_coefficients(scale, lmax, nu, regulariser, n, seed):
    points = star_surface(n, seed)
    base = shrs.fit(points, lmax, nu=nu, regulariser=regulariser)
    scaled = shrs.fit(scale * points, lmax, nu=nu, regulariser=regulariser)
    np.testing.assert_allclose(scaled.coefficients, scale * base.coefficients, rtol=1e-9,
                               atol=1e-10 * scale * np.abs(base.coefficients).max())


@given(shift=st.lists(st.floats(-100, 100), min_size=3, max_size=3), lmax=lmaxes, nu=nus, regulariser=regularisers,
       n=counts, seed=seeds)
def test_translation_changes_nothing_with_the_centroid_centre(shift, lmax, nu, regulariser, n, seed):
    points = star_surface(n, seed)
    base = shrs.fit(points, lmax, nu=nu, regulariser=regulariser, centre="centroid")
    moved = shrs.fit(points + np.asarray(shift), lmax, nu=nu, regulariser=regulariser, centre="centroid")
    # only the rounding of the shifted coordinates differs
    tolerance = 1e-12 * (1 + np.abs(shift).max()) * 100
    np.testing.assert_allclose(moved.coefficients, base.coefficients, rtol=0, atol=tolerance)
    np.testing.assert_allclose(moved.centre, base.centre + np.asarray(shift), atol=tolerance)


@given(alpha=st.floats(min_value=-np.pi, max_value=np.pi), lmax=st.integers(1, 8), nu=nus, regulariser=regularisers,
       n=counts, seed=seeds)
def test_rotation_about_z_mixes_only_plus_minus_m_pairs(alpha, lmax, nu, regulariser, n, seed):
    points = star_surface(n, seed)
    c, s = np.cos(alpha), np.sin(alpha)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    base = shrs.fit(points, lmax, nu=nu, regulariser=regulariser).coefficients
    rotated = shrs.fit(points @ rotation.T, lmax, nu=nu, regulariser=regulariser).coefficients
    # r'(θ, φ) = r(θ, φ − α): for m > 0, a cos mφ + b sin mφ turns into
    # (a cos mα − b sin mα) cos mφ + (a sin mα + b cos mα) sin mφ; m = 0 is unchanged.
    expected = base.copy()
    for l in range(lmax + 1):
        for m in range(1, l + 1):
            a, b = base[l * l + l + m], base[l * l + l - m]
            expected[l * l + l + m] = a * np.cos(m * alpha) - b * np.sin(m * alpha)
            expected[l * l + l - m] = a * np.sin(m * alpha) + b * np.cos(m * alpha)
    np.testing.assert_allclose(rotated, expected, rtol=0, atol=1e-10 * np.abs(base).max())


@given(lmax=lmaxes, nu=nus, regulariser=regularisers, n=counts, seed=seeds, bumpiness=st.floats(0.0, 0.3))
def test_evaluating_at_the_inputs_gives_radius_minus_signed_residual(lmax, nu, regulariser, n, seed, bumpiness):
    points = star_surface(n, seed, bumpiness)
    result = shrs.fit(points, lmax, nu=nu, regulariser=regulariser)
    fitted = result.evaluate(result.theta, result.phi)
    np.testing.assert_allclose(fitted, result.radii - result.signed_residuals, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.residuals, np.abs(result.signed_residuals), rtol=0, atol=0)
    # and the radii are the input's own distances from the centre
    np.testing.assert_allclose(result.radii, np.linalg.norm(points - result.centre, axis=1), rtol=1e-14)
