"""shrs: spherical-harmonic surfaces from triangle meshes.

Fit a real spherical-harmonic series to a mesh's radial function, measure the fit,
rebuild and remesh the surface, and close its holes. The numerics run in a Rust core
(``shrs._core``) on every core, with the GIL released.

Conventions: real orthonormal SH, index ``j = l² + l + m``, no Condon–Shortley phase.
"""

from __future__ import annotations

from . import _core
from ._fit import SHFit, fit, icosphere, real_sh, remesh, uv_sphere
from ._inpaint import inpaint, scale_free_nu
from ._spherical_map import SphericalMap, spherical_map
from ._io import load, save_mesh
from ._quality import QualityReport, StarShapedness, quality, star_shapedness
from ._sweep import SweepResult, sweep
from .batch import BatchResult, BatchSummary, fit_many, run_batch
from .demo import demo_mesh, run_demo
from .errors import (
    BatchError,
    InternalError,
    MemoryLimitError,
    MeshError,
    MeshFileError,
    MeshQualityWarning,
    NotStarShapedError,
    OutputExistsError,
    ParameterError,
    ShrsError,
    SolveError,
    StarShapeWarning,
    UnsolvedCellsWarning,
    InpaintWarning,
)

__version__ = "0.1.0"


def set_num_threads(threads: int) -> None:
    """Use ``threads`` worker threads for all shrs work (0: one per core).

    Parameters
    ----------
    threads : int
        Threads of the Rust pool; 0 means one per core.

    The default comes from the ``SHRS_NUM_THREADS`` environment variable, else the core count.
    """
    from ._fit import check_int

    _core.set_num_threads(check_int(threads, "threads", 0, 4096, what=" (0: one per core)"))


def get_num_threads() -> int:
    """The number of worker threads shrs uses.

    Returns
    -------
    int
    """
    return _core.get_num_threads()


def demo(outdir=None, **options):
    """Run the built-in example (see :func:`shrs.demo.run_demo`) and return its report.

    Parameters
    ----------
    outdir : str or os.PathLike, optional
        Output folder (default ``./shrs-demo``).
    **options
        ``lmax``, ``nu``, ``force``, ``quiet``, as for :func:`shrs.demo.run_demo`.

    Returns
    -------
    dict
        The report also written to ``report.json``.
    """
    return run_demo(outdir, **options)


__all__ = [
    "SHFit", "SweepResult", "QualityReport", "StarShapedness", "quality", "star_shapedness", "BatchResult", "BatchSummary", "fit_many", "run_batch", "fit", "remesh", "inpaint", "sweep", "load", "save_mesh",
    "SphericalMap", "spherical_map", "icosphere", "uv_sphere", "real_sh", "demo", "demo_mesh", "set_num_threads", "get_num_threads",
    "ShrsError", "MeshError", "MeshFileError", "NotStarShapedError", "ParameterError", "SolveError",
    "MemoryLimitError", "OutputExistsError", "InternalError", "BatchError", "StarShapeWarning",
    "MeshQualityWarning", "UnsolvedCellsWarning", "InpaintWarning", "scale_free_nu",
]
