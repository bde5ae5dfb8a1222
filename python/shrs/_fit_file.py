"""What :meth:`shrs.SHFit.load` accepts: every field of a fit file checked against the others.

A file that is a valid ``.npz`` archive can still hold a fit no shrs wrote (edited, from a
bug, from another program): ``lmax`` −1, coefficients of the wrong shape, a centre of two
numbers, an unknown method. Each would fail much later with a raw ``OverflowError`` or
``TypeError``, far from its cause, so :func:`check_fields` refuses it at load with a
:class:`~shrs.MeshFileError` naming the file and the field.
"""

from __future__ import annotations

import numbers
from pathlib import Path
from typing import Any, Dict

import numpy as np

from . import _core
from ._args import NU_RULES, REGULARISERS
from .errors import MeshFileError

#: The methods a finished fit records ("auto" resolves to one of them).
_FIT_METHODS = ("radial", "spherical-map")
_WEIGHTS = ("none", "area", "custom")


def check_format_version(path: Path, version: Any, newest: int) -> int:
    """The file's format version, or a :class:`MeshFileError` for one no shrs writes."""
    if isinstance(version, (bool, np.bool_)) or not isinstance(version, numbers.Integral) or version < 1:
        raise MeshFileError(f"{path}: field format_version is {version!r}, which no shrs writes (1 to {newest}); "
                            "the file is damaged or not a shrs fit: save the fit again")
    if version > newest:
        raise MeshFileError(f"{path}: written by a newer shrs (format {version}); upgrade shrs to read it")
    return int(version)


def check_fields(path: Path, fields: Dict[str, Any]) -> None:
    """Raise :class:`MeshFileError` naming the first field of a loaded fit that is inconsistent."""

    def bad(name: str, why: str) -> MeshFileError:
        return MeshFileError(f"{path}: field {name} {why}; the file is damaged or not a shrs fit: save the fit again")

    def real_array(name: str, shape: tuple, finite: bool = True) -> np.ndarray:
        value = np.asarray(fields[name])
        if value.dtype.kind not in "iuf":
            raise bad(name, f"holds {value.dtype} values, not real numbers")
        if value.shape != shape:
            raise bad(name, f"has shape {value.shape}, expected {shape}")
        if finite and not np.all(np.isfinite(value)):
            raise bad(name, "holds non-finite values")
        return value

    def text(name: str, allowed: tuple = ()) -> str:
        value = fields.get(name)
        if not isinstance(value, str) or (allowed and value not in allowed):
            expected = f"one of {', '.join(allowed)}" if allowed else "a string"
            raise bad(name, f"is {value!r}, expected {expected}")
        return value

    def number(name: str, low: float = -np.inf, nan: bool = True) -> float:
        value = fields.get(name)
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise bad(name, f"is {value!r}, expected a number")
        if np.isnan(value) and nan:
            return float(value)
        if not (value >= low and np.isfinite(value)):
            raise bad(name, f"is {value!r}, expected a finite number >= {low:g}")
        return float(value)

    lmax = fields.get("lmax")
    if isinstance(lmax, (bool, np.bool_)) or not isinstance(lmax, numbers.Integral) or not 0 <= lmax <= _core.MAX_LMAX:
        raise bad("lmax", f"is {lmax!r}, expected an integer from 0 to {_core.MAX_LMAX}")
    method = text("method", _FIT_METHODS)
    cartesian = method == "spherical-map"
    k = (int(lmax) + 1) ** 2
    real_array("coefficients", (k, 3) if cartesian else (k,))
    real_array("centre", (3,))
    n = np.shape(fields["radii"])[0] if np.ndim(fields["radii"]) == 1 else -1
    if n < 0:
        raise bad("radii", f"has shape {np.shape(fields['radii'])}, expected (n,)")
    for name in ("theta", "phi", "radii", "residuals"):
        real_array(name, (n,))
    real_array("signed_residuals", (n, 3) if cartesian else (n,))
    text("regulariser", REGULARISERS)
    text("nu_rule", ("fixed",) + NU_RULES)
    text("weights", _WEIGHTS)
    text("solver")
    number("nu", 0.0, nan=False)
    for name in ("msd", "xsd", "condition_estimate", "radial_fold_fraction", "radial_fold_area_fraction",
                 "seconds", "dof", "nu_scale", "ray_multi_crossing_fraction"):
        number(name)
    grid = np.shape(fields["nu_grid"])
    if len(grid) != 1:
        raise bad("nu_grid", f"has shape {grid}, expected (g,)")
    real_array("nu_grid", grid)
    real_array("nu_scores", grid, finite=False)  # a rule's score can be inf where a ν fails
    if fields.get("faces") is not None:
        _check_indices(bad, "faces", fields["faces"], n)
    if not isinstance(fields.get("method_reason", ""), str):
        raise bad("method_reason", f"is {fields['method_reason']!r}, expected a string")
    for name in ("metadata", "spherical_map", "solver_info"):
        if name in fields and not isinstance(fields[name], dict):
            raise bad(f"{name}_json", f"holds a JSON {type(fields[name]).__name__}, expected an object")
    if cartesian:
        if np.shape(fields["points"]) == (0, 3) and n:
            raise MeshFileError(f"{path}: a spherical-map fit saved without its input points (points), which "
                                "reconstruct and the residuals need; fit the mesh again with this shrs")
        real_array("points", (n, 3))
        points = fields.get("map_points", np.zeros((0, 3)))
        real_array("map_points", (np.shape(points)[0] if np.ndim(points) == 2 else -1, 3))
        p = len(points)
        _check_indices(bad, "map_faces", fields.get("map_faces", np.zeros((0, 3), np.int64)), p)
        original = fields.get("map_original_faces", 0)
        faces = len(fields.get("map_faces", ()))
        if isinstance(original, (bool, np.bool_)) or not isinstance(original, numbers.Integral) \
                or not 0 <= original <= faces:
            raise bad("map_original_faces", f"is {original!r}, expected an integer from 0 to {faces}")
        vertex_map = np.asarray(fields.get("map_vertex_map", np.zeros(0)))
        if vertex_map.size:
            if vertex_map.shape != (n,) or vertex_map.dtype.kind not in "iu" or vertex_map.min() < 0 \
                    or vertex_map.max() >= p:
                raise bad("map_vertex_map", f"must hold {n} indices into map_points (0 to {p - 1})")


def _check_indices(bad, name: str, value: Any, count: int) -> None:
    array = np.asarray(value)
    if array.size == 0 and array.ndim in (1, 2):
        return
    if array.ndim != 2 or array.shape[1] != 3 or array.dtype.kind not in "iu":
        raise bad(name, f"has shape {array.shape} and type {array.dtype}, expected (m, 3) integers")
    if array.min() < 0 or array.max() >= count:
        raise bad(name, f"holds indices from {array.min()} to {array.max()}, expected 0 to {count - 1}")
