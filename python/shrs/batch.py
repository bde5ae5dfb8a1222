"""Many meshes at once: streamed fits on local processes or any ``concurrent.futures`` executor.

Two entry points share one ordered, bounded streaming loop (:func:`_stream`):

- :func:`fit_many` yields one :class:`BatchResult` per input, in input order, holding the
  :class:`~shrs.SHFit` (and the remesh, if asked for) in memory;
- :func:`run_batch` (the ``shrs batch`` command) writes every result to an output folder
  instead (fit ``.npz``, remeshed mesh, a JSON sidecar per input, a results table and an
  aicsshparam-compatible coefficients table) and can resume an interrupted run.

At most ``window`` inputs are in flight or waiting to be yielded at any time, so memory stays
bounded however many meshes there are. The work runs wherever the executor puts it: in this
process (the Rust core then uses every core with the GIL released), in a local process
pool (``workers=N``, one Rust thread per worker by default), or on a Dask cluster
(``executor=client`` or ``client.get_executor()``).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import glob
import hashlib
import json
import math
import os
import signal
import sys
import threading
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np

from ._args import check_centre, check_fit_options, check_lmax, check_sphere_args, check_subdivisions, parse_sphere_spec
from ._fit import SHFit, fit
from ._io import MESH_SUFFIXES, PathLike, atomic_path, load, save_mesh
from .errors import BatchError, ParameterError, ShrsError

__all__ = ["BatchResult", "BatchSummary", "fit_many", "run_batch", "expand_inputs", "aics_columns",
           "coefficient_columns", "to_aics_row", "from_aics_row"]

#: Bump when the outputs of a batch change meaning, so older sidecars stop counting as done.
#: 2: rows gained nu_rule, method and method_reason; nu may be a rule; spherical-map coefficients.
_BATCH_FORMAT = 2
_SIDECAR_DIR = ".shrs-batch"
#: The options of :func:`shrs.fit` a batch accepts, with its defaults: every option of
#: :func:`shrs.fit` but ``nu`` (an argument of its own). star_check differs: a batch records
#: the star-shapedness figure instead of warning about every mesh. ``weights`` takes None or
#: "area" only: a per-vertex array fits one mesh, not a batch.
_FIT_DEFAULTS = {"regulariser": "laplace-beltrami", "centre": "centroid", "weights": None, "star_check": "ignore",
                 "method": "radial", "solver": "auto"}


# ---------------------------------------------------------------------------------------
# one result


@dataclass
class BatchResult:
    """The outcome of one input of a batch.

    Attributes
    ----------
    index : int
        Position of the input in the batch.
    source : str
        The input's path, or a label such as ``"<array 3>"`` for in-memory input.
    status : {"ok", "failed"}
    fit : SHFit or None
        The fit (``None`` when it failed, or in :func:`run_batch`, which writes it to disk).
    mesh : trimesh.Trimesh or None
        The remeshed or inpainted surface, if one was asked for.
    error : str
        The error message ("" when ok).
    error_type : str
        The exception class name ("" when ok).
    warnings : list of str
        Warnings raised while fitting (for example :class:`~shrs.StarShapeWarning`).
    n_vertices, n_faces : int
        Size of the input mesh (-1 when it could not be read).
    seconds : float
        Wall time spent on this input, loading included.
    """

    index: int
    source: str
    status: str
    fit: Optional[SHFit] = None
    mesh: Any = None
    error: str = ""
    error_type: str = ""
    warnings: List[str] = field(default_factory=list)
    n_vertices: int = -1
    n_faces: int = -1
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the input was fitted."""
        return self.status == "ok"


def _label(index: int, item: Any) -> str:
    if isinstance(item, (str, os.PathLike)):
        return str(item)
    metadata = getattr(item, "metadata", None)
    if isinstance(metadata, dict) and metadata.get("file_path"):
        return str(metadata["file_path"])
    return f"<{type(item).__name__} {index}>"


def _fit_params(lmax: Any, nu: Any, remesh: Any, inpaint: bool, fit_options: Dict[str, Any]) -> Dict[str, Any]:
    """Check everything before any work is sent anywhere, so a bad parameter fails once, not N times."""
    unknown = set(fit_options) - set(_FIT_DEFAULTS)
    if unknown:
        raise ParameterError(f"unknown fit option(s) {', '.join(sorted(unknown))}; use {', '.join(_FIT_DEFAULTS)}")
    # Every option spelled out, so equal settings give equal resume keys however they were passed.
    fit_options = {**_FIT_DEFAULTS, **fit_options}
    if not (fit_options["weights"] is None or isinstance(fit_options["weights"], str)):
        raise ParameterError("per-vertex weight arrays cannot be shared by a batch; use None or \"area\"")
    lmax = check_lmax(lmax)
    nu_value, nu_rule, _ = check_fit_options(nu, fit_options["regulariser"], fit_options["solver"],
                                             fit_options["star_check"], fit_options["method"], lmax)
    centre = check_centre(fit_options["centre"])
    fit_options["centre"] = centre if isinstance(centre, str) else centre.tolist()
    return {
        "lmax": lmax,
        "nu": nu_value if nu_rule is None else nu_rule,
        "remesh": _remesh_spec(remesh),
        "inpaint": bool(inpaint),
        "fit_options": fit_options,
    }


def _remesh_spec(remesh: Any) -> Optional[Dict[str, Any]]:
    """``None``, an icosphere level, ``"icosphere:S"``, ``"uv:AxB"`` or a dict of :meth:`SHFit.remesh`
    arguments, checked here as the remesh would check them (so a bad size fails once, before any fit)."""
    if remesh is None or remesh is False:
        return None
    if isinstance(remesh, bool):
        return {"sphere": "icosphere", "subdivisions": 4}
    if isinstance(remesh, int):
        return {"sphere": "icosphere", "subdivisions": check_subdivisions(remesh)}
    if isinstance(remesh, str):
        try:
            return parse_sphere_spec(remesh)
        except ParameterError as exc:
            raise ParameterError(f"remesh {exc}") from None
    if isinstance(remesh, dict):
        unknown = set(remesh) - {"sphere", "subdivisions", "n_lat", "n_lon"}
        if unknown:
            raise ParameterError(f"remesh: unknown argument(s) {', '.join(sorted(map(str, unknown)))}; "
                                 "use sphere, subdivisions, n_lat, n_lon")
        return check_sphere_args(remesh.get("sphere", "icosphere"), remesh.get("subdivisions"),
                                 remesh.get("n_lat"), remesh.get("n_lon"))
    raise ParameterError(f"remesh must be None, an icosphere level, a spec string or a dict, got {remesh!r}")


def _compute(index: int, item: Any, params: Dict[str, Any]) -> BatchResult:
    """Load, fit and remesh one input; never raises for a bad input, records it instead."""
    import trimesh

    start = time.perf_counter()
    result = BatchResult(index=index, source=_label(index, item), status="failed")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            mesh = load(item) if isinstance(item, (str, os.PathLike)) else item
            if isinstance(mesh, trimesh.Trimesh):
                result.n_vertices, result.n_faces = len(mesh.vertices), len(mesh.faces)
            elif np.ndim(mesh) >= 1:  # else fit says what it is not (42 is no point set)
                result.n_vertices, result.n_faces = len(mesh), 0
            shfit = fit(mesh, params["lmax"], params["nu"], **params["fit_options"])
            result.fit = shfit
            if params["inpaint"]:
                # The same path as shrs.inpaint's default: the input kept, each hole patched
                # with settings chosen for its holes (the batch's lmax and nu are the fit's,
                # and a rule such as loo never sees a hole).
                from ._inpaint import inpaint

                result.mesh = inpaint(mesh)
            elif params["remesh"] is not None:
                spec = dict(params["remesh"])
                result.mesh = shfit.remesh(spec.pop("sphere"), **spec)
            result.status = "ok"
        except ShrsError as exc:
            result.error, result.error_type = str(exc), type(exc).__name__
        except (OSError, ValueError, MemoryError) as exc:
            result.error, result.error_type = f"{type(exc).__name__}: {exc}", type(exc).__name__
        except Exception as exc:  # a bug, but one input must not sink the batch
            last = traceback.extract_tb(exc.__traceback__)[-1]
            result.error = f"internal error ({type(exc).__name__}: {exc}) at {last.filename}:{last.lineno}"
            result.error_type = "InternalError"
    result.warnings = [str(w.message) for w in caught]
    result.seconds = time.perf_counter() - start
    return result


# ---------------------------------------------------------------------------------------
# the streaming loop


def _stop_on_sigterm(signum, frame) -> None:
    raise KeyboardInterrupt("terminated (SIGTERM)")


#: The signal Linux sends a worker when its parent dies (prctl PR_SET_PDEATHSIG). Not
#: SIGTERM: Linux sends it when the parent *thread* that started the worker ends, which can
#: happen with the parent alive, so the handler checks the parent before stopping.
_PARENT_DEATH_SIGNAL = getattr(signal, "SIGUSR1", None)
#: Seconds between the watchdog's looks at the parent, and the grace a stopping worker gets
#: to remove its temporary files before it exits regardless.
_WATCH_SECONDS, _GRACE_SECONDS = 0.5, 5.0


def _parent_gone(parent: int) -> bool:
    return os.getppid() != parent


def _stop_when_parent_died(parent: int):
    def handler(signum, frame) -> None:
        if _parent_gone(parent):
            raise KeyboardInterrupt("the batch's parent process died")

    return handler


def _watch_parent(parent: int) -> None:
    """Exit once the parent is gone (its pid is no longer ours to report to).

    The portable half of "workers die with their parent": a worker blocked on the pool's
    queue would otherwise wait for work forever after ``kill -9`` of the batch. It first
    signals its own main thread, so a running fit stops like Ctrl-C and removes its
    temporary file, then exits after a grace period.
    """
    while not _parent_gone(parent):
        time.sleep(_WATCH_SECONDS)
    with contextlib.suppress(Exception):
        os.kill(os.getpid(), _PARENT_DEATH_SIGNAL or signal.SIGTERM)
    time.sleep(_GRACE_SECONDS)
    os._exit(1)


def _die_with_parent(parent: int) -> None:
    if _PARENT_DEATH_SIGNAL is not None:
        signal.signal(_PARENT_DEATH_SIGNAL, _stop_when_parent_died(parent))
        if sys.platform.startswith("linux"):
            with contextlib.suppress(Exception):  # no libc, or a sandbox refusing prctl: the watchdog remains
                import ctypes

                libc = ctypes.CDLL(None, use_errno=True)
                pr_set_pdeathsig = 1
                libc.prctl(pr_set_pdeathsig, int(_PARENT_DEATH_SIGNAL), 0, 0, 0)
    threading.Thread(target=_watch_parent, args=(parent,), name="shrs-parent-watchdog", daemon=True).start()
    if _parent_gone(parent):  # died before prctl took effect
        os.kill(os.getpid(), _PARENT_DEATH_SIGNAL or signal.SIGTERM)


def _init_worker(threads: int, parent: Optional[int] = None) -> None:
    from . import _core

    _core.set_num_threads(threads)
    # A scheduler at its time limit sends SIGTERM to every process of the job: stopping
    # like Ctrl-C lets the task's atomic writes remove their temporary files (the Rust
    # core polls for signals between blocks, so a long fit stops too).
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    if parent is not None:
        _die_with_parent(parent)


def _resolve_executor(executor: Any, workers: Optional[int]) -> Tuple[Optional[concurrent.futures.Executor], bool, int]:
    """(executor or None for in-process, whether we own it and must shut it down, parallel slots)."""
    if executor is not None:
        if workers is not None:
            raise ParameterError("pass either executor or workers, not both")
        if isinstance(executor, concurrent.futures.Executor):
            slots = getattr(executor, "_max_workers", None)
            if slots is None and hasattr(executor, "_client"):  # dask's ClientExecutor
                slots = _dask_slots(executor._client)
            return executor, False, int(slots or os.cpu_count() or 1)
        get_executor = getattr(executor, "get_executor", None)
        if callable(get_executor):  # a dask.distributed.Client, used without importing dask
            return get_executor(), False, _dask_slots(executor)
        raise ParameterError(
            f"executor must be a concurrent.futures.Executor or a dask.distributed.Client, got {type(executor).__name__}"
        )
    if workers is None or workers == 1:
        return None, False, 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ParameterError(f"workers must be an integer >= 0 (0: one per core), got {workers!r}")
    cores = os.cpu_count() or 1
    workers = workers or cores
    import multiprocessing

    # "spawn", never fork: a forked child inherits the parent's Rust thread pool as dead state.
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(max(1, cores // workers), os.getpid()),
    )
    return pool, True, workers


def _dask_slots(client: Any) -> int:
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:
        return os.cpu_count() or 1


def _stream(items: Iterable[Any], task: Callable, params: Dict[str, Any], executor: Any, workers: Optional[int],
            window: Optional[int]) -> Iterator[Any]:
    """``task(i, item, params)`` for every item, yielded in input order with at most ``window`` held."""
    pool, owned, slots = _resolve_executor(executor, workers)
    if pool is None:
        for index, item in enumerate(items):
            yield task(index, item, params)
        return
    window = max(1, int(window) if window else 2 * slots)
    iterator = enumerate(items)
    pending: Dict[int, Tuple[Any, concurrent.futures.Future]] = {}
    next_index = 0
    exhausted = False
    try:
        while True:
            while not exhausted and len(pending) < window:
                try:
                    index, item = next(iterator)
                except StopIteration:
                    exhausted = True
                    break
                try:
                    pending[index] = (item, pool.submit(task, index, item, params))
                except Exception as exc:  # e.g. an unpicklable input
                    pending[index] = (item, _failed_future(exc))
            if next_index not in pending:
                break
            item, future = pending.pop(next_index)
            try:
                outcome = future.result()
            except Exception as exc:  # the executor lost the task (a worker died, pickling, ...)
                outcome = _lost(task, next_index, item, params, exc)
            next_index += 1
            yield outcome
    finally:
        for _, future in pending.values():
            future.cancel()
        if owned:
            pool.shutdown(wait=True, cancel_futures=True)


def _failed_future(exc: BaseException) -> concurrent.futures.Future:
    future: concurrent.futures.Future = concurrent.futures.Future()
    future.set_exception(exc)
    return future


def _lost(task: Callable, index: int, item: Any, params: Dict[str, Any], exc: BaseException) -> Any:
    message = f"the executor could not run this input ({type(exc).__name__}: {exc})"
    result = BatchResult(index=index, source=_label(index, item), status="failed", error=message,
                         error_type=type(exc).__name__)
    if task is _file_task:
        return _row_of(result, item, params, coefficients=None, resumed=False)
    return result


class _Progress:
    """tqdm on a terminal (rate and ETA), a callable of the caller's, or nothing."""

    def __init__(self, progress: Any, total: Optional[int], description: str):
        self.callback: Optional[Callable] = progress if callable(progress) else None
        self.bar = None
        self.done = 0
        self.failed = 0
        self.total = total
        if progress is True and sys.stderr.isatty():
            try:
                from tqdm.auto import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, desc=description, unit="mesh", dynamic_ncols=True)

    def update(self, result: Any, ok: bool) -> None:
        self.done += 1
        self.failed += not ok
        if self.bar is not None:
            self.bar.update(1)
            if self.failed:
                self.bar.set_postfix(failed=self.failed, refresh=False)
        if self.callback is not None:
            self.callback(result, self.done, self.total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _length(items: Any) -> Optional[int]:
    try:
        return len(items)
    except TypeError:
        return None


def fit_many(
    meshes: Iterable[Any],
    lmax: int,
    nu: Union[float, str] = 0.0,
    *,
    method: str = "radial",
    remesh: Any = None,
    inpaint: bool = False,
    executor: Any = None,
    workers: Optional[int] = None,
    window: Optional[int] = None,
    progress: Any = True,
    **fit_options: Any,
) -> Iterator[BatchResult]:
    """Fit many meshes, yielding one :class:`BatchResult` per input in input order.

    A lazy generator: inputs are read from ``meshes`` only as slots free up, and at most
    ``window`` results are held, so a generator of 100,000 paths runs in bounded memory as
    long as the caller does not keep the results.

    Parameters
    ----------
    meshes : iterable of (str, os.PathLike, trimesh.Trimesh or (n, 3) array_like of float)
        Mesh files, meshes, or point sets. Paths are loaded where the work runs, so with a
        process pool or a cluster only the path travels.
    lmax : int
        Highest degree.
    nu : float or {"loo", "gcv", "lcurve"}, default 0.0
        Regularisation weight ``ν >= 0``, or a rule that chooses ν for each mesh (as in
        :func:`shrs.fit`; ``"loo"`` is the recommended one). The ν used is
        ``result.fit.nu`` and the rule ``result.fit.nu_rule``.
    method : {"radial", "spherical-map", "auto"}, default "radial"
        As in :func:`shrs.fit`: the radial fit, x, y and z over a spherical map (meshes that
        are not star-shaped), or ``"auto"`` to choose per mesh. ``result.fit.method`` and
        ``result.fit.method_reason`` record the choice; a spherical-map fit has
        ``(k, 3)`` coefficients.
    remesh : None, int, str or dict, optional
        Also evaluate each fit on a sphere mesh: an icosphere level, ``"icosphere:S"``,
        ``"uv:NLATxNLON"``, or a dict of :meth:`SHFit.remesh` arguments.
    inpaint : bool, default False
        Also fill each mesh's holes as :func:`shrs.inpaint` does by default: the input kept,
        patches with settings chosen on synthetic holes (independent of ``lmax`` and ``nu``).
    executor : concurrent.futures.Executor or dask.distributed.Client, optional
        Where to run the fits. A Dask ``Client`` is used through ``client.get_executor()``.
        The executor is not shut down.
    workers : int, optional
        Without ``executor``: ``None`` or 1 fits in this process, each fit using all Rust
        threads; ``N > 1`` starts a pool of N processes (0: one per core), each with
        ``cores // N`` Rust threads.
    window : int, optional
        Inputs in flight at once (default twice the parallel slots).
    progress : bool or callable, default True
        ``True`` shows a tqdm bar with rate and ETA when stderr is a terminal; a callable
        is called as ``progress(result, done, total)`` after each input.
    **fit_options
        Passed to :func:`shrs.fit`: ``regulariser``, ``centre``, ``weights`` (None or
        ``"area"``; a per-vertex array fits one mesh, not a batch, and is refused),
        ``solver``, and ``star_check``, default ``"ignore"``: the star-shapedness figure is
        in every radial fit as ``radial_fold_area_fraction``.

    Yields
    ------
    BatchResult
        ``status == "failed"`` with the error message for inputs that could not be fitted;
        the batch goes on.

    Raises
    ------
    ParameterError
        For a bad parameter, before any work starts.
    """
    params = _fit_params(lmax, nu, remesh, inpaint, dict(fit_options, method=method))
    total = _length(meshes)
    return _fit_many(meshes, params, executor, workers, window, progress, total)


def _fit_many(meshes, params, executor, workers, window, progress, total) -> Iterator[BatchResult]:
    bar = _Progress(progress, total, "shrs fit")
    try:
        for result in _stream(meshes, _compute, params, executor, workers, window):
            bar.update(result, result.ok)
            yield result
    finally:
        bar.close()


# ---------------------------------------------------------------------------------------
# coefficients in aicsshparam's layout


def aics_columns(lmax: int) -> List[str]:
    """aicsshparam's coefficient column names, in its order, for degree ``lmax``.

    ``shcoeffs_L{l}M{m}C`` for every ``l, m`` in ``0..lmax`` (``m > l`` included; always 0),
    then the same with ``S``: exactly the keys of ``aicsshparam.shparam.get_shcoeffs``.

    Parameters
    ----------
    lmax : int

    Returns
    -------
    list of str
        ``2·(lmax + 1)²`` names.
    """
    return [f"shcoeffs_L{l}M{m}{part}" for part in "CS" for l in range(lmax + 1) for m in range(lmax + 1)]


def to_aics_row(coefficients: Any, lmax: int) -> np.ndarray:
    """Our coefficients as one aicsshparam row (values for :func:`aics_columns`).

    aicsshparam expands ``r`` with pyshtools' defaults (4π-normalised real harmonics,
    no Condon–Shortley phase) in the longitude ``λ = φ + π``. So for ``m >= 0``:
    ``C_lm = (−1)^m · c_m · x[l² + l + m] / √(4π)`` and, for ``m >= 1``,
    ``S_lm = (−1)^m · x[l² + l − m] / √(4π)`` (see docs/usage.md).

    Parameters
    ----------
    coefficients : (k,) array_like of float
        Our orthonormal coefficients, ``k = (lmax + 1)²``.
    lmax : int

    Returns
    -------
    (2·(lmax + 1)²,) float ndarray
    """
    x = np.asarray(coefficients, dtype=np.float64)
    if x.shape != ((lmax + 1) ** 2,):
        raise ParameterError(f"coefficients must have shape ({(lmax + 1) ** 2},), got {x.shape}")
    cilm = np.zeros((2, lmax + 1, lmax + 1))
    for l in range(lmax + 1):
        base = l * l + l
        m = np.arange(l + 1)
        sign = (-1.0) ** m
        cilm[0, l, : l + 1] = sign * x[base + m]
        cilm[1, l, 1 : l + 1] = sign[1:] * x[base - m[1:]]
    return (cilm / math.sqrt(4 * math.pi)).ravel()


def from_aics_row(values: Any, lmax: int) -> np.ndarray:
    """Inverse of :func:`to_aics_row`: one aicsshparam row back to our coefficients.

    Parameters
    ----------
    values : (2·(lmax + 1)²,) array_like of float
        Values in :func:`aics_columns` order (``m > l`` entries are ignored).
    lmax : int

    Returns
    -------
    ((lmax + 1)²,) float ndarray
        Orthonormal coefficients, index ``l² + l + m``.
    """
    cilm = np.asarray(values, dtype=np.float64).reshape(2, lmax + 1, lmax + 1) * math.sqrt(4 * math.pi)
    x = np.zeros((lmax + 1) ** 2)
    for l in range(lmax + 1):
        base = l * l + l
        m = np.arange(l + 1)
        sign = (-1.0) ** m
        x[base + m] = sign * cilm[0, l, : l + 1]
        x[base - m[1:]] = sign[1:] * cilm[1, l, 1 : l + 1]
    return x


# ---------------------------------------------------------------------------------------
# the batch command: files in, a folder of outputs out, resumable


@dataclass
class BatchSummary:
    """What :func:`run_batch` did.

    Attributes
    ----------
    total, fitted, resumed, failed : int
        Inputs seen; fitted in this run; skipped because complete, up-to-date outputs
        existed; failed.
    results_table, coefficients_table : pathlib.Path
        The two tables written.
    seconds : float
        Wall time of the whole run.
    failures : list of (str, str)
        ``(path, error)`` of every failed input (the first 1,000).
    earlier : int
        Rows of inputs of earlier runs into the same folder, which this run did not name,
        kept in the tables after this run's rows.
    """

    total: int
    fitted: int
    resumed: int
    failed: int
    results_table: Path
    coefficients_table: Path
    seconds: float
    failures: List[Tuple[str, str]]
    earlier: int = 0

    @property
    def rate(self) -> float:
        """Inputs per second over the whole run."""
        return self.total / self.seconds if self.seconds > 0 else float("nan")


def expand_inputs(inputs: Iterable[PathLike], exclude: Optional[PathLike] = None) -> Iterator[Path]:
    """Mesh paths from files, folders and glob patterns, in a stable order.

    Files are taken as given (an unknown extension then fails in the batch, visibly);
    folders contribute their mesh files (recursively, sorted); patterns are expanded with
    ``**`` support. A name that matches nothing is yielded as is, so it fails visibly.
    Duplicates (the same file once symbolic links are resolved) are dropped, keeping the
    first. Nothing inside ``exclude`` is taken, however it was named.

    Parameters
    ----------
    inputs : iterable of str or os.PathLike
    exclude : str or os.PathLike, optional
        A folder whose contents are never inputs: :func:`run_batch` passes its output
        folder, so an ``--out`` inside an input folder does not feed the batch its own outputs.

    Yields
    ------
    pathlib.Path
    """
    seen = set()
    skip = None if exclude is None else os.path.normcase(os.path.realpath(exclude))

    def once(path: Path):
        # realpath: symbolic links to one file (or through a linked folder) are one input.
        key = os.path.normcase(os.path.realpath(path))
        if skip is not None and (key == skip or key.startswith(skip.rstrip(os.sep) + os.sep)):
            return  # the batch's own outputs (an --out inside an input folder) are never inputs
        if key not in seen:
            seen.add(key)
            yield path

    for entry in inputs:
        path = Path(entry)
        if path.is_dir():
            found = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES
                           and not any(part.startswith(".") for part in p.relative_to(path).parts))
            for p in found:
                yield from once(p)
        elif path.exists() or not glob.has_magic(str(entry)):
            yield from once(path)
        else:
            matches = sorted(glob.glob(str(entry), recursive=True))
            if not matches:
                yield from once(path)
            for match in matches:
                p = Path(match)
                if p.is_dir():
                    continue
                yield from once(p)


def _output_name(path: Path) -> str:
    """A file-name stem unique to the input: its name plus a short hash of its absolute path.

    The hash keeps ``a/mesh.obj`` and ``b/mesh.obj`` apart and is stable across runs, which
    resuming needs.
    """
    # fsencode: a name that is not valid UTF-8 (bytes kept as surrogates) hashes by its bytes.
    digest = hashlib.sha256(os.fsencode(os.path.abspath(path))).hexdigest()[:8]
    stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in path.name)
    return f"{stem}-{digest}"


def _file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _run_key(params: Dict[str, Any]) -> str:
    """The parameters that decide the outputs, canonically serialised."""
    from . import __version__

    return json.dumps({"format": _BATCH_FORMAT, "shrs": __version__, "lmax": params["lmax"], "nu": params["nu"],
                       "remesh": params["remesh"], "inpaint": params["inpaint"],
                       "fit_options": params["fit_options"], "mesh_format": params["mesh_format"]},
                      sort_keys=True, default=str)


def _outputs(job: Dict[str, Any], params: Dict[str, Any]) -> Dict[str, Path]:
    out = Path(params["outdir"])
    paths = {"fit": out / "fits" / f"{job['name']}.npz", "sidecar": out / _SIDECAR_DIR / f"{job['name']}.json"}
    if params["remesh"] is not None or params["inpaint"]:
        paths["mesh"] = out / "meshes" / f"{job['name']}.{params['mesh_format']}"
    return paths


def _read_sidecar(path: Path) -> Tuple[Optional[Dict[str, Any]], str]:
    """(the sidecar, "") when it is well formed; (None, why) when it is damaged; (None, "") when absent.

    A damaged resume record (cut short, hand-edited, JSON ``null`` or a list, a row missing
    columns) only means "fit this input again": it must never stop the batch.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, ""
    except (OSError, ValueError) as exc:
        return None, f"cannot read {path.name} ({type(exc).__name__})"
    try:
        sidecar = json.loads(text)
    except ValueError:
        return None, f"{path.name} is not valid JSON"
    if not isinstance(sidecar, dict):
        kind = {type(None): "null", list: "list", str: "string", bool: "boolean"}.get(type(sidecar), "number")
        return None, f"{path.name} holds a JSON {kind}, not a record"
    row, sizes = sidecar.get("row"), sidecar.get("sizes")
    if not (isinstance(sidecar.get("key"), str) and isinstance(row, dict) and isinstance(sizes, dict)):
        return None, f"{path.name} lacks its key, row or sizes"
    missing = [c for c in RESULT_COLUMNS if c not in row]
    if missing:
        return None, f"{path.name}'s row lacks {', '.join(missing[:3])}"
    return sidecar, ""


def _intact(sidecar: Dict[str, Any], paths: Dict[str, Path]) -> bool:
    """Whether every output the sidecar recorded is there with its recorded size."""
    sizes = sidecar["sizes"]
    for name, path in paths.items():
        if name == "sidecar":
            continue
        try:
            if path.stat().st_size != sizes.get(name):
                return False
        except OSError:
            return False
    return True


def _recorded_coefficients(sidecar: Dict[str, Any], fit_path: Path, lmax: int) -> Tuple[Optional[np.ndarray], str]:
    """(the coefficients of a recorded fit, "") or (None, why the fit file cannot be reused).

    The file has the recorded size, but a flipped bit (a bad CRC) or a foreign file of that
    size is only found by reading it, which :meth:`SHFit.load` does field by field.
    """
    try:
        recorded = SHFit.load(fit_path)
    except ShrsError as exc:
        return None, str(exc)
    if recorded.lmax != lmax or recorded.method != sidecar["row"].get("method"):
        return None, f"{fit_path.name} does not hold the recorded fit (lmax {recorded.lmax}, {recorded.method})"
    return recorded.coefficients, ""


def _file_task(index: int, job: Dict[str, Any], params: Dict[str, Any]) -> Dict[str, Any]:
    """One input of :func:`run_batch`: skip it if done, else fit it and write its outputs.

    Runs where the executor puts it, so it writes its own outputs (atomically) and returns
    only a table row and the coefficients: a worker never ships a mesh back.
    """
    path = Path(job["path"])
    paths = _outputs(job, params)
    try:
        key = hashlib.sha256((_file_digest(path) + params["run_key"]).encode()).hexdigest()
    except OSError:
        key = None  # unreadable: _compute reports why
    damaged = ""
    if key is not None and not params["force"]:
        sidecar, damaged = _read_sidecar(paths["sidecar"])
        if (sidecar is not None and sidecar["key"] == key and sidecar.get("status") == "ok"
                and sidecar["row"].get("status") == "ok" and _intact(sidecar, paths)):
            coefficients, damaged = _recorded_coefficients(sidecar, paths["fit"], params["lmax"])
            if coefficients is not None:
                return dict(sidecar["row"], resumed=True, coefficients=coefficients)
    result = _compute(index, str(path), params)
    coefficients = None
    if result.ok:
        try:
            result.fit.save(paths["fit"], force=True)
            if result.mesh is not None:
                save_mesh(result.mesh, paths["mesh"], force=True, protect=(path,))
            coefficients = result.fit.coefficients
        except (ShrsError, OSError) as exc:
            result.status, result.error, result.error_type = "failed", f"cannot write outputs: {exc}", type(exc).__name__
    row = _row_of(result, job, params, coefficients, resumed=False)
    if damaged:
        note = f"resume record damaged ({damaged}); fitted again"
        row["warnings"] = note + (f" | {row['warnings']}" if row["warnings"] else "")
    if key is not None:
        sidecar = {"key": key, "status": row["status"], "row": {k: v for k, v in row.items() if k != "coefficients"},
                   "sizes": {name: p.stat().st_size for name, p in paths.items() if name != "sidecar" and p.exists()}}
        with atomic_path(paths["sidecar"], force=True) as tmp:
            tmp.write_text(json.dumps(sidecar))
    return row


def _row_of(result: BatchResult, job: Dict[str, Any], params: Dict[str, Any], coefficients: Optional[np.ndarray],
            resumed: bool) -> Dict[str, Any]:
    shfit = result.fit
    paths = _outputs(job, params)
    ok = result.ok and coefficients is not None
    rule = isinstance(params["nu"], str)
    return {
        "path": str(job["path"]),
        "name": job["name"],
        "vertices": result.n_vertices,
        "faces": result.n_faces,
        "lmax": params["lmax"],
        # The nu used: the chosen one under a rule (NaN when the input failed before the choice).
        "nu": float(shfit.nu) if ok else (float("nan") if rule else params["nu"]),
        "nu_rule": shfit.nu_rule if ok else (params["nu"] if rule else "fixed"),
        "method": shfit.method if ok else "",
        "method_reason": shfit.method_reason if ok else "",
        "msd": shfit.msd if ok else float("nan"),
        "xsd": shfit.xsd if ok else float("nan"),
        "radial_fold_area_fraction": shfit.radial_fold_area_fraction if ok else float("nan"),
        "seconds": round(result.seconds, 6),
        "status": "ok" if ok else "failed",
        "error": "" if ok else result.error,
        "error_type": "" if ok else result.error_type,
        "warnings": " | ".join(result.warnings),
        "fit_file": str(paths["fit"].relative_to(params["outdir"])) if ok else "",
        "mesh_file": str(paths["mesh"].relative_to(params["outdir"])) if ok and "mesh" in paths else "",
        "resumed": resumed,
        "coefficients": coefficients,
    }


RESULT_COLUMNS = ["path", "name", "vertices", "faces", "lmax", "nu", "nu_rule", "method", "method_reason", "msd",
                  "xsd", "radial_fold_area_fraction", "seconds", "status", "error", "error_type", "warnings",
                  "fit_file", "mesh_file", "resumed"]


def coefficient_columns(lmax: int, method: str = "radial") -> List[str]:
    """The columns of a batch's coefficients table.

    A radial fit's radius series goes into aicsshparam's ``shcoeffs_L{l}M{m}C/S`` columns
    (:func:`aics_columns`). A spherical-map fit has three series, x, y and z over the map
    (coefficients ``(k, 3)``); they are not a radius, so they go into the same layout and
    convention under the prefixes ``x_``, ``y_`` and ``z_`` (``x_shcoeffs_L0M0C``, ...),
    which code selecting ``shcoeffs_*`` columns does not pick up. A row leaves the columns
    of the other kind NaN, and its ``method`` column says which kind it is.

    Parameters
    ----------
    lmax : int
    method : {"radial", "spherical-map", "auto"}, default "radial"
        The batch's method: ``"radial"`` gives ``path`` and the aicsshparam columns only
        (the layout of aicsshparam's tables); ``"spherical-map"`` gives ``path``,
        ``method`` and the x, y, z columns; ``"auto"`` all of them.

    Returns
    -------
    list of str
        ``1 + 2·(lmax + 1)²`` names for ``"radial"``, ``2 + 6·(lmax + 1)²`` for
        ``"spherical-map"``, ``2 + 8·(lmax + 1)²`` for ``"auto"``.
    """
    names = aics_columns(lmax)
    cartesian = [f"{axis}_{name}" for axis in "xyz" for name in names]
    if method == "radial":
        return ["path"] + names
    if method == "spherical-map":
        return ["path", "method"] + cartesian
    return ["path", "method"] + names + cartesian


def _coefficient_row(row: Dict[str, Any], lmax: int, columns: List[str]) -> Dict[str, Any]:
    """One coefficients-table row: the fit's series in its own columns, NaN in the others."""
    names = aics_columns(lmax)
    out: Dict[str, Any] = dict.fromkeys(columns, float("nan"))
    out["path"] = row["path"]
    if "method" in out:
        out["method"] = row["method"]
    x = np.asarray(row["coefficients"], dtype=np.float64)
    if row["method"] == "spherical-map":
        for i, axis in enumerate("xyz"):
            out.update(zip((f"{axis}_{name}" for name in names), to_aics_row(x[:, i], lmax).tolist()))
    else:
        out.update(zip(names, to_aics_row(x, lmax).tolist()))
    return out


class _TableWriter:
    """Rows streamed into a Parquet or CSV file that appears atomically when closed."""

    def __init__(self, path: Path, columns: List[str], fmt: str, types: Dict[str, str], batch_rows: int = 256):
        self.path, self.columns, self.fmt, self.types = path, columns, fmt, types
        self.batch_rows = batch_rows
        self.buffer: List[Dict[str, Any]] = []
        self._context = atomic_path(path, force=True)
        self.tmp = self._context.__enter__()
        if fmt == "csv":
            # surrogateescape: a file name that is not valid UTF-8 is written as its own bytes,
            # and read_table reads it back the same way, so the path column round-trips.
            self.handle = open(self.tmp, "w", newline="", encoding="utf-8", errors="surrogateescape")
            self.csv = csv.writer(self.handle, lineterminator="\n")
            self.csv.writerow(columns)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            self.pa = pa
            self.schema = pa.schema([(c, getattr(pa, types.get(c, "float64"))()) for c in columns])
            self.parquet = pq.ParquetWriter(str(self.tmp), self.schema)

    def write(self, row: Dict[str, Any]) -> None:
        if self.fmt == "csv":
            self.csv.writerow([_csv_cell(row[c]) for c in self.columns])
            return
        self.buffer.append(row)
        if len(self.buffer) >= self.batch_rows:
            self._flush()

    def _flush(self) -> None:
        if self.buffer:
            arrays = {c: [utf8_text(r[c]) for r in self.buffer] for c in self.columns}
            self.parquet.write_table(self.pa.table(arrays, schema=self.schema))
            self.buffer = []

    def close(self, ok: bool = True) -> None:
        try:
            if self.fmt == "csv":
                self.handle.close()
            else:
                self._flush()
                self.parquet.close()
        except BaseException:
            ok = False
            raise
        finally:
            if ok:
                self._context.__exit__(None, None, None)
            else:
                self._context.__exit__(RuntimeError, RuntimeError("aborted"), None)


def utf8_text(value: Any) -> Any:
    """``value`` with the bytes of a file name that is not valid UTF-8 spelled ``\\xNN``.

    Python keeps such bytes as lone surrogates, which UTF-8 text (a Parquet column, the
    terminal) cannot hold. Other values pass through.
    """
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            return value.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    return value


def _csv_cell(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    return value


def table_format(requested: Optional[str] = None) -> str:
    """The table format a batch writes.

    Parameters
    ----------
    requested : {"parquet", "csv"}, optional
        ``None`` picks Parquet when pyarrow is importable, else CSV.

    Returns
    -------
    str
        ``"parquet"`` or ``"csv"``.

    Raises
    ------
    ParameterError
        For another format, or Parquet without pyarrow.
    """
    if requested not in (None, "parquet", "csv"):
        raise ParameterError(f"table format must be parquet or csv, got {requested!r}")
    if requested == "csv":
        return "csv"
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        if requested == "parquet":
            raise ParameterError("Parquet tables need pyarrow: pip install pyarrow, or use csv") from None
        return "csv"
    return "parquet"


def run_batch(
    inputs: Iterable[PathLike],
    outdir: PathLike,
    lmax: int,
    nu: Union[float, str] = 0.0,
    *,
    method: str = "radial",
    remesh: Any = None,
    inpaint: bool = False,
    executor: Any = None,
    workers: Optional[int] = None,
    window: Optional[int] = None,
    progress: Any = True,
    force: bool = False,
    table: Optional[str] = None,
    mesh_format: str = "ply",
    **fit_options: Any,
) -> BatchSummary:
    """Fit every mesh file in ``inputs`` and write the outputs to ``outdir``; resumable.

    For each input ``NAME`` (its file name plus a hash of its path) the folder gets
    ``fits/NAME.npz`` (:meth:`SHFit.load` reads it), ``meshes/NAME.ply`` with ``remesh``
    or ``inpaint``, and ``.shrs-batch/NAME.json``, a sidecar holding a SHA-256 of the input's
    bytes and the parameters. A re-run skips every input whose sidecar matches and whose
    outputs are intact. ``results.parquet`` (or ``.csv``) has one row per input, with the
    ν used (``nu``, ``nu_rule``) and the method (``method``, ``method_reason``);
    ``coefficients.parquet`` (or ``.csv``) has one row per fitted input with the columns
    of :func:`coefficient_columns`: ``path`` and aicsshparam's ``shcoeffs_L{l}M{m}C/S``
    columns (see :func:`to_aics_row`), and with ``method`` other than ``"radial"`` also
    ``method`` and ``x_``/``y_``/``z_``-prefixed columns for spherical-map fits. Both
    tables list the inputs in order, then the rows of inputs that earlier runs into
    ``outdir`` fitted and this run did not name (the tables describe the folder), and are
    replaced atomically at the end. A damaged resume record means that input is fitted
    again. Nothing inside ``outdir`` is taken as an input.

    Parameters
    ----------
    inputs : iterable of str or os.PathLike
        Files, folders and glob patterns (see :func:`expand_inputs`).
    outdir : str or os.PathLike
        Output folder, created if missing.
    lmax, nu, method, remesh, inpaint, executor, workers, window, progress, **fit_options
        As for :func:`fit_many`. With an executor the workers write the outputs, so
        ``outdir`` must be on a file system they share.
    force : bool, default False
        Redo every input, even those with up-to-date outputs.
    table : {"parquet", "csv"}, optional
        Table format; default Parquet when pyarrow is importable, else CSV.
    mesh_format : str, default "ply"
        Extension of remeshed outputs (ply, obj, off, stl, glb, gltf; a gltf file holds its buffers).

    Returns
    -------
    BatchSummary
        Also when inputs failed; :class:`~shrs.errors.BatchError` is for the CLI.
    """
    start = time.perf_counter()
    params = _fit_params(lmax, nu, remesh, inpaint, dict(fit_options, method=method))
    if f".{mesh_format}" not in MESH_SUFFIXES:
        raise ParameterError(f"mesh_format {mesh_format!r}: use one of {', '.join(s[1:] for s in MESH_SUFFIXES)}")
    fmt = table_format(table)
    out = Path(outdir)
    for sub in ("", "fits", _SIDECAR_DIR) + (("meshes",) if params["remesh"] is not None or inpaint else ()):
        (out / sub).mkdir(parents=True, exist_ok=True)
    params.update(outdir=str(out), force=bool(force), mesh_format=mesh_format)
    params["run_key"] = _run_key(params)
    paths = list(expand_inputs(inputs, exclude=out))
    total = len(paths)
    jobs = ({"path": str(p), "name": _output_name(p)} for p in paths)

    suffix = ".parquet" if fmt == "parquet" else ".csv"
    results_path, coefficients_path = out / f"results{suffix}", out / f"coefficients{suffix}"
    types = {"path": "string", "name": "string", "vertices": "int64", "faces": "int64", "lmax": "int64",
             "nu_rule": "string", "method": "string", "method_reason": "string",
             "status": "string", "error": "string", "error_type": "string", "warnings": "string",
             "fit_file": "string", "mesh_file": "string", "resumed": "bool_"}
    columns = coefficient_columns(params["lmax"], params["fit_options"]["method"])
    results = _TableWriter(results_path, RESULT_COLUMNS, fmt, types)
    coefficients = _TableWriter(coefficients_path, columns, fmt, {"path": "string", "method": "string"})
    bar = _Progress(progress, total, "shrs batch")
    counts = {"fitted": 0, "resumed": 0, "failed": 0}
    failures: List[Tuple[str, str]] = []
    seen = 0
    names = set()
    earlier = 0
    ok = False
    try:
        for row in _stream(jobs, _file_task, params, executor, workers, window):
            seen += 1
            names.add(row["name"])
            results.write(row)
            if row["status"] == "ok":
                counts["resumed" if row["resumed"] else "fitted"] += 1
                coefficients.write(_coefficient_row(row, params["lmax"], columns))
            else:
                counts["failed"] += 1
                if len(failures) < 1000:
                    failures.append((row["path"], row["error"]))
            bar.update(row, row["status"] == "ok")
        for row, fitted in _earlier_rows(out, names, params["lmax"], columns):
            earlier += 1
            results.write(row)
            if fitted is not None:
                coefficients.write(_coefficient_row(dict(row, coefficients=fitted), params["lmax"], columns))
        ok = True
    finally:
        bar.close()
        results.close(ok)
        coefficients.close(ok)
    return BatchSummary(total=seen, results_table=results_path, coefficients_table=coefficients_path,
                        seconds=time.perf_counter() - start, failures=failures, earlier=earlier, **counts)


def _earlier_rows(out: Path, names: set, lmax: int, columns: List[str]) -> Iterator[Tuple[Dict[str, Any], Any]]:
    """The rows of inputs that earlier runs into ``out`` fitted and this run did not name.

    The tables describe the whole folder, so a second batch into it (other inputs, say)
    does not lose the first one's rows. Each comes from its sidecar, sorted by path, as
    its run recorded it; with its coefficients when they fit this run's columns (the same
    lmax, and a radial fit or a table with the spherical-map columns), else ``None``.
    A row whose outputs are gone, or whose sidecar is damaged, is left out.
    """
    found = []
    for sidecar_path in sorted((out / _SIDECAR_DIR).glob("*.json")):
        name = sidecar_path.stem
        if name in names:
            continue
        sidecar, _ = _read_sidecar(sidecar_path)
        if sidecar is None:
            continue
        row = {c: sidecar["row"][c] for c in RESULT_COLUMNS}
        outputs = [row["fit_file"], row["mesh_file"]] if row["status"] == "ok" else []
        if not all((out / f).is_file() for f in outputs if f):
            continue
        found.append((str(row["path"]), name, sidecar, row))
    for _, name, sidecar, row in sorted(found, key=lambda item: item[:2]):
        fitted = None
        fits_columns = ("x_shcoeffs_L0M0C" if row["method"] == "spherical-map" else "shcoeffs_L0M0C") in columns
        if row["status"] == "ok" and row["lmax"] == lmax and fits_columns:
            fitted, _ = _recorded_coefficients(sidecar, out / row["fit_file"], lmax)
        yield row, fitted


def read_table(path: PathLike):
    """Read a batch table (Parquet or CSV) into a dict of column name to numpy array.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    dict of str to ndarray
        Numeric columns as float or int arrays, text as object arrays.
    """
    p = Path(path)
    if p.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(str(p))
        return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    with open(p, newline="", encoding="utf-8", errors="surrogateescape") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        columns: List[List[str]] = [[] for _ in header]
        for record in reader:
            for column, value in zip(columns, record):
                column.append(value)
    out = {}
    for name, values in zip(header, columns):
        try:
            out[name] = np.array([int(v) for v in values], dtype=np.int64)
            continue
        except ValueError:
            pass
        try:
            out[name] = np.array([float(v) for v in values], dtype=np.float64)
        except ValueError:
            out[name] = np.array(values, dtype=object)
    return out
