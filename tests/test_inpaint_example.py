"""examples/inpaint.rs, the Rust-only pipeline (read, inpaint, write), gives the surface
``shrs.inpaint`` gives with the same arguments: the same faces, the same vertices (issue 18).

The example is built with cargo (release, as the README's test command builds it anyway);
without a Rust toolchain the test is skipped, saying so."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
import trimesh

import shrs
from conftest import REPO, shared_mesh


@pytest.fixture(scope="module")
def example():
    if shutil.which("cargo") is None:
        pytest.skip("cargo is not installed: the Rust example cannot be built")
    subprocess.run(["cargo", "build", "--release", "--quiet", "--example", "inpaint"], cwd=REPO, check=True,
                   timeout=1800)
    return REPO / "target" / "release" / "examples" / "inpaint"


@pytest.mark.parametrize("arguments", [("20", "1e-4"), ()], ids=["given settings", "chosen settings"])
def test_the_rust_example_inpaints_as_python_does(example, tmp_path, arguments):
    source = shared_mesh("derived__bumpy-cube_hole.obj")
    out = tmp_path / "filled.ply"
    run = subprocess.run([str(example), str(source), str(out), *arguments], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "holes closed" in run.stdout and "watertight true" in run.stdout, run.stdout
    rust = trimesh.load(out, process=False)
    lmax, nu = (int(arguments[0]), float(arguments[1])) if arguments else (None, None)
    python = shrs.inpaint(source, lmax, nu)
    np.testing.assert_array_equal(np.asarray(rust.faces), np.asarray(python.faces))
    # The PLY holds doubles: the same bits, not only float32 precision.
    np.testing.assert_array_equal(np.asarray(rust.vertices), np.asarray(python.vertices))
    assert len(python.vertices) > len(trimesh.load(source, process=False).vertices)
