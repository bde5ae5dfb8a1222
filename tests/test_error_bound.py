"""``solver_info["error_bound"]`` bounds the coefficients' error end to end (issue 17, item 6):
against the exact solution of the least-squares problem the fit was given, not of the system
a route happened to assemble. The pcg route once reported 9e-11 on the mannequin at lmax 25,
ν = 0, while its coefficients were 2.8e-8 off (the moment route 3e-8): the moment
quadrature's rounding, amplified by a condition number of 1e11, was outside its bound.

The reference: numpy's lstsq, then iterative refinement whose residuals ``b − Ax`` and
``AᵀW r`` are summed in long double, with corrections from a float64 Cholesky factor. Each
step shrinks the error by about ``κ·eps`` (1e-5 here), and the long-double residuals keep
the limit near ``κ(A)·eps_ld``, orders of magnitude below the 1e-9 being tested.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import trimesh

import shrs
from conftest import shared_mesh


def penalty_diagonal(lmax, nu, regulariser="laplace-beltrami"):
    degrees = np.concatenate([[l] * (2 * l + 1) for l in range(lmax + 1)]).astype(float)
    if regulariser == "identity":
        return nu * np.ones_like(degrees)
    return nu * (degrees * (degrees + 1)) ** 2  # Laplace–Beltrami, the default regulariser


def exact_solution(theta, phi, values, weights, lmax, nu):
    a = shrs.real_sh(theta, phi, lmax)
    b = values.reshape(len(theta), -1)
    p = penalty_diagonal(lmax, nu)
    g = a.T @ (weights[:, None] * a) + np.diag(p)
    factor = scipy.linalg.cho_factor(g)
    # Penalty rows under the weighted rows make lstsq solve the same regularised problem.
    rows = np.vstack([np.sqrt(weights)[:, None] * a, np.diag(np.sqrt(p))])
    rhs = np.vstack([np.sqrt(weights)[:, None] * b, np.zeros((len(p), b.shape[1]))])
    x = np.linalg.lstsq(rows, rhs, rcond=None)[0].astype(np.longdouble)
    al, bl, wl, pl = (v.astype(np.longdouble) for v in (a, b, weights, p))
    for _ in range(4):
        s = al.T @ (wl[:, None] * (bl - al @ x)) - pl[:, None] * x
        x += scipy.linalg.cho_solve(factor, s.astype(float))
    return x.astype(float)


def relative_error(got, want):
    got, want = got.reshape(want.shape), want
    return max(np.linalg.norm(got[:, c] - want[:, c]) / np.linalg.norm(want[:, c]) for c in range(want.shape[1]))


def check(fit, values, weights, nu):
    want = exact_solution(fit.theta, fit.phi, values, weights, fit.lmax, nu)
    error = relative_error(fit.coefficients, want)
    bound = fit.solver_info["error_bound"]
    assert bound >= error, (fit.solver, bound, error, fit.solver_info)
    return error, bound


MANNEQUIN_SOLVERS = ["normal-equations", "gram-moments", "pcg", "auto"]


@pytest.mark.parametrize("solver", MANNEQUIN_SOLVERS)
def test_the_bound_holds_on_the_mannequin_at_lmax_25_without_a_penalty(solver):
    mesh = trimesh.load(shared_mesh("tutte__mannequin.obj"), process=False)
    try:
        fit = shrs.fit(mesh, 25, nu=0.0, solver=solver, star_check="ignore")
    except shrs.SolveError as error:
        # Forced CG may refuse what it cannot certify; it must say so, not claim 9e-11.
        assert solver == "pcg" and "1e-9" in str(error), error
        return
    error, bound = check(fit, fit.radii, np.ones(len(fit.radii)), 0.0)
    # Refined from the points' own residuals, every route meets the promise here.
    assert error <= 1e-9 and bound <= 1e-9, (fit.solver, error, bound)


def cap_directions(n, cap, seed):
    rng = np.random.default_rng(seed)
    z = 1 - cap * 2 * rng.random(n)
    phi = rng.uniform(-np.pi, np.pi, n)
    return np.arccos(z), phi


@pytest.mark.parametrize(
    "cap, lmax, nu, weighted, solver, promised",
    [
        # κ about 1e16: nothing can be claimed, and the bound must say so (infinite).
        (0.3, 8, 0.0, False, "normal-equations", False),
        (0.3, 8, 0.0, True, "gram-moments", False),
        (0.5, 12, 0.0, False, "auto", False),
        # κ about 3e9 and 9e7: refined to the floor κ(A)·u, within the promise.
        (0.4, 12, 1e-7, True, "normal-equations", True),
        (0.4, 12, 1e-7, True, "gram-moments", True),
        (0.7, 20, 1e-6, True, "auto", True),
        # CG certifies end to end where it can, and refuses where it cannot.
        (1.0, 30, 0.0, False, "pcg", True),
        (1.0, 40, 1e-5, True, "pcg", True),
        (0.9, 24, 1e-4, True, "pcg", True),
        (0.7, 20, 1e-6, True, "pcg", False),
    ],
)
def test_the_bound_holds_on_ill_conditioned_caps(cap, lmax, nu, weighted, solver, promised):
    # Directions in a polar cap: the smaller the cap, the worse the conditioning (κ up
    # to about 1e16 here), so any rounding a bound leaves out shows.
    n = 6000
    theta, phi = cap_directions(n, cap, seed=lmax)
    radii = 1 + 0.2 * np.cos(theta) ** 2 + 0.05 * np.sin(3 * phi) * np.sin(theta)
    weights = np.random.default_rng(1).uniform(0.2, 2.0, n) if weighted else np.ones(n)
    try:
        fit = shrs._core.fit_directions(theta, phi, radii[:, None], lmax, nu, "laplace-beltrami", weights, solver)
    except shrs.SolveError as error:
        # Forced CG refuses what it cannot certify end to end, saying so.
        assert solver == "pcg" and not promised and "1e-9" in str(error), error
        return
    want = exact_solution(theta, phi, radii, weights, lmax, nu)
    error = relative_error(fit["coefficients"], want)
    bound = fit["solver_info"]["error_bound"]
    assert bound >= error, (fit["solver"], bound, error, fit["solver_info"])
    if promised:
        assert bound <= 1e-9, (fit["solver"], bound, error, fit["solver_info"])
    else:
        assert bound == np.inf or solver == "pcg", (fit["solver"], bound, error)


@pytest.mark.parametrize(
    "n, lmax, nu, regulariser, cap, weighted",
    [
        (600, 30, 1e-4, "laplace-beltrami", 1.0, False),
        (600, 30, 1e-3, "laplace-beltrami", 1.0, True),
        (900, 40, 1e-5, "laplace-beltrami", 0.6, True),
        (500, 25, 1e-3, "identity", 1.0, False),
        (700, 30, 1e-2, "identity", 0.5, True),
    ],
)
def test_the_kernel_form_bounds_its_error_from_the_penalty(n, lmax, nu, regulariser, cap, weighted):
    # Fewer points than coefficients: the kernel (dual) form keeps no factor of G, so its
    # bound comes from the penalty's floor under G's spectrum. It must hold, and it must be
    # a number (it was NaN).
    theta, phi = cap_directions(n, cap, seed=n + lmax)
    radii = 1 + 0.2 * np.cos(theta) ** 2 + 0.05 * np.sin(3 * phi) * np.sin(theta)
    weights = np.random.default_rng(2).uniform(0.2, 2.0, n) if weighted else np.ones(n)
    fit = shrs._core.fit_directions(theta, phi, radii[:, None], lmax, nu, regulariser, weights, "kernel-form")
    a = shrs.real_sh(theta, phi, lmax)
    p = penalty_diagonal(lmax, nu, regulariser)
    rows = np.vstack([np.sqrt(weights)[:, None] * a, np.diag(np.sqrt(p))])
    rhs = np.concatenate([np.sqrt(weights) * radii, np.zeros(len(p))])
    want = np.linalg.lstsq(rows, rhs, rcond=None)[0][:, None]
    error = relative_error(fit["coefficients"], want)
    bound = fit["solver_info"]["error_bound"]
    assert np.isfinite(bound) and bound >= error, (bound, error, fit["solver_info"])
    assert bound <= 1e-6, (bound, error)


@pytest.mark.parametrize("nu", [5e-5, 1e-5])
def test_cg_corrects_for_the_moments_rounding_and_certifies_a_holed_sphere(nu):
    # A bumpy UV sphere with a 15° hole at the north pole (7,309 points, lmax 40): CG
    # converges on the system from the moments, but the points' own residual first bounds
    # the error above 1e-9 (the moments' rounding). One correction solve against that
    # residual brings it inside, where the route used to refuse (and "auto" fell back to
    # a dense solve four times slower on the headline fit).
    vertices, _ = shrs.uv_sphere(60, 120)
    u = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    rng = np.random.default_rng(0)
    bumps = 0.1 * u[:, 0] * u[:, 1] + 0.05 * np.sin(3 * u[:, 2]) + 0.002 * rng.standard_normal(len(u))
    points = (vertices * (1 + bumps)[:, None])[u[:, 2] <= np.cos(np.radians(15))]
    fit = shrs.fit(points, 40, nu=nu, solver="pcg")
    assert fit.solver == "pcg" and fit.solver_info["refinements"] >= 1, fit.solver_info
    error, bound = check(fit, fit.radii, np.ones(len(fit.radii)), nu)
    assert bound <= 1e-9, (bound, error)
    assert fit.solver_info["error_bound"] == bound
