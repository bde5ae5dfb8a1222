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
mod inpaint;
mod mesh_io;
mod nu_select;
mod reliability;
mod spherical_map;

pub(crate) fn to_pyerr(error: ShrsError) -> PyErr {
    let message = error.to_string();
    let class = match error.kind() {
        ErrorKind::Mesh => "MeshError",
        ErrorKind::MeshFile => "MeshFileError",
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

/// Refuse an unreadable `SHRS_MAX_MEMORY` or `SHRS_NUM_THREADS` before any work, and have
/// the thread pool running in this process (again, after a `fork()`); when the system
/// allowed fewer threads than asked for, say so with a `RuntimeWarning`.
pub(crate) fn environment(py: Python<'_>) -> PyResult<()> {
    memory::check_environment().map_err(to_pyerr)?;
    if let Some(notice) = parallel::ready().map_err(to_pyerr)? {
        let message = std::ffi::CString::new(notice).unwrap_or_default();
        PyErr::warn(py, &py.get_type::<pyo3::exceptions::PyRuntimeWarning>(), &message, 1)?;
    }
    Ok(())
}

/// Run `work` with the GIL released, interruptible by signals, with panics contained.
///
/// `work` runs on the caller's thread, where Python delivers signals: a poll made there
/// asks Python and, on a pending signal, raises a flag that polls from other threads read.
/// Polls made only inside the pool while the caller waits would never see a signal; such
/// work goes through [`run_watched`] instead.
pub(crate) fn run<T: Send>(py: Python<'_>, work: impl FnOnce(fit::Interrupt<'_>) -> crate::Result<T> + Send) -> PyResult<T> {
    use std::sync::atomic::{AtomicBool, Ordering};
    environment(py)?;
    finish(py.detach(|| {
        let caller = std::thread::current().id();
        let stop = AtomicBool::new(false);
        let interrupt = || {
            if std::thread::current().id() == caller && !stop.load(Ordering::Relaxed) && Python::attach(|py| py.check_signals().is_err()) {
                stop.store(true, Ordering::Relaxed);
            }
            stop.load(Ordering::Relaxed)
        };
        std::panic::catch_unwind(AssertUnwindSafe(|| work(&interrupt)))
    }))
}

/// [`run`] for work that polls its interrupt from inside the pool (the spherical map),
/// on a helper thread while the caller's thread watches for signals (see [`watched`]).
/// The helper costs a spawn and two hand-overs per call, so only such work uses it.
pub(crate) fn run_watched<T: Send>(py: Python<'_>, work: impl FnOnce(fit::Interrupt<'_>) -> crate::Result<T> + Send) -> PyResult<T> {
    environment(py)?;
    finish(py.detach(|| watched(work)))
}

/// [`run`] for work that never polls for interrupts.
pub(crate) fn run_plain<T: Send>(py: Python<'_>, work: impl FnOnce(fit::Interrupt<'_>) -> crate::Result<T> + Send) -> PyResult<T> {
    environment(py)?;
    finish(py.detach(|| std::panic::catch_unwind(AssertUnwindSafe(|| work(&fit::never)))))
}

fn finish<T>(outcome: std::thread::Result<crate::Result<T>>) -> PyResult<T> {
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

/// How often the caller's thread asks Python for a pending signal while `work` runs.
const SIGNAL_POLL: std::time::Duration = std::time::Duration::from_millis(20);

/// Run `work` on a helper thread while this thread, the caller's, asks Python every
/// [`SIGNAL_POLL`] whether a signal is pending, and raises a flag that `work`'s polls
/// read. Python runs signal handlers only on its main thread, so a poll that asked Python
/// itself would see Ctrl-C only when made on the caller's thread, never from inside the
/// pool, where the spherical map and other phases poll; the flag is seen from any thread,
/// without the GIL. Panics are caught on the helper thread.
fn watched<T: Send>(work: impl FnOnce(fit::Interrupt<'_>) -> crate::Result<T> + Send) -> std::thread::Result<crate::Result<T>> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::mpsc;
    let stop = AtomicBool::new(false);
    let flagged = || stop.load(Ordering::Relaxed);
    let pending = std::sync::Mutex::new(Some(work));
    let take = || pending.lock().unwrap_or_else(|p| p.into_inner()).take();
    std::thread::scope(|scope| {
        let (sender, receiver) = mpsc::channel::<()>();
        let spawned = std::thread::Builder::new()
            // The caller's own thread would have the main thread's 8 MiB.
            .stack_size(8 << 20)
            .name("shrs-call".into())
            .spawn_scoped(scope, || {
                let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| match take() {
                    Some(work) => work(&flagged),
                    None => Err(crate::ShrsError::Internal("the call's work was taken twice".into())),
                }));
                drop(sender);
                outcome
            });
        let Ok(helper) = spawned else {
            // No thread to spare (a process limit): poll Python directly, on this thread.
            let interrupt = || Python::attach(|py| py.check_signals().is_err());
            return std::panic::catch_unwind(AssertUnwindSafe(|| match take() {
                Some(work) => work(&interrupt),
                None => Err(crate::ShrsError::Internal("the call's work was taken twice".into())),
            }));
        };
        while let Err(mpsc::RecvTimeoutError::Timeout) = receiver.recv_timeout(SIGNAL_POLL) {
            if !stop.load(Ordering::Relaxed) && Python::attach(|py| py.check_signals().is_err()) {
                stop.store(true, Ordering::Relaxed);
            }
        }
        helper.join().unwrap_or_else(Err)
    })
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

pub(crate) fn mesh_out<'py>(py: Python<'py>, mesh: sphere::TriMesh) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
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
    let data = run_plain(py, |_| fit::basis_matrix(t, p, lmax))?;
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
    let data = run_plain(py, |_| fit::synthesize_with(t, p, c, ncomp, lmax, tolerance))?;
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
        info.set_item("cg_error_bound", it.error_bound)?;
        info.set_item("preconditioner", it.preconditioner)?;
        info.set_item("fallback", it.fallback.clone().unwrap_or_default())?;
    }
    // Every route's: the bound on the coefficients' error against the exact solution.
    info.set_item("error_bound", result.error_bound)?;
    info.set_item("refinements", result.refinements)?;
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
    let (msd, xsd) = run(py, |interrupt| crate::routes::sweep(&samples, &lmaxes, &nus, regulariser, interrupt))?;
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
    let s = run_plain(py, |_| geometry::spherical_coordinates(pts, centre))?;
    Ok((PyArray1::from_vec(py, s.r), PyArray1::from_vec(py, s.theta), PyArray1::from_vec(py, s.phi)))
}

/// Check vertices (finite, non-empty) and faces (indices in range).
#[pyfunction]
fn validate_mesh<'py>(py: Python<'py>, vertices: PyReadonlyArray2<'py, f64>, faces: PyReadonlyArray2<'py, i64>) -> PyResult<()> {
    let v = rows::<3, f64>(&vertices, "vertices")?;
    let f = rows::<3, i64>(&faces, "faces")?;
    run_plain(py, |_| {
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
    let areas = run_plain(py, |_| Ok(geometry::vertex_areas(v, &checked_faces(v, f)?)))?;
    Ok(PyArray1::from_vec(py, areas))
}

/// A power of two near the largest |value| of an (n, 3) array: the unit a fit works in.
#[pyfunction]
fn unit_scale(values: PyReadonlyArray2<'_, f64>) -> PyResult<f64> {
    Ok(fit::unit_scale(values.as_array().iter().copied()))
}

/// Mean of the vertices (the paper's centre), independent of the thread count.
#[pyfunction]
fn vertex_centroid<'py>(py: Python<'py>, vertices: PyReadonlyArray2<'py, f64>) -> PyResult<[f64; 3]> {
    let v = rows::<3, f64>(&vertices, "vertices")?;
    run_plain(py, |_| {
        geometry::validate_points(v, "mesh")?;
        Ok(geometry::vertex_centroid(v))
    })
}

/// Area-weighted surface centroid.
#[pyfunction]
fn area_centroid<'py>(py: Python<'py>, vertices: PyReadonlyArray2<'py, f64>, faces: PyReadonlyArray2<'py, i64>) -> PyResult<[f64; 3]> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    run_plain(py, |_| Ok(geometry::area_centroid(v, &checked_faces(v, f)?)))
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
    let folds = run_plain(py, |_| Ok(geometry::radial_folds(v, checked_in_place(v, f)?, centre)))?;
    Ok((folds.face_fraction, folds.area_fraction))
}

/// Unit icosphere (vertices (V, 3), faces (F, 3)).
#[pyfunction]
fn icosphere<'py>(py: Python<'py>, subdivisions: i64) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    if subdivisions < 0 {
        return Err(to_pyerr(ShrsError::param("subdivisions", format!("{subdivisions}: must be >= 0"))));
    }
    let level = u32::try_from(subdivisions).unwrap_or(u32::MAX);
    let mesh = run_plain(py, |_| sphere::icosphere(level))?;
    mesh_out(py, mesh)
}

/// Unit UV sphere (vertices (V, 3), faces (F, 3)).
#[pyfunction]
fn uv_sphere<'py>(py: Python<'py>, n_lat: usize, n_lon: usize) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let mesh = run_plain(py, |_| sphere::uv_sphere(n_lat, n_lon))?;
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
    let points = run_plain(py, |_| crate::remesh::radial_surface(c, lmax, centre, d))?;
    let n = points.len();
    array2(py, points.into_flattened(), [n, 3])
}

/// Refuse `what` if it needs more than the memory budget.
#[pyfunction]
fn check_memory(py: Python<'_>, what: String, requested: u64) -> PyResult<()> {
    environment(py)?;
    memory::check(what, requested).map_err(to_pyerr)
}

/// (bytes, source) of the memory budget.
#[pyfunction]
fn memory_budget() -> PyResult<(u64, &'static str)> {
    memory::budget().map_err(to_pyerr)
}

/// Bytes a fit needs by `solver`, or by the route the dispatcher would take for
/// `solver="auto"`; with a `nu_rule` ("loo", "gcv", "lcurve") the bytes of the ν search,
/// which assembles and eigendecomposes its own system whatever the solver. This is the
/// figure the fit checks against the memory budget before it allocates.
#[pyfunction]
#[pyo3(signature = (n, lmax, ncomp, nu=0.0, regulariser="none", solver="normal-equations", nu_rule=None))]
#[allow(clippy::too_many_arguments)]
fn fit_bytes(
    py: Python<'_>,
    n: usize,
    lmax: usize,
    ncomp: usize,
    nu: f64,
    regulariser: &str,
    solver: &str,
    nu_rule: Option<&str>,
) -> PyResult<u64> {
    // The estimate counts per-thread buffers, so the pool must be known.
    environment(py)?;
    let regulariser = Regulariser::from_name(regulariser).map_err(to_pyerr)?;
    if let Some(rule) = nu_rule {
        let criterion = crate::nu_select::Criterion::from_name(rule).map_err(to_pyerr)?;
        return Ok(crate::nu_select::bytes(n, lmax, ncomp, regulariser, criterion, NU_GRID_POINTS).saturating_add(wrapper_bytes(n, ncomp)));
    }
    let options = FitOptions { lmax, nu, regulariser };
    let route = match crate::routes::Route::from_name(solver).map_err(to_pyerr)? {
        Some(route) => route,
        None => crate::routes::choose(n, &options, ncomp),
    };
    Ok(route.bytes(n, lmax, ncomp).saturating_add(wrapper_bytes(n, ncomp)))
}

/// Bytes of the per-point arrays `shrs.fit` holds beside the route's own work: the
/// coordinates and their centred copy, θ, φ and the weights, the values, and the fitted
/// values and residuals it returns. Without them the figure was a third under the peak
/// at 200,000 points (pcg, lmax 100).
fn wrapper_bytes(n: usize, ncomp: usize) -> u64 {
    crate::memory::f64_bytes(n as u128 * (9 + 3 * ncomp as u128))
}

/// The ν grid every ν search records (as `shrs.fit` passes it to `fit_auto_nu`).
const NU_GRID_POINTS: usize = 30;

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
fn get_num_threads(py: Python<'_>) -> PyResult<usize> {
    environment(py)?;
    Ok(parallel::num_threads())
}

/// Panic on purpose, to test that panics become `shrs.InternalError`.
#[pyfunction]
fn _panic_for_test(py: Python<'_>) -> PyResult<()> {
    run_plain(py, |_| -> crate::Result<()> { panic!("deliberate test panic") })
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
    m.add_function(wrap_pyfunction!(unit_scale, m)?)?;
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
    inpaint::register(m)?;
    mesh_io::register(m)?;
    Ok(())
}
