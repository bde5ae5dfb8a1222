"""Issue 6: pyshtools interop, the power spectrum, and metadata through save/load."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import shrs
from shrs import interop

from conftest import fibonacci_directions, shared_mesh

pyshtools = pytest.importorskip("pyshtools")


def _random_fit(rng, lmax=7):
    x = rng.normal(size=(lmax + 1) ** 2) / (1 + np.repeat(np.arange(lmax + 1), 2 * np.arange(lmax + 1) + 1))
    x[0] = 5.0
    return shrs.SHFit.from_pyshtools(interop.to_cilm(x, lmax, "ortho"), normalization="ortho"), x


@pytest.mark.parametrize("normalization", ["4pi", "ortho", "schmidt", "unnorm"])
@pytest.mark.parametrize("csphase", [1, -1])
def test_to_pyshtools_evaluates_like_shrs(rng, normalization, csphase):
    fit, x = _random_fit(rng)
    np.testing.assert_array_equal(fit.coefficients, x)
    theta, phi = fibonacci_directions(60, jitter=0.05)
    ours = fit.evaluate(theta, phi)
    coeffs = fit.to_pyshtools(normalization, csphase, as_shcoeffs=True)
    assert (coeffs.normalization, coeffs.csphase) == (normalization, csphase)
    theirs = coeffs.expand(lat=90 - np.degrees(theta), lon=np.degrees(phi))
    np.testing.assert_allclose(theirs, ours, rtol=1e-11, atol=1e-11)
    back = shrs.SHFit.from_pyshtools(coeffs)  # the object carries its own flags
    np.testing.assert_allclose(back.coefficients, x, rtol=1e-12, atol=1e-14)
    raw = shrs.SHFit.from_pyshtools(fit.to_pyshtools(normalization, csphase), normalization, csphase)
    np.testing.assert_allclose(raw.coefficients, x, rtol=1e-12, atol=1e-14)


def test_pyshtools_least_squares_agrees_with_shrs_fit():
    theta, phi = fibonacci_directions(600, jitter=0.02)
    radius = 1 + 0.2 * np.cos(theta) ** 2 + 0.1 * np.sin(theta) ** 3 * np.sin(3 * phi)
    points = radius[:, None] * np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    ours = shrs.fit(points, 6, 0.0, centre=[0, 0, 0])
    cilm, _ = pyshtools.expand.SHExpandLSQ(ours.radii, 90 - np.degrees(ours.theta), np.degrees(ours.phi), 6, norm=1,
                                           csphase=1)
    theirs = shrs.SHFit.from_pyshtools(cilm, "4pi", 1)
    np.testing.assert_allclose(theirs.coefficients, ours.coefficients, rtol=1e-9, atol=1e-11)


def test_complex_shcoeffs_and_bad_flags(rng):
    fit, x = _random_fit(rng, lmax=4)
    complex_coeffs = fit.to_pyshtools("ortho", -1, as_shcoeffs=True).convert(kind="complex")
    np.testing.assert_allclose(shrs.SHFit.from_pyshtools(complex_coeffs).coefficients, x, rtol=1e-12, atol=1e-13)
    with pytest.raises(shrs.ParameterError, match="normalization"):
        fit.to_pyshtools("geodesy")
    with pytest.raises(shrs.ParameterError, match="csphase"):
        fit.to_pyshtools(csphase=0)
    with pytest.raises(shrs.ParameterError, match="shape"):
        shrs.SHFit.from_pyshtools(np.zeros((3, 2, 2)))


def test_power_spectrum_matches_pyshtools(rng):
    fit, x = _random_fit(rng)
    spectrum = fit.power_spectrum()
    assert spectrum.shape == (8,)
    assert spectrum.sum() == pytest.approx(np.sum(x**2), rel=1e-14)
    # pyshtools' power is the mean square over the sphere, S_l / (4π), in every normalisation.
    for normalization in ("ortho", "4pi", "schmidt"):
        theirs = pyshtools.spectralanalysis.spectrum(fit.to_pyshtools(normalization), normalization=normalization,
                                                     unit="per_l")
        np.testing.assert_allclose(spectrum / (4 * np.pi), theirs, rtol=1e-12)


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_power_spectrum_is_rotation_invariant(rng):
    mesh = trimesh.load(shared_mesh("igltut__bumpy.off"), process=False)
    lmax, nu = 10, 1e-4
    reference = shrs.fit(mesh, lmax, nu).power_spectrum()
    assert np.all(reference[1:] > 0)
    for _ in range(3):
        rotation = _random_rotation(rng)
        rotated = trimesh.Trimesh(vertices=mesh.vertices @ rotation.T, faces=mesh.faces, process=False)
        result = shrs.fit(rotated, lmax, nu)
        # A rotation changes the coefficients within each degree but not their energy.
        assert not np.allclose(result.coefficients, shrs.fit(mesh, lmax, nu).coefficients, atol=1e-3)
        np.testing.assert_allclose(result.power_spectrum(), reference, rtol=1e-8, atol=1e-14)


def test_trimesh_metadata_survives_fit_save_and_load(tmp_path):
    mesh = shrs.load(shared_mesh("trimesh__ballA.off"))
    mesh.metadata.update({"subject": "cell-17", "stage": 3})
    result = shrs.fit(mesh, 4, 1e-3)
    assert result.metadata["subject"] == "cell-17" and result.metadata["stage"] == 3
    loaded = shrs.SHFit.load(result.save(tmp_path / "fit.npz"))
    assert loaded.metadata["subject"] == "cell-17" and loaded.metadata["stage"] == 3
    assert loaded.metadata["file_path"] == result.metadata["file_path"]
