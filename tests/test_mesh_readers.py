"""shrs.load through the Rust readers: the outside review's bad files (issue 17 items 8–13),
and the same arrays as trimesh on every real mesh of the four formats."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import shrs
from shrs.errors import MemoryLimitError, MeshFileError

from conftest import MESHES

REAL = sorted(p for p in MESHES.glob("*") if p.suffix.lower() in (".obj", ".off", ".ply", ".stl"))


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


@pytest.mark.skipif(not REAL, reason="../shared/meshes is not beside the repository")
@pytest.mark.parametrize("path", REAL, ids=lambda p: p.name)
def test_real_meshes_load_as_trimesh_loads_them(path):
    ours = shrs.load(path)
    theirs = trimesh.load_mesh(path, process=False)
    if path.suffix.lower() == ".obj" and len(theirs.vertices) != len(ours.vertices):
        # trimesh splits OBJ vertices along texture seams; shrs keeps one per `v` line.
        # Then every face must still sit on the same points.
        np.testing.assert_array_equal(ours.vertices[ours.faces], theirs.vertices[theirs.faces])
        return
    np.testing.assert_array_equal(ours.vertices, theirs.vertices)
    np.testing.assert_array_equal(ours.faces, theirs.faces)
    assert ours.vertices.dtype == np.float64 and ours.faces.dtype == np.int64


def test_obj_relative_indices_between_vertices(tmp_path):
    # Item 8: each triangle written right after its own vertices, with negative indices.
    rng = np.random.default_rng(8)
    triangles = rng.normal(size=(40, 3, 3))
    lines = []
    for triangle in triangles:
        lines += [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in triangle] + ["f -3 -2 -1"]
    mesh = shrs.load(_write(tmp_path, "relative.obj", "\n".join(lines) + "\n"))
    assert mesh.vertices.shape == (120, 3) and mesh.faces.shape == (40, 3)
    np.testing.assert_array_equal(mesh.vertices[mesh.faces], triangles)


def test_zero_based_obj_is_refused_with_the_fix(tmp_path):
    # Item 9: index 0 is not an OBJ index; a 0-based export must not lose a vertex silently.
    path = _write(tmp_path, "zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 0 2 1\nf 0 1 3\nf 0 3 2\nf 1 2 3\n")
    with pytest.raises(MeshFileError, match="uses index 0, but OBJ indices start at 1.*add 1 to every face index"):
        shrs.load(path)


def _strip_ply(encoding: str) -> bytes:
    points = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0), (0, 2, 0), (1, 2, 0)]
    strip = [0, 1, 2, 3, -1, 2, 3, 4, 5]
    head = (
        f"ply\nformat {encoding} 1.0\nelement vertex 6\nproperty float x\nproperty float y\n"
        "property float z\nelement tristrips 1\nproperty list int int vertex_indices\nend_header\n"
    ).encode()
    if encoding == "ascii":
        body = "".join(f"{x} {y} {z}\n" for x, y, z in points) + f"{len(strip)} " + " ".join(map(str, strip)) + "\n"
        return head + body.encode()
    order = "<" if encoding == "binary_little_endian" else ">"
    body = b"".join(struct.pack(order + "3f", *p) for p in points)
    return head + body + struct.pack(order + "i", len(strip)) + struct.pack(order + f"{len(strip)}i", *strip)


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_triangle_strip_ply_is_read_as_faces(tmp_path, encoding):
    # Item 10: the strip 0 1 2 3 | 2 3 4 5 is four triangles, winding alternating.
    mesh = shrs.load(_write(tmp_path, "strips.ply", _strip_ply(encoding)))
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [2, 1, 3], [2, 3, 4], [4, 3, 5]])
    np.testing.assert_array_equal(mesh.vertices[5], [1, 2, 0])


TETRA_VERTICES = "0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
TETRA_FACES = "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"


@pytest.mark.parametrize("declared", [1, 3, 5])
def test_off_face_count_must_match_the_faces_it_holds(tmp_path, declared):
    # Item 11: a header that declares fewer (or more) faces than follow is refused.
    path = _write(tmp_path, "count.off", f"OFF\n4 {declared} 0\n{TETRA_VERTICES}{TETRA_FACES}")
    with pytest.raises(MeshFileError, match=f"declares 4 vertices and {declared} faces, but the file holds 4 vertices and 4 faces"):
        shrs.load(path)


def test_ply_with_more_faces_than_declared_is_refused(tmp_path):
    head = (
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with pytest.raises(MeshFileError, match="declares 4 vertices and 2 faces, but more data follows them"):
        shrs.load(_write(tmp_path, "count.ply", head + TETRA_VERTICES + TETRA_FACES))


def test_off_header_past_64_kib_is_checked_like_any_other(tmp_path):
    comments = "# a comment line that pads the header out\n" * 2000
    assert len(comments) > 1 << 16
    good = _write(tmp_path, "long.off", f"OFF\n{comments}4 4 0\n{TETRA_VERTICES}{TETRA_FACES}")
    assert shrs.load(good).faces.shape == (4, 3)
    cut = _write(tmp_path, "long_cut.off", f"OFF\n{comments}4 4 0\n{TETRA_VERTICES}{TETRA_FACES[:-8]}")
    with pytest.raises(MeshFileError, match="but the file holds 4 vertices and 3 faces"):
        shrs.load(cut)


@pytest.mark.parametrize(
    "name, text",
    [
        ("bom.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"),
        ("bom.off", f"OFF\n4 4 0\n{TETRA_VERTICES}{TETRA_FACES}"),
        (
            "bom.ply",
            "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face 4\nproperty list uchar int vertex_indices\nend_header\n{TETRA_VERTICES}{TETRA_FACES}",
        ),
    ],
)
def test_a_utf8_bom_changes_nothing(tmp_path, name, text):
    # Item 12.
    plain = shrs.load(_write(tmp_path, "plain" + Path(name).suffix, text))
    with_bom = shrs.load(_write(tmp_path, name, b"\xef\xbb\xbf" + text.encode()))
    np.testing.assert_array_equal(with_bom.vertices, plain.vertices)
    np.testing.assert_array_equal(with_bom.faces, plain.faces)
    assert plain.faces.shape == (4, 3)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("OFF\n-3 2 0\n", 'its counts line \\(line 2\\) is "-3 2 0"'),
        ("OFF\nabc def\n", 'its counts line \\(line 2\\) is "abc def"'),
        ("OFF\n", "ends before its counts line"),
    ],
)
def test_bad_header_counts_name_the_line(tmp_path, text, needle):
    with pytest.raises(MeshFileError, match=needle):
        shrs.load(_write(tmp_path, "bad.off", text))


def test_a_symlink_loop_is_called_a_loop(tmp_path):
    link = tmp_path / "loop.obj"
    os.symlink(link, link)
    with pytest.raises(MeshFileError, match="symbolic link loop"):
        shrs.load(link)


def test_a_zero_filled_2gb_ply_is_refused_without_reading_it(tmp_path):
    # Item 13: the review's file took 4.4 GB before a MemoryError. A sparse file costs no
    # disk; loading it must be refused from its head, in a few MB.
    path = tmp_path / "zeros.ply"
    with open(path, "wb") as handle:
        handle.truncate(2 << 30)
    code = (
        "import resource, shrs\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "try:\n    shrs.load(%r)\nexcept shrs.errors.MeshFileError as exc:\n    print('refused', exc)\n"
        "print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)\n" % str(path)
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("refused") and 'does not start with the line "ply"' in lines[0], out.stdout
    assert int(lines[-1]) < 64, f"loading the refused file grew the peak by {lines[-1]} MiB"


HUGE_PLY_HEAD = (
    "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\n"
    "property float y\nproperty float z\nend_header\n"
).encode()


def test_declared_counts_are_never_allocated_in_a_small_file(tmp_path):
    with pytest.raises(MeshFileError, match="declares 1000000000000 vertices and 0 faces, but the file holds 0 vertices"):
        shrs.load(_write(tmp_path, "huge.ply", HUGE_PLY_HEAD + b"\0" * 4))


def test_declared_counts_are_checked_against_the_size_of_a_large_file_before_reading(tmp_path):
    path = _write(tmp_path, "huge_sparse.ply", HUGE_PLY_HEAD)
    with open(path, "r+b") as handle:
        handle.truncate(64 << 20)
    with pytest.raises(MeshFileError, match="which take at least 12000000000000 bytes, but only 671[0-9]{5} bytes follow"):
        shrs.load(path)


def test_a_mesh_over_the_memory_budget_is_refused_before_it_is_read(tmp_path, monkeypatch):
    sphere = trimesh.creation.icosphere(subdivisions=5)
    path = tmp_path / "sphere.ply"
    sphere.export(path)
    monkeypatch.setenv("SHRS_MAX_MEMORY", "64K")
    with pytest.raises(MemoryLimitError, match="SHRS_MAX_MEMORY"):
        shrs.load(path)
    monkeypatch.delenv("SHRS_MAX_MEMORY")
    np.testing.assert_allclose(shrs.load(path).vertices, sphere.vertices, rtol=0, atol=1e-7)


def test_written_meshes_read_back_through_the_rust_readers(tmp_path):
    rng = np.random.default_rng(3)
    sphere = trimesh.creation.icosphere(subdivisions=2)
    vertices = sphere.vertices * rng.uniform(0.5, 2.0, size=(len(sphere.vertices), 1))
    mesh = trimesh.Trimesh(vertices, sphere.faces, process=False)
    for suffix in (".obj", ".off", ".ply"):
        path = tmp_path / f"m{suffix}"
        mesh.export(path)
        back = shrs.load(path)
        np.testing.assert_array_equal(back.faces, mesh.faces)
        # trimesh's text writers round to 8 decimals; its binary PLY keeps float32 or better.
        np.testing.assert_allclose(back.vertices, mesh.vertices, rtol=0, atol=1e-7)
