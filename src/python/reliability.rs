//! Bindings for the mesh-defect report behind shrs's data-quality warnings, and the panic
//! hook that keeps a contained panic from printing to the user's terminal.

use std::sync::{Mutex, Once};

use numpy::PyReadonlyArray2;
use pyo3::prelude::*;

use super::{checked_in_place, rows, run_plain};
use crate::quality;

/// (degenerate faces, duplicate vertices, unreferenced vertices) of a mesh.
#[pyfunction]
fn mesh_defects<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
) -> PyResult<(usize, usize, usize)> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    let d = run_plain(py, |_| Ok(quality::mesh_defects(v, checked_in_place(v, f)?)))?;
    Ok((d.degenerate_faces, d.duplicate_vertices, d.unreferenced_vertices))
}

/// (degenerate faces, duplicate vertices, unreferenced vertices, radial fold face
/// fraction, radial fold area fraction about `centre`), from one pass over the faces.
#[pyfunction]
fn mesh_survey<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    centre: [f64; 3],
) -> PyResult<(usize, usize, usize, f64, f64)> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    let (d, folds) = run_plain(py, |_| Ok(quality::mesh_survey(v, checked_in_place(v, f)?, Some(centre))))?;
    let folds = folds.unwrap_or_default();
    Ok((d.degenerate_faces, d.duplicate_vertices, d.unreferenced_vertices, folds.face_fraction, folds.area_fraction))
}

/// Directed edges that more than one face uses in the same direction; see
/// [`quality::winding_conflicts`]. Indices are checked against the largest one, so a
/// negative index is an error rather than skipped.
#[pyfunction]
fn winding_conflicts<'py>(py: Python<'py>, faces: PyReadonlyArray2<'py, i64>) -> PyResult<usize> {
    let f = rows::<3, i64>(&faces, "faces")?;
    run_plain(py, |_| {
        let n_vertices = f.iter().flatten().copied().max().map_or(0, |m| m.max(-1) + 1) as usize;
        crate::geometry::check_faces(f, n_vertices)?;
        Ok(quality::winding_conflicts(f, n_vertices))
    })
}

/// The last panic's message and location, recorded by the hook for [`take_panic`].
static LAST_PANIC: Mutex<Option<String>> = Mutex::new(None);

/// Replace the default panic hook, which prints a message (and with `RUST_BACKTRACE` a
/// backtrace) to stderr, by one that records the message and where it happened: `run`
/// turns every panic into `shrs.InternalError` carrying that text, so the CLI can still
/// report it in one line. With `RUST_BACKTRACE` set the default output is kept for debugging.
fn install_panic_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let message = info
                .payload()
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| info.payload().downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic".into());
            let text = match info.location() {
                Some(at) => format!("{message} (at {}:{})", at.file(), at.line()),
                None => message,
            };
            *LAST_PANIC.lock().unwrap_or_else(|p| p.into_inner()) = Some(text);
            if std::env::var_os("RUST_BACKTRACE").is_some_and(|v| v != "0") {
                default(info);
            }
        }));
    });
}

/// The recorded text of the most recent panic, if any.
pub(crate) fn take_panic() -> Option<String> {
    LAST_PANIC.lock().unwrap_or_else(|p| p.into_inner()).take()
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    install_panic_hook();
    m.add_function(wrap_pyfunction!(mesh_defects, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_survey, m)?)?;
    m.add_function(wrap_pyfunction!(winding_conflicts, m)?)?;
    Ok(())
}
