"""The batch's engine: one input's work (:func:`_compute`) and the ordered, bounded streaming
loop (:func:`_stream`) that runs it in this process, on a local process pool or on any
``concurrent.futures`` executor (Dask included). :mod:`shrs.batch` builds :func:`~shrs.fit_many`
on it and :mod:`shrs._batch_files` the ``shrs batch`` command.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import signal
import sys
import threading
import time
import traceback
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Tuple

import numpy as np

from ._args import check_centre, check_fit_options, check_lmax, check_sphere_args, check_subdivisions, parse_sphere_spec
from ._fit import SHFit, fit
from ._io import load, load_plain
from ._plain_mesh import PlainMesh, is_trimesh
from .errors import ParameterError, ShrsError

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
    # The batch command writes its meshes itself and never needs trimesh for PLY;
    # fit_many hands its meshes to the caller, as trimesh.Trimesh.
    plain = params.get("plain", False)
    start = time.perf_counter()
    result = BatchResult(index=index, source=_label(index, item), status="failed")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if isinstance(item, (str, os.PathLike)):
                mesh = load_plain(item) if plain else load(item)
            else:
                mesh = item
            if isinstance(mesh, PlainMesh) or is_trimesh(mesh):
                result.n_vertices, result.n_faces = len(mesh.vertices), len(mesh.faces)
            elif np.ndim(mesh) >= 1:  # else fit says what it is not (42 is no point set)
                result.n_vertices, result.n_faces = len(mesh), 0
            shfit = fit(mesh, params["lmax"], params["nu"], **params["fit_options"])
            result.fit = shfit
            if params["inpaint"]:
                # The same path as shrs.inpaint's default: the input kept, each hole patched
                # with settings chosen for its holes (the batch's lmax and nu are the fit's,
                # and a rule such as loo never sees a hole).
                from ._inpaint import _patch, inpaint

                result.mesh = _patch(mesh, None, None, None, None, {}) if plain else inpaint(mesh)
            elif params["remesh"] is not None:
                spec = dict(params["remesh"])
                sphere = spec.pop("sphere")
                if plain and not shfit.is_cartesian:
                    result.mesh = shfit._plain_remesh(sphere, **spec)
                else:
                    result.mesh = shfit.remesh(sphere, **spec)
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
    # A task whose outcome is not a BatchResult (the batch command's rows) says how to report one.
    as_outcome = getattr(task, "outcome_of_lost", None)
    return as_outcome(result, item, params) if as_outcome is not None else result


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
