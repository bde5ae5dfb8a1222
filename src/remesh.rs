//! Surfaces from fitted radial series: evaluation on a sphere sampling.

use crate::error::{Result, ShrsError};
use crate::fit;
use crate::sphere::TriMesh;

/// Place every vertex of a unit-sphere mesh at the fitted radius along its direction from
/// `centre`. The faces are kept, so a closed sphere mesh gives a closed surface.
///
/// Fails with [`ShrsError::NonFiniteResult`] if any radius is not finite.
pub fn remesh(coefficients: &[f64], lmax: usize, centre: [f64; 3], sphere: &TriMesh) -> Result<TriMesh> {
    let vertices = radial_surface(coefficients, lmax, centre, &sphere.vertices)?;
    Ok(TriMesh { vertices, faces: sphere.faces.clone() })
}

/// The surface point `centre + r(u)·u` along each direction `u` (normalised here).
pub fn radial_surface(coefficients: &[f64], lmax: usize, centre: [f64; 3], directions: &[[f64; 3]]) -> Result<Vec<[f64; 3]>> {
    if let Some(index) = directions.iter().position(|v| !v.iter().all(|c| c.is_finite()) || *v == [0.0; 3]) {
        return Err(ShrsError::NonFiniteInput { what: "directions (finite and non-zero)", index });
    }
    let (theta, phi): (Vec<f64>, Vec<f64>) = directions.iter().map(|v| (v[0].hypot(v[1]).atan2(v[2]), v[1].atan2(v[0]))).unzip();
    let radii = fit::synthesize(&theta, &phi, coefficients, 1, lmax)?;
    if let Some(index) = radii.iter().position(|r| !r.is_finite()) {
        return Err(ShrsError::NonFiniteResult { what: "remeshed radius", index });
    }
    Ok(directions
        .iter()
        .zip(&radii)
        .map(|(v, &r)| {
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [centre[0] + r * v[0] / n, centre[1] + r * v[1] / n, centre[2] + r * v[2] / n]
        })
        .collect())
}
