"""Patch-mode inpainting (the default): the input kept bit for bit, each hole closed by a
patch, watertight, genus 0, no new crossing faces, no balloon; and the settings it picks."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

import shrs
from shrs.errors import InpaintWarning, MeshError, ParameterError

from conftest import shared_mesh


# ---------------------------------------------------------------------------------------
# helpers: cutting holes, and an independent (numpy) check for crossing faces


def cut_holes(mesh, axes, degrees, centre=None):
    """``mesh`` without the faces whose centroid lies within ``degrees`` of each axis (seen
    from ``centre``, by default the bounding-box centre), unreferenced vertices dropped."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    centre = vertices.mean(axis=0) if centre is None else np.asarray(centre, dtype=float)
    middle = vertices[faces].mean(axis=1) - centre
    middle /= np.linalg.norm(middle, axis=1, keepdims=True)
    drop = np.zeros(len(faces), dtype=bool)
    for axis, angle in zip(axes, degrees):
        axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        drop |= middle @ axis > np.cos(np.radians(angle))
    kept = faces[~drop]
    used = np.unique(kept)
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    return trimesh.Trimesh(vertices[used], remap[kept], process=False, validate=False)


def _segments_cross_triangles(p, q, a, b, c):
    """Row-wise: segment p-q passes strictly through triangle abc (no shared touching)."""
    def orient(u, v, w, x):
        return np.einsum("ij,ij->i", np.cross(v - u, w - u), x - u)

    s1, s2 = orient(a, b, c, p), orient(a, b, c, q)
    straddle = (s1 * s2) < 0
    o1, o2, o3 = orient(p, q, a, b), orient(p, q, b, c), orient(p, q, c, a)
    inside = ((o1 > 0) & (o2 > 0) & (o3 > 0)) | ((o1 < 0) & (o2 < 0) & (o3 < 0))
    return straddle & inside


def crossing_faces(mesh, first_new):
    """Faces from ``first_new`` on that cross any other face, found with numpy and a
    k-d tree (independent of the Rust test)."""
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.faces)
    tri = v[f]
    centroid = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centroid[:, None], axis=2).max(axis=1)
    tree = cKDTree(centroid)
    reach = 2 * radius.max()
    pairs = []
    for i in range(first_new, len(f)):
        for j in tree.query_ball_point(centroid[i], radius[i] + reach):
            if j != i and np.linalg.norm(centroid[i] - centroid[j]) <= radius[i] + radius[j]:
                pairs.append((i, j))
    if not pairs:
        return np.zeros(0, dtype=int)
    pairs = np.array(pairs)
    hit = np.zeros(len(pairs), dtype=bool)
    for first, second in ((0, 1), (1, 0)):
        t, s = tri[pairs[:, first]], tri[pairs[:, second]]
        for k in range(3):
            hit |= _segments_cross_triangles(t[:, k], t[:, (k + 1) % 3], s[:, 0], s[:, 1], s[:, 2])
    return np.unique(pairs[hit, 0])


def check_guarantees(holed, out):
    """The patch-mode promises, each checked from the output mesh itself."""
    n, m = len(holed.vertices), len(holed.faces)
    # every input vertex bit for bit, every input face, in order
    assert out.vertices[:n].tobytes() == np.ascontiguousarray(holed.vertices, dtype=np.float64).tobytes()
    np.testing.assert_array_equal(out.faces[:m], holed.faces)
    assert len(out.vertices) > n or len(out.faces) > m
    filled_v, filled_f = out.vertex_attributes["filled"], out.face_attributes["filled"]
    assert not filled_v[:n].any() and filled_v[n:].all()
    assert not filled_f[:m].any() and filled_f[m:].all()
    assert out.is_watertight and out.is_winding_consistent
    assert out.euler_number == 2 and out.body_count == 1
    assert out.volume > 0
    info = out.metadata["inpaint"]
    assert info["watertight"] is True and info["genus"] == 0
    assert info["crossing_faces"] == 0
    assert crossing_faces(out, m).size == 0
    # no balloon: the fill stays inside the input's box grown by 5% of its diagonal
    lo, hi = holed.bounds
    margin = 0.05 * np.linalg.norm(hi - lo)
    fill = out.vertices[n:]
    assert (fill >= lo - margin).all() and (fill <= hi + margin).all()
    return info


def ellipsoid(a=1.0, b=0.8, c=0.6, subdivisions=5):
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return trimesh.Trimesh(sphere.vertices * [a, b, c], sphere.faces, process=False)


def ellipsoid_distance(points, a=1.0, b=0.8, c=0.6):
    """First-order distance to the ellipsoid x²/a² + y²/b² + z²/c² = 1."""
    s = np.array([a, b, c]) ** 2
    value = (points**2 / s).sum(axis=1) - 1.0
    gradient = np.linalg.norm(2 * points / s, axis=1)
    return np.abs(value) / gradient


# ---------------------------------------------------------------------------------------
# synthetic holes


def test_one_hole_in_an_ellipsoid_is_filled_on_the_ellipsoid():
    holed = cut_holes(ellipsoid(), [(1, 0.3, 0.2)], [25])
    assert not holed.is_watertight
    out = shrs.inpaint(holed)
    info = check_guarantees(holed, out)
    assert len(info["holes"]) == 1
    diagonal = np.linalg.norm(holed.extents)
    distance = ellipsoid_distance(out.vertices[len(holed.vertices):]) / diagonal
    # the fill lies on the true surface to within 1e-3 (mean) and 3e-3 (max) of the diagonal;
    # a flat cap over this 25° hole would stand ~3e-2 off it
    assert distance.mean() < 1e-3 and distance.max() < 3e-3, (distance.mean(), distance.max())
    # its vertices are spaced like the mesh around it
    new = out.faces[out.face_attributes["filled"]]
    old = holed.edges_unique_length.mean()
    patch_edges = np.linalg.norm(out.vertices[new] - out.vertices[np.roll(new, 1, axis=1)], axis=2)
    assert 0.6 * old < patch_edges.mean() < 1.6 * old


def test_three_holes_of_different_sizes_in_a_sphere():
    holed = cut_holes(trimesh.creation.icosphere(subdivisions=5), [(0, 0, 1), (1, 0, 0), (-0.3, -1, 0.1)], [10, 20, 30])
    out = shrs.inpaint(holed)
    info = check_guarantees(holed, out)
    assert len(info["holes"]) == 3
    sizes = sorted(h["vertices"] for h in info["holes"])
    assert sizes[0] < sizes[1] < sizes[2]
    radius = np.linalg.norm(out.vertices[len(holed.vertices):], axis=1)
    assert np.abs(radius - 1).max() < 5e-3


def test_a_non_star_shaped_mesh():
    # spot's OBJ repeats its UV-seam vertices; merged, it is one closed genus-0 surface
    raw = trimesh.load(shared_mesh("common3d__spot.obj"), process=False, force="mesh")
    closed = trimesh.Trimesh(raw.vertices, raw.faces, process=True)
    assert closed.is_watertight and closed.euler_number == 2
    holed = cut_holes(closed, [(0, 0, 1), (1, 0.2, -0.3)], [15, 12])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", shrs.StarShapeWarning)
        out = shrs.inpaint(holed)
    check_guarantees(holed, out)
    _, distance, _ = trimesh.proximity.closest_point(closed, out.vertices[len(holed.vertices):])
    assert distance.max() < 0.05 * np.linalg.norm(closed.extents)


def test_a_cad_part_with_sharp_edges():
    box = trimesh.creation.box(extents=(2.0, 1.2, 0.8))
    for _ in range(4):
        box = box.subdivide()
    part = trimesh.Trimesh(box.vertices, box.faces, process=False)
    # across an edge and a corner: the fill must bend around them without crossing
    holed = cut_holes(part, [(1, 0.6, 0.0), (-1, -0.6, -0.4)], [14, 14])
    out = shrs.inpaint(holed)
    check_guarantees(holed, out)
    lo, hi = part.bounds
    fill = out.vertices[len(holed.vertices):]
    # the fill stays within a small distance of the box it was cut from
    outside = np.maximum(np.maximum(lo - fill, fill - hi), 0).max()
    assert outside < 0.02 * np.linalg.norm(part.extents)


@pytest.mark.parametrize("name, axes, degrees", [
    ("vhacd__egea.off", [(0, 0, 1)], [20]),
    ("igltut__decimated-max.obj", [(0, 0, 1), (1, 0, 0), (0, 1, 0)], [12, 15, 10]),
])
def test_shared_meshes_with_holes_cut(name, axes, degrees):
    closed = shrs.load(shared_mesh(name))
    holed = cut_holes(closed, axes, degrees)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", shrs.StarShapeWarning)
        out = shrs.inpaint(holed)
    check_guarantees(holed, out)
    _, distance, _ = trimesh.proximity.closest_point(closed, out.vertices[len(holed.vertices):])
    assert distance.mean() < 0.01 * np.linalg.norm(closed.extents)


def test_a_real_open_mesh():
    holed = shrs.load(shared_mesh("derived__bumpy-cube_hole.obj"))
    closed = shrs.load(shared_mesh("igltut__bumpy-cube.obj"))
    out = shrs.inpaint(holed)
    check_guarantees(holed, out)
    _, distance, _ = trimesh.proximity.closest_point(closed, out.vertices[len(holed.vertices):])
    assert distance.mean() < 0.01 * np.linalg.norm(closed.extents)


# ---------------------------------------------------------------------------------------
# settings


def test_settings_are_chosen_on_synthetic_holes_and_recorded():
    holed = cut_holes(ellipsoid(), [(0, 1, 0.3)], [20])
    out = shrs.inpaint(holed)
    s = out.metadata["inpaint"]["settings"]
    assert "synthetic holes" in s["reason"]
    scored = s["scores"]
    assert len(scored) > 1
    best = min(scored, key=lambda c: c[3])
    assert (best[0], best[2]) == (s["lmax"], s["shape"])
    if s["shape"] == "sh":
        assert best[1] == s["nu"]
        assert s["raw_nu"] == pytest.approx(s["nu"] * len(holed.vertices) / (4 * np.pi), rel=1e-12)


def test_given_settings_are_used_and_said_to_be_given():
    holed = cut_holes(ellipsoid(subdivisions=4), [(1, 0, 0)], [25])
    out = shrs.inpaint(holed, 12, nu_scaled=1e-4)
    s = out.metadata["inpaint"]["settings"]
    assert (s["lmax"], s["nu"], s["shape"], s["reason"]) == (12, 1e-4, "sh", "lmax and nu were given")
    raw = shrs.inpaint(holed, 12, 1e-4 * len(holed.vertices) / (4 * np.pi))
    assert raw.metadata["inpaint"]["settings"]["nu"] == pytest.approx(1e-4, rel=1e-12)
    np.testing.assert_allclose(raw.vertices, out.vertices, rtol=0, atol=1e-12)


def test_the_scale_free_nu_smooths_alike_on_any_vertex_count():
    # The same surface at 2.5k and 10k vertices. One scale-free nu smooths both alike (the
    # fit's residual agrees to 10%); one raw nu smooths the coarse mesh about 3x harder.
    coarse = cut_holes(ellipsoid(subdivisions=4), [(1, 0, 0)], [25])
    fine = cut_holes(ellipsoid(subdivisions=5), [(1, 0, 0)], [25])
    assert shrs.scale_free_nu(1.0, 4 * 1000) == pytest.approx(np.pi / 1000)
    scaled = [shrs.inpaint(h, 16, nu_scaled=1e-3).metadata["inpaint"]["msd"] for h in (coarse, fine)]
    raw = [shrs.inpaint(h, 16, 0.2).metadata["inpaint"]["msd"] for h in (coarse, fine)]
    assert scaled[0] / scaled[1] == pytest.approx(1.0, abs=0.1), scaled
    assert raw[0] / raw[1] > 2, raw


def test_nu_zero_with_holes_is_warned_and_replaced():
    holed = cut_holes(ellipsoid(subdivisions=4), [(1, 0, 0)], [25])
    with pytest.warns(InpaintWarning, match="nu=0"):
        out = shrs.inpaint(holed, 20, 0.0)
    s = out.metadata["inpaint"]["settings"]
    assert s["shape"] == "fair" or s["nu"] > 0
    check_guarantees(holed, out)


@pytest.mark.parametrize("rule", ["loo", "gcv", "lcurve"])
def test_rules_that_cannot_see_holes_are_refused(rule):
    holed = cut_holes(ellipsoid(subdivisions=3), [(1, 0, 0)], [25])
    with pytest.raises(ParameterError, match="never see"):
        shrs.inpaint(holed, 10, rule)


def test_a_closed_mesh_comes_back_as_it_was():
    closed = ellipsoid(subdivisions=3)
    out = shrs.inpaint(closed)
    assert out.vertices.tobytes() == closed.vertices.tobytes()
    np.testing.assert_array_equal(out.faces, closed.faces)
    assert out.metadata["inpaint"]["settings"]["shape"] == "none"


def test_options_of_the_remesh_are_refused_in_patch_mode(tmp_path):
    holed = cut_holes(ellipsoid(subdivisions=3), [(1, 0, 0)], [25])
    with pytest.raises(ParameterError, match="keep_input=False"):
        shrs.inpaint(holed, 10, 1e-4, subdivisions=3)
    with pytest.raises(ParameterError, match="keep_input=False"):
        shrs.inpaint(holed, 10, 1e-4, method="spherical-map")
    with pytest.raises(ParameterError, match="needs lmax and nu"):
        shrs.inpaint(holed, keep_input=False)
    points = tmp_path / "points.ply"
    trimesh.PointCloud(holed.vertices).export(points)
    with pytest.raises(MeshError, match="no faces"):
        shrs.inpaint(points)


def test_keep_input_false_is_the_paper_remesh():
    holed = cut_holes(ellipsoid(subdivisions=4), [(1, 0, 0)], [25])
    out = shrs.inpaint(holed, 12, 1e-4, keep_input=False, subdivisions=3)
    assert len(out.vertices) == 642 and out.is_watertight and out.euler_number == 2
    reference = shrs.fit(holed, 12, 1e-4).remesh("icosphere", subdivisions=3)
    np.testing.assert_array_equal(out.vertices, reference.vertices)


def test_each_hole_records_its_own_choice():
    holed = cut_holes(ellipsoid(), [(1, 0.3, 0.2), (-0.2, -1, 0.4)], [12, 25])
    info = shrs.inpaint(holed).metadata["inpaint"]
    assert len(info["holes"]) == 2
    for hole in info["holes"]:
        assert "beside this hole" in hole["reason"]
        assert hole["shape"] in ("sh", "fair") and hole["fill"] in ("sh", "fair")
        if hole["shape"] == "sh":
            assert hole["lmax"] in (10, 15, 20) and hole["nu"] > 0
            assert hole["raw_nu"] == pytest.approx(hole["nu"] * len(holed.vertices) / (4 * np.pi), rel=1e-12)


def test_the_cli_needs_no_flags_and_says_what_it_chose(tmp_path):
    import subprocess
    import sys

    holed = cut_holes(ellipsoid(subdivisions=4), [(1, 0, 0)], [25])
    source, target = tmp_path / "holed.ply", tmp_path / "closed.ply"
    holed.export(source)
    run = subprocess.run([sys.executable, "-m", "shrs", "inpaint", str(source), str(target)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "chosen overall" in run.stdout and "synthetic holes" in run.stdout and "watertight=True" in run.stdout
    closed = trimesh.load(target, process=False)
    assert closed.is_watertight and closed.euler_number == 2
    # the input file's vertices come back bit for bit (trimesh writes PLY in float32, both times)
    read = trimesh.load(source, process=False)
    assert closed.vertices[:len(read.vertices)].tobytes() == read.vertices.tobytes()
    np.testing.assert_array_equal(closed.faces[:len(read.faces)], read.faces)
    # the filled marks are written too, for vertices and faces
    header = target.read_bytes()[:1000].split(b"end_header")[0].decode()
    assert header.count("property uchar filled") == 2, header


def test_fit_many_inpaints_as_inpaint_does():
    holed = cut_holes(ellipsoid(subdivisions=4), [(1, 0, 0)], [25])
    (result,) = list(shrs.fit_many([holed], 8, 1e-4, inpaint=True))
    assert result.ok, result.error
    reference = shrs.inpaint(holed)
    np.testing.assert_array_equal(result.mesh.vertices, reference.vertices)
    np.testing.assert_array_equal(result.mesh.faces, reference.faces)


def test_two_holes_touching_at_a_vertex():
    # Around one vertex of a sphere, remove two faces that are not neighbours: two holes
    # meet at that vertex, with a fan of faces between them on each side.
    sphere = trimesh.creation.icosphere(subdivisions=3)
    v = int(np.argmax(sphere.vertices[:, 2]))
    around = [f for f in range(len(sphere.faces)) if v in sphere.faces[f]]
    centre = sphere.vertices[v]
    e1 = np.cross(centre, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(centre, e1)
    angle = [np.arctan2((sphere.triangles_center[f] - centre) @ e2, (sphere.triangles_center[f] - centre) @ e1) for f in around]
    ring = [around[i] for i in np.argsort(angle)]
    drop = {ring[0], ring[2]}
    holed = trimesh.Trimesh(sphere.vertices, [f for i, f in enumerate(sphere.faces) if i not in drop], process=False)
    out = shrs.inpaint(holed)
    info = check_guarantees(holed, out)
    assert len(info["holes"]) == 2 and all(h["boundary"] == 3 for h in info["holes"])
