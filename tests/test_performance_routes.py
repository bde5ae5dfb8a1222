"""Issue #4: every fast fit route agrees with an independent numpy solve of the normal
equations, and the dispatcher records the route it took."""

from __future__ import annotations

import numpy as np
import pytest

import shrs
from conftest import fibonacci_directions, scipy_real_sh

ROUTES = ("normal-equations", "gram-moments", "kernel-form")


def penalty(lmax, regulariser):
    l = np.concatenate([np.full(2 * d + 1, d) for d in range(lmax + 1)]).astype(float)
    if regulariser == "laplace-beltrami":
        return (l * (l + 1)) ** 2
    if regulariser == "identity":
        return np.ones_like(l)
    return np.zeros_like(l)


def numpy_reference(theta, phi, radii, lmax, nu, regulariser, weights):
    a = scipy_real_sh(theta, phi, lmax)
    w = np.ones(len(radii)) if weights is None else weights
    gram = a.T @ (w[:, None] * a) + np.diag(nu * penalty(lmax, regulariser))
    x = np.linalg.solve(gram, a.T @ (w * radii))
    residuals = np.abs(radii - a @ x)
    return x, residuals.mean(), residuals.max()


def star_points(n, seed=0):
    theta, phi = fibonacci_directions(n, jitter=0.02, seed=seed)
    r = 1 + 0.3 * np.cos(2 * theta) * np.sin(phi) + 0.05 * np.sin(7 * theta) * np.cos(5 * phi)
    u = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    return r[:, None] * u


CASES = [
    # (solver, n, lmax, nu, regulariser): the kernel form only where it applies (nu > 0).
    ("normal-equations", 600, 10, 0.0, "none"),
    ("gram-moments", 600, 10, 0.0, "none"),
    ("gram-moments", 600, 10, 1e-3, "identity"),
    ("gram-moments", 600, 10, 5e-5, "laplace-beltrami"),
    ("kernel-form", 250, 18, 1e-3, "identity"),
    ("kernel-form", 250, 18, 5e-5, "laplace-beltrami"),
    ("kernel-form", 250, 18, 1e-2, "laplace-beltrami"),
]


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("solver,n,lmax,nu,regulariser", CASES)
def test_route_matches_numpy_normal_equations(solver, n, lmax, nu, regulariser, weighted):
    points = star_points(n)
    rng = np.random.default_rng(3)
    weights = rng.uniform(0.2, 3.0, n) if weighted else None
    if weighted:
        weights[::41] = 0.0  # zero weights drop points from the system
    result = shrs.fit(points, lmax, nu=nu, regulariser=regulariser, centre=(0, 0, 0), weights=weights, solver=solver)
    assert result.solver == solver
    x, msd, xsd = numpy_reference(result.theta, result.phi, result.radii, lmax, nu, regulariser, weights)
    np.testing.assert_allclose(result.coefficients, x, rtol=0, atol=1e-9 * np.abs(x).max())
    assert result.msd == pytest.approx(msd, rel=1e-8)
    assert result.xsd == pytest.approx(xsd, rel=1e-8)


def test_all_routes_agree_on_one_problem_to_1e9():
    points = star_points(700, seed=5)
    lmax, nu = 26, 2e-5  # k = 729 > n: every route applies
    fits = {s: shrs.fit(points, lmax, nu=nu, centre=(0, 0, 0), solver=s) for s in ROUTES}
    reference = fits["normal-equations"].coefficients
    for solver, result in fits.items():
        assert np.abs(result.coefficients - reference).max() <= 1e-9 * np.abs(reference).max(), solver


def test_auto_picks_the_kernel_for_few_points_and_moments_for_many():
    few = shrs.fit(star_points(300), 30, nu=5e-5, centre=(0, 0, 0))
    assert few.solver == "kernel-form"
    many = shrs.fit(star_points(30000), 12, nu=0.0, regulariser="none", centre=(0, 0, 0))
    assert many.solver == "gram-moments"
    # The recorded route gives the reference answer.
    again = shrs.fit(star_points(300), 30, nu=5e-5, centre=(0, 0, 0), solver="normal-equations")
    assert np.abs(few.coefficients - again.coefficients).max() <= 1e-9 * np.abs(again.coefficients).max()


def test_kernel_form_refuses_an_unpenalised_fit_and_unknown_solvers_are_named():
    points = star_points(100)
    with pytest.raises(shrs.ParameterError, match="kernel-form"):
        shrs.fit(points, 12, nu=0.0, centre=(0, 0, 0), solver="kernel-form")
    with pytest.raises(shrs.ParameterError, match="gram-moments"):
        shrs.fit(points, 4, solver="lsmr")
    with pytest.raises(shrs.ParameterError, match="solver"):
        shrs.fit(points, 4, solver=3)


def test_sweep_by_moments_matches_single_fits():
    points = star_points(4000, seed=2)
    result = shrs.sweep(points, lmax=[6, 12], nu=[0.0, 1e-4], centre=(0, 0, 0))
    for i, lmax in enumerate([6, 12]):
        for j, nu in enumerate([0.0, 1e-4]):
            single = shrs.fit(points, lmax, nu=nu, centre=(0, 0, 0), solver="normal-equations")
            assert result.msd[i, j] == pytest.approx(single.msd, rel=1e-9)
            assert result.xsd[i, j] == pytest.approx(single.xsd, rel=1e-9)


@pytest.mark.parametrize("solver", ROUTES)
def test_thread_count_does_not_change_the_answer(solver):
    points = star_points(500, seed=4)
    before = shrs.get_num_threads()
    try:
        shrs.set_num_threads(1)
        one = shrs.fit(points, 24, nu=1e-4, centre=(0, 0, 0), solver=solver)
        shrs.set_num_threads(2)
        assert shrs.get_num_threads() == 2
        two = shrs.fit(points, 24, nu=1e-4, centre=(0, 0, 0), solver=solver)
    finally:
        shrs.set_num_threads(before)
    np.testing.assert_allclose(one.coefficients, two.coefficients, rtol=0, atol=1e-11 * np.abs(one.coefficients).max())


def test_real_sh_matches_scipy():
    theta, phi = fibonacci_directions(300, jitter=0.05, seed=1)
    np.testing.assert_allclose(shrs.real_sh(theta, phi, 15), scipy_real_sh(theta, phi, 15), atol=1e-12)


def test_batched_evaluation_matches_scipy_at_poles_and_both_hemispheres():
    theta, phi = fibonacci_directions(203, jitter=0.01, seed=9)  # leaves a partial batch
    theta = np.concatenate([theta, [0.0, 1e-7, np.pi / 2, np.pi - 1e-7, np.pi]])
    phi = np.concatenate([phi, [0.3, -2.0, 1.0, 2.5, -0.1]])
    lmax = 24
    rng = np.random.default_rng(2)
    x = rng.normal(size=((lmax + 1) ** 2, 1))
    want = scipy_real_sh(theta, phi, lmax) @ x
    got = shrs._core.synthesize(theta, phi, x, lmax)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(x).sum())
    # Several components take the general path.
    x3 = rng.normal(size=((lmax + 1) ** 2, 3))
    np.testing.assert_allclose(
        shrs._core.synthesize(theta, phi, x3, lmax), scipy_real_sh(theta, phi, lmax) @ x3, rtol=0, atol=1e-12 * np.abs(x3).sum()
    )
