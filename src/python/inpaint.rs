//! Bindings for hole filling that keeps the input (`crate::inpaint`).

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use super::{array2, checked_faces, rows, run};
use crate::inpaint::{self, InpaintOptions};

/// Fill every hole of (vertices (V, 3), faces (F, 3)) with a patch; returns a dict.
/// `lmax` / `nu` (scale-free) of None are chosen on synthetic holes.
#[pyfunction]
#[pyo3(signature = (vertices, faces, lmax=None, nu=None))]
fn inpaint_patches<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    lmax: Option<usize>,
    nu: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let (v, f) = (rows::<3, f64>(&vertices, "vertices")?, rows::<3, i64>(&faces, "faces")?);
    let options = InpaintOptions { lmax, nu };
    let result = run(py, |interrupt| inpaint::inpaint(v, &checked_faces(v, f)?, &options, interrupt))?;
    let out = PyDict::new(py);
    let n = result.points.len();
    out.set_item("vertices", array2(py, result.points.into_flattened(), [n, 3])?)?;
    let flat: Vec<i64> = result.faces.iter().flatten().map(|&i| i64::from(i)).collect();
    out.set_item("faces", PyArray1::from_vec(py, flat).reshape([result.faces.len(), 3])?)?;
    out.set_item("input_vertices", result.input_vertices)?;
    out.set_item("input_faces", result.input_faces)?;
    let holes = PyList::empty(py);
    for hole in &result.holes {
        let h = PyDict::new(py);
        h.set_item("boundary", hole.boundary)?;
        h.set_item("vertices", hole.vertices)?;
        h.set_item("faces", hole.faces)?;
        h.set_item("chart", hole.chart)?;
        h.set_item("fill", hole.fill)?;
        h.set_item("crossing_faces", hole.crossing_faces)?;
        h.set_item("lmax", hole.settings.lmax)?;
        h.set_item("nu", hole.settings.nu)?;
        h.set_item("raw_nu", hole.settings.raw_nu)?;
        h.set_item("shape", hole.settings.shape)?;
        h.set_item("reason", hole.settings.reason.as_str())?;
        holes.append(h)?;
    }
    out.set_item("holes", holes)?;
    let s = &result.settings;
    let settings = PyDict::new(py);
    settings.set_item("lmax", s.lmax)?;
    settings.set_item("nu", s.nu)?;
    settings.set_item("raw_nu", s.raw_nu)?;
    settings.set_item("shape", s.shape)?;
    settings.set_item("reason", s.reason.as_str())?;
    let scores = PyList::empty(py);
    for c in &s.scores {
        scores.append((c.lmax, c.nu, c.shape, c.error))?;
    }
    settings.set_item("scores", scores)?;
    out.set_item("settings", settings)?;
    out.set_item("centre", result.centre.to_vec())?;
    out.set_item("msd", result.msd)?;
    out.set_item("watertight", result.watertight)?;
    out.set_item("genus", result.genus)?;
    Ok(out)
}

/// The scale-free ν of a raw ν on `n_vertices` vertices ([`crate::inpaint::scale_free_nu`]).
#[pyfunction]
fn scale_free_nu(nu: f64, n_vertices: usize) -> f64 {
    crate::inpaint::scale_free_nu(nu, n_vertices)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(inpaint_patches, m)?)?;
    m.add_function(wrap_pyfunction!(scale_free_nu, m)?)?;
    Ok(())
}
