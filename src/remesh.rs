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
            // In units of the direction's largest component: its squared length would
            // underflow to 0 for [1e-320, 0, 0] and overflow for [1e308, 1e308, 0].
            let s = fit::unit_scale(v.iter().copied());
            let v = v.map(|c| c / s);
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [centre[0] + r * v[0] / n, centre[1] + r * v[1] / n, centre[2] + r * v[2] / n]
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_of_any_finite_length_give_the_same_point() {
        // r = 2 + 0.5·Y_10·√(4π/3)·... : a constant and a z term, so points differ by direction.
        let mut coefficients = vec![0.0; 4];
        coefficients[0] = 2.0 * (4.0 * std::f64::consts::PI).sqrt();
        coefficients[2] = 0.3;
        let centre = [0.25, -1.0, 0.5];
        for unit in [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, -3.0, 4.0]] {
            let want = radial_surface(&coefficients, 1, centre, &[unit]).unwrap()[0];
            // Powers of two, so the components keep their ratios even where they are subnormal.
            for exponent in [-1070, -1060, -600, 600, 1021] {
                let length = if exponent < -1000 { 2f64.powi(exponent + 100) * 2f64.powi(-100) } else { 2f64.powi(exponent) };
                let direction = unit.map(|c| c * length);
                let got = radial_surface(&coefficients, 1, centre, &[direction]).unwrap()[0];
                for axis in 0..3 {
                    assert!((got[axis] - want[axis]).abs() <= 1e-15 * 4.0, "{direction:?}: {got:?} against {want:?}");
                }
            }
        }
        // The two: a subnormal direction, and one whose squared length overflows.
        let along_x = radial_surface(&coefficients, 1, centre, &[[1.0, 0.0, 0.0]]).unwrap()[0];
        assert_eq!(radial_surface(&coefficients, 1, centre, &[[1e-320, 0.0, 0.0]]).unwrap()[0], along_x);
        let diagonal = radial_surface(&coefficients, 1, centre, &[[1.0, 1.0, 0.0]]).unwrap()[0];
        assert_eq!(radial_surface(&coefficients, 1, centre, &[[1e308, 1e308, 0.0]]).unwrap()[0], diagonal);
    }
}
