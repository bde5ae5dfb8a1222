"""Issue 6: batches of fits (fit_many, run_batch, `shrs batch`), resume, and Dask."""

from __future__ import annotations

import concurrent.futures
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

import shrs
from shrs import batch
from shrs.cli import main

from conftest import shared_mesh

SMALL = ["igltut__bumpy.off", "trimesh__ballA.off", "tutte__mannequin.obj", "common3d__spot.obj"]
LMAX, NU = 8, 1e-4


def _ellipsoid(a: float, b: float, c: float, level: int = 3) -> trimesh.Trimesh:
    vertices, faces = shrs.icosphere(level)
    return trimesh.Trimesh(vertices=vertices * [a, b, c], faces=faces, process=False)


@pytest.fixture
def inputs(tmp_path):
    """A folder with shared meshes and one of each kind of broken file."""
    folder = tmp_path / "in"
    folder.mkdir()
    for name in SMALL:
        shutil.copy(shared_mesh(name), folder / name)
    (folder / "garbage.obj").write_bytes(bytes(range(256)) * 4)
    ply = shared_mesh("stanbun__bun_zipper.ply").read_bytes()
    (folder / "truncated.ply").write_bytes(ply[: len(ply) // 3])
    (folder / "nan.obj").write_text("v 0 0 1\nv nan 0 0\nv 0 1 0\nv 1 1 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n")
    unknown = tmp_path / "mesh.xyz"
    unknown.write_text("0 0 0\n")
    return folder, unknown


BROKEN = {"garbage.obj": "MeshFileError", "truncated.ply": "MeshFileError", "nan.obj": "MeshFileError",
          "mesh.xyz": "MeshFileError"}


# ---------------------------------------------------------------------------------------
# fit_many


def test_fit_many_matches_single_fits_in_order():
    meshes = [_ellipsoid(1.0, 1.2, 0.8), _ellipsoid(2.0, 1.0, 1.0, level=2).vertices, shared_mesh("igltut__bumpy.off")]
    results = list(shrs.fit_many(meshes, LMAX, NU, progress=False))
    assert [r.index for r in results] == [0, 1, 2]
    assert all(r.ok for r in results)
    for mesh, result in zip(meshes, results):
        alone = shrs.fit(mesh, LMAX, NU, star_check="ignore")
        np.testing.assert_allclose(result.fit.coefficients, alone.coefficients, rtol=1e-12, atol=1e-14)
    # An ellipsoid's radial function is even, so odd degrees vanish.
    x = results[0].fit.coefficients
    odd = [j for j in range(len(x)) if int(math.isqrt(j)) % 2 == 1]
    assert np.max(np.abs(x[odd])) < 1e-10
    assert results[1].n_faces == 0 and results[2].n_vertices == 1250


def test_fit_many_records_failures_and_goes_on(inputs):
    folder, unknown = inputs
    paths = sorted(folder.iterdir()) + [unknown]
    results = list(shrs.fit_many(paths, LMAX, NU, progress=False))
    by_name = {Path(r.source).name: r for r in results}
    for name, error_type in BROKEN.items():
        assert by_name[name].status == "failed"
        assert by_name[name].error_type == error_type, by_name[name].error
        assert name in by_name[name].error or "non-finite" in by_name[name].error
    for name in SMALL:
        assert by_name[name].ok, by_name[name].error
        assert by_name[name].fit.radial_fold_area_fraction >= 0


def test_fit_many_streams_with_bounded_lookahead():
    consumed = []

    def meshes():
        for i in range(12):
            consumed.append(i)
            yield _ellipsoid(1.0 + 0.05 * i, 1.0, 0.9, level=2)

    window = 3
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        for result in shrs.fit_many(meshes(), 6, NU, executor=pool, window=window, progress=False):
            # never more than `window` inputs read beyond the one just yielded
            assert len(consumed) <= result.index + 1 + window
            assert result.ok
            assert result.fit.coefficients[0] == pytest.approx(
                shrs.fit(_ellipsoid(1.0 + 0.05 * result.index, 1.0, 0.9, level=2), 6, NU).coefficients[0], rel=1e-12)


def test_fit_many_process_pool_and_remesh():
    meshes = [_ellipsoid(1.0, 1.0 + 0.1 * i, 0.9, level=2) for i in range(3)]
    results = list(shrs.fit_many(meshes, 6, NU, workers=2, remesh="icosphere:2", progress=False))
    for mesh, result in zip(meshes, results):
        assert result.ok
        np.testing.assert_allclose(result.fit.coefficients, shrs.fit(mesh, 6, NU).coefficients, rtol=1e-10, atol=1e-13)
        assert len(result.mesh.vertices) == 162 and result.mesh.is_watertight


def test_fit_many_progress_callback_and_bad_parameters():
    seen = []
    list(shrs.fit_many([_ellipsoid(1, 1, 1, 1)] * 2, 2, 0.0, progress=lambda r, d, t: seen.append((r.index, d, t))))
    assert seen == [(0, 1, 2), (1, 2, 2)]
    with pytest.raises(shrs.ParameterError, match="lmax"):
        shrs.fit_many([], -1)
    with pytest.raises(shrs.ParameterError, match="executor"):
        list(shrs.fit_many([_ellipsoid(1, 1, 1, 1)], 2, executor=object()))
    with pytest.raises(shrs.ParameterError, match="remesh"):
        shrs.fit_many([], 2, remesh="cube:3")
    with pytest.raises(shrs.ParameterError, match="regulariser"):
        shrs.fit_many([], 2, regulariser="tv")
    with pytest.raises(shrs.ParameterError, match="centre"):
        shrs.fit_many([], 2, centre="middle")
    with pytest.raises(shrs.ParameterError, match="fit option"):
        shrs.fit_many([], 2, lambda_=3)
    with pytest.raises(shrs.ParameterError, match="workers"):
        list(shrs.fit_many([_ellipsoid(1, 1, 1, 1)], 2, workers=-1))


# ---------------------------------------------------------------------------------------
# aicsshparam layout


def test_aics_columns_match_aicsshparam_key_order():
    # aicsshparam: for suffix in C, S: for (l, m) in zip(lvalues.flatten(), lvalues.T.flatten())
    lmax = 3
    lvalues = np.repeat(np.arange(lmax + 1).reshape(-1, 1), lmax + 1, axis=1)
    expected = [f"shcoeffs_L{l}M{m}{s}" for s in "CS" for l, m in zip(lvalues.flatten(), lvalues.T.flatten())]
    assert batch.aics_columns(lmax) == expected


def test_aics_row_reproduces_the_surface_in_aicsshparam_convention(rng):
    pyshtools = pytest.importorskip("pyshtools")
    lmax = 6
    x = rng.normal(size=(lmax + 1) ** 2)
    row = batch.to_aics_row(x, lmax)
    np.testing.assert_allclose(batch.from_aics_row(row, lmax), x, rtol=0, atol=1e-15)
    cilm = row.reshape(2, lmax + 1, lmax + 1)
    assert np.all(cilm[:, np.triu_indices(lmax + 1, 1)[0], np.triu_indices(lmax + 1, 1)[1]] == 0)
    # aicsshparam evaluates with pyshtools defaults (4pi, no Condon-Shortley) at longitude phi + pi.
    theta = rng.uniform(0.1, 3.0, 40)
    phi = rng.uniform(-np.pi, np.pi, 40)
    ours = shrs.real_sh(theta, phi, lmax) @ x
    coeffs = pyshtools.SHCoeffs.from_array(cilm, normalization="4pi", csphase=1)
    theirs = coeffs.expand(lat=90 - np.degrees(theta), lon=np.degrees(phi + np.pi))
    np.testing.assert_allclose(theirs, ours, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------------------
# run_batch / shrs batch


def _tables(out: Path, fmt: str):
    return batch.read_table(out / f"results.{fmt}"), batch.read_table(out / f"coefficients.{fmt}")


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_run_batch_outputs(inputs, tmp_path, fmt):
    if fmt == "parquet":
        pytest.importorskip("pyarrow")
    folder, unknown = inputs
    out = tmp_path / "out"
    summary = batch.run_batch([folder, unknown], out, LMAX, NU, remesh="icosphere:2", progress=False, table=fmt)
    assert (summary.total, summary.fitted, summary.failed, summary.resumed) == (8, 4, 4, 0)
    results, coefficients = _tables(out, fmt)
    names = [Path(p).name for p in results["path"]]
    assert names == sorted(p.name for p in folder.iterdir()) + ["mesh.xyz"]
    status = dict(zip(names, results["status"]))
    assert {n for n, s in status.items() if s == "failed"} == set(BROKEN)
    errors = dict(zip(names, results["error_type"]))
    assert all(errors[n] == t for n, t in BROKEN.items())
    assert len(coefficients["path"]) == 4
    for i, path in enumerate(coefficients["path"]):
        row = results["path"].tolist().index(path)
        saved = shrs.SHFit.load(out / results["fit_file"][row])
        direct = shrs.fit(path, LMAX, NU, star_check="ignore")
        np.testing.assert_allclose(saved.coefficients, direct.coefficients, rtol=1e-12, atol=1e-14)
        assert results["msd"][row] == pytest.approx(direct.msd, rel=1e-12)
        assert results["radial_fold_area_fraction"][row] == pytest.approx(direct.radial_fold_area_fraction, abs=1e-15)
        assert results["vertices"][row] == len(direct.radii)
        values = np.array([coefficients[c][i] for c in batch.aics_columns(LMAX)], dtype=float)
        # direct is a fresh fit: its sums may round differently across threads (~1e-15 of c00).
        np.testing.assert_allclose(batch.from_aics_row(values, LMAX), direct.coefficients, rtol=1e-12, atol=1e-14)
        remeshed = trimesh.load(out / results["mesh_file"][row], process=False)
        assert len(remeshed.vertices) == 162


def test_resume_skips_up_to_date_outputs_only(inputs, tmp_path):
    folder, _ = inputs
    out = tmp_path / "out"
    first = batch.run_batch([folder], out, LMAX, NU, progress=False, table="csv")
    assert (first.fitted, first.failed) == (4, 3)
    fits = {p.name: p.stat().st_mtime_ns for p in (out / "fits").iterdir()}

    again = batch.run_batch([folder], out, LMAX, NU, progress=False, table="csv")
    assert (again.fitted, again.resumed, again.failed) == (0, 4, 3)  # failures are retried, not skipped
    assert {p.name: p.stat().st_mtime_ns for p in (out / "fits").iterdir()} == fits
    results, _ = _tables(out, "csv")
    assert list(results["resumed"][results["status"] == "ok"]) == ["true"] * 4

    # new content (a trailing comment changes the bytes) -> refit that one only
    with open(folder / "igltut__bumpy.off", "a") as handle:
        handle.write("# touched\n")
    # a deleted output -> refit; a damaged sidecar -> refit
    victim = next(p for p in (out / "fits").iterdir() if p.name.startswith("trimesh__ballA"))
    victim.unlink()
    sidecar = next(p for p in (out / ".shrs-batch").iterdir() if p.name.startswith("common3d__spot"))
    sidecar.write_text("{not json")
    third = batch.run_batch([folder], out, LMAX, NU, progress=False, table="csv")
    assert (third.fitted, third.resumed) == (3, 1)
    # other parameters -> everything is redone
    fourth = batch.run_batch([folder], out, LMAX, 2 * NU, progress=False, table="csv")
    assert (fourth.fitted, fourth.resumed) == (4, 0)
    results, _ = _tables(out, "csv")
    assert set(results["nu"][results["status"] == "ok"]) == {2 * NU}


def test_cli_batch_exit_codes_and_lines(inputs, tmp_path, capsys):
    folder, _ = inputs
    good = [str(folder / n) for n in SMALL[:2]]
    out = tmp_path / "out"
    assert main(["batch", *good, "--out", str(out), "--lmax", "4", "--nu", "1e-3", "--table", "csv"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("[1/2] ") and " ok msd " in lines[0]
    assert "2 fitted, 0 up to date, 0 failed" in lines[-1]
    pattern = str(folder / "*.obj")
    code = main(["batch", pattern, "--out", str(out), "--lmax", "4", "--nu", "1e-3", "--table", "csv", "--inpaint"])
    captured = capsys.readouterr()
    assert code == 8
    assert "2 of 4 inputs failed" in captured.err
    results = batch.read_table(out / "results.csv")
    names = [Path(p).name for p in results["path"]]
    # this run's inputs in order, then the rows the first run left in the folder (sorted by path)
    assert names == ["common3d__spot.obj", "garbage.obj", "nan.obj", "tutte__mannequin.obj",
                     "igltut__bumpy.off", "trimesh__ballA.off"]
    # spot is closed (the OBJ reader shares its seam positions): inpainting returns it as it was
    spot = trimesh.load(out / results["mesh_file"][0], process=False)
    assert len(spot.vertices) == len(shrs.load(folder / "common3d__spot.obj").vertices) and spot.is_watertight
    mannequin = trimesh.load(out / results["mesh_file"][3], process=False)
    holed = trimesh.load(folder / "tutte__mannequin.obj", process=False)
    # the input kept (the writer's precision aside) and the neck hole patched
    assert mannequin.is_watertight and mannequin.euler_number == 2 and len(mannequin.vertices) > len(holed.vertices)
    np.testing.assert_allclose(mannequin.vertices[:len(holed.vertices)], holed.vertices, rtol=0, atol=1e-5)
    assert main(["batch", str(folder), "--out", str(out), "--lmax", "4", "--remesh", "cube"]) == 4
    # an explicit centre applies to every mesh
    ball = str(folder / "trimesh__ballA.off")
    assert main(["batch", ball, "--out", str(tmp_path / "c"), "--lmax", "4", "--centre=-4,0,0", "--table", "csv"]) == 0
    row = batch.read_table(tmp_path / "c" / "results.csv")
    assert row["msd"][0] == pytest.approx(shrs.fit(ball, 4, 0.0, centre=[-4, 0, 0]).msd, rel=1e-12)


# ---------------------------------------------------------------------------------------
# Dask


def test_dask_local_cluster_gives_the_local_results(inputs, tmp_path):
    distributed = pytest.importorskip("distributed")
    folder, unknown = inputs
    local = batch.run_batch([folder, unknown], tmp_path / "local", LMAX, NU, progress=False, table="csv")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster, distributed.Client(cluster) as client:
        remote = batch.run_batch([folder, unknown], tmp_path / "dask", LMAX, NU, executor=client, progress=False,
                                 table="csv")
        via_executor = list(shrs.fit_many([folder / n for n in SMALL], LMAX, NU, executor=client.get_executor(),
                                          progress=False))
        # The fit options travel to the workers too: method="auto" and a nu rule.
        options = dict(method="auto", progress=False, table="csv")
        mapped = batch.run_batch([folder / n for n in SMALL], tmp_path / "dask-auto", LMAX, "loo", executor=client,
                                 **options)
    assert mapped.fitted == len(SMALL)
    batch.run_batch([folder / n for n in SMALL], tmp_path / "local-auto", LMAX, "loo", **options)
    auto_remote, auto_local = (batch.read_table(tmp_path / d / "results.csv") for d in ("dask-auto", "local-auto"))
    assert list(auto_remote["method"]) == list(auto_local["method"]) and "spherical-map" in auto_local["method"]
    assert list(auto_remote["method_reason"]) == list(auto_local["method_reason"])
    np.testing.assert_allclose(auto_remote["nu"], auto_local["nu"], rtol=1e-10)
    assert (remote.fitted, remote.failed) == (local.fitted, local.failed)
    a, b = _tables(tmp_path / "local", "csv"), _tables(tmp_path / "dask", "csv")
    for left, right in zip(a, b):
        assert list(left) == list(right)
        for column in left:
            if column in ("seconds",):
                continue
            if left[column].dtype == object:
                assert list(left[column]) == list(right[column]), column
            else:
                # The same code on a different thread count can reassociate sums: equal to rounding.
                np.testing.assert_allclose(left[column], right[column], rtol=1e-11, atol=1e-14, err_msg=column)
    for name, result in zip(SMALL, via_executor):
        row = list(a[0]["path"]).index(str(folder / name))
        assert result.ok and result.fit.msd == pytest.approx(a[0]["msd"][row], rel=1e-11)


def test_progress_bar_on_a_terminal_shows_rate_and_eta(monkeypatch):
    import io

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    results = list(shrs.fit_many([_ellipsoid(1, 1, 1, 1)] * 3, 2, 0.0))
    assert len(results) == 3
    text = terminal.getvalue()
    assert "3/3" in text and "mesh/s" in text and "<" in text  # count, rate, elapsed<remaining


def test_cli_batch_on_a_dask_scheduler_address(inputs, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    folder, _ = inputs
    good = [str(folder / n) for n in SMALL[:2]]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        args = ["batch", *good, "--out", str(tmp_path / "out"), "--lmax", "4", "--table", "csv"]
        assert main(args + ["--dask", cluster.scheduler_address]) == 0
        assert "2 fitted" in capsys.readouterr().out
        assert main(args + ["--dask", cluster.scheduler_address, "--workers", "2"]) == 4
    assert "either --workers or --dask" in capsys.readouterr().err
    results = batch.read_table(tmp_path / "out" / "results.csv")
    for path, msd in zip(results["path"], results["msd"]):
        assert msd == pytest.approx(shrs.fit(path, 4, 0.0).msd, rel=1e-11)


# ---------------------------------------------------------------------------------------
# fit options in batches: method, nu rules, star_check, solver


SPOT = "common3d__spot.obj"  # not star-shaped: 10.7% of its area faces away from the centroid


def _star_shaped(tmp_path: Path) -> Path:
    """A star-shaped mesh written to a file (a path compares exactly with shrs.fit on the same file)."""
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.vertices = mesh.vertices * [1.2, 1.0, 0.8]
    path = tmp_path / "ellipsoid.ply"
    mesh.export(path)
    return path


@pytest.mark.parametrize("nu", [1e-4, "loo"])
def test_fit_many_method_auto_and_nu_rule_match_single_fits(tmp_path, nu):
    paths = [_star_shaped(tmp_path), shared_mesh(SPOT)]
    results = list(shrs.fit_many(paths, LMAX, nu, method="auto", progress=False))
    assert all(r.ok for r in results), [r.error for r in results]
    assert [r.fit.method for r in results] == ["radial", "spherical-map"]
    assert results[0].fit.method_reason.startswith("auto: star-shaped")
    assert results[1].fit.method_reason.startswith("auto: not star-shaped")
    assert results[1].fit.coefficients.shape == ((LMAX + 1) ** 2, 3)
    for path, result in zip(paths, results):
        alone = shrs.fit(path, LMAX, nu, method="auto", star_check="ignore")
        assert (result.fit.method, result.fit.method_reason) == (alone.method, alone.method_reason)
        assert result.fit.nu_rule == alone.nu_rule == ("fixed" if nu == 1e-4 else "loo")
        assert result.fit.nu == pytest.approx(alone.nu, rel=1e-10)
        np.testing.assert_allclose(result.fit.coefficients, alone.coefficients, rtol=1e-10, atol=1e-10)


def test_fit_many_process_pool_carries_method_and_nu_rule(tmp_path):
    # "loo", not "gcv": GCV's minimum on spot is flat enough that the worker's single Rust
    # thread moves the chosen nu by ~1e-6 relative; leave-one-out agrees to rounding.
    paths = [_star_shaped(tmp_path), shared_mesh(SPOT)]
    pooled = list(shrs.fit_many(paths, LMAX, "loo", method="auto", workers=2, progress=False))
    for path, result in zip(paths, pooled):
        alone = shrs.fit(path, LMAX, "loo", method="auto", star_check="ignore")
        assert result.ok and (result.fit.method, result.fit.nu_rule) == (alone.method, "loo")
        assert result.fit.nu == pytest.approx(alone.nu, rel=1e-10)
        np.testing.assert_allclose(result.fit.coefficients, alone.coefficients, rtol=1e-10, atol=1e-10)


def test_batch_fit_options_are_checked_once_with_a_reason():
    mesh = [_ellipsoid(1, 1, 1, 1)]
    for call in (shrs.fit_many, lambda *a, **k: batch.run_batch(a[0], "never-written", *a[1:], **k)):
        with pytest.raises(shrs.ParameterError, match="unknown method 'foo'"):
            call(mesh, 4, method="foo")
        with pytest.raises(shrs.ParameterError, match="loo"):
            call(mesh, 4, "bar")
        with pytest.raises(shrs.ParameterError, match="needs a penalty"):
            call(mesh, 4, "loo", regulariser="none")
        with pytest.raises(shrs.ParameterError, match="solver"):
            call(mesh, 4, solver="fastest")
        with pytest.raises(shrs.ParameterError, match="per-vertex weight arrays cannot be shared"):
            call(mesh, 4, weights=np.ones(42))
    assert not Path("never-written").exists()
    # star_check and solver pass through: "error" fails the non-star-shaped radial fit only.
    results = list(shrs.fit_many([_ellipsoid(1.0, 1.1, 0.9), shared_mesh(SPOT)], 4, 1e-4, star_check="error",
                                 solver="normal-equations", progress=False))
    assert results[0].ok and results[0].fit.solver == "normal-equations"
    assert (results[1].status, results[1].error_type) == ("failed", "NotStarShapedError")


def test_run_batch_records_method_reason_and_chosen_nu(tmp_path):
    star = _star_shaped(tmp_path)
    spot = shared_mesh(SPOT)
    out = tmp_path / "out"
    summary = batch.run_batch([star, spot], out, LMAX, "loo", method="auto", progress=False, table="csv")
    assert (summary.fitted, summary.failed) == (2, 0)
    results, coefficients = _tables(out, "csv")
    assert list(results["method"]) == ["radial", "spherical-map"]
    assert results["method_reason"][0].startswith("auto: star-shaped")
    assert results["method_reason"][1].startswith("auto: not star-shaped")
    assert list(results["nu_rule"]) == ["loo", "loo"]
    names = batch.aics_columns(LMAX)
    assert list(coefficients) == batch.coefficient_columns(LMAX, "auto")
    assert list(coefficients["method"]) == ["radial", "spherical-map"]
    for row, path in enumerate([star, spot]):
        alone = shrs.fit(path, LMAX, "loo", method="auto", star_check="ignore")
        assert results["nu"][row] == pytest.approx(alone.nu, rel=1e-10)
        saved = shrs.SHFit.load(out / results["fit_file"][row])
        assert (saved.method, saved.nu_rule) == (alone.method, "loo")
        np.testing.assert_allclose(saved.coefficients, alone.coefficients, rtol=1e-10, atol=1e-10)
        radial = np.array([coefficients[c][row] for c in names], dtype=float)
        xyz = [np.array([coefficients[f"{axis}_{c}"][row] for c in names], dtype=float) for axis in "xyz"]
        if alone.method == "radial":
            np.testing.assert_allclose(batch.from_aics_row(radial, LMAX), alone.coefficients, rtol=1e-10, atol=1e-10)
            assert all(np.isnan(v).all() for v in xyz)
        else:
            assert np.isnan(radial).all()  # a radius column would be wrong data for x, y, z series
            recovered = np.column_stack([batch.from_aics_row(v, LMAX) for v in xyz])
            np.testing.assert_allclose(recovered, alone.coefficients, rtol=1e-10, atol=1e-10)
    # Resuming reuses both kinds, table rows unchanged.
    again = batch.run_batch([star, spot], out, LMAX, "loo", method="auto", progress=False, table="csv")
    assert (again.fitted, again.resumed) == (0, 2)
    resumed, recoefficients = _tables(out, "csv")
    assert list(resumed["method_reason"]) == list(results["method_reason"])
    np.testing.assert_array_equal(resumed["nu"], results["nu"])
    for column in coefficients:
        if column not in ("path", "method"):
            np.testing.assert_array_equal(recoefficients[column], coefficients[column])
    # Another method is another parameter set: everything is redone.
    third = batch.run_batch([star, spot], out, LMAX, "loo", method="spherical-map", progress=False, table="csv")
    assert (third.fitted, third.resumed) == (2, 0)
    results, coefficients = _tables(out, "csv")
    assert list(results["method_reason"]) == ["requested", "requested"]
    assert list(coefficients) == batch.coefficient_columns(LMAX, "spherical-map")


def test_run_batch_tables_layout_per_method(tmp_path):
    pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    spot = shared_mesh(SPOT)
    radial = batch.run_batch([spot], tmp_path / "r", 4, 1e-4, progress=False, table="parquet")
    columns = pq.read_table(radial.coefficients_table).column_names
    assert columns == ["path"] + batch.aics_columns(4)  # aicsshparam's layout, unchanged for radial batches
    results = pq.read_table(radial.results_table)
    assert results.column("method").to_pylist() == ["radial"]
    assert results.column("method_reason").to_pylist() == ["requested"]
    assert results.column("nu_rule").to_pylist() == ["fixed"] and results.column("nu").to_pylist() == [1e-4]
    mapped = batch.run_batch([spot, tmp_path / "missing.obj"], tmp_path / "m", 4, "gcv", method="auto",
                             progress=False, table="parquet")
    assert (mapped.fitted, mapped.failed) == (1, 1)
    results = pq.read_table(mapped.results_table).to_pydict()
    assert results["method"] == ["spherical-map", ""] and results["nu_rule"] == ["gcv", "gcv"]
    assert math.isnan(results["nu"][1])  # failed before a rule could choose
    table = pq.read_table(mapped.coefficients_table)
    assert table.column_names == batch.coefficient_columns(4, "auto") and table.num_rows == 1


def test_cli_batch_method_auto_nu_loo_end_to_end(tmp_path):
    import subprocess
    import sys

    star, spot = _star_shaped(tmp_path), shared_mesh(SPOT)
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "shrs", "batch", str(star), str(spot), "--out", str(out),
                           "--lmax", str(LMAX), "--method", "auto", "--nu", "loo", "--table", "csv"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert " by loo method radial" in lines[0] and " by loo method spherical-map" in lines[1]
    assert "2 fitted, 0 up to date, 0 failed" in lines[-1]
    results = batch.read_table(out / "results.csv")
    assert list(results["method"]) == ["radial", "spherical-map"]
    for row, path in enumerate([star, spot]):
        alone = shrs.fit(path, LMAX, "loo", method="auto", star_check="ignore")
        assert results["method_reason"][row] == alone.method_reason
        assert results["nu"][row] == pytest.approx(alone.nu, rel=1e-10)
        saved = shrs.SHFit.load(out / results["fit_file"][row])
        np.testing.assert_allclose(saved.coefficients, alone.coefficients, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("flags, message", [
    (["--method", "foo"], "argument --method: invalid choice: 'foo'"),
    (["--nu", "bar"], "argument --nu: 'bar': use a number >= 0, loo, gcv or lcurve"),
    (["--star-check", "maybe"], "argument --star-check: invalid choice: 'maybe'"),
])
def test_cli_batch_bad_method_or_nu_is_a_usage_error(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as exit_:
        main(["batch", str(tmp_path / "x.obj"), "--out", str(tmp_path / "out"), "--lmax", "4", *flags])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("shrs: error: ") and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


def test_cli_batch_fit_flags_are_shrs_fits_flags(tmp_path, capsys):
    from shrs.cli import _nu, _parser

    commands = next(a for a in _parser()._actions if a.dest == "command").choices
    fit, run = ({a.dest: a for a in commands[name]._actions} for name in ("fit", "batch"))
    for dest in ("lmax", "nu", "regulariser", "centre", "weights", "star_check", "method", "solver"):
        assert fit[dest].option_strings == run[dest].option_strings, dest
        assert fit[dest].choices == run[dest].choices and fit[dest].type is run[dest].type, dest
    assert run["nu"].type is _nu and run["method"].default == fit["method"].default == "radial"
    assert run["star_check"].default == "ignore"  # as run_batch: the table records every mesh's figure
    # A parameter error past argparse is one typed line, exit code 4.
    spot = str(shared_mesh(SPOT))
    assert main(["batch", spot, "--out", str(tmp_path / "o"), "--lmax", "4", "--nu", "loo",
                 "--regulariser", "none"]) == 4
    assert "needs a penalty" in capsys.readouterr().err
