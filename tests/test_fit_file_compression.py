"""SHFit.save stores its members by default and deflates them with compress=True; both load
back bit for bit (issue 18: the write was 63x an uncompressed np.savez)."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
import trimesh

import shrs


@pytest.mark.parametrize("compress, method", [(False, zipfile.ZIP_STORED), (True, zipfile.ZIP_DEFLATED)])
def test_save_stores_or_deflates_and_loads_back_exactly(tmp_path, compress, method):
    sphere = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(5)
    mesh = trimesh.Trimesh(sphere.vertices * rng.uniform(0.9, 1.1, (len(sphere.vertices), 1)), sphere.faces,
                           process=False)
    fit = shrs.fit(mesh, 8, nu=1e-4)
    path = fit.save(tmp_path / "fit", compress=compress)
    with zipfile.ZipFile(path) as archive:
        assert {info.compress_type for info in archive.infolist()} == {method}
    back = shrs.SHFit.load(path)
    for name in ("coefficients", "centre", "residuals", "theta", "phi", "radii"):
        np.testing.assert_array_equal(getattr(back, name), getattr(fit, name))
    np.testing.assert_array_equal(back.faces, fit.faces)
    assert (back.msd, back.xsd, back.nu, back.lmax) == (fit.msd, fit.xsd, fit.nu, fit.lmax)
