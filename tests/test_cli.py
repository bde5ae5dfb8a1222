"""The shrs command end to end, in temporary folders."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import shrs

from conftest import shared_mesh


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "shrs", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def bumpy(tmp_path_factory):
    return shared_mesh("igltut__bumpy.off")


def test_help_documents_every_command_and_flag():
    out = run("--help")
    assert out.returncode == 0
    for command in ("fit", "remesh", "inpaint", "sweep", "demo"):
        assert command in out.stdout
    fit_help = run("fit", "--help").stdout
    for flag in ("--lmax", "--nu", "--regulariser", "--json", "-o", "--centre", "--weights", "--solver", "--debug"):
        assert flag in fit_help


def test_fit_prints_the_figures_and_writes_a_loadable_fit(bumpy, tmp_path):
    out = run("fit", bumpy, "--lmax", 12, "--nu", 1e-5, "-o", tmp_path / "fit.npz")
    assert out.returncode == 0, out.stderr
    for word in ("n 1250", "k 169", "msd", "xsd", "time"):
        assert word in out.stdout
    saved = shrs.SHFit.load(tmp_path / "fit.npz")
    direct = shrs.fit(bumpy, 12, 1e-5)
    # Two processes may sum in different thread orders: agreement to rounding of c00.
    np.testing.assert_allclose(saved.coefficients, direct.coefficients, rtol=1e-12, atol=1e-13)
    js = run("fit", bumpy, "--lmax", 12, "--nu", 1e-5, "--json")
    report = json.loads(js.stdout)
    assert report["n"] == 1250 and report["k"] == 169
    assert report["msd"] == pytest.approx(direct.msd, rel=1e-12)
    assert report["xsd"] == pytest.approx(direct.xsd, rel=1e-12)
    assert report["seconds"] > 0


def test_solver_flag_picks_the_route_and_names_a_bad_one(bumpy):
    # n = 1250 < k = 1681 at lmax 40: both routes apply, and must agree.
    reports = {}
    for solver in ("kernel-form", "normal-equations"):
        out = run("fit", bumpy, "--lmax", 40, "--nu", 1e-4, "--solver", solver, "--json")
        assert out.returncode == 0, out.stderr
        reports[solver] = json.loads(out.stdout)
        assert reports[solver]["solver"] == solver
    assert reports["kernel-form"]["msd"] == pytest.approx(reports["normal-equations"]["msd"], rel=1e-8)
    bad = run("fit", bumpy, "--lmax", 4, "--solver", "fastest")
    assert bad.returncode == shrs.errors.EXIT_CODES[shrs.errors.ParameterError]
    assert "fastest" in bad.stderr and "Traceback" not in bad.stderr


def test_remesh_on_icosphere_and_uv(bumpy, tmp_path):
    out = run("remesh", bumpy, tmp_path / "ico.ply", "--lmax", 10, "--sphere", "icosphere:3")
    assert out.returncode == 0, out.stderr
    ico = trimesh.load(tmp_path / "ico.ply", process=False)
    assert len(ico.vertices) == 642 and ico.is_watertight
    out = run("remesh", bumpy, tmp_path / "uv.obj", "--lmax", 10, "--nu", 1e-4, "--sphere", "uv:12x24")
    assert out.returncode == 0, out.stderr
    uv = trimesh.load(tmp_path / "uv.obj", process=False, force="mesh")
    assert len(uv.vertices) == 12 * 24 + 2 and uv.is_watertight


def test_inpaint_writes_a_watertight_mesh(tmp_path):
    holed = shared_mesh("derived__bumpy-cube_hole.obj")
    out = run("inpaint", holed, tmp_path / "closed.ply", "--remesh", "--lmax", 20, "--nu", 1e-5, "--subdivisions", 4)
    assert out.returncode == 0, out.stderr
    closed = trimesh.load(tmp_path / "closed.ply", process=False)
    assert closed.is_watertight and len(closed.vertices) == 2562


def test_sweep_writes_csv_and_plot(bumpy, tmp_path):
    out = run("sweep", bumpy, "--lmax", "4,8", "--nu", "0,1e-4", "--csv", tmp_path / "grid.csv", "--plot", tmp_path / "grid.png")
    assert out.returncode == 0, out.stderr
    rows = list(csv.DictReader(open(tmp_path / "grid.csv")))
    assert [(int(r["lmax"]), float(r["nu"])) for r in rows] == [(4, 0.0), (4, 1e-4), (8, 0.0), (8, 1e-4)]
    direct = shrs.fit(bumpy, 8, 1e-4)
    assert float(rows[3]["msd"]) == pytest.approx(direct.msd, rel=1e-9)
    assert (tmp_path / "grid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_runs_the_main_job(tmp_path):
    out = run("demo", tmp_path / "demo")
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["inpainted_watertight"] is True
    for name in ("demo_input.ply", "demo_remeshed.ply", "demo_inpainted.ply", "demo_fit.npz", "demo.png"):
        assert (tmp_path / "demo" / name).stat().st_size > 0
    assert "not star-shaped" in out.stderr + out.stdout
    inpainted = trimesh.load(tmp_path / "demo" / "demo_inpainted.ply", process=False)
    assert inpainted.is_watertight


def _write(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "case,expected_code,needle",
    [
        ("empty", 3, "no vertices"),
        ("nan", 3, "non-finite"),
        ("bad-face", 3, "refers to vertex 9"),
        ("missing", 3, "no such file"),
        ("negative-lmax", 4, "lmax must be >= 0"),
        ("negative-nu", 4, "nu must be finite and >= 0"),
        ("regulariser", 4, "unknown regulariser"),
    ],
)
def test_bad_input_gets_one_typed_line_and_no_output(tmp_path, case, expected_code, needle):
    good = "OFF\n4 4 0\n1 0 0\n0 1 0\n0 0 1\n-1 -1 -1\n3 0 1 2\n3 0 3 1\n3 1 3 2\n3 2 3 0\n"
    mesh = tmp_path / "in.off"
    args = ["--lmax", "1"]
    if case == "empty":
        _write(mesh, "OFF\n0 0 0\n")
    elif case == "nan":
        _write(mesh, good.replace("0 0 1\n", "nan 0 1\n", 1))
    elif case == "bad-face":
        _write(mesh, good.replace("3 0 1 2", "3 0 1 9"))
    elif case == "missing":
        mesh = tmp_path / "absent.off"
    else:
        _write(mesh, good)
        args = {"negative-lmax": ["--lmax", "-1"], "negative-nu": ["--lmax", "1", "--nu", "-1"],
                "regulariser": ["--lmax", "1", "--regulariser", "tikhonov"]}[case]
    output = tmp_path / "out.ply"
    out = run("remesh", mesh, output, *args)
    assert out.returncode == expected_code, (out.returncode, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("shrs: error: "), out.stderr
    assert needle in lines[0]
    assert "Traceback" not in out.stderr
    assert not output.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.ply")]


@pytest.mark.parametrize(
    "extra,output_name,expected_code,needle",
    [
        (["--sphere", "icosphere:-1"], "out.ply", 2, "subdivisions must be >= 0"),
        (["--sphere", "uv:0x16"], "out.ply", 2, "n_lat must be >= 1"),
        ([], "missing-folder/out.ply", 3, "output folder does not exist"),
        (["--plot", "picture.txt"], "out.ply", 3, "plots are PNG images"),
    ],
)
def test_bad_outputs_are_refused_before_the_fit(tmp_path, extra, output_name, expected_code, needle):
    # The input cannot be read, so any error about the output must come before the fit
    # (before the input is even opened): otherwise this would fail on the input instead.
    out = run("remesh", tmp_path / "absent.off", tmp_path / output_name, "--lmax", "4", *extra)
    assert out.returncode == expected_code, (out.returncode, out.stderr)
    assert needle in out.stderr and "Traceback" not in out.stderr
    assert not list(tmp_path.iterdir())
