"""Mesh files in and out: loading through trimesh, and atomic writes."""

from __future__ import annotations

import contextlib
import glob
import os
import stat
import tempfile
from pathlib import Path
from typing import Iterator, Union

import numpy as np

from .errors import MeshError, MeshFileError, OutputExistsError

PathLike = Union[str, "os.PathLike[str]"]

#: File extensions :func:`load` reads (through trimesh).
MESH_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")


def load(path: PathLike, merge_vertices: bool = False):
    """Load a triangle mesh from an OBJ, PLY, OFF, STL or glTF file.

    Parameters
    ----------
    path : str or os.PathLike
        The mesh file. Its extension picks the format.
    merge_vertices : bool, default False
        Merge vertices at identical positions. By default nothing is changed: vertices
        and faces keep their order and count (trimesh's ``process=False``).

    Returns
    -------
    trimesh.Trimesh
        The mesh, with ``metadata["file_path"]`` set. A file holding vertices but no faces
        (a point cloud) comes back as a mesh with no faces: :func:`shrs.fit` fits it as a
        point set (radially), and whatever needs triangles says it has none.

    Raises
    ------
    MeshFileError
        If the file is missing, a folder, unreadable, of an unknown type, or holds no vertices.
    MeshError
        If it holds non-triangular faces or invalid indices.
    """
    import trimesh

    p = Path(path)
    suffix = p.suffix.lower()
    if p.is_dir():
        raise MeshFileError(
            f"{p}: is a directory, not a mesh file; give a mesh file path "
            "(shrs batch fits every mesh in a folder)"
        )
    if suffix not in MESH_SUFFIXES:
        raise MeshFileError(
            f"{p}: unknown mesh file type {suffix!r}; use one of {', '.join(MESH_SUFFIXES)}"
        )
    if not p.exists():
        if glob.has_magic(str(p)):
            raise MeshFileError(f"{p}: the pattern matched no files (and no file has this name)")
        raise MeshFileError(f"{p}: no such file")
    if not p.is_file():
        raise MeshFileError(f"{p}: not a regular file")
    try:
        with open(p, "rb") as handle:
            handle.read(1)
    except OSError as exc:
        raise MeshFileError(f"{p}: cannot read it ({exc.strerror or exc})") from exc
    try:
        loaded = trimesh.load(str(p), process=False, force="mesh")
        if isinstance(loaded, trimesh.Trimesh) and len(loaded.vertices) == 0:
            # force="mesh" drops the vertices of a file with no faces: read it as it is.
            loaded = _point_cloud(trimesh, trimesh.load(str(p), process=False), loaded)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshFileError(f"{p}: not a readable {suffix[1:].upper()} mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshFileError(f"{p}: holds no triangle mesh")
    if len(loaded.vertices) == 0:
        raise MeshFileError(f"{p}: holds no vertices (empty, truncated or not a mesh)")
    faces = np.asarray(loaded.faces)
    if faces.ndim != 2 or (faces.size and faces.shape[1] != 3):
        raise MeshError(f"{p}: faces must be triangles, got shape {faces.shape}")
    _check_declared_counts(p, suffix, len(loaded.vertices), len(faces))
    if merge_vertices:
        loaded.merge_vertices()
    loaded.metadata["file_path"] = str(p.resolve())
    return loaded


def _point_cloud(trimesh, raw, empty):
    """A face-less Trimesh holding the vertices of ``raw`` (a point cloud), else ``empty``."""
    if isinstance(raw, trimesh.Scene):
        clouds = [g for g in raw.geometry.values() if isinstance(g, (trimesh.PointCloud, trimesh.Trimesh))]
        vertices = [np.asarray(g.vertices) for g in clouds if len(g.vertices)]
        points = np.concatenate(vertices) if vertices else np.zeros((0, 3))
    elif isinstance(raw, (trimesh.PointCloud, trimesh.Trimesh)):
        points = np.asarray(raw.vertices)
    else:
        return empty
    if len(points) == 0:
        return empty
    return trimesh.Trimesh(vertices=points, faces=np.zeros((0, 3), dtype=np.int64), process=False)


def _check_declared_counts(path: Path, suffix: str, vertices: int, faces: int) -> None:
    # trimesh reads an OFF or ASCII PLY file cut off inside its face list without
    # complaint and returns the faces it found; a fit of such a mesh would quietly
    # have a hole. Both formats declare their counts in the header, so compare.
    declared = _declared_counts(path, suffix)
    if declared is None:
        return
    want_vertices, want_faces = declared
    # Polygons are split into triangles on loading, so more faces than declared is fine.
    if vertices != want_vertices or faces < want_faces:
        raise MeshFileError(
            f"{path}: the header declares {want_vertices} vertices and {want_faces} faces, "
            f"but the file holds {vertices} vertices and {faces} faces; "
            "it is truncated or corrupt: export it again"
        )


def _declared_counts(path: Path, suffix: str):
    try:
        with open(path, "rb") as handle:
            head = handle.read(1 << 16)
    except OSError:
        return None
    lines = head.decode("latin-1").splitlines()
    if suffix == ".off":
        words = []
        for line in lines:
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            words.extend(line.split())
            if len(words) >= 3:
                break
        if words and words[0].upper().endswith("OFF"):
            words = words[1:]
            if len(words) < 2:
                # The header keyword and counts may share a line ("OFF 8 12 0") or not.
                return None
        try:
            return int(words[0]), int(words[1])
        except (IndexError, ValueError):
            return None
    if suffix == ".ply":
        counts = {}
        for line in lines:
            parts = line.split()
            if parts[:1] == ["element"] and len(parts) == 3 and parts[2].isdigit():
                counts[parts[1]] = int(parts[2])
            if parts[:1] == ["end_header"]:
                break
        else:
            return None
        if "vertex" in counts and "face" in counts:
            return counts["vertex"], counts["face"]
    return None


def check_output_folder(target: Path) -> Path:
    """The folder ``target`` would be written in, or :class:`MeshFileError` if it is missing."""
    directory = target.parent if str(target.parent) else Path(".")
    if not directory.is_dir():
        raise MeshFileError(f"{directory}: output folder does not exist")
    return directory


@contextlib.contextmanager
def atomic_path(path: PathLike, force: bool = False, protect: tuple = ()) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success fsync it and rename it over ``path``.

    A run killed at any moment leaves either the old file or the complete new one. On an
    error the temporary file is removed and ``path`` is untouched.

    Parameters
    ----------
    path : str or os.PathLike
        The final output path.
    force : bool, default False
        Replace an existing file. Without it an existing output is refused.
    protect : tuple of paths
        Inputs that must never be overwritten, whatever ``force`` says.
    """
    target = Path(path)
    for other in protect:
        if other is not None and _same_file(target, Path(other)):
            raise OutputExistsError(f"{target}: refusing to overwrite the input file; choose another output path")
    if target.exists() and not force:
        raise OutputExistsError(f"{target}: already exists; pass --force (force=True) to replace it")
    directory = check_output_folder(target)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".tmp{target.suffix}", dir=directory)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp made the file 0600; give it the mode the target would have had.
        os.chmod(tmp, _output_mode(target))
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, target)
        _fsync_directory(directory)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _read_umask() -> "int | None":
    """The process umask from /proc/self/status (Linux 4.7+), or None where unavailable.

    ``os.umask`` can only be read by setting it, which races with other threads creating
    files, so it is used once, at import, and only where /proc cannot tell.
    """
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as handle:
            for line in handle:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8) & 0o777
    except (OSError, ValueError, IndexError):
        pass
    return None


def _import_umask() -> int:
    mask = _read_umask()
    if mask is None:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


_IMPORT_UMASK = _import_umask()


def _output_mode(target: Path) -> int:
    """Permission bits for a new output: an existing target's own, else 0666 less the umask."""
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        pass
    mask = _read_umask()
    return 0o666 & ~(_IMPORT_UMASK if mask is None else mask)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _fsync_directory(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def save_mesh(mesh, path: PathLike, force: bool = False, protect: tuple = ()) -> Path:
    """Write a mesh atomically; the extension picks the format (PLY, OBJ, OFF, STL, GLB).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh to write.
    path : str or os.PathLike
        The output file.
    force : bool, default False
        Replace an existing file.
    protect : tuple of paths
        Inputs never to overwrite.

    Returns
    -------
    pathlib.Path
        The written path.
    """
    target = Path(path)
    suffix = target.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshFileError(f"{target}: unknown mesh file type {suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    with atomic_path(target, force=force, protect=protect) as tmp:
        mesh.export(str(tmp), file_type=suffix[1:])
    return target
