"""Issue 17, outputs: what may be replaced (regular files only), glTF in one file, a stopped
command's outputs, the demo's folder, and fit files checked field by field on load."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import shrs
from shrs.cli import main
from shrs.errors import MeshFileError, OutputExistsError

from conftest import assert_one_line_error


def ellipsoid(level: int = 2) -> trimesh.Trimesh:
    vertices, faces = shrs.icosphere(level)
    return trimesh.Trimesh(vertices * [1.3, 1.0, 0.8], faces, process=False)


def hidden(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# ---------------------------------------------------------------------------------------
# what an output may replace


def _writers(result, mesh):
    """Every kind of output, as a function of (path, force)."""
    return {
        "mesh.ply": lambda path, force: shrs.save_mesh(mesh, path, force=force),
        "fit.npz": lambda path, force: result.save(path, force=force),
        "grid.csv": lambda path, force: shrs.sweep(mesh, [2], [1e-3]).to_csv(path, force=force),
    }


def test_force_never_replaces_a_fifo_or_a_directory(tmp_path):
    # --force replaced FIFOs and device nodes with regular files (as root, sweep --csv
    # /dev/null --force would have replaced /dev/null), and a directory gave a raw
    # IsADirectoryError naming the hidden temporary file.
    mesh = ellipsoid()
    result = shrs.fit(mesh, 3, 1e-3)
    for kind, write in _writers(result, mesh).items():
        fifo = tmp_path / f"pipe-{kind}"
        os.mkfifo(fifo)
        for force in (False, True):
            with pytest.raises(OutputExistsError, match=r"is a FIFO \(named pipe\), not a regular file"):
                write(fifo, force)
        assert fifo.is_fifo()
        folder = tmp_path / f"dir-{kind}"
        folder.mkdir()
        with pytest.raises(MeshFileError, match="is a directory; give a file name") as info:
            write(folder, True)
        assert str(info.value).startswith(str(folder)) and isinstance(info.value, OSError)
        assert folder.is_dir()
    assert hidden(tmp_path) == []
    # the CLI refuses them before the fit (exit 7 and 3), with one line
    source = tmp_path / "in.ply"
    shrs.save_mesh(mesh, source)
    os.mkfifo(tmp_path / "out.ply")
    done = subprocess.run([sys.executable, "-m", "shrs", "remesh", str(source), str(tmp_path / "out.ply"), "--lmax",
                           "2", "--force"], capture_output=True, text=True, timeout=300)
    assert "not a regular file" in assert_one_line_error(done, 7)
    done = subprocess.run([sys.executable, "-m", "shrs", "sweep", str(source), "--lmax", "2", "--nu", "0",
                           "--csv", str(tmp_path / "dir-grid.csv"), "--force"], capture_output=True, text=True,
                          timeout=300)
    assert "is a directory" in assert_one_line_error(done, 3)


def test_force_writes_through_a_symlink_and_refuses_a_dangling_one(tmp_path):
    mesh = ellipsoid()
    real = tmp_path / "real" / "out.ply"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "link.ply"
    link.symlink_to(real)
    with pytest.raises(OutputExistsError, match="already exists"):
        shrs.save_mesh(mesh, link)
    shrs.save_mesh(mesh, link, force=True)
    # the link is kept and the file it points to replaced, with its temporary beside it
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert len(trimesh.load(real, process=False).vertices) == len(mesh.vertices)
    assert hidden(tmp_path) == [] and hidden(real.parent) == []
    dangling = tmp_path / "dangling.ply"
    dangling.symlink_to(tmp_path / "nowhere" / "x.ply")
    for force in (False, True):
        with pytest.raises(OutputExistsError, match="is a symbolic link to .*, which does not exist"):
            shrs.save_mesh(mesh, dangling, force=force)
    # a link to the input is the input
    with pytest.raises(OutputExistsError, match="refusing to overwrite the input"):
        shrs.save_mesh(mesh, link, force=True, protect=(real,))


def test_gltf_outputs_are_one_file_and_obey_no_overwrite(tmp_path):
    # trimesh wrote gltf_buffer_0.bin beside every .gltf: a batch's meshes overwrote each
    # other's buffers, and an existing buffer was replaced without --force.
    (tmp_path / "gltf_buffer_0.bin").write_bytes(b"someone else's")
    first, second = ellipsoid(1), ellipsoid(2)
    shrs.save_mesh(first, tmp_path / "a.gltf")
    shrs.save_mesh(second, tmp_path / "b.gltf")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gltf", "b.gltf", "gltf_buffer_0.bin"]
    assert (tmp_path / "gltf_buffer_0.bin").read_bytes() == b"someone else's"
    for name, mesh in (("a.gltf", first), ("b.gltf", second)):
        loaded = trimesh.load(tmp_path / name, process=False, force="mesh")
        np.testing.assert_allclose(np.sort(loaded.vertices, axis=0), np.sort(mesh.vertices, axis=0), atol=1e-6)
    with pytest.raises(OutputExistsError):
        shrs.save_mesh(first, tmp_path / "a.gltf")


# ---------------------------------------------------------------------------------------
# a stopped command


STOP_DURING = r"""
import os, signal, sys, time
import shrs, shrs.cli, shrs._quality, shrs.plot
def stop(*args, **kwargs):  # the signal arrives while --report (or --plot) runs, after the mesh was saved
    os.kill(os.getpid(), signal.{signal})
    time.sleep(30)
shrs._quality.quality = stop
shrs.plot.plot_meshes = stop
sys.exit(shrs.cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("signal_name, code, said", [("SIGTERM", 143, "terminated (SIGTERM)"),
                                                    ("SIGINT", 130, "interrupted")])
@pytest.mark.parametrize("stage", ["--report", "--plot"])
def test_a_command_stopped_after_writing_its_mesh_removes_it_and_says_so(tmp_path, signal_name, code, said, stage):
    # It said "partial outputs were removed" but kept the mesh, so the same command then
    # failed with exit 7. Now the command is all or nothing and names what it removed.
    source = tmp_path / "in.ply"
    shrs.save_mesh(ellipsoid(), source)
    out = tmp_path / "out.ply"
    extra = ["--report"] if stage == "--report" else ["--plot", str(tmp_path / "side.png")]
    command = ["remesh", str(source), str(out), "--lmax", "3", "--nu", "1e-3", *extra]
    done = subprocess.run([sys.executable, "-c", STOP_DURING.replace("{signal}", signal_name), *command],
                          capture_output=True, text=True, timeout=300)
    line = assert_one_line_error(done, code)
    assert line == f"shrs: error: {said}; removed the outputs it had written: {out} (the command did not finish)"
    assert not out.exists() and hidden(tmp_path) == []
    # the same command now runs (no exit 7)
    assert main(["remesh", str(source), str(out), "--lmax", "3", "--nu", "1e-3"]) == 0 and out.exists()


def test_a_stopped_batch_says_its_finished_outputs_are_kept():
    from shrs.cli import _stopped

    assert _stopped("batch", []).startswith("finished inputs' outputs are kept and a rerun resumes")
    assert _stopped("fit", []) == "no output was written"


# ---------------------------------------------------------------------------------------
# the demo's folder


def test_demo_does_not_overwrite_without_force(tmp_path, capsys):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "report.json").write_text("mine")
    (out / "demo.png").write_text("mine too")
    assert main(["demo", str(out)]) == 7
    error = capsys.readouterr().err
    assert "already holds demo.png, report.json from an earlier demo; pass --force" in error
    assert (out / "report.json").read_text() == "mine" and sorted(p.name for p in out.iterdir()) == [
        "demo.png", "report.json"]  # refused before any work: nothing else written
    assert main(["demo", str(out), "--force"]) == 0
    assert (out / "report.json").read_text() != "mine"


# ---------------------------------------------------------------------------------------
# fit files, field by field


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fits")
    radial = shrs.fit(ellipsoid(3), 6, 1e-4).save(folder / "radial.npz")
    cartesian = shrs.fit(ellipsoid(3), 6, 1e-4, method="spherical-map").save(folder / "map.npz")
    return {"radial": dict(np.load(radial)), "spherical-map": dict(np.load(cartesian))}


FIELD_CASES = [
    ("radial", {"lmax": -1}, "field lmax is -1, expected an integer from 0 to 2700"),
    ("radial", {"lmax": 2.5}, "field lmax is 2.5"),
    ("radial", {"lmax": np.arange(2)}, r"field lmax has shape \(2,\), expected a single value"),
    ("radial", {"coefficients": np.zeros((49, 2))}, r"field coefficients has shape \(49, 2\), expected \(49,\)"),
    ("radial", {"coefficients": np.zeros(50)}, r"field coefficients has shape \(50,\), expected \(49,\)"),
    ("radial", {"coefficients": np.full(49, np.nan)}, "field coefficients holds non-finite values"),
    ("radial", {"coefficients": np.array(["x"] * 49)}, "field coefficients holds <U1 values, not real numbers"),
    ("spherical-map", {"coefficients": np.zeros(49)}, r"field coefficients has shape \(49,\), expected \(49, 3\)"),
    ("radial", {"centre": np.zeros(2)}, r"field centre has shape \(2,\), expected \(3,\)"),
    ("radial", {"centre": np.array([0, np.inf, 0])}, "field centre holds non-finite values"),
    ("radial", {"format_version": -5}, "field format_version is -5, which no shrs writes"),
    ("radial", {"format_version": 99}, r"written by a newer shrs \(format 99\)"),
    ("radial", {"method": "bogus"}, "field method is 'bogus', expected one of radial, spherical-map"),
    ("radial", {"regulariser": "tikhonov"}, "field regulariser is 'tikhonov'"),
    ("radial", {"nu": -1.0}, "field nu is -1.0, expected a finite number >= 0"),
    ("radial", {"nu_rule": "magic"}, "field nu_rule is 'magic'"),
    ("radial", {"residuals": np.zeros(3)}, r"field residuals has shape \(3,\), expected \(642,\)"),
    ("radial", {"faces": np.array([[0, 1, 9999]])}, "field faces holds indices from 0 to 9999, expected 0 to 641"),
    ("radial", {"metadata_json": "[1, 2]"}, "field metadata_json holds a JSON list, expected an object"),
    ("spherical-map", {"map_faces": np.array([[0, 1, 10**6]])}, "field map_faces holds indices"),
    ("spherical-map", {"map_vertex_map": np.full(642, -1)}, "field map_vertex_map must hold 642 indices"),
    ("spherical-map", {"points": np.zeros((0, 3))}, "a spherical-map fit saved without its input points"),
]


@pytest.mark.parametrize("kind, change, needle", FIELD_CASES, ids=[f"{c[0]}-{next(iter(c[1]))}" for c in FIELD_CASES])
def test_load_checks_every_field_and_names_it(tmp_path, saved, kind, change, needle):
    # lmax -1, 2-D coefficients, a 2-element centre, format_version -5 and method "bogus"
    # all loaded, and failed later with raw OverflowError, TypeError or ValueError.
    fields = dict(saved[kind])
    fields.update({name: np.asarray(value) for name, value in change.items()})
    np.savez(tmp_path / "bad.npz", **fields)
    with pytest.raises(MeshFileError, match=needle) as info:
        shrs.SHFit.load(tmp_path / "bad.npz")
    assert str(info.value).startswith(str(tmp_path / "bad.npz"))


def test_an_older_spherical_map_file_without_its_map_still_remeshes(tmp_path, saved):
    fields = {k: v for k, v in saved["spherical-map"].items()
              if k not in ("map_points", "map_faces", "map_original_faces", "map_vertex_map", "method_reason")}
    np.savez(tmp_path / "old.npz", **fields)
    old = shrs.SHFit.load(tmp_path / "old.npz")
    with pytest.warns(shrs.MeshQualityWarning, match="saved without its map"):
        remeshed = old.remesh("icosphere", subdivisions=3)
    # the surface is the coefficients' own: the same points as the current file gives
    np.savez(tmp_path / "new.npz", **saved["spherical-map"])
    full = shrs.SHFit.load(tmp_path / "new.npz").remesh("icosphere", subdivisions=3)
    np.testing.assert_array_equal(remeshed.vertices, full.vertices)
    assert set(remeshed.vertex_attributes) == {"radius"} and {"filled", "residual"} <= set(full.vertex_attributes)


def test_save_defaults_to_no_overwrite(tmp_path):
    result = shrs.fit(ellipsoid(), 2, 1e-3)
    result.save(tmp_path / "f.npz")
    with pytest.raises(OutputExistsError, match="already exists"):
        result.save(tmp_path / "f.npz")
    assert result.save(tmp_path / "f.npz", force=True) == tmp_path / "f.npz"


def test_sweep_refuses_a_missing_csv_folder_before_the_sweep(tmp_path, monkeypatch, capsys):
    import shrs._sweep

    source = tmp_path / "in.ply"
    shrs.save_mesh(ellipsoid(), source)

    def never(*args, **kwargs):
        raise AssertionError("the sweep ran before its output was checked")

    monkeypatch.setattr(shrs._sweep, "sweep", never)
    assert main(["sweep", str(source), "--lmax", "2", "--nu", "0", "--csv", str(tmp_path / "no" / "grid.csv")]) == 3
    assert "output folder does not exist" in capsys.readouterr().err
