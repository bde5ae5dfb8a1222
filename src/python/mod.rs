//! The `shrs._core` extension module: thin wrappers from numpy arrays to the Rust core.
//!
//! Arrays arrive as read-only views, so C-contiguous float64 input is never copied (the
//! Python side makes non-contiguous input contiguous). Results move into numpy without a
//! copy. Every call that does real work goes through [`run`], which releases the GIL,
//! lets Ctrl-C interrupt it between blocks, turns a panic into `shrs.InternalError` rather
//! than letting it escape, and maps [`ShrsError`] onto the `shrs.errors` hierarchy.

/// The extension's own allocator, so a fit's large temporary buffers are recycled the
/// same way whatever glibc's malloc has adapted to in the host process.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::panic::AssertUnwindSafe;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyType};

use crate::error::{ErrorKind, ShrsError};
use crate::fit::{self, FitOptions, Regulariser, Samples};
use crate::{geometry, memory, parallel, sh, sphere};

mod coverage;
mod distance;
mod nu_select;
mod reliability;
mod spherical_map;

pub(crate) fn to_pyerr(error: ShrsError) -> PyErr {
    let message = error.to_string();
    let class = match error.kind() {
        ErrorKind::Mesh => "MeshError",
        ErrorKind::Parameter => "ParameterError",
        ErrorKind::Solve => "SolveError",
        ErrorKind::Memory => "MemoryLimitError",
        ErrorKind::Interrupted => return PyKeyboardInterrupt::new_err(message),
        ErrorKind::Internal => "InternalError",
    };
    Python::attach(|py| match py.import("shrs.errors").and_then(|m| m.getattr(class)).and_then(|c| Ok(c.cast_into::<PyType>()?)) {
        Ok(class) => PyErr::from_type(class, message),
        Err(_) => PyRuntimeError::new_err(message),
    })
}

/// Run `work` with the GIL released, interruptible by signals, with panics contained.
pub(crate) fn run<T: Send>(py: Python<'_>, work: impl FnOnce(fit::Interrupt<'_>) -> crate::Result<T> + Send) -> PyResult<T> {
    let outcome = py.detach(|| {
        let interrupt = || Python::attach(|py| py.check_signals().is_err());
        // On this thread, not inside the pool: Python runs signal handlers only on the
        // main thread, so `interrupt` polled from a pool worker would never see Ctrl-C.
        // The kernels enter the pool themselves (`parallel::install`).
        std::panic::catch_unwind(AssertUnwindSafe(|| work(&interrupt)))
    });
    match outcome {
        Ok(result) => result.map_err(to_pyerr),
        Err(panic) => {
            let what = reliability::take_panic().unwrap_or_else(|| {
                panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".into())
            });
            Err(to_pyerr(ShrsError::Internal(what)))
        }
    }
}

pub(crate) fn slice<'a>(array: &'a PyReadonlyArray1<'_, f64>, name: &'static str) -> PyResult<&'a [f64]> {
    array.as_slice().map_err(|_| to_pyerr(ShrsError::param(name, "must be a contiguous float64 array")))
}

pub(crate) fn rows<'a, const N: usize, T: numpy::Element>(
    array: &'a PyReadonlyArray2<'_, T>,
    name: &'static str,
) -> PyResult<&'a [[T; N]]> {
    if array.shape()[1] != N {
        return Err(to_pyerr(ShrsError::param(name, format!("must have shape (n, {N}), got {:?}", array.shape()))));
    }
    let flat = array.as_slice().map_err(|_| to_pyerr(ShrsError::param(name, "must be C-contiguous")))?;
    Ok(flat.as_chunks::<N>().0)
}

pub(crate) fn array2<'py>(py: Python<'py>, data: Vec<f64>, shape: [usize; 2]) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, data).reshape(shape)?.into_any())
}

fn mesh_out<'py>(py: Python<'py>, mesh: sphere::TriMesh) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let nv = mesh.vertices.len();
    let nf = mesh.faces.len();
    let vertices = array2(py, mesh.vertices.into_flattened(), [nv, 3])?;
    let faces: Vec<i64> = mesh.faces.into_flattened().into_iter().map(i64::from).collect();
    let faces = PyArray1::from_vec(py, faces).reshape([nf, 3])?.into_any();
    Ok((vertices, faces))
}

/// Real orthonormal SH basis matrix, shape (n, (lmax+1)²).
#[pyfunction]
fn real_sh<'py>(
    py: Python<'py>,
    theta: PyReadonlyArray1<'py, f64>,
    phi: PyReadonlyArray1<'py, f64>,
    lmax: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let (t, p) = (slice(&theta, "theta")?, slice(&phi, "phi")?);
    let n = t.len();
    let data = run(py, |_| fit::basis_matrix(t, p, lmax))?;
    array2(py, data, [n, sh::num_coefficients(lmax)])
}

/// Evaluate series with (k, ncomp) coefficients at directions; returns (n, ncomp).
/// `tolerance`: None lets the size pick the route, 0 forces the exact recurrence, ε > 0
/// the fast route to ε.
#[pyfunction]
#[pyo3(signature = (theta, phi, coefficients, lmax, tolerance=None))]
fn synthesize<'py>(
    py: Python<'py>,
    theta: PyReadonlyArray1<'py, f64>,
    phi: PyReadonlyArray1<'py, f64>,
    coefficients: PyReadonlyArray2<'py, f64>,
    lmax: usize,
    tolerance: Option<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    let (t, p) = (slice(&theta, "theta")?, slice(&phi, "phi")?);
    let ncomp = coefficients.shape()[1];
    let c = coefficients.as_slice().map_err(|_| to_pyerr(ShrsError::param("coefficients", "must be C-contiguous")))?;
    let n = t.len();
    let data = run(py, |_| fit::synthesize_with(t, p, c, ncomp, lmax, tolerance))?;
    array2(py, data, [n, ncomp])
}

/// `Aᵀ V` for (n, ncomp) values at directions; returns (k, ncomp). `tolerance` as in
/// `synthesize`: None lets the size decide, 0 is the exact recurrence.
#[pyfunction]
#[pyo3(signature = (theta, phi, values, lmax, tolerance=None))]
fn adjoint<'py>(
    py: Python<'py>,
    theta: PyReadonlyArray1<'py, f64>,
    phi: PyReadonlyArray1<'py, f64>,
    values: PyReadonlyArray2<'py, f64>,
    lmax: usize,
    tolerance: Option<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    let (t, p) = (slice(&theta, "theta")?, slice(&phi, "phi")?);
    let ncomp = values.shape()[1];
    let v = values.as_slice().map_err(|_| to_pyerr(ShrsError::param("values", "must be C-contiguous")))?;
    let data = run(py, |interrupt| fit::adjoint_with(t, p, v, ncomp, lmax, tolerance, interrupt))?;
    let k = data.len() / ncomp.max(1);
    array2(py, data, [k, ncomp])
}

/// Least-squares fit; returns a dict of coefficients (k, ncomp), residuals (n, ncomp),
/// residual_norms (n,), msd, xsd, condition_estimate, solver (the route taken; `solver`
/// "auto" lets the dispatcher choose) and solver_info (iterations, residual and fallback of
/// the "pcg" route; empty for direct routes). `max_iterations` caps CG's iterations.
#[pyfunction]
#[pyo3(signature = (theta, phi, values, lmax, nu, regulariser, weights=None, solver="auto", max_iterations=None))]
#[allow(clippy::too_many_arguments)]
fn fit_directions<'py>(
    py: Python<'py>,
    theta: PyReadonlyArray1<'py, f64>,
    phi: PyReadonlyArray1<'py, f64>,
    values: PyReadonlyArray2<'py, f64>,
    lmax: usize,
    nu: f64,
    regulariser: &str,
    weights: Option<PyReadonlyArray1<'py, f64>>,
    solver: &str,
    max_iterations: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let (t, p) = (slice(&theta, "theta")?, slice(&phi, "phi")?);
    let ncomp = values.shape()[1];
    let v = values.as_slice().map_err(|_| to_pyerr(ShrsError::param("values", "must be C-contiguous")))?;
    let w = match &weights {
        Some(w) => Some(slice(w, "weights")?),
        None => None,
    };
    let regulariser = Regulariser::from_name(regulariser).map_err(to_pyerr)?;
    let options = FitOptions { lmax, nu, regulariser };
    let samples = Samples { theta: t, phi: p, values: v, ncomp, weights: w };
    let route = crate::routes::Route::from_name(solver).map_err(to_pyerr)?;
    let settings = crate::routes::pcg::Settings {
        fallback: route.is_none(),
        max_iterations: max_iterations.unwrap_or(crate::routes::pcg::DEFAULT_MAX_ITERATIONS),
        ..Default::default()
    };
    let (result, route) = run(py, |interrupt| crate::routes::fit_with(&samples, &options, route, &settings, interrupt))?;
    fit_result(py, result, t.len(), lmax, ncomp, route)
}

/// The dict every fit binding returns: coefficients (k, ncomp), residuals (n, ncomp),
/// residual_norms (n,), msd, xsd, condition_estimate, solver (the route) and solver_info
/// (the iterative route's record; empty for direct routes).
pub(crate) fn fit_result<'py>(
    py: Python<'py>,
    result: fit::Fit,
    n: usize,
    lmax: usize,
    ncomp: usize,
    route: crate::routes::Route,
) -> PyResult<Bound<'py, PyDict>> {
    let k = sh::num_coefficients(lmax);
    let out = PyDict::new(py);
    out.set_item("coefficients", array2(py, result.coefficients, [k, ncomp])?)?;
    out.set_item("residuals", array2(py, result.residuals, [n, ncomp])?)?;
    out.set_item("residual_norms", PyArray1::from_vec(py, result.residual_norms))?;
    out.set_item("msd", result.msd)?;
    out.set_item("xsd", result.xsd)?;
    out.set_item("condition_estimate", result.condition_estimate)?;
    out.set_item("solver", route.name())?;
    let info = PyDict::new(py);
    if let Some(it) = &result.iterative {
        info.set_item("method", "pcg")?;
        info.set_item("iterations", it.iterations)?;
        info.set_item("relative_residual", it.relative_residual)?;
        info.set_item("condition", it.condition)?;
        info.set_item("error_bound", it.error_bound)?;
        info.set_item("preconditioner", it.preconditioner)?;
        info.set_item("fallback", it.fallback.clone().unwrap_or_default())?;
    }
    out.set_item("solver_info", info)?;
    Ok(out)
}

/// msd and xsd over lmaxes × nus, each of shape (len(lmaxes), len(nus)).
#[pyfunction]
#[pyo3(signature = (theta, phi, radii, lmaxes, nus, regulariser, weights=None))]
#[allow(clippy::too_many_arguments)]
fn sweep<'py>(
    py: Python<'py>,
    theta: PyReadonlyArray1<'py, f64>,
    phi: PyReadonlyArray1<'py, f64>,
    radii: PyReadonlyArray1<'py, f64>,
    lmaxes: Vec<usize>,
    nus: Vec<f64>,
    regulariser: &str,
    weights: Option<PyReadonlyArray1<'py, f64>>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let (t, p, r) = (slice(&theta, "theta")?, slice(&phi, "phi")?, slice(&radii, "radii")?);
    let w = match &weights {
        Some(w) => Some(slice(w, "weights")?),
        None => None,
    };
    let regulariser = Regulariser::from_name(regulariser).map_err(to_pyerr)?;
    let samples = Samples { theta: t, phi: p, values: r, ncomp: 1, weights: w };
    let (msd, xsd) = run(py, |interrupt| fit::sweep(&samples, &lmaxes, &nus, regulariser, interrupt))?;
    let shape = [lmaxes.len(), nus.len()];
    Ok((array2(py, msd, shape)?, array2(py, xsd, shape)?))
}

/// (r, theta, phi) of (n, 3) points about a centre.
#[pyfunction]
fn spherical_coordinates<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'py, f64>,
    centre: [f64; 3],
) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>)> {
    let pts = rows::<3, f64>(&points, "points")?;
    let s = run(py, |_| geometry::spherical_coordinates(pts, centre))?;
    Ok((PyArray1::from_vec(py, s.r), PyArray1::from_vec(py, s.theta), PyArray1::from_vec(py, s.phi)))
}

/// Check vertices (finite, non-empty) and faces (indices in range).
#[pyfunction]
fn validate_mesh<'py>(py: Python<'py>, vertices: PyReadonlyArray2<'py, f64>, faces: PyReadonlyArray2<'py, i64>) -> PyResult<()> {
    let v = rows::<3, f64>(&vertices, "vertices")?;
    let f = rows::<3, i64>(&faces, "faces")?;
    run(py, |_| {
        geometry::validate_points(v, "mesh")?;
        geometry::check_faces(f, v.len())
    })
}

/// `faces` as they are, once checked against `vertices`: for the passes that read numpy's
/// `i64` indices directly rather than convert a large face array first.
pub(crate) fn checked_in_place<'a>(vertices: &[[f64; 3]], faces: &'a [[i64; 3]]) -> crate::Result<&'a [[i64; 3]]> {
    geometry::validate_points(vertices, "mesh")?;
    geometry::check_faces(faces, vertices.len())?;
    Ok(faces)
}

pub(crate) fn checked_faces(vertices: &[[f64; 3]], faces: &[[i64; 3]]) -> crate::Result<Vec<[u32; 3]>> {
    geometry::validate_points(vertices, "mesh")?;
    geometry::validate_faces(faces, vertices.len())
}

/// Barycentric vertex areas, shape (n,).
#[pyfunction]
fn vertex_areas<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    let areas = run(py, |_| Ok(geometry::vertex_areas(v, &checked_faces(v, f)?)))?;
    Ok(PyArray1::from_vec(py, areas))
}

/// Mean of the vertices (the paper's centre), independent of the thread count.
#[pyfunction]
fn vertex_centroid<'py>(py: Python<'py>, vertices: PyReadonlyArray2<'py, f64>) -> PyResult<[f64; 3]> {
    let v = rows::<3, f64>(&vertices, "vertices")?;
    run(py, |_| {
        geometry::validate_points(v, "mesh")?;
        Ok(geometry::vertex_centroid(v))
    })
}

/// Area-weighted surface centroid.
#[pyfunction]
fn area_centroid<'py>(py: Python<'py>, vertices: PyReadonlyArray2<'py, f64>, faces: PyReadonlyArray2<'py, i64>) -> PyResult<[f64; 3]> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    run(py, |_| Ok(geometry::area_centroid(v, &checked_faces(v, f)?)))
}

/// (face fraction, area fraction) of faces whose orientation flips under radial projection.
#[pyfunction]
fn radial_folds<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    centre: [f64; 3],
) -> PyResult<(f64, f64)> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    let folds = run(py, |_| Ok(geometry::radial_folds(v, checked_in_place(v, f)?, centre)))?;
    Ok((folds.face_fraction, folds.area_fraction))
}

/// Unit icosphere (vertices (V, 3), faces (F, 3)).
#[pyfunction]
fn icosphere<'py>(py: Python<'py>, subdivisions: i64) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    if subdivisions < 0 {
        return Err(to_pyerr(ShrsError::param("subdivisions", format!("{subdivisions}: must be >= 0"))));
    }
    let level = u32::try_from(subdivisions).unwrap_or(u32::MAX);
    let mesh = run(py, |_| sphere::icosphere(level))?;
    mesh_out(py, mesh)
}

/// Unit UV sphere (vertices (V, 3), faces (F, 3)).
#[pyfunction]
fn uv_sphere<'py>(py: Python<'py>, n_lat: usize, n_lon: usize) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let mesh = run(py, |_| sphere::uv_sphere(n_lat, n_lon))?;
    mesh_out(py, mesh)
}

/// Points `centre + r(u)·u` of a radial series along (V, 3) directions.
#[pyfunction]
fn radial_surface<'py>(
    py: Python<'py>,
    coefficients: PyReadonlyArray1<'py, f64>,
    lmax: usize,
    centre: [f64; 3],
    directions: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyAny>> {
    let c = slice(&coefficients, "coefficients")?;
    let d = rows::<3, f64>(&directions, "directions")?;
    let points = run(py, |_| crate::remesh::radial_surface(c, lmax, centre, d))?;
    let n = points.len();
    array2(py, points.into_flattened(), [n, 3])
}

/// Refuse `what` if it needs more than the memory budget.
#[pyfunction]
fn check_memory(what: String, requested: u64) -> PyResult<()> {
    memory::check(what, requested).map_err(to_pyerr)
}

/// (bytes, source) of the memory budget.
#[pyfunction]
fn memory_budget() -> (u64, &'static str) {
    memory::budget()
}

/// Bytes a fit needs by `solver`, or by the route the dispatcher would take for
/// `solver="auto"`.
#[pyfunction]
#[pyo3(signature = (n, lmax, ncomp, nu=0.0, regulariser="none", solver="normal-equations"))]
fn fit_bytes(n: usize, lmax: usize, ncomp: usize, nu: f64, regulariser: &str, solver: &str) -> PyResult<u64> {
    let regulariser = Regulariser::from_name(regulariser).map_err(to_pyerr)?;
    let options = FitOptions { lmax, nu, regulariser };
    let route = match crate::routes::Route::from_name(solver).map_err(to_pyerr)? {
        Some(route) => route,
        None => crate::routes::choose(n, &options, ncomp),
    };
    Ok(route.bytes(n, lmax, ncomp))
}

/// Raise `shrs.ParameterError` if `solver` cannot solve this fit, then `shrs.SolveError`
/// if an unregularised fit of `n` points cannot determine its coefficients. Fits call it
/// before weighing their memory, whose error would otherwise suggest a larger limit for a
/// fit that cannot succeed.
#[pyfunction]
fn check_determined(n: usize, lmax: usize, nu: f64, regulariser: &str, solver: &str) -> PyResult<()> {
    let regulariser = Regulariser::from_name(regulariser).map_err(to_pyerr)?;
    let options = FitOptions { lmax, nu, regulariser };
    if let Some(route) = crate::routes::Route::from_name(solver).map_err(to_pyerr)? {
        route.check_applies(&options).map_err(to_pyerr)?;
    }
    options.check_determined(n).map_err(to_pyerr)
}

/// Use this many worker threads (0 = one per core).
#[pyfunction]
fn set_num_threads(threads: usize) -> PyResult<()> {
    parallel::set_num_threads(threads).map_err(to_pyerr)
}

/// The number of worker threads.
#[pyfunction]
fn get_num_threads() -> usize {
    parallel::num_threads()
}

/// Panic on purpose, to test that panics become `shrs.InternalError`.
#[pyfunction]
fn _panic_for_test(py: Python<'_>) -> PyResult<()> {
    run(py, |_| -> crate::Result<()> { panic!("deliberate test panic") })
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("MAX_LMAX", fit::MAX_LMAX)?;
    m.add("MAX_ICOSPHERE_SUBDIVISIONS", sphere::MAX_ICOSPHERE_SUBDIVISIONS)?;
    m.add_function(wrap_pyfunction!(real_sh, m)?)?;
    m.add_function(wrap_pyfunction!(synthesize, m)?)?;
    m.add_function(wrap_pyfunction!(adjoint, m)?)?;
    m.add_function(wrap_pyfunction!(fit_directions, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(spherical_coordinates, m)?)?;
    m.add_function(wrap_pyfunction!(validate_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(vertex_areas, m)?)?;
    m.add_function(wrap_pyfunction!(area_centroid, m)?)?;
    m.add_function(wrap_pyfunction!(vertex_centroid, m)?)?;
    m.add_function(wrap_pyfunction!(radial_folds, m)?)?;
    m.add_function(wrap_pyfunction!(icosphere, m)?)?;
    m.add_function(wrap_pyfunction!(uv_sphere, m)?)?;
    m.add_function(wrap_pyfunction!(radial_surface, m)?)?;
    m.add_function(wrap_pyfunction!(check_memory, m)?)?;
    m.add_function(wrap_pyfunction!(memory_budget, m)?)?;
    m.add_function(wrap_pyfunction!(fit_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(check_determined, m)?)?;
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(get_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_test, m)?)?;
    reliability::register(m)?;
    coverage::register(m)?;
    spherical_map::register(m)?;
    nu_select::register(m)?;
    distance::register(m)?;
    Ok(())
}
