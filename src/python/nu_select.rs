//! Bindings for the automatic ν search.

use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::{fit_result, run, slice, to_pyerr};
use crate::error::ShrsError;
use crate::fit::{Regulariser, Samples};
use crate::nu_select::{self, Criterion};

/// Fit with ν chosen by "loo", "gcv" or "lcurve"; the dict of `fit_directions` plus the
/// chosen nu, the recorded curve (nus, scores, residual_norms, penalty_norms, dofs), the
/// effective dof and nu_scale. `radii` is `(n,)` (a radial fit) or `(n, c)` (c components
/// sharing one influence matrix, e.g. x, y, z of a spherical-map fit).
#[pyfunction]
#[pyo3(signature = (theta, phi, radii, lmax, regulariser, criterion, grid_points=30, weights=None))]
#[allow(clippy::too_many_arguments)]
fn fit_auto_nu<'py>(
    py: Python<'py>,
    theta: PyReadonlyArray1<'py, f64>,
    phi: PyReadonlyArray1<'py, f64>,
    radii: PyReadonlyArrayDyn<'py, f64>,
    lmax: usize,
    regulariser: &str,
    criterion: &str,
    grid_points: usize,
    weights: Option<PyReadonlyArray1<'py, f64>>,
) -> PyResult<Bound<'py, PyDict>> {
    let (t, p) = (slice(&theta, "theta")?, slice(&phi, "phi")?);
    let ncomp = match radii.shape() {
        [_] => 1,
        [_, c] if *c > 0 => *c,
        shape => return Err(to_pyerr(ShrsError::param("radii", format!("shape {shape:?}: give (n,) or (n, c) values")))),
    };
    let r = radii.as_slice().map_err(|_| to_pyerr(ShrsError::param("radii", "must be C-contiguous")))?;
    let w = match &weights {
        Some(w) => Some(slice(w, "weights")?),
        None => None,
    };
    let regulariser = Regulariser::from_name(regulariser).map_err(to_pyerr)?;
    let criterion = Criterion::from_name(criterion).map_err(to_pyerr)?;
    let samples = Samples { theta: t, phi: p, values: r, ncomp, weights: w };
    let (result, search, route) = run(py, |interrupt| nu_select::fit_auto(&samples, lmax, regulariser, criterion, grid_points, interrupt))?;
    let out = fit_result(py, result, t.len(), lmax, ncomp, route)?;
    out.set_item("nu", search.nu)?;
    out.set_item("criterion", search.criterion.name())?;
    out.set_item("nus", PyArray1::from_vec(py, search.nus))?;
    out.set_item("scores", PyArray1::from_vec(py, search.scores))?;
    out.set_item("curve_residual_norms", PyArray1::from_vec(py, search.residual_norms))?;
    out.set_item("curve_penalty_norms", PyArray1::from_vec(py, search.penalty_norms))?;
    out.set_item("dofs", PyArray1::from_vec(py, search.dofs))?;
    out.set_item("dof", search.dof)?;
    out.set_item("nu_scale", search.nu_scale)?;
    Ok(out)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(fit_auto_nu, m)?)?;
    Ok(())
}
