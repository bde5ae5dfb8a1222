"""Mesh files in and out: loading (shrs's Rust readers, trimesh for glTF), and atomic writes."""

from __future__ import annotations

import contextlib
import contextvars
import errno
import glob
import os
import signal
import stat
import sys
import tempfile
from pathlib import Path
from typing import Iterator, List, Optional, Union

import numpy as np

from .errors import MeshError, MeshFileError, OutputExistsError

PathLike = Union[str, "os.PathLike[str]"]

#: File extensions :func:`load` reads (through trimesh).
MESH_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")


#: The formats the Rust readers take (strict, and several times faster than trimesh's);
#: the others go through trimesh.
RUST_SUFFIXES = (".obj", ".ply", ".off", ".stl")


def load(path: PathLike, merge_vertices: bool = False):
    """Load a triangle mesh from an OBJ, PLY, OFF, STL or glTF file.

    OBJ, PLY (ASCII or binary, triangle strips included), OFF and STL are read by shrs's
    own strict readers (``shrs._core.read_mesh``): a file that holds less, or more, than it
    declares is refused, never returned in part. glTF goes through trimesh.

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
        point set (radially), and whatever needs triangles says it has none. Polygons are
        split into triangles as trimesh splits them; an OBJ keeps one vertex per ``v``
        line (trimesh would split vertices along texture seams).

    Raises
    ------
    MeshFileError
        If the file is missing, a folder, unreadable, of an unknown type, truncated,
        malformed, or holds no vertices.
    MemoryLimitError
        If the mesh it declares would not fit in the memory budget.
    MeshError
        If a glTF file holds non-triangular faces.
    """
    import trimesh

    p, suffix = _readable(path)
    if suffix in RUST_SUFFIXES:
        from . import _core

        vertices, faces = _core.read_mesh(str(p))
        loaded = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    else:
        loaded = _load_with_trimesh(trimesh, p, suffix)
    if merge_vertices:
        # Positions decide: a UV-mapped mesh read by trimesh repeats its seam vertices with
        # other texture coordinates or normals, and merging only exact (position, UV, normal)
        # copies would leave those seams open.
        loaded.merge_vertices(merge_tex=True, merge_norm=True)
    loaded.metadata["file_path"] = str(p.resolve())
    return loaded


def load_plain(path: PathLike, merge_vertices: bool = False):
    """:func:`load` for the command line: a :class:`~shrs._plain_mesh.PlainMesh` where the Rust
    readers take the file and nothing is merged (no trimesh import), else :func:`load`'s Trimesh."""
    if merge_vertices or Path(path).suffix.lower() not in RUST_SUFFIXES:
        return load(path, merge_vertices)
    from . import _core
    from ._plain_mesh import PlainMesh

    p, _ = _readable(path)
    vertices, faces = _core.read_mesh(str(p))
    return PlainMesh(vertices, faces, {"file_path": str(p.resolve())})


def _readable(path: PathLike):
    """(the path, its lower-case suffix) of a mesh file that exists and can be read, or MeshFileError."""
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
        raise MeshFileError(f"{p}: {_why_missing(p)}")
    if not p.is_file():
        raise MeshFileError(f"{p}: not a regular file")
    try:
        with open(p, "rb") as handle:
            handle.read(1)
    except OSError as exc:
        raise MeshFileError(f"{p}: cannot read it ({exc.strerror or exc})") from exc
    return p, suffix


def _why_missing(p: Path) -> str:
    """Why ``p`` does not exist: no such file, a dangling link, or a loop of links."""
    if glob.has_magic(str(p)):
        return "the pattern matched no files (and no file has this name)"
    if not os.path.lexists(p):
        return "no such file"
    try:
        os.stat(p)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "is a symbolic link loop (the link leads back to itself); point it at a mesh file"
        if exc.errno == errno.ENOENT:
            return f"is a broken symbolic link (to {os.readlink(p)!r}, which does not exist); point it at a mesh file"
        return f"cannot be opened ({exc.strerror or exc})"
    return "no such file"


def _load_with_trimesh(trimesh, p: Path, suffix: str):
    """A glTF (or other trimesh-only) file as one Trimesh."""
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


def check_output_folder(target: Path) -> Path:
    """The folder ``target`` would be written in, or :class:`MeshFileError` if it is missing."""
    directory = target.parent if str(target.parent) else Path(".")
    if not directory.is_dir():
        raise MeshFileError(f"{directory}: output folder does not exist")
    return directory


_KINDS = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def output_target(path: PathLike, force: bool = False, protect: tuple = ()) -> Path:
    """The regular file an output named ``path`` is written to, or a typed error; writes nothing.

    Outputs are written to a temporary file renamed over the target, which would replace
    whatever the name holds. So only regular files are replaced (with ``force``): a
    directory is a :class:`MeshFileError`, and a FIFO, a device node or a socket an
    :class:`OutputExistsError`, whatever ``force`` says (``--force`` must not turn
    ``/dev/null`` into a file). A symbolic link is written *through*: the file it points
    to is replaced and the link is kept; a link to nothing is refused. The CLI calls this
    before a fit, :func:`atomic_path` again before writing.

    Parameters
    ----------
    path : str or os.PathLike
        The output's name.
    force : bool, default False
        Replace an existing regular file.
    protect : tuple of paths
        Inputs that must never be overwritten, whatever ``force`` says.

    Returns
    -------
    pathlib.Path
        ``path`` itself, or the file a symbolic link at ``path`` points to.
    """
    target = Path(path)
    for other in protect:
        if other is not None and _same_file(target, Path(other)):
            raise OutputExistsError(f"{target}: refusing to overwrite the input file; choose another output path")
    real = target
    if target.is_symlink():
        real = Path(os.path.realpath(target))
        if not real.exists():
            raise OutputExistsError(f"{target}: is a symbolic link to {real}, which does not exist; "
                                    "remove the link or choose another output path")
    try:
        mode = os.stat(real).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:
        raise MeshFileError(f"{target}: cannot inspect the output ({exc.strerror or exc})") from exc
    if mode is not None:
        if stat.S_ISDIR(mode):
            raise MeshFileError(f"{target}: is a directory; give a file name for the output")
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
            raise OutputExistsError(f"{target}: is {kind}, not a regular file; shrs replaces only regular files "
                                    "(even with --force): choose another output path")
        if not force:
            raise OutputExistsError(f"{target}: already exists; pass --force (force=True) to replace it")
    check_output_folder(real)
    return real


#: The outputs completed under :func:`recording_outputs` (per context, so threads of a batch do not mix in).
_RECORDED: "contextvars.ContextVar[Optional[List[Path]]]" = contextvars.ContextVar("shrs_outputs", default=None)


@contextlib.contextmanager
def recording_outputs() -> Iterator[List[Path]]:
    """Collect the path of every output :func:`atomic_path` completes inside the block.

    The CLI uses it so that a command stopped by Ctrl-C or SIGTERM can remove what it
    had already written and say so: a command is then all or nothing, and rerunning it
    does not trip over its own earlier output.
    """
    written: List[Path] = []
    token = _RECORDED.set(written)
    try:
        yield written
    finally:
        _RECORDED.reset(token)


@contextlib.contextmanager
def atomic_path(path: PathLike, force: bool = False, protect: tuple = (), durable: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success fsync it and rename it over ``path``.

    A run killed at any moment leaves either the old file or the complete new one. On an
    error the temporary file is removed and ``path`` is untouched. What may be replaced is
    decided by :func:`output_target` (regular files only; symbolic links written through).

    Parameters
    ----------
    path : str or os.PathLike
        The final output path.
    force : bool, default False
        Replace an existing file. Without it an existing output is refused.
    protect : tuple of paths
        Inputs that must never be overwritten, whatever ``force`` says.
    durable : bool, default True
        fsync the file before the rename and its folder after. ``False`` keeps the rename
        atomic for a killed process (the kernel still holds the data) but not across a
        power cut, until a :class:`SyncBarrier` (or the kernel) has flushed it: the batch
        uses it with a barrier every few seconds and checksums verified on resume.
    """
    target = output_target(path, force=force, protect=protect)
    directory = check_output_folder(target)
    tmp = None
    try:
        # Ctrl-C or SIGTERM between creating the temporary file and knowing its name would
        # leave it behind; held, they arrive once ``tmp`` is set, inside this try.
        with _signals_held():
            fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".tmp{target.suffix}", dir=directory)
            os.close(fd)
            tmp = Path(tmp_name)
        yield tmp
        # mkstemp made the file 0600; give it the mode the target would have had.
        os.chmod(tmp, _output_mode(target))
        if durable:
            with open(tmp, "rb+") as handle:
                os.fsync(handle.fileno())
        os.replace(tmp, target)
        if durable:
            _fsync_directory(directory)
    except BaseException:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        raise
    written = _RECORDED.get()
    if written is not None:
        written.append(Path(path))


_HELD = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM") if hasattr(signal, name))


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM for this thread while the block runs (where the platform can)."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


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


class SyncBarrier:
    """Makes the files written with ``atomic_path(..., durable=False)`` durable, in one go.

    One ``syncfs`` of the output's file system (Linux) costs about what one ``fsync`` does,
    where the batch used to pay six per mesh (three files and their three folders). Where
    ``syncfs`` is missing, each recorded file and folder is fsynced instead.
    """

    def __init__(self, folder: PathLike):
        self.folder = Path(folder)
        self.pending: List[Path] = []
        self._syncfs = _syncfs_function()

    def written(self, path: PathLike) -> None:
        """Record a file written without its fsync."""
        self.pending.append(Path(path))

    def sync(self) -> None:
        """Flush every file recorded since the last call (and the folders naming them)."""
        if not self.pending:
            return
        if self._syncfs is not None:
            with contextlib.suppress(OSError):
                fd = os.open(self.folder, os.O_RDONLY)
                try:
                    if self._syncfs(fd) == 0:
                        self.pending = []
                        return
                finally:
                    os.close(fd)
        for path in self.pending:
            with contextlib.suppress(OSError):
                fd = os.open(path, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        for folder in {p.parent for p in self.pending}:
            _fsync_directory(folder)
        self.pending = []


def _syncfs_function():
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        function = ctypes.CDLL(None, use_errno=True).syncfs
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int]
    return function


def save_mesh(mesh, path: PathLike, force: bool = False, protect: tuple = ()) -> Path:
    """Write a mesh atomically; the extension picks the format (PLY, OBJ, OFF, STL, GLB, glTF).

    A ``.gltf`` output carries its buffers inside (base64), so it is one file like the others.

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
    return write_mesh_file(mesh, path, force, protect)


def write_mesh_file(mesh, path: PathLike, force: bool = False, protect: tuple = (), durable: bool = True) -> Path:
    """:func:`save_mesh`; ``durable=False`` leaves the fsync to a :class:`SyncBarrier`."""
    target = Path(path)
    suffix = target.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshFileError(f"{target}: unknown mesh file type {suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    # A .gltf file refers to its buffers by name, and trimesh writes them as gltf_buffer_N.bin
    # beside it: every mesh of a batch would overwrite the last one's, outside any atomic or
    # no-overwrite rule. Embedded (base64) buffers keep the output one file.
    options = {"embed_buffers": True} if suffix == ".gltf" else {}
    from ._plain_mesh import PlainMesh

    if isinstance(mesh, PlainMesh):
        data = None
        if suffix == ".ply":
            with contextlib.suppress(ValueError):  # an attribute it cannot write: trimesh can
                data = mesh.ply_bytes()
        if data is not None:
            with atomic_path(target, force=force, protect=protect, durable=durable) as tmp:
                tmp.write_bytes(data)
            return target
        mesh = mesh.to_trimesh()
    with atomic_path(target, force=force, protect=protect, durable=durable) as tmp:
        mesh.export(str(tmp), file_type=suffix[1:], **options)
    return target
