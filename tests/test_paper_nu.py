"""Automatic ν (issue 5): GCV and L-curve from one eigendecomposition.

References are independent: the influence matrix, residuals and penalty formed directly
with numpy from the basis matrix, and held-out error of fits on 90% of a mesh's vertices.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.linalg

import shrs
from shrs import _core

from conftest import fibonacci_directions, shared_mesh


def _penalty(lmax):
    degree = np.floor(np.sqrt(np.arange((lmax + 1) ** 2)))
    return (degree * (degree + 1)) ** 2


def _direct_scores(theta, phi, radii, weights, lmax, nus, penalty):
    """GCV score, dof, residual and penalty norms by forming H = A(AᵀWA + νR)⁻¹AᵀW."""
    a = shrs.real_sh(theta, phi, lmax)
    keep = weights > 0
    sw = np.sqrt(weights[keep])
    aw, bw = a[keep] * sw[:, None], radii[keep] * sw
    out = []
    for nu in nus:
        m = aw.T @ aw + nu * np.diag(penalty)
        hat = aw @ np.linalg.solve(m, aw.T)
        x = np.linalg.solve(m, aw.T @ bw)
        res = bw - aw @ x
        n = keep.sum()
        out.append((n * res @ res / (n - np.trace(hat)) ** 2, np.trace(hat), np.linalg.norm(res),
                    np.sqrt(x @ (penalty * x))))
    return np.array(out)


@pytest.mark.parametrize("regulariser", ["laplace-beltrami", "identity"])
def test_spectral_scores_equal_direct_influence_matrix(regulariser):
    theta, phi = fibonacci_directions(400, jitter=0.05)
    rng = np.random.default_rng(3)
    radii = 3 + 0.4 * np.cos(theta) ** 2 + 0.2 * np.sin(3 * phi) * np.sin(theta) ** 3 + rng.normal(0, 0.01, 400)
    weights = rng.uniform(0.5, 2.0, 400)
    weights[::9] = 0.0
    lmax = 9
    result = _core.fit_auto_nu(theta, phi, radii, lmax, regulariser, "gcv", 30, weights)
    penalty = _penalty(lmax) if regulariser == "laplace-beltrami" else np.ones((lmax + 1) ** 2)
    picks = [5, 12, 20, 27]
    direct = _direct_scores(theta, phi, radii, weights, lmax, result["nus"][picks], penalty)
    np.testing.assert_allclose(result["scores"][picks], direct[:, 0], rtol=1e-7)
    np.testing.assert_allclose(result["dofs"][picks], direct[:, 1], rtol=1e-8)
    np.testing.assert_allclose(result["curve_residual_norms"][picks], direct[:, 2], rtol=1e-7)
    np.testing.assert_allclose(result["curve_penalty_norms"][picks], direct[:, 3], rtol=1e-6)
    # The chosen ν minimises the GCV score (checked on a dense grid with the direct formula).
    dense = result["nu"] * np.logspace(-1, 1, 9)
    scores = _direct_scores(theta, phi, radii, weights, lmax, dense, penalty)[:, 0]
    # (It may sit at the low end of the search range when least squares is best.)
    inside = dense >= result["nus"][0]
    assert scores[4] <= scores[inside].min() * (1 + 1e-9)
    # And the final fit is the ordinary fit at that ν.
    plain = _core.fit_directions(theta, phi, radii.reshape(-1, 1), lmax, result["nu"], regulariser, weights)
    np.testing.assert_allclose(result["coefficients"], plain["coefficients"], rtol=1e-9, atol=1e-12)


def test_lcurve_corner_is_the_curvature_maximum():
    theta, phi = fibonacci_directions(600, jitter=0.03)
    rng = np.random.default_rng(5)
    radii = 2 + 0.3 * np.cos(theta) + 0.1 * np.sin(2 * phi) * np.sin(theta) ** 2 + rng.normal(0, 0.02, 600)
    lmax = 12
    result = _core.fit_auto_nu(theta, phi, radii, lmax, "laplace-beltrami", "lcurve", 30, None)
    nus = result["nu"] * np.exp(np.linspace(-1.5, 1.5, 61))
    d = _direct_scores(theta, phi, radii, np.ones(600), lmax, nus, _penalty(lmax))
    x, y, t = np.log(d[:, 2]), np.log(d[:, 3]), np.log(nus)
    xp, yp = np.gradient(x, t), np.gradient(y, t)
    xpp, ypp = np.gradient(xp, t), np.gradient(yp, t)
    kappa = (xp * ypp - yp * xpp) / (xp**2 + yp**2) ** 1.5
    # The direct curvature peaks within a grid step (a factor e^0.05) of the chosen ν.
    assert abs(t[np.argmax(kappa[2:-2]) + 2] - np.log(result["nu"])) <= 0.11


def test_fit_api_records_the_curve_and_round_trips(tmp_path):
    mesh = shrs.load(shared_mesh("igltut__bumpy.off"))
    result = shrs.fit(mesh, 12, nu="gcv")
    assert result.nu_rule == "gcv" and result.nu > 0
    assert result.nu_grid.shape == (30,) and result.nu_scores.shape == (30,)
    assert 1 < result.dof < 169
    assert result.nu_grid[0] <= result.nu <= result.nu_grid[-1]
    again = shrs.SHFit.load(result.save(tmp_path / "fit.npz"))
    assert again.nu == result.nu and again.nu_rule == "gcv" and again.dof == result.dof
    np.testing.assert_array_equal(again.nu_grid, result.nu_grid)
    fixed = shrs.fit(mesh, 12, nu=result.nu)
    np.testing.assert_allclose(fixed.coefficients, result.coefficients, rtol=1e-10, atol=1e-13)
    assert fixed.nu_rule == "fixed" and np.isnan(fixed.dof)


def test_bad_rules_are_parameter_errors():
    mesh = shrs.load(shared_mesh("igltut__bumpy.off"))
    with pytest.raises(shrs.ParameterError, match="gcv"):
        shrs.fit(mesh, 4, nu="aic")
    with pytest.raises(shrs.ParameterError, match="penalty"):
        shrs.fit(mesh, 4, nu="gcv", regulariser="none")


def test_cli_nu_gcv(tmp_path, capsys):
    from shrs.cli import main

    code = main(["fit", str(shared_mesh("igltut__bumpy.off")), "--lmax", "8", "--nu", "gcv", "--json"])
    assert code == 0
    import json

    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["nu_rule"] == "gcv" and report["nu"] > 0 and report["dof"] > 1


# ---------------------------------------------------------------------------------------
# Automatic ν against held-out error on real meshes


@functools.lru_cache(maxsize=None)
def _held_out_case(name, lmax):
    """Training data, the held-out 10% and the normal equations of the training 90%."""
    mesh = shrs.load(shared_mesh(name))
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    radii, theta, phi = _core.spherical_coordinates(vertices, vertices.mean(axis=0))
    test = np.random.default_rng(0).random(len(vertices)) < 0.1
    k = (lmax + 1) ** 2
    gram = np.zeros((k, k))
    rhs = np.zeros(k)
    index = np.flatnonzero(~test)
    for start in range(0, len(index), 2000):
        rows = index[start:start + 2000]
        a = shrs.real_sh(theta[rows], phi[rows], lmax)
        gram += a.T @ a
        rhs += a.T @ radii[rows]
    return theta, phi, radii, test, gram, rhs, {}


def _held_out_msd(name, lmax, nu):
    """Mean |residual| on the held-out vertices of the ν fit to the other 90%, by scipy."""
    theta, phi, radii, test, gram, rhs, cache = _held_out_case(name, lmax)
    if nu not in cache:
        x = scipy.linalg.cho_solve(scipy.linalg.cho_factor(gram + nu * np.diag(_penalty(lmax))), rhs)
        cache[nu] = np.abs(shrs.real_sh(theta[test], phi[test], lmax) @ x - radii[test]).mean()
    return cache[nu]


def _held_out_best_nu(name, lmax, centre_nu):
    """ν minimising the held-out msd over a 0.2-decade grid of ±1.6 decades."""
    # The grid is anchored at 10^(0.2 j), not at centre_nu, so two rules share its points.
    first = np.round(np.log10(centre_nu) / 0.2) - 8
    grid = 10.0 ** (0.2 * (first + np.arange(17)))
    errors = [_held_out_msd(name, lmax, nu) for nu in grid]
    best = int(np.argmin(errors))
    assert 0 < best < len(grid) - 1, "held-out optimum at the grid's edge; widen the grid"
    return grid[best]


def _rule_against_held_out(name, lmax, rule):
    theta, phi, radii, test, *_ = _held_out_case(name, lmax)
    # The rule sees exactly the training 90% (weight 0 for the held-out vertices), same centre.
    chosen = _core.fit_auto_nu(theta, phi, radii, lmax, "laplace-beltrami", rule, 30, (~test).astype(float))
    return chosen["nu"], _held_out_best_nu(name, lmax, chosen["nu"])


# Plain GCV matches held-out error at lmax 40 when there are 3 or more points per
# coefficient, and misses by 13-56x elsewhere: it replaces each vertex's leverage H_ii by the
# mean, and mesh vertices are far from evenly spread over the sphere. Exact leave-one-out of
# the msd ("loo") uses each vertex's own leverage and meets the factor 4 in every case.
# The GCV misses are strict expected failures, so a fix shows up as an XPASS; the numbers
# are in docs/paper-reproduction.md.
_OVERSMOOTHS = pytest.mark.xfail(strict=True, reason="GCV oversmooths these meshes at this lmax")
_SLOW = pytest.mark.slow
HELD_OUT = [
    ("matthew__mannequin.off", 40, ()),       # n/k = 3.6
    ("igltut__decimated-max.obj", 40, ()),    # n/k = 2.8
    ("vhacd__egea.off", 40, (_SLOW,)),        # n/k = 4.4
    ("vhacd__mannequin.off", 40, (_SLOW,)),   # n/k = 6.2
    ("igltut__bunny.off", 40, ("gcv-miss",)),  # n/k = 1.9 (not star-shaped; radial fit anyway)
    ("tutte__mannequin.obj", 40, ("gcv-miss",)),                  # n/k = 0.68
    ("matthew__mannequin.off", 60, (_SLOW, "gcv-miss")),          # n/k = 1.6
    ("vhacd__mannequin.off", 60, (_SLOW, "gcv-miss")),            # n/k = 2.8
]


def _cases(rule):
    out = []
    for name, lmax, tags in HELD_OUT:
        if rule == "gcv" and "gcv-miss" in tags and lmax > 40:
            # About 80 s each, to show a miss the lmax-40 cases already show; the
            # lmax-60 GCV figures are in docs/paper-reproduction.md.
            continue
        marks = [t for t in tags if t != "gcv-miss"]
        if rule == "gcv" and "gcv-miss" in tags:
            marks.append(_OVERSMOOTHS)
        out.append(pytest.param(name, lmax, marks=marks, id=f"{name}-{lmax}"))
    return out


@pytest.mark.parametrize("name,lmax", _cases("loo"))
def test_loo_nu_is_within_a_factor_4_of_the_held_out_optimum(name, lmax):
    chosen, best = _rule_against_held_out(name, lmax, "loo")
    assert best / 4 <= chosen <= best * 4, f"leave-one-out nu {chosen:.3g}, held-out best {best:.3g}"


@pytest.mark.parametrize("name,lmax", _cases("gcv"))
def test_gcv_nu_is_within_a_factor_4_of_the_held_out_optimum(name, lmax):
    chosen, best = _rule_against_held_out(name, lmax, "gcv")
    assert best / 4 <= chosen <= best * 4, f"GCV nu {chosen:.3g}, held-out best {best:.3g}"


def test_loo_and_gcv_agree_with_truth_on_iid_noise_with_uneven_sampling():
    """Known coefficients plus i.i.d. noise, directions crowded towards one pole: both rules
    must pick a ν whose error against the noise-free surface is near the best on a grid
    (brute-force numpy solves), where GCV is known to be near-optimal."""
    rng = np.random.default_rng(11)
    n, lmax = 2500, 16
    z = 1 - 2 * rng.random(n) ** 1.6          # density rises towards z = -1 ... +1 unevenly
    theta, phi = np.arccos(z), rng.uniform(-np.pi, np.pi, n)
    degree = np.floor(np.sqrt(np.arange((lmax + 1) ** 2)))
    truth = rng.normal(size=degree.size) * 0.2 / (1 + degree) ** 2.5
    truth[0] = 8.0
    a = shrs.real_sh(theta, phi, lmax)
    clean = a @ truth
    radii = clean + rng.normal(scale=0.01, size=n)
    penalty = _penalty(lmax)
    gram, rhs = a.T @ a, a.T @ radii
    grid = 10.0 ** np.arange(-8, 0.01, 0.1)
    errors = [np.abs(a @ np.linalg.solve(gram + nu * np.diag(penalty), rhs) - clean).mean() for nu in grid]
    best = np.min(errors)
    for rule in ("loo", "gcv"):
        chosen = _core.fit_auto_nu(theta, phi, radii, lmax, "laplace-beltrami", rule, 30, None)
        error = np.abs(a @ chosen["coefficients"][:, 0] - clean).mean()
        assert error <= 1.15 * best, f"{rule}: nu {chosen['nu']:.3g}, error {error:.3g} vs best {best:.3g}"


def test_cli_nu_loo(capsys):
    from shrs.cli import main

    code = main(["fit", str(shared_mesh("igltut__bumpy.off")), "--lmax", "8", "--nu", "loo", "--json"])
    assert code == 0
    import json

    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["nu_rule"] == "loo" and report["nu"] > 0 and report["dof"] > 1


@pytest.mark.parametrize("rule", ["gcv", "loo"])
def test_spherical_map_rules_match_brute_force_numpy(rule):
    """x, y, z share one influence matrix; the scores sum their residuals (numpy reference)."""
    mesh = shrs.load(shared_mesh("igltut__bumpy.off"))
    lmax = 8
    result = shrs.fit(mesh, lmax, nu=rule, method="spherical-map")
    assert result.method == "spherical-map" and result.nu_rule == rule and result.nu > 0
    a = shrs.real_sh(result.theta, result.phi, lmax)
    points = np.asarray(mesh.vertices, dtype=np.float64)
    n = len(points)
    penalty = _penalty(lmax)

    def scores(nu):
        m = a.T @ a + nu * np.diag(penalty)
        hat = a @ np.linalg.solve(m, a.T)
        residual = points - hat @ points
        if rule == "gcv":
            return n * (residual ** 2).sum() / (n - np.trace(hat)) ** 2
        return (np.linalg.norm(residual, axis=1) / (1 - np.diag(hat))).mean()

    picks = [8, 14, 20, 26]
    expected = [scores(nu) for nu in result.nu_grid[picks]]
    np.testing.assert_allclose(result.nu_scores[picks], expected, rtol=1e-7)
    # The chosen ν is the brute-force minimum (to the rule's grid step for loo).
    dense = result.nu * np.logspace(-0.5, 0.5, 11)
    values = [scores(nu) for nu in dense]
    assert values[5] <= min(values) * (1 + (1e-9 if rule == "gcv" else 2e-3))
    fixed = shrs.fit(mesh, lmax, nu=result.nu, method="spherical-map")
    np.testing.assert_allclose(result.coefficients, fixed.coefficients, rtol=1e-9, atol=1e-12)
