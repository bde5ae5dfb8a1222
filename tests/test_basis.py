"""The real SH basis against independent references: scipy, closed forms, quadrature."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial.legendre import leggauss

import shrs

from conftest import fibonacci_directions, scipy_real_sh


def test_matches_scipy_to_degree_30():
    theta, phi = fibonacci_directions(400, jitter=0.05, seed=1)
    theta = np.concatenate([theta, [0.0, np.pi, 1e-7, np.pi - 1e-7]])
    phi = np.concatenate([phi, [0.3, -1.0, 2.0, 3.1]])
    ours = shrs.real_sh(theta, phi, 30)
    ref = scipy_real_sh(theta, phi, 30)
    assert ours.shape == (len(theta), 31 * 31)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)


def test_index_layout_and_low_degree_closed_forms():
    theta, phi = np.array([0.4, 2.0]), np.array([-0.5, 1.7])
    basis = shrs.real_sh(theta, phi, 1)
    x, y, z = np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)
    c = np.sqrt(3 / (4 * np.pi))
    # j = l² + l + m: (0,0), (1,-1) ~ y, (1,0) ~ z, (1,1) ~ x.
    np.testing.assert_allclose(basis, np.column_stack([np.full(2, 0.5 / np.sqrt(np.pi)), c * y, c * z, c * x]), atol=1e-15)


@pytest.mark.parametrize("theta", [1e-9, 1e-4, 0.02, 0.7, np.pi / 2, 2.2, np.pi - 3e-5, np.pi])
def test_addition_theorem_every_degree_to_2000(theta):
    lmax = 2000
    row = shrs.real_sh(np.array([theta]), np.array([0.917]), lmax)[0]
    l = np.arange(lmax + 1)
    sums = np.add.reduceat(row**2, l**2)
    expected = (2 * l + 1) / (4 * np.pi)
    assert np.all(np.isfinite(row))
    np.testing.assert_allclose(sums, expected, rtol=1e-10, atol=0)


def gauss_grid(lmax):
    """A product grid exact for polynomials of degree 2·lmax on the sphere."""
    x, w = leggauss(lmax + 1)
    n_phi = 2 * lmax + 2
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    theta = np.repeat(np.arccos(x), n_phi)
    weights = np.repeat(w, n_phi) * (2 * np.pi / n_phi)
    return theta, np.tile(phi, len(x)), weights


def test_orthonormal_by_quadrature_to_degree_60():
    theta, phi, w = gauss_grid(60)
    basis = shrs.real_sh(theta, phi, 60)
    gram = basis.T @ (w[:, None] * basis)
    np.testing.assert_allclose(gram, np.eye(gram.shape[0]), atol=1e-12)


def test_orthonormal_by_quadrature_to_degree_200():
    lmax = 200
    theta, phi, w = gauss_grid(lmax)
    rng = np.random.default_rng(3)
    k = (lmax + 1) ** 2
    # Every coefficient of the top degrees plus a random sample of the rest: the full k × k
    # Gram matrix at this degree would need 13 GB.
    columns = np.unique(np.concatenate([np.arange(lmax**2, k), rng.choice(k, 300, replace=False), [0, 1, 2, 3]]))
    gram = np.zeros((len(columns), len(columns)))
    for start in range(0, len(theta), 400):
        block = shrs.real_sh(theta[start:start + 400], phi[start:start + 400], lmax)[:, columns]
        gram += block.T @ (w[start:start + 400, None] * block)
    np.testing.assert_allclose(gram, np.eye(len(columns)), atol=1e-11)


def test_basis_rejects_bad_arguments():
    with pytest.raises(shrs.ParameterError):
        shrs.real_sh([0.1], [0.2], -1)
    with pytest.raises(shrs.ParameterError):
        shrs.real_sh([0.1], [0.2], 2.5)
    with pytest.raises(shrs.ParameterError):
        shrs.real_sh([0.1, 0.2], [0.2], 3)
