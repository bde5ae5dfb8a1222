"""Checks of user arguments and the conversion of mesh inputs, below every module that fits.

:mod:`shrs._fit`, :mod:`shrs._quality`, :mod:`shrs._sweep`, the batch and the CLI all take
the same arguments; each check lives here once, so they refuse exactly the same things.
"""

from __future__ import annotations

import numbers
import os
import warnings
from typing import Any, Optional

import numpy as np

from . import _core
from ._io import load
from ._spherical_map import check_method
from .errors import MeshError, ParameterError, StarShapeWarning

REGULARISERS = ("laplace-beltrami", "identity", "none")
STAR_CHECKS = ("warn", "error", "ignore")
#: Rules that choose ν automatically (``fit(..., nu="gcv")``).
NU_RULES = ("loo", "gcv", "lcurve")
#: Flipped-area share above which a mesh counts as "not star-shaped" for warnings (0.1%).
STAR_TOLERANCE = 0.001

# ---------------------------------------------------------------------------------------
# argument checking


def check_int(value: Any, name: str, low: int, high: Optional[int] = None, *, what: str = "") -> int:
    """Return ``value`` as an int in ``[low, high]``, or raise :class:`ParameterError`.

    A float with an integral value (``40.0``) is accepted; a bool is not.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if not (isinstance(value, float) and value.is_integer()):
            raise ParameterError(f"{name} must be an integer >= {low}{what}, got {value!r}")
    value = int(value)
    if value < low:
        raise ParameterError(f"{name} must be >= {low}{what}, got {value}")
    if high is not None and value > high:
        raise ParameterError(f"{name} {value} is above the supported maximum {high}")
    return value


def check_lmax(lmax: Any) -> int:
    """Return ``lmax`` as an int, or raise :class:`ParameterError`."""
    return check_int(lmax, "lmax", 0, _core.MAX_LMAX)


def check_nu(nu: Any) -> float:
    """Return ``nu`` as a float, or raise :class:`ParameterError`."""
    if isinstance(nu, bool) or not isinstance(nu, numbers.Real):
        raise ParameterError(f"nu must be a number >= 0, got {nu!r}")
    nu = float(nu)
    if not np.isfinite(nu) or nu < 0:
        raise ParameterError(f"nu must be finite and >= 0, got {nu}")
    return nu


def check_nu_or_rule(nu: Any):
    """Return ``(ν, None)`` for a number or ``(None, rule)`` for ``"loo"``/``"gcv"``/``"lcurve"``."""
    if isinstance(nu, str):
        if nu not in NU_RULES:
            raise ParameterError(f'nu must be a number >= 0, "loo", "gcv" or "lcurve", got {nu!r}')
        return None, nu
    return check_nu(nu), None


def check_regulariser(regulariser: Any) -> str:
    """Return the regulariser's name, or raise :class:`ParameterError`."""
    if regulariser not in REGULARISERS:
        raise ParameterError(f"unknown regulariser {regulariser!r}; use one of {', '.join(REGULARISERS)}")
    return regulariser


def check_solver(solver: Any) -> str:
    """Return the solver's name, or raise :class:`ParameterError`.

    The names are the core's own (``"auto"`` or a route, see :func:`fit`): it parses them.
    """
    if not isinstance(solver, str):
        raise ParameterError(f"solver must be a string such as \"auto\", got {solver!r}")
    _core.fit_bytes(1, 0, 1, 1.0, "laplace-beltrami", solver)  # raises ParameterError for an unknown route
    return solver


#: The largest ν·R (the penalty's top diagonal entry) a fit accepts. Beyond about 1e308 it
#: overflows to inf and the Cholesky factorisation fails, which would read as "raise nu";
#: the margin leaves room for the sums around it.
LARGEST_PENALTY = 1e300


def check_penalty(nu: float, lmax: int, regulariser: str) -> None:
    """Refuse a ν so large that ν times the penalty's largest entry overflows (a :class:`ParameterError`)."""
    if nu <= 0 or regulariser == "none":
        return
    top = float(lmax * (lmax + 1)) ** 2 if regulariser == "laplace-beltrami" else 1.0
    if not nu * top <= LARGEST_PENALTY:
        raise ParameterError(
            f"nu = {nu:g} is too large: nu times the {regulariser} penalty at degree {lmax} ({top:g}) is above "
            f"{LARGEST_PENALTY:g} and overflows double precision; lower nu (long before this, the penalty has "
            "forced every coefficient it weighs to 0)"
        )


def check_fit_options(nu: Any, regulariser: Any, solver: Any, star_check: Any, method: Any,
                      lmax: Optional[int] = None) -> tuple:
    """Check :func:`fit`'s options that do not need the mesh; ``(ν, rule, regulariser)``.

    ``(ν, None)`` for a number, ``(None, rule)`` for a rule that chooses ν. Raises
    :class:`ParameterError` for the first bad one. :func:`fit` and the batch both call it,
    so a batch refuses exactly what a single fit would, before any work.
    """
    nu, nu_rule = check_nu_or_rule(nu)
    regulariser = check_regulariser(regulariser)
    check_solver(solver)
    if nu_rule is not None and regulariser == "none":
        raise ParameterError(f'nu="{nu_rule}" needs a penalty to weigh; use regulariser="laplace-beltrami" or "identity"')
    if not isinstance(star_check, str) or star_check not in STAR_CHECKS:
        raise ParameterError(f"star_check must be one of {', '.join(STAR_CHECKS)}, got {star_check!r}")
    check_method(method)
    if nu_rule is None and lmax is not None:
        check_penalty(nu, lmax, regulariser)
    if nu_rule is None:
        # Whether a forced route applies (kernel-form needs a penalty) does not depend on the
        # mesh; one point at lmax 0 is determined, so only the route is judged here.
        _core.check_determined(1, 0, nu, regulariser, solver)
    return nu, nu_rule, regulariser


def check_subdivisions(subdivisions: Any) -> int:
    """Return an icosphere level as an int, or raise :class:`ParameterError`."""
    return check_int(subdivisions, "subdivisions", 0, _core.MAX_ICOSPHERE_SUBDIVISIONS)


def _not_real(values: Any) -> Optional[str]:
    """Why ``values`` is not an array of real numbers (its element kind), or None if it is.

    numpy would convert complex numbers by dropping their imaginary part and strings by
    parsing them, so a fit of such input would run on something the caller never meant.
    """
    if isinstance(values, np.ndarray):
        array = values
    else:
        try:
            array = np.asarray(values)
        except (TypeError, ValueError):
            return None  # ragged or odd: the float conversion below says what is wrong
    kind = array.dtype.kind
    if kind in "iuf":
        return None
    if kind == "O":
        bad = next((v for v in array.flat if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real)), None)
        return None if bad is None else f"{type(bad).__name__} values such as {bad!r}"
    names = {"c": "complex numbers", "U": "strings", "S": "bytes", "b": "booleans", "M": "dates", "m": "time spans"}
    return names.get(kind, f"{array.dtype} values")


def _float_array(values: Any, name: str, ndim: int) -> np.ndarray:
    why = _not_real(values)
    if why is not None:
        raise ParameterError(f"{name} must hold real numbers, got {why}")
    try:
        array = np.ascontiguousarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be numeric: {exc}") from exc
    if array.ndim != ndim:
        raise ParameterError(f"{name} must be {ndim}-dimensional, got shape {array.shape}")
    return array


def lengths(vectors: np.ndarray) -> np.ndarray:
    """Row lengths of (n, 3) vectors, squared in units of the largest component, so they
    neither overflow (1e155 and up) nor underflow (1e-155 and down); bitwise the plain norm
    wherever that one does neither."""
    scale = _core.unit_scale(np.ascontiguousarray(vectors, dtype=np.float64).reshape(-1, 3))
    return np.linalg.norm(vectors / scale, axis=1) * scale


def _mesh_arrays(mesh: Any):
    """(vertices (n, 3) float64, faces (m, 3) int64 or None, source) from any accepted input."""
    from ._plain_mesh import PlainMesh, is_trimesh

    source = mesh
    if isinstance(mesh, (str, os.PathLike)):
        mesh = load(mesh)
    if isinstance(mesh, PlainMesh) or is_trimesh(mesh):
        vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces)
        if faces.size == 0:
            faces = None
        else:
            if faces.ndim != 2 or faces.shape[1] != 3:
                raise MeshError(f"faces must be triangles with shape (m, 3), got {faces.shape}")
            faces = np.ascontiguousarray(faces, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1:] != (3,):
            raise MeshError(f"vertices must have shape (n, 3), got {vertices.shape}")
        _core.validate_mesh(vertices, faces if faces is not None else np.zeros((0, 3), np.int64))
        return vertices, faces, mesh
    why = _not_real(mesh)
    if why is not None:
        raise MeshError(f"the point coordinates must be real numbers, got {why}; pass an (n, 3) float array")
    if np.ndim(mesh) == 0:  # before ascontiguousarray, which makes 42 a (1,) array
        raise MeshError(
            f"expected a trimesh.Trimesh, a mesh file path or an (n, 3) array of points, got {type(source).__name__} "
            f"{source!r}"[:300]
        )
    try:
        points = np.ascontiguousarray(mesh, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshError(
            f"expected a trimesh.Trimesh, a mesh file path or an (n, 3) array of points, got {type(source).__name__}"
        ) from exc
    if points.ndim != 2 or points.shape[1:] != (3,):
        raise MeshError(f"points must have shape (n, 3), got {points.shape}")
    _core.validate_mesh(points, np.zeros((0, 3), np.int64))
    return points, None, None


def no_faces_error(source: Any, needs: str) -> MeshError:
    """The error for a point set (or a point-cloud file) given where triangles are needed."""
    path = getattr(source, "metadata", {}).get("file_path") if source is not None else None
    if path:
        return MeshError(f"{path}: has no faces (it is a point cloud); {needs}")
    return MeshError(f"the input has no faces (it is a point set); {needs}")


def _centre(centre: Any, vertices: np.ndarray, faces: Optional[np.ndarray], warn: bool = True,
            scale: float = 1.0) -> np.ndarray:
    """The centre's point, in the units of ``vertices``: an explicit point is divided by
    ``scale``, the unit (``_core.unit_scale``) ``vertices`` were divided by."""
    if isinstance(centre, str):
        if centre == "centroid":
            return np.asarray(_core.vertex_centroid(vertices))
        if centre == "area":
            if faces is None:
                raise ParameterError('centre="area" needs a mesh with faces; use "centroid" for a point set')
            return np.asarray(_core.area_centroid(vertices, faces))
        raise ParameterError(f'unknown centre {centre!r}; use "centroid", "area" or a (3,) point')
    given = check_centre(centre)
    point = given / scale
    # Column by column: numpy's axis-0 min/max over (n, 3) rows is about 20x slower.
    lo = np.array([vertices[:, i].min() for i in range(3)])
    hi = np.array([vertices[:, i].max() for i in range(3)])
    if warn and (np.any(point < lo) or np.any(point > hi)):
        warnings.warn(
            f"the centre {given.tolist()} lies outside the mesh's bounding box; "
            "the radial function then folds over most of the surface",
            StarShapeWarning,
            stacklevel=3,
        )
    return point


def check_centre(centre: Any):
    """``"centroid"``, ``"area"`` or a finite (3,) point as a float array; else :class:`ParameterError`.

    Needs no mesh, so a batch checks it before its first fit.
    """
    if isinstance(centre, str):
        if centre not in ("centroid", "area"):
            raise ParameterError(f'unknown centre {centre!r}; use "centroid", "area" or a (3,) point')
        return centre
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "overflow" for 1e400: the check below names it
        point = _float_array(centre, "centre", 1)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ParameterError(f"centre must be a finite (3,) point, got {centre!r}")
    return point


def _weights(weights: Any, vertices: np.ndarray, faces: Optional[np.ndarray]):
    """(weights array or None, a short description)."""
    if weights is None:
        return None, "none"
    if isinstance(weights, str):
        if weights != "area":
            raise ParameterError(f'unknown weights {weights!r}; use None, "area" or an (n,) array')
        if faces is None:
            raise ParameterError('weights="area" needs a mesh with faces')
        areas = np.asarray(_core.vertex_areas(vertices, faces))
        # Normalised to mean 1 so ν means the same as unweighted.
        mean = areas.mean()
        if not mean > 0:
            raise MeshError("the mesh has zero total area, so area weights are undefined")
        return areas / mean, "area"
    array = _float_array(weights, "weights", 1)
    if array.shape != (len(vertices),):
        raise ParameterError(f"weights must have shape ({len(vertices)},), got {array.shape}")
    return array, "custom"


def check_uv(n_lat: Any, n_lon: Any) -> tuple:
    """Return a UV sphere's ``(n_lat, n_lon)`` as ints, or raise :class:`ParameterError`."""
    n_lat, n_lon = check_int(n_lat, "n_lat", 1), check_int(n_lon, "n_lon", 3)
    if n_lat * n_lon + 2 > 2**32 - 1:
        raise ParameterError(f"n_lat x n_lon = {n_lat * n_lon} is too many vertices for 32-bit face indices")
    return n_lat, n_lon


def parse_sphere_spec(text: str) -> dict:
    """``"icosphere:S"`` or ``"uv:NLATxNLON"`` as :meth:`SHFit.remesh` arguments, checked as the
    remesh will check them, so a bad size fails before any fit, not after it.

    Raises :class:`ParameterError` naming the spec and the accepted forms.
    """
    kind, _, rest = str(text).partition(":")
    try:
        if kind == "icosphere":
            return {"sphere": "icosphere", "subdivisions": check_subdivisions(int(rest) if rest else 4)}
        if kind == "uv":
            n_lat, _, n_lon = rest.lower().partition("x")
            n_lat, n_lon = check_uv(int(n_lat), int(n_lon))
            return {"sphere": "uv", "n_lat": n_lat, "n_lon": n_lon}
    except ParameterError as exc:
        raise ParameterError(f"{text!r}: {exc}") from None
    except ValueError:
        pass
    raise ParameterError(f"{text!r}: use icosphere:S (e.g. icosphere:4) or uv:NLATxNLON (e.g. uv:64x128)")


def check_sphere_args(sphere: Any, subdivisions: Any = None, n_lat: Any = None, n_lon: Any = None) -> dict:
    """The checked arguments of one sampling sphere, refusing those of the other kind.

    An icosphere has a level and no rings; a UV sphere has rings and no level. Passing
    ``n_lat`` with ``"icosphere"`` (or ``subdivisions`` with ``"uv"``) would be silently
    ignored, so it is a :class:`ParameterError`.
    """
    if sphere == "icosphere":
        if n_lat is not None or n_lon is not None:
            raise ParameterError('n_lat and n_lon size a UV sphere; with sphere="icosphere" give subdivisions '
                                 '(or use sphere="uv")')
        return {"sphere": "icosphere", "subdivisions": check_subdivisions(4 if subdivisions is None else subdivisions)}
    if sphere == "uv":
        if subdivisions is not None:
            raise ParameterError('subdivisions sizes an icosphere; with sphere="uv" give n_lat and n_lon '
                                 '(or use sphere="icosphere")')
        n_lat, n_lon = check_uv(64 if n_lat is None else n_lat, 128 if n_lon is None else n_lon)
        return {"sphere": "uv", "n_lat": n_lat, "n_lon": n_lon}
    raise ParameterError(f'unknown sphere {sphere!r}; use "icosphere" or "uv"')
