"""Type stubs for the Rust extension ``shrs._core`` (hand-written; checked by ``mypy.stubtest``).

Arrays are float64 and C-contiguous unless noted; index arrays are int64. Shapes are in
the comments: n input points, k = (lmax + 1)² coefficients, V output directions.
"""

from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

_F1 = npt.NDArray[np.float64]
_F2 = npt.NDArray[np.float64]
_I1 = npt.NDArray[np.int64]
_I2 = npt.NDArray[np.int64]
_Point = Union[Sequence[float], Tuple[float, float, float], npt.NDArray[np.float64]]

# pyo3 lists every function and constant it adds, in the order they are registered.
__all__ = [
    "inpaint_patches", "scale_free_nu", "winding_conflicts", "MAX_LMAX", "MAX_ICOSPHERE_SUBDIVISIONS", "real_sh", "synthesize", "adjoint", "fit_directions", "sweep",
    "spherical_coordinates", "validate_mesh", "vertex_areas", "vertex_centroid", "area_centroid", "unit_scale", "radial_folds", "icosphere",
    "uv_sphere", "radial_surface", "check_memory", "memory_budget", "fit_bytes", "check_determined", "set_num_threads",
    "get_num_threads", "_panic_for_test", "ray_coverage", "mesh_defects", "mesh_survey",
    "spherical_map", "area_distortion", "flipped_faces", "locate_on_sphere",
    "fit_auto_nu", "closest_points", "ray_crossings", "read_mesh", "write_mesh",
]

MAX_LMAX: int
MAX_ICOSPHERE_SUBDIVISIONS: int

# Basis (n, k) at (n,) theta and phi.
def real_sh(theta: _F1, phi: _F1, lmax: int) -> _F2: ...

# (n, ncomp) values of series with (k, ncomp) coefficients. tolerance: None lets the size pick
# the route, 0 is the exact recurrence, eps > 0 the fast (torus FFT + NUFFT) route to eps.
def synthesize(theta: _F1, phi: _F1, coefficients: _F2, lmax: int, tolerance: Optional[float] = None) -> _F2: ...

# (k, ncomp) A^T V for (n, ncomp) values V; tolerance as for synthesize.
def adjoint(theta: _F1, phi: _F1, values: _F2, lmax: int, tolerance: Optional[float] = None) -> _F2: ...

# Keys: coefficients (k, ncomp), residuals (n, ncomp), residual_norms (n,), msd, xsd, condition_estimate,
# solver (the route taken; `solver` "auto" lets the dispatcher choose), solver_info (dict: iterations,
# relative_residual, condition, error_bound, preconditioner, fallback of the "pcg" route; empty otherwise).
# `max_iterations` caps the "pcg" route's iterations.
def fit_directions(
    theta: _F1,
    phi: _F1,
    values: _F2,
    lmax: int,
    nu: float,
    regulariser: str,
    weights: Optional[_F1] = None,
    solver: str = "auto",
    max_iterations: Optional[int] = None,
) -> Dict[str, Any]: ...

# (msd, xsd), each (len(lmaxes), len(nus)).
def sweep(
    theta: _F1,
    phi: _F1,
    radii: _F1,
    lmaxes: Sequence[int],
    nus: Sequence[float],
    regulariser: str,
    weights: Optional[_F1] = None,
) -> Tuple[_F2, _F2]: ...

# (r, theta, phi), each (n,), of (n, 3) points about a centre.
def spherical_coordinates(points: _F2, centre: _Point) -> Tuple[_F1, _F1, _F1]: ...
def validate_mesh(vertices: _F2, faces: _I2) -> None: ...

# (n,) barycentric vertex areas.
def vertex_areas(vertices: _F2, faces: _I2) -> _F1: ...
def vertex_centroid(vertices: _F2) -> List[float]: ...
def unit_scale(values: _F2) -> float: ...
def area_centroid(vertices: _F2, faces: _I2) -> List[float]: ...

# (face fraction, area fraction) turned away from the centre.
def radial_folds(vertices: _F2, faces: _I2, centre: _Point) -> Tuple[float, float]: ...

# (vertices (V, 3), faces (F, 3) int64).
def icosphere(subdivisions: int) -> Tuple[_F2, _I2]: ...
def uv_sphere(n_lat: int, n_lon: int) -> Tuple[_F2, _I2]: ...

# (V, 3) points centre + r(u)·u for (k,) coefficients.
def radial_surface(coefficients: _F1, lmax: int, centre: _Point, directions: _F2) -> _F2: ...

# (face (V,) int64, -1 where no input face meets the ray; barycentric (V, 3)).
def ray_coverage(
    vertices: _F2, faces: _I2, centre: _Point, directions: _F2, neighbours: int = 8
) -> Tuple[_I1, _F2]: ...
# (degenerate faces, duplicate vertices, unreferenced vertices).
def mesh_defects(vertices: _F2, faces: _I2) -> Tuple[int, int, int]: ...
# mesh_defects and radial_folds about centre from one pass over the faces.
def mesh_survey(vertices: _F2, faces: _I2, centre: _Point) -> Tuple[int, int, int, float, float]: ...
def winding_conflicts(faces: _I2) -> int: ...
def inpaint_patches(vertices: _F2, faces: _I2, lmax: Optional[int] = None, nu: Optional[float] = None) -> Dict[str, Any]: ...
def scale_free_nu(nu: float, n_vertices: int) -> float: ...
def check_memory(what: str, requested: int) -> None: ...
def memory_budget() -> Tuple[int, str]: ...
def fit_bytes(
    n: int, lmax: int, ncomp: int, nu: float = 0.0, regulariser: str = "none", solver: str = "normal-equations",
    nu_rule: Optional[str] = None,
) -> int: ...
def check_determined(n: int, lmax: int, nu: float, regulariser: str, solver: str) -> None: ...
def set_num_threads(threads: int) -> None: ...
def get_num_threads() -> int: ...
def _panic_for_test() -> None: ...

# Bijective area-balanced spherical map of a genus-0 mesh: a dict with points (n, 3),
# welded_points, vertex_map, faces, original_faces, holes, flipped, distortion,
# conformal_distortion, iterations, best_iteration, passes, mobius_shift, coarse_vertices.
def spherical_map(
    vertices: _F2, faces: _I2, max_iterations: int = 150, stiffness_exponent: float = 0.3,
    boundary_scale: float = 0.25, passes: int = 10, mobius: bool = True,
    coarse_to_fine_above: int = 2000,
) -> Dict[str, Any]: ...

# (p5, p95, mean |log|) of per-face sphere-area share over mesh-area share.
def area_distortion(vertices: _F2, sphere: _F2, faces: _I2) -> Tuple[float, float, float]: ...
def flipped_faces(sphere: _F2, faces: _I2) -> int: ...

# (m,) index of the spherical-mesh face containing each query direction.
def locate_on_sphere(sphere: _F2, faces: _I2, queries: _F2) -> _I1: ...

# A fit with nu chosen by "loo", "gcv" or "lcurve": the fit_directions keys plus nu, nus,
# scores, dof and nu_scale. radii is (n,) for a radial fit or (n, c) for c components.
def fit_auto_nu(
    theta: _F1, phi: _F1, radii: Union[_F1, _F2], lmax: int, regulariser: str, criterion: str,
    grid_points: int = 30, weights: Optional[_F1] = None,
) -> Dict[str, Any]: ...

# (distances (Q,), face indices (Q,) int64, closest points (Q, 3)) on a triangle mesh.
def closest_points(vertices: _F2, faces: _I2, queries: _F2) -> Tuple[_F1, _I1, _F2]: ...

# (D,) uint32 surface crossings of the ray from origin along each direction.
def ray_crossings(vertices: _F2, faces: _I2, origin: _Point, directions: _F2) -> npt.NDArray[np.uint32]: ...

# (vertices (n, 3), faces (m, 3)) of an OBJ, OFF, PLY or STL file (format by extension).
def read_mesh(path: str) -> Tuple[_F2, _I2]: ...

# Write a mesh atomically; the extension picks the format (OBJ, OFF, binary PLY, binary STL).
def write_mesh(path: str, vertices: _F2, faces: _I2) -> None: ...
