//! Bindings for [`crate::coverage`].

use numpy::{PyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

use super::{array2, checked_faces, rows, run_plain};

/// (face (V,) int64, -1 where no input face meets the ray; barycentric (V, 3)) of rays
/// from `centre` along `directions` through the input mesh.
#[pyfunction]
#[pyo3(signature = (vertices, faces, centre, directions, neighbours=8))]
fn ray_coverage<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    centre: [f64; 3],
    directions: PyReadonlyArray2<'py, f64>,
    neighbours: usize,
) -> PyResult<(Bound<'py, PyArray1<i64>>, Bound<'py, PyAny>)> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    let d = rows::<3, f64>(&directions, "directions")?;
    let cover = run_plain(py, |_| crate::coverage::ray_coverage(v, &checked_faces(v, f)?, centre, d, neighbours))?;
    let n = cover.face.len();
    Ok((PyArray1::from_vec(py, cover.face), array2(py, cover.barycentric.into_flattened(), [n, 3])?))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(ray_coverage, m)?)
}
