"""The batch's tables: aicsshparam's coefficient layout, the results and coefficients tables
(Parquet or CSV, streamed and replaced atomically), and reading them back."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from ._io import PathLike, atomic_path
from .errors import ParameterError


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
            arrays = [_arrow_column(self.pa, field.type, [utf8_text(r[field.name]) for r in self.buffer])
                      for field in self.schema]
            self.parquet.write_table(self.pa.Table.from_arrays(arrays, schema=self.schema))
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


def _arrow_column(pa: Any, kind: Any, values: List[Any]) -> Any:
    """One column as an Arrow array built from its buffers.

    ``pa.array`` imports pandas on its first call (to ask whether the values are a pandas
    object): half a second, longer than a batch of small meshes takes to write. The column
    types of a batch table are few, and these are their exact Arrow layouts; anything else
    (a missing value, say) goes through ``pa.array``.
    """
    n = len(values)
    if any(v is None for v in values):
        return pa.array(values, type=kind)
    if kind == pa.string():
        encoded = [v.encode("utf-8") for v in values]
        offsets = np.zeros(n + 1, dtype=np.int32)
        np.cumsum([len(e) for e in encoded], out=offsets[1:])
        return pa.Array.from_buffers(kind, n, [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))])
    if kind == pa.bool_():
        bits = np.packbits(np.array([bool(v) for v in values], dtype=bool), bitorder="little")
        return pa.Array.from_buffers(kind, n, [None, pa.py_buffer(bits)])
    if kind in (pa.int64(), pa.float64()):
        data = np.array(values, dtype=np.int64 if kind == pa.int64() else np.float64)
        return pa.Array.from_buffers(kind, n, [None, pa.py_buffer(data)])
    return pa.array(values, type=kind)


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
