//! Bindings for the spherical map (`crate::spherical_map`).

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::{array2, rows, run_plain, run_watched, to_pyerr};
use crate::geometry;
use crate::spherical_map::{self as map, locate::Locator, AreaDistortion, MapOptions};

fn faces_u32(vertices: &[[f64; 3]], faces: &[[i64; 3]]) -> crate::Result<Vec<[u32; 3]>> {
    geometry::validate_points(vertices, "mesh")?;
    geometry::validate_faces(faces, vertices.len())
}

fn distortion_dict<'py>(py: Python<'py>, d: &AreaDistortion) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("p5", d.p5)?;
    out.set_item("p95", d.p95)?;
    out.set_item("mean_abs_log", d.mean_abs_log)?;
    Ok(out)
}

fn faces_out<'py>(py: Python<'py>, faces: &[[u32; 3]]) -> PyResult<Bound<'py, PyAny>> {
    let flat: Vec<i64> = faces.iter().flatten().map(|&v| i64::from(v)).collect();
    Ok(PyArray1::from_vec(py, flat).reshape([faces.len(), 3])?.into_any())
}

// The signature below needs a literal default for its text signature (stubtest reads it).
const _: () = assert!(map::COARSE_TO_FINE_ABOVE == 2_000);

/// Bijective area-balanced map of a genus-0 mesh onto the unit sphere; returns a dict.
#[pyfunction]
#[pyo3(signature = (vertices, faces, max_iterations=150, stiffness_exponent=0.3, boundary_scale=0.25, passes=10, mobius=true, coarse_to_fine_above=2_000))]
fn spherical_map<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    max_iterations: usize,
    stiffness_exponent: f64,
    boundary_scale: f64,
    passes: usize,
    mobius: bool,
    coarse_to_fine_above: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    let options = MapOptions { max_iterations, stiffness_exponent, boundary_scale, passes, mobius, coarse_to_fine_above };
    let result = run_watched(py, |interrupt| map::spherical_map(v, &faces_u32(v, f)?, &options, interrupt))?;
    let out = PyDict::new(py);
    let n = result.points.len();
    out.set_item("points", array2(py, result.points.into_flattened(), [n, 3])?)?;
    let nw = result.welded_points.len();
    out.set_item("welded_points", array2(py, result.welded_points.into_flattened(), [nw, 3])?)?;
    let vertex_map: Vec<i64> = result.vertex_map.iter().map(|&w| i64::from(w)).collect();
    out.set_item("vertex_map", PyArray1::from_vec(py, vertex_map))?;
    out.set_item("faces", faces_out(py, &result.faces)?)?;
    out.set_item("original_faces", result.original_faces)?;
    out.set_item("holes", result.holes)?;
    out.set_item("flipped", result.flipped)?;
    out.set_item("distortion", distortion_dict(py, &result.distortion)?)?;
    out.set_item("conformal_distortion", distortion_dict(py, &result.conformal_distortion)?)?;
    out.set_item("iterations", result.iterations)?;
    out.set_item("best_iteration", result.best_iteration)?;
    out.set_item("passes", result.passes)?;
    out.set_item("mobius_shift", result.mobius_shift)?;
    out.set_item("coarse_vertices", result.coarse_vertices)?;
    Ok(out)
}

/// (p5, p95, mean |log|) of the per-face ratio of sphere-area share to mesh-area share.
#[pyfunction]
fn area_distortion<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    sphere: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
) -> PyResult<(f64, f64, f64)> {
    let (v, s, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, f64>(&sphere, "sphere")?, rows::<3, i64>(&faces, "faces")?);
    if s.len() != v.len() {
        return Err(to_pyerr(crate::ShrsError::LengthMismatch { what: "sphere", got: s.len(), expected: v.len() }));
    }
    let d = run_plain(py, |_| Ok(map::area_distortion(v, s, &faces_u32(v, f)?)))?;
    Ok((d.p5, d.p95, d.mean_abs_log))
}

/// Faces of a spherical mesh whose orientation is reversed or degenerate.
#[pyfunction]
fn flipped_faces<'py>(py: Python<'py>, sphere: PyReadonlyArray2<'py, f64>, faces: PyReadonlyArray2<'py, i64>) -> PyResult<usize> {
    let (s, f) = (rows::<3, f64>(&sphere, "sphere")?, rows::<3, i64>(&faces, "faces")?);
    run_plain(py, |_| Ok(map::flipped_faces(s, &faces_u32(s, f)?)))
}

/// For each query direction, the index of the spherical-mesh face that contains it.
#[pyfunction]
fn locate_on_sphere<'py>(
    py: Python<'py>,
    sphere: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    queries: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let (s, f, q) = (rows::<3, f64>(&sphere, "sphere")?, rows::<3, i64>(&faces, "faces")?, rows::<3, f64>(&queries, "queries")?);
    let found = run_plain(py, |_| {
        let faces = faces_u32(s, f)?;
        geometry::validate_points(q, "query directions")?;
        Ok(Locator::new(s, &faces).locate_all(q))
    })?;
    Ok(PyArray1::from_vec(py, found.into_iter().map(i64::from).collect()))
}

/// Add this module's functions to `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(spherical_map, m)?)?;
    m.add_function(wrap_pyfunction!(area_distortion, m)?)?;
    m.add_function(wrap_pyfunction!(flipped_faces, m)?)?;
    m.add_function(wrap_pyfunction!(locate_on_sphere, m)?)?;
    Ok(())
}
