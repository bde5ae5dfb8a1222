"""Issue #4, part A: the fast synthesis/adjoint (torus FFT + NUFFT) against the exact
recurrence and scipy, to the bound it documents, and fits that use it against exact fits."""

from __future__ import annotations

import numpy as np
import pytest

import shrs
from shrs import _core

from conftest import scipy_real_sh as scipy_real_basis, shared_mesh


def directions(n, seed):
    """Uniform, clustered and near-polar directions, with exactly θ = 0 and π among them."""
    rng = np.random.default_rng(seed)
    third = n // 3
    theta = np.concatenate([
        np.arccos(rng.uniform(-1, 1, third)),
        1.1 + 1e-3 * rng.uniform(-1, 1, third),
        np.where(rng.uniform(size=n - 2 * third) < 0.5, 0.0, np.pi) + np.array([1, -1])[rng.integers(0, 2, n - 2 * third)] * 1e-3 * rng.uniform(0, 1, n - 2 * third),
        [0.0, 0.0, np.pi, np.pi],
    ])
    theta = np.clip(theta, 0.0, np.pi)
    phi = np.concatenate([rng.uniform(0, 2 * np.pi, third), 2.0 + 1e-3 * rng.uniform(-1, 1, third),
                          rng.uniform(-np.pi, np.pi, n - 2 * third), [0.0, 4.0, 1.0, 2 * np.pi]])
    return theta, phi


def synthesis_bound(x, lmax, tolerance):
    """The documented bound: tolerance · ‖x‖₂ · √(k / 4π) per component."""
    return tolerance * np.linalg.norm(x, axis=0) * np.sqrt((lmax + 1) ** 2 / (4 * np.pi))


@pytest.mark.parametrize("lmax,n", [(0, 60), (1, 200), (7, 600), (60, 2000), (100, 1500)])
def test_synthesis_meets_its_bound_against_the_exact_recurrence(lmax, n):
    theta, phi = directions(n, lmax)
    rng = np.random.default_rng(lmax + 10)
    x = rng.normal(size=((lmax + 1) ** 2, 2))
    exact = _core.synthesize(theta, phi, x, lmax, tolerance=0.0)
    for tolerance in (1e-6, 1e-10, 1e-12, 1e-13):
        fast = _core.synthesize(theta, phi, x, lmax, tolerance=tolerance)
        error = np.abs(fast - exact).max(axis=0)
        assert np.all(error <= synthesis_bound(x, lmax, tolerance)), (tolerance, error)
        # And not vacuously: the error scales with the tolerance asked for.
        if tolerance == 1e-6 and lmax > 0:
            assert error.max() > 1e-14 * np.abs(exact).max()


def test_synthesis_matches_scipy_at_low_degree():
    theta, phi = directions(300, 3)
    lmax = 7
    x = np.random.default_rng(4).normal(size=((lmax + 1) ** 2, 1))
    want = scipy_real_basis(theta, phi, lmax) @ x
    got = _core.synthesize(theta, phi, x, lmax, tolerance=1e-13)
    assert np.abs(got - want).max() <= synthesis_bound(x, lmax, 1e-13).max()


@pytest.mark.parametrize("lmax,n", [(0, 50), (1, 300), (7, 500), (60, 2000), (100, 1200)])
def test_adjoint_is_the_transpose_and_meets_its_bound(lmax, n):
    theta, phi = directions(n, 100 + lmax)
    rng = np.random.default_rng(lmax)
    k = (lmax + 1) ** 2
    v = rng.normal(size=(len(theta), 1))
    x = rng.normal(size=(k, 1))
    exact = _core.adjoint(theta, phi, v, lmax, tolerance=0.0)
    for tolerance in (1e-6, 1e-10, 1e-12, 1e-13):
        fast = _core.adjoint(theta, phi, v, lmax, tolerance=tolerance)
        bound = tolerance * np.abs(v).sum() * np.sqrt(k / (4 * np.pi))
        assert np.abs(fast - exact).max() <= bound, tolerance
        # <S x, v> = <x, Sᵀ v> for the fast pair itself, to rounding.
        sx = _core.synthesize(theta, phi, x, lmax, tolerance=tolerance)
        lhs, rhs = float(sx[:, 0] @ v[:, 0]), float(x[:, 0] @ fast[:, 0])
        assert abs(lhs - rhs) <= 1e-13 * np.abs(sx[:, 0] * v[:, 0]).sum()


def test_adjoint_matches_scipy_at_low_degree():
    theta, phi = directions(400, 8)
    lmax = 9
    v = np.random.default_rng(5).normal(size=(len(theta), 3))
    want = scipy_real_basis(theta, phi, lmax).T @ v
    got = _core.adjoint(theta, phi, v, lmax, tolerance=1e-12)
    bound = 1e-12 * np.abs(v).sum(axis=0) * np.sqrt((lmax + 1) ** 2 / (4 * np.pi))
    assert np.all(np.abs(got - want).max(axis=0) <= bound + 1e-13 * np.abs(want).max())


def test_tolerance_zero_is_exact_and_bad_tolerances_are_refused():
    theta, phi = directions(100, 2)
    x = np.random.default_rng(0).normal(size=(16, 1))
    # tolerance=0 is the exact recurrence itself, bit for bit.
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SHRS_EXACT_SH", "1")
        exact = _core.synthesize(theta, phi, x, 3)
    assert np.array_equal(_core.synthesize(theta, phi, x, 3, tolerance=0.0), exact)
    fit = shrs.fit(star_points(500), 12, centre=(0, 0, 0))
    np.testing.assert_array_equal(fit.evaluate(theta, phi, tolerance=0.0), fit.evaluate(theta, phi))
    np.testing.assert_allclose(fit.evaluate(theta, phi, tolerance=1e-12), fit.evaluate(theta, phi, tolerance=0.0),
                               rtol=0, atol=synthesis_bound(fit.coefficients.reshape(-1, 1), 12, 1e-12).max())
    for bad in (-1e-3, 1e-14, float("nan"), 1.0):
        with pytest.raises(shrs.ParameterError, match="tolerance"):
            _core.synthesize(theta, phi, x, 3, tolerance=bad)
        with pytest.raises(shrs.ParameterError, match="tolerance"):
            _core.adjoint(theta, phi, x[:1].repeat(len(theta), 0), 3, tolerance=bad)
    with pytest.raises(shrs.MeshError, match="values has a non-finite value"):
        _core.adjoint(theta, phi, np.full((len(theta), 1), np.nan), 3)
    with pytest.raises(shrs.ParameterError, match="values"):
        _core.adjoint(theta, phi, np.ones((len(theta) - 1, 1)), 3)


def star_points(n, seed=0):
    from conftest import fibonacci_directions

    theta, phi = fibonacci_directions(n, jitter=0.3, seed=seed)
    r = 1.0 + 0.2 * np.cos(3 * theta) * np.sin(2 * phi) + 0.1 * np.sin(5 * theta)
    return np.column_stack([r * np.sin(theta) * np.cos(phi), r * np.sin(theta) * np.sin(phi), r * np.cos(theta)])


@pytest.mark.parametrize("regulariser,nu", [("none", 0.0), ("identity", 1e-3), ("laplace-beltrami", 1e-6)])
def test_fits_through_the_fast_adjoint_equal_exact_fits(monkeypatch, regulariser, nu):
    # 30,000 points at lmax 40: the moments at degree 80 (n·k ≈ 2e8) take the fast route.
    points = star_points(30_000)
    weights = np.random.default_rng(1).uniform(0.5, 2.0, len(points))
    fast = shrs.fit(points, 40, nu=nu, regulariser=regulariser, centre=(0, 0, 0), weights=weights,
                    solver="gram-moments")
    monkeypatch.setenv("SHRS_EXACT_SH", "1")
    exact = shrs.fit(points, 40, nu=nu, regulariser=regulariser, centre=(0, 0, 0), weights=weights,
                     solver="gram-moments")
    scale = np.abs(exact.coefficients).max()
    assert np.abs(fast.coefficients - exact.coefficients).max() <= 1e-9 * scale
    assert fast.msd == pytest.approx(exact.msd, rel=1e-9)
    assert fast.xsd == pytest.approx(exact.xsd, rel=1e-9)


def test_evaluate_on_a_large_grid_takes_the_fast_route_and_agrees(monkeypatch):
    points = star_points(4000)
    fit = shrs.fit(points, 60, nu=1e-4, centre=(0, 0, 0))
    vertices, _ = shrs.icosphere(5)
    theta = np.arccos(np.clip(vertices[:, 2], -1, 1))
    phi = np.arctan2(vertices[:, 1], vertices[:, 0])
    fast = fit.evaluate(theta, phi)
    monkeypatch.setenv("SHRS_EXACT_SH", "1")
    exact = fit.evaluate(theta, phi)
    bound = synthesis_bound(fit.coefficients.reshape(-1, 1), 60, 1e-13).max()
    assert np.abs(fast - exact).max() <= bound
    # The auto route really was the fast one: bit-identical to an explicit fast call.
    monkeypatch.delenv("SHRS_EXACT_SH")
    assert np.array_equal(fast, fit.evaluate(theta, phi, tolerance=1e-13))


def test_every_degree_to_300_through_the_public_calls_matches_the_exact_recurrence():
    """Issue #17.1: the fast route panicked inside rustfft at 37 degrees up to 400 (82, 106,
    148, ...), because its scratch was sized for one kind of FFT plan; round degrees hid it.
    Every degree, through what users call, against the exact recurrence (tolerance 0)."""
    theta, phi = directions(9, 1)
    for lmax in range(0, 301):
        k = (lmax + 1) ** 2
        x = np.random.default_rng(lmax).normal(size=(k, 1))
        exact = _core.synthesize(theta, phi, x, lmax, 0.0)
        fast = _core.synthesize(theta, phi, x, lmax, 1e-12)
        assert np.all(np.abs(fast - exact) <= synthesis_bound(x, lmax, 1e-12)), lmax
        v = np.random.default_rng(1000 + lmax).normal(size=(theta.size, 1))
        exact_t = _core.adjoint(theta, phi, v, lmax, 0.0)
        fast_t = _core.adjoint(theta, phi, v, lmax, 1e-12)
        bound = 1e-12 * np.abs(v).sum() * np.sqrt(k / (4 * np.pi))
        assert np.max(np.abs(fast_t - exact_t)) <= bound, lmax


def test_the_reviewed_fit_at_lmax_82_runs_and_its_residuals_are_exact():
    """The review's case: `shrs fit vhacd__egea.off --lmax 82 --nu 1e-5` exited 70. Its
    residuals (fast synthesis at 8,268 points) match the exact recurrence's."""
    fit = shrs.fit(str(shared_mesh("vhacd__egea.off")), lmax=82, nu=1e-5)
    exact = fit.evaluate(fit.theta, fit.phi, tolerance=0.0)
    np.testing.assert_allclose(fit.radii - fit.signed_residuals, exact, rtol=0, atol=1e-10 * fit.radii.max())
    assert 0 < fit.msd < fit.xsd
