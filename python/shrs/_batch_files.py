"""The ``shrs batch`` command's work: files in, a folder of outputs out, resumable.

Each input's outputs are written atomically (temporary file, rename) and recorded in a JSON
sidecar with their sizes and CRC-32s; a rerun skips an input whose sidecar matches its bytes
and parameters and whose outputs check out. See docs/reliability.md for the fsync policy.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple, Union

import numpy as np

from ._batch_stream import BatchResult, _compute, _fit_params, _Progress, _stream
from ._batch_tables import RESULT_COLUMNS, _coefficient_row, _TableWriter, coefficient_columns, table_format
from ._fit import SHFit
from ._io import MESH_SUFFIXES, PathLike, SyncBarrier, atomic_path, write_mesh_file
from .errors import ParameterError, ShrsError

#: Bump when the outputs of a batch change meaning, so older sidecars stop counting as done.
#: 2: rows gained nu_rule, method and method_reason; nu may be a rule; spherical-map coefficients.
_BATCH_FORMAT = 2
_SIDECAR_DIR = ".shrs-batch"
#: Seconds between durability barriers of an in-process batch: a power cut loses at most
#: the inputs of the last few seconds, which the CRC-32s in their sidecars tell a rerun to redo.
_SYNC_SECONDS = 2.0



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


def _intact(sidecar: Dict[str, Any], paths: Dict[str, Path]) -> Tuple[bool, str]:
    """(whether every recorded output is there with its recorded size and CRC-32, why not).

    The CRC is what makes skipping the per-file fsync safe: after a power cut, a renamed
    output whose data had not reached the disk (empty, or zeros) is found and fitted again.
    The fit file is not summed here: :meth:`SHFit.load` checks its members' own CRCs and
    says what is wrong. Sidecars of earlier versions have no CRCs (their outputs were fsynced).
    """
    sizes, crcs = sidecar["sizes"], sidecar.get("crc32")
    if not isinstance(crcs, (dict, type(None))):
        return False, f"{paths['sidecar'].name}'s crc32 is not a record"
    for name, path in paths.items():
        if name == "sidecar":
            continue
        try:
            if path.stat().st_size != sizes.get(name):
                return False, ""
            if name != "fit" and crcs is not None and _crc32(path) != crcs.get(name):
                return False, f"{path.name} does not match its recorded CRC-32"
        except OSError:
            return False, ""
    return True, ""


def _crc32(path: Path) -> int:
    crc = 0
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            crc = zlib.crc32(block, crc)
    return crc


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
                and sidecar["row"].get("status") == "ok"):
            intact, damaged = _intact(sidecar, paths)
            if intact:
                coefficients, damaged = _recorded_coefficients(sidecar, paths["fit"], params["lmax"])
                if coefficients is not None:
                    return dict(sidecar["row"], resumed=True, coefficients=coefficients)
    result = _compute(index, str(path), params)
    coefficients = None
    durable = params.get("durable", True)
    written: Dict[str, Path] = {}
    if result.ok:
        try:
            written["fit"] = result.fit._save(paths["fit"], force=True, _durable=durable)
            if result.mesh is not None:
                written["mesh"] = write_mesh_file(result.mesh, paths["mesh"], force=True, protect=(path,),
                                                  durable=durable)
            coefficients = result.fit.coefficients
        except (ShrsError, OSError) as exc:
            result.status, result.error, result.error_type = "failed", f"cannot write outputs: {exc}", type(exc).__name__
    row = _row_of(result, job, params, coefficients, resumed=False)
    if damaged:
        note = f"resume record damaged ({damaged}); fitted again"
        row["warnings"] = note + (f" | {row['warnings']}" if row["warnings"] else "")
    if key is not None:
        sidecar = {"key": key, "status": row["status"], "row": {k: v for k, v in row.items() if k != "coefficients"},
                   "sizes": {name: p.stat().st_size for name, p in paths.items() if name != "sidecar" and p.exists()},
                   "crc32": {name: _crc32(p) for name, p in written.items() if name != "fit"}}
        with atomic_path(paths["sidecar"], force=True, durable=durable) as tmp:
            tmp.write_text(json.dumps(sidecar))
        written["sidecar"] = paths["sidecar"]
    if not durable:
        # For run_batch's SyncBarrier; not a table column.
        row["_unsynced"] = [str(p) for p in written.values()]
    return row


def _lost_row(result: BatchResult, job: Dict[str, Any], params: Dict[str, Any]) -> Dict[str, Any]:
    return _row_of(result, job, params, coefficients=None, resumed=False)


_file_task.outcome_of_lost = _lost_row  # type: ignore[attr-defined]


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
    # In this process, outputs are made durable by a barrier every few seconds instead of
    # six fsyncs per input (docs/reliability.md); a worker elsewhere fsyncs its own files.
    params["durable"] = not (executor is None and workers in (None, 1))
    params["plain"] = True
    barrier = SyncBarrier(out)
    synced = time.monotonic()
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
            for written in row.pop("_unsynced", ()):
                barrier.written(written)
            if time.monotonic() - synced >= _SYNC_SECONDS:
                barrier.sync()
                synced = time.monotonic()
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
        # The tables name the outputs: those reach the disk first, also when stopped.
        barrier.sync()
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
