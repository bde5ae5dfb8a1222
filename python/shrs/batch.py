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

The machinery lives in three modules this one re-exports: :mod:`shrs._batch_stream` (one
input's work and the streaming loop), :mod:`shrs._batch_files` (the command: outputs,
resume records, durability) and :mod:`shrs._batch_tables` (the tables and aicsshparam's layout).
"""

from __future__ import annotations

from typing import Any, Iterable, Iterator, Optional, Union

from ._batch_files import (  # noqa: F401  (re-exported: shrs.batch's names stay where they were)
    _BATCH_FORMAT,
    _SIDECAR_DIR,
    BatchSummary,
    expand_inputs,
    run_batch,
)
from ._batch_stream import (  # noqa: F401
    _FIT_DEFAULTS,
    BatchResult,
    _compute,
    _fit_params,
    _init_worker,
    _length,
    _Progress,
    _stream,
)
from ._batch_tables import (  # noqa: F401
    RESULT_COLUMNS,
    aics_columns,
    coefficient_columns,
    from_aics_row,
    read_table,
    table_format,
    to_aics_row,
    utf8_text,
)

__all__ = ["BatchResult", "BatchSummary", "fit_many", "run_batch", "expand_inputs", "aics_columns",
           "coefficient_columns", "to_aics_row", "from_aics_row"]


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
