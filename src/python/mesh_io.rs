//! Bindings for [`crate::mesh::io`]: read a mesh file in Rust, with the GIL released.

use std::path::PathBuf;

use numpy::PyReadonlyArray2;
use pyo3::prelude::*;

use super::{checked_faces, mesh_out, rows, run_plain};
use crate::mesh::io;
use crate::mesh::Mesh;

/// (vertices (n, 3) float64, faces (m, 3) int64) of an OBJ, OFF, PLY or STL file, chosen
/// by its extension; `MeshFileError` naming the file for anything it cannot hold.
#[pyfunction]
fn read_mesh<'py>(py: Python<'py>, path: PathBuf) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let mesh = run_plain(py, |_| io::read(&path))?;
    mesh_out(py, mesh)
}

/// Write vertices and faces to `path` (format by extension), atomically.
#[pyfunction]
fn write_mesh<'py>(
    py: Python<'py>,
    path: PathBuf,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
) -> PyResult<()> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    run_plain(py, |_| io::write(&Mesh { vertices: v.to_vec(), faces: checked_faces(v, f)? }, &path))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(write_mesh, m)?)
}
