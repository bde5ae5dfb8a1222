"""``condition_estimate`` of the direct routes is a Hager–Higham estimate of κ₁ of the matrix
they factor (issue 17, item 6): within a factor 10 of numpy's condition number of the
regularised normal matrix, built here from the explicit basis matrix. The pivot ratio it
replaced said 66 where the truth was 1e11.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import shrs
from conftest import shared_mesh


def normal_matrix(fit, nu=0.0):
    a = shrs.real_sh(fit.theta, fit.phi, fit.lmax)
    l = np.concatenate([[l] * (2 * l + 1) for l in range(fit.lmax + 1)])
    return a.T @ a + nu * np.diag((l * (l + 1.0)) ** 2)


def assert_within_ten(estimate, truth):
    assert truth / 10 <= estimate <= truth * 10, (estimate, truth)


@pytest.mark.parametrize("solver", ["normal-equations", "gram-moments"])
def test_condition_estimate_on_the_mannequin_at_lmax_25(solver):
    mesh = trimesh.load(shared_mesh("tutte__mannequin.obj"), process=False)
    fit = shrs.fit(mesh, 25, nu=0.0, solver=solver, star_check="ignore")
    truth = np.linalg.cond(normal_matrix(fit))
    assert truth > 1e6  # the case the pivot ratio got wrong by orders of magnitude
    assert_within_ten(fit.condition_estimate, truth)


@pytest.mark.parametrize("cap, lmax, nu", [(0.3, 8, 0.0), (0.6, 12, 0.0), (0.3, 10, 1e-6), (1.0, 15, 0.0)])
def test_condition_estimate_on_clustered_directions(cap, lmax, nu):
    # Directions in a polar cap of the given cos-theta extent: the smaller the cap, the
    # worse conditioned the normal matrix (1.0 covers the whole sphere: well conditioned).
    rng = np.random.default_rng(3)
    n = 4000
    z = 1 - cap * 2 * rng.random(n) if cap < 1 else rng.uniform(-1, 1, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    s = np.sqrt(1 - z**2)
    points = np.column_stack([s * np.cos(phi), s * np.sin(phi), z]) * (1 + 0.1 * z[:, None] ** 2)
    fit = shrs.fit(points, lmax, nu=nu, centre=(0, 0, 0), solver="normal-equations")
    assert_within_ten(fit.condition_estimate, np.linalg.cond(normal_matrix(fit, nu)))
