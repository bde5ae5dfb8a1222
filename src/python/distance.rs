//! Bindings for closest points and ray crossings.

use numpy::{PyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

use super::{array2, checked_faces, rows, run_plain};
use crate::distance::{self, Bvh};

/// Closest points on the mesh (vertices (V, 3), faces (F, 3)) to (Q, 3) queries:
/// (distances (Q,), face indices (Q,), points (Q, 3)).
#[pyfunction]
fn closest_points<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    queries: PyReadonlyArray2<'py, f64>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<i64>>, Bound<'py, PyAny>)> {
    let (v, f, q) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?, rows::<3, f64>(&queries, "queries")?);
    let found = run_plain(py, |_| {
        let bvh = Bvh::new(v, &checked_faces(v, f)?)?;
        distance::closest_points(&bvh, q)
    })?;
    let n = found.len();
    let distances = found.iter().map(|c| c.distance).collect();
    let face = found.iter().map(|c| c.face as i64).collect();
    let points = found.iter().flat_map(|c| c.point).collect();
    Ok((PyArray1::from_vec(py, distances), PyArray1::from_vec(py, face), array2(py, points, [n, 3])?))
}

/// Number of surface crossings of the ray from `origin` along each of (D, 3) directions.
#[pyfunction]
fn ray_crossings<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    origin: [f64; 3],
    directions: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let (v, f, d) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?, rows::<3, f64>(&directions, "directions")?);
    let counts = run_plain(py, |_| {
        let bvh = Bvh::new(v, &checked_faces(v, f)?)?;
        distance::ray_crossing_counts(&bvh, origin, d)
    })?;
    Ok(PyArray1::from_vec(py, counts))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(closest_points, m)?)?;
    m.add_function(wrap_pyfunction!(ray_crossings, m)?)?;
    Ok(())
}
