"""Files in and out, from a user review: output permissions, SIGTERM, damaged fit files,
point-cloud files, the demo's folder, and a few messages and error types.

Each test fails on the code before its fix; the rows are in docs/reliability.md.
"""

from __future__ import annotations

import csv
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

import shrs
from shrs.errors import MeshError, MeshFileError, OutputExistsError, ParameterError

from conftest import assert_one_line_error


def ellipsoid(subdivisions: int = 2, axes=(1.3, 1.0, 0.8)) -> trimesh.Trimesh:
    vertices, faces = shrs.icosphere(subdivisions)
    return trimesh.Trimesh(vertices * np.asarray(axes), faces, process=False)


def shrs_cli(*args, cwd=None, umask=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "shrs", *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout, preexec_fn=None if umask is None else (lambda: os.umask(umask)))


def mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def hidden_temporaries(folder: Path):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") and ".tmp" in p.name)


# ---------------------------------------------------------------------------------------
# 1. output permissions


@pytest.fixture
def umask():
    """Set the process umask for a test and restore it after."""
    saved = os.umask(0o022)
    os.umask(saved)

    def set_mask(mask: int) -> None:
        os.umask(mask)

    yield set_mask
    os.umask(saved)


def test_outputs_get_the_umask_mode_not_0600(tmp_path, umask):
    from shrs.plot import plot_residuals

    mesh = ellipsoid()
    result = shrs.fit(mesh, 4, nu=1e-4)
    sweep = shrs.sweep(mesh, lmax=[2], nu=[1e-4])
    writers = {
        "mesh.ply": lambda p: shrs.save_mesh(mesh, p),
        "fit.npz": result.save,
        "grid.csv": sweep.to_csv,
        "res.png": lambda p: plot_residuals(result, p),
    }
    for mask, expected in ((0o022, 0o644), (0o027, 0o640), (0o002, 0o664)):
        umask(mask)
        for name, write in writers.items():
            target = tmp_path / f"{mask:o}-{name}"
            write(target)
            assert mode(target) == expected, (name, oct(mask), oct(mode(target)))
    umask(0o022)
    assert not hidden_temporaries(tmp_path)


def test_overwriting_an_output_keeps_its_mode(tmp_path, umask):
    umask(0o022)
    mesh = ellipsoid()
    target = tmp_path / "out.ply"
    shrs.save_mesh(mesh, target)
    os.chmod(target, 0o640)
    shrs.save_mesh(ellipsoid(axes=(1.0, 1.0, 1.0)), target, force=True)
    assert mode(target) == 0o640
    fit_file = tmp_path / "fit.npz"
    shrs.fit(mesh, 2).save(fit_file)
    os.chmod(fit_file, 0o604)
    shrs.fit(mesh, 3).save(fit_file, force=True)
    assert mode(fit_file) == 0o604
    assert shrs.SHFit.load(fit_file).lmax == 3


def test_cli_outputs_follow_the_umask(tmp_path):
    source = tmp_path / "in.ply"
    shrs.save_mesh(ellipsoid(), source)
    done = shrs_cli("fit", source, "--lmax", 4, "-o", tmp_path / "fit.npz", umask=0o022)
    assert done.returncode == 0, done.stderr
    done = shrs_cli("remesh", source, tmp_path / "re.ply", "--lmax", 4, "--sphere", "icosphere:2", umask=0o022)
    assert done.returncode == 0, done.stderr
    assert mode(tmp_path / "fit.npz") == 0o644
    assert mode(tmp_path / "re.ply") == 0o644
    os.chmod(tmp_path / "re.ply", 0o640)
    done = shrs_cli("remesh", source, tmp_path / "re.ply", "--lmax", 4, "--sphere", "icosphere:2", "--force",
                    umask=0o022)
    assert done.returncode == 0, done.stderr
    assert mode(tmp_path / "re.ply") == 0o640
    done = shrs_cli("batch", source, "--out", tmp_path / "batch", "--lmax", 2, "--table", "csv", umask=0o027)
    assert done.returncode == 0, done.stderr
    written = [p for p in (tmp_path / "batch").rglob("*") if p.is_file()]
    assert written and {mode(p) for p in written} == {0o640}, {p.name: oct(mode(p)) for p in written}


def test_the_umask_is_read_without_changing_it():
    from shrs import _io

    mask = os.umask(0o022)
    os.umask(mask)
    if Path("/proc/self/status").exists():
        assert _io._read_umask() == mask
    assert _io._output_mode(Path("/nonexistent/x.ply")) == 0o666 & ~mask


# ---------------------------------------------------------------------------------------
# 2. SIGTERM


# A SIGTERM during a long fit: tests/test_reliability.py, test_a_signal_stops_a_long_fit_promptly_with_no_output.


def test_sigterm_while_writing_removes_the_temporary_file(tmp_path):
    # A level-8 icosphere remesh (655,362 vertices): the PLY write takes long enough to
    # catch its hidden temporary file on disk and send SIGTERM then, as SLURM would.
    source = tmp_path / "in.ply"
    shrs.save_mesh(ellipsoid(3), source)
    out = tmp_path / "out.ply"
    caught = False
    for attempt in range(4):
        process = subprocess.Popen([sys.executable, "-m", "shrs", "remesh", str(source), str(out), "--lmax", "10",
                                    "--nu", "1e-4", "--sphere", "icosphere:8", "--force"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while process.poll() is None and time.monotonic() < deadline:
            if list(tmp_path.glob(".out.ply.*")):
                process.send_signal(signal.SIGTERM)
                caught = True
                break
            time.sleep(0.002)
        _, stderr = process.communicate(timeout=120)
        if caught:
            break
        assert process.returncode == 0, stderr
        out.unlink()
    if not caught:
        pytest.skip("the write was always over before its temporary file could be seen")
    assert process.returncode == 143, stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1].startswith("shrs: error: terminated")
    assert not hidden_temporaries(tmp_path), hidden_temporaries(tmp_path)
    assert not out.exists()


WORKER_UNDER_SIGTERM = r"""
import os, signal, sys, threading, time
from pathlib import Path
import numpy as np, trimesh, shrs
from shrs import batch
batch._init_worker(1)  # what a batch's process-pool worker runs first
folder = Path(sys.argv[1])
vertices, faces = shrs.icosphere(8)
mesh = trimesh.Trimesh(vertices, faces, process=False)
def kill_when_writing():
    while not [p for p in folder.iterdir() if ".tmp" in p.name]:
        time.sleep(0.001)
    os.kill(os.getpid(), signal.SIGTERM)
threading.Thread(target=kill_when_writing, daemon=True).start()
try:
    shrs.save_mesh(mesh, folder / "out.ply")
except KeyboardInterrupt as stop:
    print("stopped:", stop)
    sys.exit(3)
"""


def test_a_batch_worker_under_sigterm_removes_its_temporary_file(tmp_path):
    # Worker processes start fresh, without the CLI's handler; a scheduler's SIGTERM
    # reaches them too, and must not leave a half-written hidden file behind.
    done = subprocess.run([sys.executable, "-c", WORKER_UNDER_SIGTERM, str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    if done.returncode == 0:
        pytest.skip("the write was over before the signal arrived")
    assert done.returncode == 3 and "stopped: terminated (SIGTERM)" in done.stdout, done.stderr
    assert not hidden_temporaries(tmp_path) and not (tmp_path / "out.ply").exists()


def test_the_sigterm_handler_is_restored_after_main(tmp_path):
    from shrs import cli

    before = signal.getsignal(signal.SIGTERM)
    source = tmp_path / "in.ply"
    shrs.save_mesh(ellipsoid(), source)
    assert cli.main(["fit", str(source), "--lmax", "2"]) == 0
    assert signal.getsignal(signal.SIGTERM) is before


# ---------------------------------------------------------------------------------------
# 3. damaged fit files


@pytest.fixture
def fit_file(tmp_path):
    return shrs.fit(ellipsoid(3), 8, nu=1e-4).save(tmp_path / "fit.npz")


def test_damaged_fit_files_are_typed_errors_naming_the_problem(tmp_path, fit_file):
    data = fit_file.read_bytes()
    cases = {
        "missing.npz": (None, "does not exist"),
        "trunc.npz": (data[:len(data) // 2], "is truncated or corrupt"),
        "head.npz": (data[:200], "is truncated or corrupt"),
        "empty.npz": (b"", "is empty"),
        "junk.npz": (b"hello, not a fit at all\n" * 40, "is not a shrs fit file"),
        "other.npz": ("savez", "is not a shrs fit file: missing keys format_version"),
        "single.npz": ("save", "is not a shrs fit file"),
    }
    bad_member = bytearray(data)
    bad_member[len(data) // 3:len(data) // 3 + 64] = bytes(64)
    cases["corrupt.npz"] = (bytes(bad_member), "is truncated or corrupt")
    for name, (content, needle) in cases.items():
        path = tmp_path / name
        if content == "savez":
            np.savez(path, a=np.arange(3))
        elif content == "save":
            with open(path, "wb") as handle:
                np.save(handle, np.arange(3))
        elif content is not None:
            path.write_bytes(content)
        with pytest.raises(MeshFileError) as info:
            shrs.SHFit.load(path)
        message = str(info.value)
        assert needle in message, (name, message)
        assert message.startswith(str(path)), message
        assert "pickle" not in message.lower(), message
    folder = tmp_path / "folder.npz"
    folder.mkdir()
    with pytest.raises(MeshFileError, match="is a directory"):
        shrs.SHFit.load(folder)
    assert shrs.SHFit.load(fit_file).lmax == 8


def test_a_fit_from_a_newer_shrs_says_so(tmp_path, fit_file):
    with np.load(fit_file) as data:
        payload = {name: data[name] for name in data.files}
    payload["format_version"] = np.asarray(99)
    newer = tmp_path / "newer.npz"
    np.savez(newer, **payload)
    with pytest.raises(MeshFileError, match=r"newer shrs \(format 99\)") as info:
        shrs.SHFit.load(newer)
    assert "not a shrs fit file" not in str(info.value)


# ---------------------------------------------------------------------------------------
# 4. point-cloud files


@pytest.fixture
def point_files(tmp_path):
    points = ellipsoid().vertices
    ply = tmp_path / "pc.ply"
    trimesh.PointCloud(points).export(str(ply))
    obj = tmp_path / "pc.obj"
    obj.write_text("".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in points))
    return points, ply, obj


def test_point_cloud_files_fit_as_point_sets(point_files):
    points, ply, obj = point_files
    reference = shrs.fit(points, 6, nu=1e-4)
    for path in (ply, obj):
        loaded = shrs.load(path)
        assert loaded.vertices.shape == points.shape and len(loaded.faces) == 0
        np.testing.assert_allclose(loaded.vertices, points, rtol=0, atol=1e-6)
        result = shrs.fit(path, 6, nu=1e-4)
        assert result.faces is None
        np.testing.assert_allclose(result.coefficients, reference.coefficients, rtol=0, atol=1e-6)
        assert shrs.fit(path, 6, nu=1e-4, method="auto").method == "radial"
        assert shrs.inpaint(path, 6, 1e-4, keep_input=False).is_watertight


def test_point_cloud_files_where_faces_are_needed_say_they_have_none(point_files):
    _, ply, obj = point_files
    for path in (ply, obj):
        with pytest.raises(MeshError, match=r"has no faces.*spherical-map"):
            shrs.fit(path, 4, method="spherical-map")
        with pytest.raises(MeshError, match="has no faces"):
            shrs.star_shapedness(path)
        with pytest.raises(MeshError, match="has no faces"):
            shrs.quality(path, ellipsoid())
    assert "has no faces" in assert_one_line_error(shrs_cli("fit", ply, "--lmax", 4, "--method", "spherical-map"), 3)
    done = shrs_cli("fit", ply, "--lmax", 4)
    assert done.returncode == 0, done.stderr
    assert "n 162" in done.stdout


def test_only_files_without_vertices_hold_no_vertices(tmp_path):
    empty_ply = tmp_path / "empty.ply"
    empty_ply.write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    empty_obj = tmp_path / "empty.obj"
    empty_obj.write_text("# nothing here\n")
    for path in (empty_ply, empty_obj):
        with pytest.raises(MeshFileError, match="holds no vertices"):
            shrs.load(path)


# ---------------------------------------------------------------------------------------
# 5. the demo's output folder


def test_demo_folder_errors_name_the_fix(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    line = assert_one_line_error(shrs_cli("demo", afile), 7)
    assert "is a file, not a folder; choose a folder path" in line
    assert afile.read_text() == "keep me"
    line = assert_one_line_error(shrs_cli("demo", afile / "sub"), 3)
    assert f"cannot create folder {afile / 'sub'}" in line and "Errno" not in line
    if Path("/proc").is_dir() and not Path("/proc/demo").exists():
        line = assert_one_line_error(shrs_cli("demo", "/proc/demo"), 3)
        assert "cannot create folder /proc/demo" in line and "Errno" not in line
    with pytest.raises(OutputExistsError, match="is a file, not a folder"):
        shrs.run_demo(afile, quiet=True)


# ---------------------------------------------------------------------------------------
# 6. messages and types


def test_a_bad_face_index_names_the_last_valid_index():
    vertices, faces = shrs.icosphere(2)
    assert len(vertices) == 162
    faces = faces.copy()
    faces[5, 1] = 9999
    with pytest.raises(MeshError, match=r"valid indices are 0\.\.161\)"):
        shrs.fit(trimesh.Trimesh(vertices, faces, process=False), 2)


def test_non_finite_evaluation_angles_are_parameter_errors():
    result = shrs.fit(ellipsoid(), 4)
    for theta, phi in ((np.nan, 0.0), (0.5, np.inf), ([0.1, 0.2], [0.0, -np.inf])):
        with pytest.raises(ParameterError, match="evaluation angles must be finite") as info:
            result.evaluate(theta, phi)
        assert "before fitting" not in str(info.value)
    with pytest.raises(ParameterError, match="evaluation directions must be finite and non-zero"):
        result.surface_points([[1.0, 0.0, 0.0], [np.nan, 0.0, 1.0]])
    with pytest.raises(ParameterError, match="evaluation directions"):
        result.surface_points([[0.0, 0.0, 0.0]])
    assert result.evaluate(0.5, 0.25).shape == ()


def test_star_shapedness_takes_the_centres_fit_takes():
    mesh = ellipsoid(axes=(1.3, 1.0, 0.8))
    mesh.vertices += [0.2, 0.0, 0.0]
    by_default = shrs.star_shapedness(mesh)
    assert shrs.star_shapedness(mesh, None) == by_default == shrs.star_shapedness(mesh, "centroid")
    assert shrs.star_shapedness(mesh, mesh.vertices.mean(axis=0)) == by_default
    assert shrs.star_shapedness(mesh, "area").rays == 2000
    for bad in ("middle", [0.0, 0.0], [0.0, np.nan, 0.0], "x,y,z"):
        with pytest.raises(ParameterError, match="centre"):
            shrs.star_shapedness(mesh, bad)


def test_fitting_a_directory_says_it_is_a_directory(tmp_path):
    line = assert_one_line_error(shrs_cli("fit", ".", "--lmax", 4, cwd=tmp_path), 3)
    assert "is a directory" in line and "unknown mesh file type" not in line
    folder = tmp_path / "folder.obj"
    folder.mkdir()
    with pytest.raises(MeshFileError, match="is a directory"):
        shrs.load(folder)


def test_a_batch_glob_that_matches_nothing_says_so(tmp_path):
    source = tmp_path / "in.ply"
    shrs.save_mesh(ellipsoid(), source)
    pattern = str(tmp_path / "nomatch*.ply")
    done = shrs_cli("batch", pattern, source, "--out", tmp_path / "out", "--lmax", 2, "--table", "csv")
    assert done.returncode == 8, done.stderr
    assert "Traceback" not in done.stderr
    with open(tmp_path / "out" / "results.csv", newline="") as handle:
        rows = {row["path"]: row for row in csv.DictReader(handle)}
    assert rows[pattern]["status"] == "failed"
    assert "the pattern matched no files" in rows[pattern]["error"]
    assert rows[str(source)]["status"] == "ok"
    with pytest.raises(MeshFileError, match="no such file"):
        shrs.load(tmp_path / "plain-missing.ply")
