"""Issue #4, part B: the matrix-free conjugate-gradient route ("pcg") agrees with an
independent numpy/scipy solve of the normal equations to 1e-9, reports iterations and a
residual that are real, and never returns an unconverged answer silently."""

from __future__ import annotations

import numpy as np
import pytest

import shrs
from shrs import _core
from conftest import fibonacci_directions
from conftest import scipy_real_sh as scipy_real_basis
from test_performance_routes import penalty


def clustered_directions(n, seed=0):
    """Irregular sampling: jittered Fibonacci directions plus half as many again in one
    patch, so AᵀWA is far from a multiple of the identity and CG has real work to do."""
    theta, phi = fibonacci_directions(n, jitter=0.01, seed=seed)
    rng = np.random.default_rng(seed)
    extra = n // 2
    z = rng.uniform(0.2, 0.6, extra)
    return np.concatenate([theta, np.arccos(z)]), np.concatenate([phi, rng.uniform(0.0, 1.0, extra)])


def random_directions(n, seed=0):
    """Independent random directions with density rising towards one pole: at n ≈ 3k the
    unpenalised AᵀA is so ill-conditioned that CG cannot certify 1e-9 in double precision."""
    rng = np.random.default_rng(seed)
    return np.arccos(2 * rng.uniform(size=n) ** 0.6 - 1), rng.uniform(-np.pi, np.pi, n)


def values_at(theta, phi, ncomp):
    base = 1 + 0.3 * np.cos(2 * theta) * np.sin(phi) + 0.05 * np.sin(7 * theta) * np.cos(5 * phi)
    columns = [base, 2 - 0.5 * base + 0.1 * np.cos(9 * phi) * np.sin(theta) ** 9, base**2][:ncomp]
    return np.ascontiguousarray(np.stack(columns, axis=1))


def numpy_solve(theta, phi, values, lmax, nu, regulariser, weights):
    a = scipy_real_basis(theta, phi, lmax)
    w = np.ones(len(theta)) if weights is None else weights
    system = a.T @ (w[:, None] * a) + np.diag(nu * penalty(lmax, regulariser))
    rhs = a.T @ (w[:, None] * values)
    return np.linalg.solve(system, rhs), system, rhs


# lmax 30 is above the preconditioner's dense low-degree block (24), so the iterations
# matter; n ≫ k (ν = 0 well posed) and n ≈ k (penalised).
CASES = [
    (1600, 0.0, "none"),  # 2400 directions
    (1600, 1e-2, "identity"),
    (1600, 5e-5, "laplace-beltrami"),
    (660, 0.3, "identity"),  # 990 directions for k = 961
    (660, 5e-5, "laplace-beltrami"),
]


@pytest.mark.parametrize("ncomp", [1, 3])
@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("n,nu,regulariser", CASES)
def test_pcg_matches_numpy_normal_equations(n, nu, regulariser, weighted, ncomp):
    lmax = 30
    theta, phi = clustered_directions(n, seed=n + ncomp)
    values = values_at(theta, phi, ncomp)
    weights = None
    n = len(theta)
    if weighted:
        weights = np.random.default_rng(7).uniform(0.2, 3.0, n)
        weights[::37] = 0.0
    want, system, rhs = numpy_solve(theta, phi, values, lmax, nu, regulariser, weights)
    try:
        result = _core.fit_directions(theta, phi, values, lmax, nu, regulariser, weights, "pcg")
    except shrs.SolveError as error:
        # n ≈ k with the identity penalty: CG converges (424 iterations, residual 3e-14) but
        # its end-to-end bound, through the M-norm, is 3e-9; it refuses rather than claim
        # 1e-9, and "auto" solves it directly to the promise.
        assert (n, regulariser) == (990, "identity") and "end-to-end bound" in str(error), error
        auto = _core.fit_directions(theta, phi, values, lmax, nu, regulariser, weights, "auto")
        assert auto["solver"] != "pcg"
        # The kernel form (n < 2k here) makes no bound yet: NaN, as documented.
        bound = auto["solver_info"]["error_bound"]
        assert bound <= 1e-9 or (auto["solver"] == "kernel-form" and np.isnan(bound))
        assert np.abs(auto["coefficients"] - want).max() <= 1e-9 * np.abs(want).max()
        return
    assert result["solver"] == "pcg"
    got = result["coefficients"]
    assert np.abs(got - want).max() <= 1e-9 * np.abs(want).max()
    info = result["solver_info"]
    # Clustered directions: the default preconditioner's Jacobi probe hands over to the
    # dense low-degree block.
    assert info["fallback"] == "" and info["preconditioner"] == "low-degree-dense after jacobi"
    assert info["iterations"] >= 2
    # The certified bound is per component: the worst component's own residual × condition,
    # at most the product of the worst residual and the worst condition.
    assert info["cg_error_bound"] <= info["relative_residual"] * info["condition"] * (1 + 1e-12)
    if ncomp == 1:
        assert info["cg_error_bound"] == pytest.approx(info["relative_residual"] * info["condition"])
    assert info["cg_error_bound"] <= 1e-10 and info["condition"] >= 1.0
    # End to end (the points' own residual, and its rounding): still within the promise.
    assert info["error_bound"] <= 1e-9
    # The reported residual is real: the answer's own residual, checked here in numpy,
    # is of the size it reports (unpreconditioned, so within the preconditioner's scale).
    residual = np.linalg.norm(system @ got - rhs) / np.linalg.norm(rhs)
    assert residual <= 1e-9
    assert info["relative_residual"] > 0


def test_iterations_and_residual_respond_to_the_problem():
    """Harder sampling takes more iterations; an exactly preconditioned degree takes one."""
    theta, phi = clustered_directions(4000, seed=3)
    values = values_at(theta, phi, 1)
    easy = _core.fit_directions(theta, phi, values, 20, 5e-5, "laplace-beltrami", None, "pcg")
    hard = _core.fit_directions(theta, phi, values, 40, 5e-5, "laplace-beltrami", None, "pcg")
    # lmax ≤ 24: the preconditioner is the whole matrix, so one step solves it.
    assert easy["solver_info"]["iterations"] == 1
    assert hard["solver_info"]["iterations"] > 5


def test_a_forced_cap_too_small_raises_and_auto_falls_back_recorded():
    lmax, n = 50, 6000
    theta, phi = clustered_directions(n, seed=11)
    values = values_at(theta, phi, 1)
    with pytest.raises(shrs.SolveError, match="could not certify a 1e-9 answer after 2 iterations"):
        _core.fit_directions(theta, phi, values, lmax, 5e-5, "laplace-beltrami", None, "pcg", 2)
    free = _core.fit_directions(theta, phi, values, lmax, 5e-5, "laplace-beltrami", None, "auto")
    assert free["solver"] == "pcg" and free["solver_info"]["fallback"] == ""
    capped = _core.fit_directions(theta, phi, values, lmax, 5e-5, "laplace-beltrami", None, "auto", 2)
    assert capped["solver"] == "gram-moments"
    assert capped["solver_info"]["iterations"] == 2
    assert "cap" in capped["solver_info"]["fallback"]
    reference = _core.fit_directions(theta, phi, values, lmax, 5e-5, "laplace-beltrami", None, "normal-equations")
    scale = np.abs(reference["coefficients"]).max()
    for result in (free, capped):
        assert np.abs(result["coefficients"] - reference["coefficients"]).max() <= 1e-9 * scale
    # A direct route records only its end-to-end bound and refinement steps.
    assert set(reference["solver_info"]) == {"error_bound", "refinements"}
    assert reference["solver_info"]["error_bound"] <= 1e-9


def test_an_uncertifiable_problem_raises_when_forced_and_is_solved_directly_under_auto():
    theta, phi = random_directions(3000, seed=1)
    values = values_at(theta, phi, 1)
    with pytest.raises(shrs.SolveError, match="pcg"):
        _core.fit_directions(theta, phi, values, 30, 0.0, "none", None, "pcg")
    auto = _core.fit_directions(theta, phi, values, 30, 0.0, "none", None, "auto")
    # AᵀA is too ill-conditioned here for any normal-equations answer to be exact to 1e-9
    # (numpy's included), so what is checked is that CG's answer was not the one returned.
    assert auto["solver"] != "pcg"
    if "fallback" in auto["solver_info"]:
        assert auto["solver_info"]["fallback"]


def test_an_unpenalised_fit_with_too_few_points_is_refused_by_pcg():
    theta, phi = clustered_directions(200, seed=1)
    with pytest.raises(shrs.SolveError, match="cannot determine"):
        _core.fit_directions(theta, phi, values_at(theta, phi, 1), 20, 0.0, "none", None, "pcg")


def test_an_unsolvable_fit_is_refused_as_such_before_its_memory_is_weighed(monkeypatch):
    # The bunny's 3,485 points at lmax 200 (40,401 coefficients) without a penalty: the
    # memory check used to speak first, suggesting a larger SHRS_MAX_MEMORY for a fit that
    # cannot succeed at any size.
    monkeypatch.setenv("SHRS_MAX_MEMORY", "64M")
    points = np.random.default_rng(3).normal(size=(3485, 3))
    with pytest.raises(shrs.SolveError, match=r"3485 points cannot determine 40401 coefficients \(lmax 200\).*at most 58"):
        shrs.fit(points, 200, 0.0)
    with pytest.raises(shrs.MemoryLimitError):  # with a penalty it is a memory question
        shrs.fit(points, 200, 1e-4)


def test_shfit_records_and_saves_solver_info(tmp_path):
    theta, phi = clustered_directions(2500, seed=5)
    r = values_at(theta, phi, 1)[:, 0]
    points = r[:, None] * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    fit = shrs.fit(points, 30, nu=5e-5, centre=(0, 0, 0), solver="pcg")
    assert fit.solver == "pcg" and fit.solver_info["iterations"] >= 2
    again = shrs.SHFit.load(fit.save(tmp_path / "fit"))
    assert again.solver_info == fit.solver_info
    direct = shrs.fit(points, 30, nu=5e-5, centre=(0, 0, 0), solver="normal-equations")
    assert "iterations" not in direct.solver_info and direct.solver_info["error_bound"] <= 1e-9
    assert np.abs(fit.coefficients - direct.coefficients).max() <= 1e-9 * np.abs(direct.coefficients).max()
