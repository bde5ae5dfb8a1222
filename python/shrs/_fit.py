"""Fitting and remeshing: the Python face of the Rust core."""

from __future__ import annotations

import time
import warnings
from typing import Any, Optional, Sequence, Union

import numpy as np

from . import _core
from ._args import (  # noqa: F401  (re-exported: shrs._fit.check_lmax and friends stay importable)
    NU_RULES,
    REGULARISERS,
    STAR_CHECKS,
    STAR_TOLERANCE,
    _centre,
    _float_array,
    _mesh_arrays,
    lengths,
    _weights,
    check_fit_options,
    check_int,
    check_lmax,
    check_nu,
    check_nu_or_rule,
    check_regulariser,
    check_solver,
    check_sphere_args,
    check_subdivisions,
    check_uv,
    no_faces_error,
)
from ._defects import warn_defect_counts, warn_mesh_defects
from ._quality import _star_arrays
from .errors import (
    MeshError,
    MeshQualityWarning,
    NotStarShapedError,
    StarShapeWarning,
)
from ._shfit import SHFit
from ._spheres import auto_subdivisions, icosphere, real_sh, sphere_mesh, uv_sphere  # noqa: F401


def fit(
    mesh: Any,
    lmax: int,
    nu: Union[float, str] = 0.0,
    regulariser: str = "laplace-beltrami",
    centre: Union[str, Sequence[float]] = "centroid",
    weights: Any = None,
    star_check: str = "warn",
    method: str = "radial",
    solver: str = "auto",
) -> SHFit:
    """Fit real spherical harmonics up to degree ``lmax`` to a surface's radial function.

    Solves ``(AᵀWA + νR) x = AᵀWb`` with ``A_ij = Y_j(θ_i, φ_i)`` and ``b_i = r_i``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, str, os.PathLike or (n, 3) array_like of float
        The surface: a mesh, a mesh file, or points.
    lmax : int
        Highest degree, ``>= 0``; ``k = (lmax + 1)²`` coefficients.
    nu : float or {"loo", "gcv", "lcurve"}, default 0.0
        Regularisation weight ``ν >= 0``; 0 is ordinary least squares. It applies to the
        orthonormal basis and the mesh's own units, as in the paper (divide by
        ``SHFit.nu_scale`` for a scale-free value). ``"loo"`` chooses the ν that minimises
        the exact leave-one-out msd (each vertex predicted by the fit without it; the
        recommended rule on meshes), ``"gcv"`` minimises the generalised cross-validation
        score, ``"lcurve"`` takes the L-curve's corner. All score log-spaced ν from one
        eigendecomposition and record a 30-point curve in the result. For
        ``method="spherical-map"`` one ν serves x, y and z, which share the influence
        matrix; the scores sum (GCV) or take the norm of (leave-one-out) their residuals.
    regulariser : {"laplace-beltrami", "identity", "none"}
        ``R = diag(l²(l+1)²)``, ``R = I``, or no penalty.
    centre : {"centroid", "area"} or (3,) array_like of float
        The vertex mean (as the paper), the area-weighted surface centroid, or a point.
    weights : None, "area" or (n,) array_like of float
        Per-vertex weights ``W``: none, barycentric vertex areas (normalised to mean 1),
        or your own (``>= 0``).
    star_check : {"warn", "error", "ignore"}
        What to do when more than 0.1% of the mesh's area faces away from the centre
        (radial fits only).
    method : {"radial", "spherical-map", "auto"}, default "radial"
        ``"radial"`` fits the radius along rays from ``centre`` (the paper's method; it
        folds where the mesh is not star-shaped). ``"spherical-map"`` maps the mesh
        (genus 0, holes allowed) bijectively onto the sphere and fits x, y and z over it.
        ``"auto"`` uses radial when at most ``STAR_TOLERANCE`` of the area faces away from
        the centre and the map otherwise; ``SHFit.method`` and ``SHFit.method_reason``
        record the choice.
    solver : {"auto", "normal-equations", "gram-moments", "kernel-form", "pcg"}
        The route that solves the system; ``"auto"`` picks the fastest by a cost model
        (see docs/performance.md). Each bounds its coefficients' error against the exact
        least-squares solution in ``SHFit.solver_info["error_bound"]``: within 1e-9 where
        the conditioning allows it in double precision (the direct routes and CG refine
        against the points' residuals to get there; the kernel form's bound, from the
        penalty alone, is often above it). ``"pcg"`` (conjugate gradients) certifies 1e-9
        end to end or raises :class:`SolveError`; under ``"auto"`` an uncertified CG run
        falls back to a dense solve, recorded in ``SHFit.solver_info``.

    Returns
    -------
    SHFit

    Raises
    ------
    MeshError
        Empty, non-finite or malformed input, or a vertex at the centre.
    ParameterError
        A parameter out of range.
    SolveError
        The points do not determine the coefficients (raise ν or lower ``lmax``).
    MemoryLimitError
        The normal matrix would not fit in memory.
    """
    lmax = check_lmax(lmax)
    nu, nu_rule, regulariser = check_fit_options(nu, regulariser, solver, star_check, method, lmax)
    vertices, faces, source_mesh = _mesh_arrays(mesh)
    # The fit runs in units of the mesh's size, an exact power of two, so that no square of a
    # coordinate (radii, areas, folds, rays) under- or overflows at 1e-300 or 1e307;
    # _in_mesh_units scales the results back, bit for bit where nothing would have.
    scale = _core.unit_scale(vertices)
    if scale != 1.0:
        vertices = vertices / scale
    point_weights, weights_kind = _weights(weights, vertices, faces)
    # A radial fit of a mesh counts its defects and folds in one pass, below.
    defects_warned = method != "radial" or faces is None
    if defects_warned:
        warn_mesh_defects(vertices, faces, weights_kind)
    # "auto" measures the folds and the rays (and, where the folds look bad, the winding) to
    # choose; a radial choice then reuses them and the centre. The rays are always cast: nested
    # shells, or any surface a ray crosses more than once with every face turned outwards, have
    # no folds at all.
    centre_point, auto_folds, auto_conflicts, auto_crossing = None, None, None, None
    if method != "radial":
        from ._spherical_map import choose_method

        fold_area = float("nan")
        if faces is not None and method == "auto":
            centre_point = _centre(centre, vertices, faces, scale=scale)
            star = _star_arrays(vertices, faces, centre_point)
            auto_folds = (star.fold_face_fraction, star.fold_area_fraction)
            auto_crossing = star.multi_crossing_fraction
            fold_area = auto_folds[1]
            if fold_area > STAR_TOLERANCE:
                auto_conflicts = winding_conflicts(faces)
        chosen, reason = choose_method(method, faces, fold_area, STAR_TOLERANCE, auto_crossing, bool(auto_conflicts))
        if chosen == "spherical-map":
            try:
                return _in_mesh_units(_fit_spherical_map(vertices, faces, source_mesh, lmax,
                                                         nu if nu_rule is None else nu_rule, regulariser, centre,
                                                         point_weights, weights_kind, reason, solver, scale), scale)
            except MeshError as exc:
                if method != "auto":
                    raise
                # "auto" promises a fit: where the map cannot be built (not genus 0, not
                # manifold, loose vertices) the radial fit is what is left, folds and all.
                reason = f"{reason}; but the spherical map cannot be built ({exc}), so it was fitted radially"
                warnings.warn(f'method="auto": the spherical map cannot be built ({exc}); fitting radially instead',
                              MeshQualityWarning, stacklevel=2)
    else:
        reason = "requested"
    _check_fit_memory(len(vertices), lmax, 1, nu if nu_rule is None else nu_rule, regulariser, solver)
    if centre_point is None:
        centre_point = _centre(centre, vertices, faces, scale=scale)
    start = time.perf_counter()
    radii, theta, phi = _core.spherical_coordinates(vertices, centre_point)
    fold_fraction, fold_area, multi_crossing = (float("nan"), float("nan"), float("nan"))
    if faces is not None:
        if defects_warned:
            fold_fraction, fold_area = auto_folds or _core.radial_folds(vertices, faces, centre_point)
        else:
            *counts, fold_fraction, fold_area = _core.mesh_survey(vertices, faces, centre_point)
            warn_defect_counts(tuple(counts), weights_kind, stacklevel=3)
        conflicts = 0
        if auto_crossing is not None:
            multi_crossing = auto_crossing
        if star_check != "ignore":
            if auto_crossing is None:
                multi_crossing = _star_arrays(vertices, faces, centre_point).multi_crossing_fraction
            if fold_area > STAR_TOLERANCE:
                conflicts = auto_conflicts if auto_conflicts is not None else winding_conflicts(faces)
        _check_star(fold_fraction, fold_area, star_check, multi_crossing, conflicts)
    if nu_rule is None:
        result = _core.fit_directions(
            theta, phi, radii.reshape(-1, 1), lmax, nu, regulariser, point_weights, solver
        )
        search = {"nu_rule": "fixed"}
    else:
        result = _core.fit_auto_nu(theta, phi, radii, lmax, regulariser, nu_rule, 30, point_weights)
        nu = float(result["nu"])
        search = {"nu_rule": nu_rule, "nu_grid": result["nus"], "nu_scores": result["scores"],
                  "dof": float(result["dof"]), "nu_scale": float(result["nu_scale"])}
    seconds = time.perf_counter() - start
    signed = result["residuals"][:, 0]
    metadata = dict(getattr(source_mesh, "metadata", {}) or {})
    return _in_mesh_units(SHFit(
        coefficients=result["coefficients"][:, 0].copy(),
        lmax=lmax,
        nu=nu,
        regulariser=regulariser,
        centre=np.asarray(centre_point, dtype=np.float64),
        residuals=np.abs(signed),
        signed_residuals=signed.copy(),
        msd=float(result["msd"]),
        xsd=float(result["xsd"]),
        theta=theta,
        phi=phi,
        radii=radii,
        faces=faces,
        weights=weights_kind,
        condition_estimate=float(result["condition_estimate"]),
        radial_fold_fraction=float(fold_fraction),
        radial_fold_area_fraction=float(fold_area),
        ray_multi_crossing_fraction=float(multi_crossing),
        solver=result["solver"],
        solver_info=dict(result.get("solver_info", {})),
        method="radial",
        method_reason=reason,
        seconds=seconds,
        metadata=metadata,
        **search,
    ), scale)


#: The power of the length unit each rule's score carries: the leave-one-out mean residual
#: is a length, the GCV score a squared one, the L-curve's curvature (of a log-log curve) none.
_SCORE_UNITS = {"fixed": 0, "loo": 1, "gcv": 2, "lcurve": 0}


def _in_mesh_units(result: SHFit, scale: float) -> SHFit:
    """A fit made in units of ``scale`` (see :func:`fit`), with its lengths in the mesh's units."""
    if scale == 1.0:
        return result
    with np.errstate(over="ignore"):
        for name in ("coefficients", "centre", "residuals", "signed_residuals", "radii", "points"):
            setattr(result, name, np.asarray(getattr(result, name)) * scale)
        result.msd, result.xsd = result.msd * scale, result.xsd * scale
        # A GCV score of a mesh near 1e307 is beyond float64 (inf) in the mesh's units.
        for _ in range(_SCORE_UNITS.get(result.nu_rule, 0)):
            result.nu_scores = np.asarray(result.nu_scores) * scale
    if not all(np.isfinite(getattr(result, name)).all() for name in ("coefficients", "centre", "radii", "residuals")):
        raise MeshError(
            f"the coordinates are too large: the mesh's size (about {scale:.3g}) makes its fitted coefficients or its "
            "distances from the centre exceed the largest float64 (about 1.8e308); scale the mesh down before fitting")
    return result


def _check_fit_memory(n: int, lmax: int, ncomp: int, nu: Any, regulariser: str, solver: str) -> None:
    if isinstance(nu, str):
        # A search for nu assembles and eigendecomposes its own system, whatever the route.
        _core.check_memory("this fit's nu search", _core.fit_bytes(n, lmax, ncomp, 0.0, regulariser, solver, nu))
        return
    _core.check_determined(n, lmax, float(nu), regulariser, solver)
    _core.check_memory("this fit", _core.fit_bytes(n, lmax, ncomp, float(nu), regulariser, solver))


def _fit_spherical_map(vertices, faces, source_mesh, lmax, nu, regulariser, centre, point_weights, weights_kind,
                       reason, solver="auto", scale=1.0) -> SHFit:
    from ._spherical_map import fit_cartesian

    if faces is None:
        raise no_faces_error(source_mesh, 'method="spherical-map" needs a mesh with faces; '
                                          'a point set can only be fitted radially (method="radial")')
    _check_fit_memory(len(vertices), lmax, 3, nu, regulariser, solver)
    centre_point = np.asarray(_centre(centre, vertices, faces, scale=scale), dtype=np.float64)
    start = time.perf_counter()
    mapping, result, theta, phi, fit_seconds = fit_cartesian(vertices, faces, lmax, nu, regulariser, point_weights,
                                                             solver=solver)
    seconds = time.perf_counter() - start
    search = {"nu_rule": "fixed"}
    if isinstance(nu, str):
        nu = float(result["nu"])
        search = {"nu_rule": result["criterion"], "nu_grid": result["nus"], "nu_scores": result["scores"],
                  "dof": float(result["dof"]), "nu_scale": float(result["nu_scale"])}
    signed = result["residuals"]
    summary = mapping.summary()
    summary["fit_seconds"] = fit_seconds
    return SHFit(
        coefficients=result["coefficients"],
        lmax=lmax,
        nu=nu,
        regulariser=regulariser,
        centre=centre_point,
        residuals=np.asarray(result["residual_norms"]),
        signed_residuals=signed,
        msd=float(result["msd"]),
        xsd=float(result["xsd"]),
        theta=theta,
        phi=phi,
        radii=lengths(vertices - centre_point),
        faces=faces,
        weights=weights_kind,
        condition_estimate=float(result["condition_estimate"]),
        radial_fold_fraction=float("nan"),
        radial_fold_area_fraction=float("nan"),
        solver=result["solver"],
        solver_info=dict(result.get("solver_info", {})),
        method="spherical-map",
        method_reason=reason,
        seconds=seconds,
        metadata=dict(getattr(source_mesh, "metadata", {}) or {}),
        points=vertices,
        spherical_map=summary,
        map_points=mapping.welded_points,
        map_faces=mapping.faces,
        map_original_faces=mapping.original_faces,
        map_vertex_map=mapping.vertex_map,
        **search,
    )


def winding_conflicts(faces: np.ndarray) -> int:
    """Directed edges that more than one face uses in the same direction.

    Zero for a consistently oriented mesh; each face wound against its neighbours adds
    up to three. The star-shape check reads "faces away from the centre" off the winding,
    so where this is not zero only its ray test means anything.
    """
    return int(_core.winding_conflicts(np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)))


def _check_star(fold_fraction: float, fold_area: float, star_check: str,
                multi_crossing: float = float("nan"), winding_conflicts: int = 0) -> None:
    crossing_bad = bool(multi_crossing > STAR_TOLERANCE)
    if star_check == "ignore" or (fold_area <= STAR_TOLERANCE and not crossing_bad):
        return
    if winding_conflicts and not np.isnan(multi_crossing) and not crossing_bad:
        warnings.warn(
            f"mesh quality: the faces' winding is inconsistent ({winding_conflicts} directed edge(s) are used twice "
            f"in the same direction), so {100 * fold_area:.2f}% of the area facing away from the centre says "
            f"nothing; by the ray test ({100 * multi_crossing:.2f}% of 2000 rays from the centre cross the surface "
            "more than once) the mesh is star-shaped and the radial fit is fine. Reorient the faces "
            "(trimesh.repair.fix_winding) for normals, remeshes and the spherical map",
            MeshQualityWarning,
            stacklevel=3,
        )
        return
    rays = "" if np.isnan(multi_crossing) else (
        f"; {100 * multi_crossing:.2f}% of 2000 rays from the centre cross the surface more than once")
    winding = (f" (the faces' winding is also inconsistent at {winding_conflicts} edge(s), which inflates the "
               "first figure)") if winding_conflicts else ""
    message = (
        f"the mesh is not star-shaped about its centre: {100 * fold_fraction:.2f}% of its faces "
        f"({100 * fold_area:.2f}% of its area) face away from the centre{rays}{winding}, so the radial "
        "function is multivalued there and the radial fit folds"
    )
    if star_check == "error":
        raise NotStarShapedError(message + '; pass star_check="warn" to fit anyway')
    warnings.warn(message, StarShapeWarning, stacklevel=3)




def remesh(mesh: Any, lmax: int, nu: float = 0.0, sphere: str = "icosphere", subdivisions: Optional[int] = None,
           n_lat: Optional[int] = None, n_lon: Optional[int] = None, **fit_options: Any):
    """Fit ``mesh`` and evaluate the fit on a regular sphere mesh.

    Parameters
    ----------
    mesh, lmax, nu
        As for :func:`fit`.
    sphere, subdivisions, n_lat, n_lon
        As for :meth:`SHFit.remesh`.
    **fit_options
        Passed to :func:`fit` (``regulariser``, ``centre``, ``weights``, ``star_check``).

    Returns
    -------
    trimesh.Trimesh
    """
    return fit(mesh, lmax, nu, **fit_options).remesh(sphere, subdivisions=subdivisions, n_lat=n_lat, n_lon=n_lon)
