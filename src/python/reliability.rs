//! Bindings for the mesh-defect report behind shrs's data-quality warnings.

use numpy::PyReadonlyArray2;
use pyo3::prelude::*;

use super::{checked_faces, rows, run};
use crate::quality;

/// (degenerate faces, duplicate vertices, unreferenced vertices) of a mesh.
#[pyfunction]
fn mesh_defects<'py>(py: Python<'py>, vertices: PyReadonlyArray2<'py, f64>, faces: PyReadonlyArray2<'py, i64>) -> PyResult<(usize, usize, usize)> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    let d = run(py, |_| Ok(quality::mesh_defects(v, &checked_faces(v, f)?)))?;
    Ok((d.degenerate_faces, d.duplicate_vertices, d.unreferenced_vertices))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(mesh_defects, m)?)?;
    Ok(())
}
