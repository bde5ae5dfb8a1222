"""The trimesh-free mesh of the command line (shrs._plain_mesh) against trimesh itself.

``shrs batch`` and ``shrs inpaint`` write PLY without importing trimesh; their files must be
the bytes trimesh would have written, and their watertightness trimesh's.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import trimesh

import shrs
from shrs._io import load_plain, save_mesh
from shrs._plain_mesh import PlainMesh


def _holed_sphere():
    vertices, faces = shrs.icosphere(3)
    vertices = vertices * (1 + 0.1 * vertices[:, :1] * vertices[:, 1:2])
    keep = ~(vertices[faces][:, :, 2] > 0.8).any(axis=1)
    mesh = trimesh.Trimesh(vertices, faces[keep], process=False)
    mesh.remove_unreferenced_vertices()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_a_remesh_is_written_as_trimesh_writes_it(tmp_path):
    vertices, faces = _holed_sphere()
    fitted = shrs.fit(trimesh.Trimesh(vertices, faces, process=False), 6, 1e-3)
    plain = fitted._plain_remesh("icosphere", subdivisions=3)
    reference = fitted.remesh("icosphere", subdivisions=3)
    assert list(plain.vertex_attributes) == ["radius", "signed_radius", "filled", "residual"]
    assert plain.vertex_attributes["filled"].any()  # the hole is marked, so the attribute is exercised
    assert plain.ply_bytes() == reference.export(file_type="ply")
    save_mesh(plain, tmp_path / "plain.ply")
    save_mesh(reference, tmp_path / "reference.ply")
    assert (tmp_path / "plain.ply").read_bytes() == (tmp_path / "reference.ply").read_bytes()
    # Formats it does not write itself go through trimesh, with the same content.
    save_mesh(plain, tmp_path / "plain.obj")
    save_mesh(reference, tmp_path / "reference.obj")
    assert (tmp_path / "plain.obj").read_bytes() == (tmp_path / "reference.obj").read_bytes()


def test_inpaint_output_bytes_and_watertightness_match_trimesh(tmp_path):
    vertices, faces = _holed_sphere()
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    path = tmp_path / "holed.ply"
    mesh.export(path)
    from shrs._inpaint import _patch

    plain = _patch(load_plain(path), None, None, None, None, {})
    reference = shrs.inpaint(shrs.load(path))
    assert isinstance(reference, trimesh.Trimesh)
    assert plain.ply_bytes() == reference.export(file_type="ply")
    assert plain.is_watertight == reference.is_watertight is True
    assert PlainMesh(vertices, faces).is_watertight == mesh.is_watertight is False


@pytest.mark.parametrize("faces", [np.array([[0, 1, 2], [0, 2, 1]]), np.array([[0, 1, 2], [0, 2, 1], [0, 1, 2]]),
                                   np.zeros((0, 3), dtype=np.int64)])
def test_watertightness_of_small_cases_is_trimesh_s(faces):
    vertices = np.eye(3)
    assert PlainMesh(vertices, faces).is_watertight == trimesh.Trimesh(vertices, faces, process=False).is_watertight


def test_the_inpaint_command_does_not_import_trimesh(tmp_path):
    vertices, faces = _holed_sphere()
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "holed.ply")
    code = ("import sys; from shrs.cli import main; "
            f"code = main(['inpaint', {str(tmp_path / 'holed.ply')!r}, {str(tmp_path / 'out.ply')!r}]); "
            "assert code == 0, code; print('trimesh' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "False"
    assert (tmp_path / "out.ply").read_bytes() == shrs.inpaint(shrs.load(tmp_path / "holed.ply")).export(file_type="ply")


def test_a_batch_writes_the_remesh_and_the_inpainted_mesh_trimesh_would(tmp_path):
    vertices, faces = _holed_sphere()
    (tmp_path / "in").mkdir()
    path = tmp_path / "in" / "holed.ply"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    for option, reference in (({"remesh": 3}, lambda mesh: shrs.fit(mesh, 6, 1e-3, star_check="ignore")
                               .remesh("icosphere", subdivisions=3)),
                              ({"inpaint": True}, lambda mesh: shrs.inpaint(mesh))):
        out = tmp_path / f"out-{next(iter(option))}"
        assert shrs.run_batch([tmp_path / "in"], out, 6, 1e-3, progress=False, table="csv", **option).fitted == 1
        written = next((out / "meshes").iterdir()).read_bytes()
        assert written == reference(shrs.load(path)).export(file_type="ply")
