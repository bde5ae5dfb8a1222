use super::*;

fn awkward_directions() -> (Vec<f64>, Vec<f64>) {
    // Poles, near-poles (scaled seeds at high order), the equator, both hemispheres,
    // and a count that leaves a partial batch.
    let theta = vec![0.0, 1e-9, 1e-3, 0.02, 0.3, 1.0, PI / 2.0, 2.0, 3.0, PI - 1e-4, PI - 1e-8, PI, 0.7, 2.9, 1.3, 0.05, 3.1];
    let phi: Vec<f64> = (0..theta.len()).map(|i| -3.1 + 0.37 * i as f64).collect();
    (theta, phi)
}

#[test]
fn batched_synthesis_equals_the_scalar_one() {
    let (theta, phi) = awkward_directions();
    for lmax in [0usize, 1, 7, 150, 700] {
        let k = sh::num_coefficients(lmax);
        let ncomp = if lmax == 7 { 3 } else { 1 };
        let coefficients: Vec<f64> =
            (0..k * ncomp).map(|j| (((j * 7919) % 1013) as f64 / 506.0 - 1.0) / (1.0 + (j / ncomp) as f64).sqrt()).collect();
        let got = synthesize(&theta, &phi, &coefficients, ncomp, lmax);
        let legendre = Legendre::new(lmax);
        let (mut scratch, mut acc, mut value) = (vec![0.0; lmax + 1], vec![0.0; 2 * ncomp], vec![0.0; ncomp]);
        let scale: f64 = coefficients.iter().map(|c| c.abs()).sum();
        for (i, (&t, &p)) in theta.iter().zip(&phi).enumerate() {
            sh::synthesize_point(&legendre, t, p, &coefficients, ncomp, &mut value, &mut scratch, &mut acc);
            for c in 0..ncomp {
                let diff = (got[i * ncomp + c] - value[c]).abs();
                assert!(diff < 1e-13 * scale, "lmax {lmax} point {i}: {} vs {}", got[i * ncomp + c], value[c]);
            }
        }
    }
}

#[test]
fn batched_adjoint_equals_the_transposed_basis_matrix() {
    let (theta, phi) = awkward_directions();
    let n = theta.len();
    for (lmax, ncomp) in [(0usize, 1usize), (9, 2), (400, 1)] {
        let k = sh::num_coefficients(lmax);
        let values: Vec<f64> = (0..n * ncomp).map(|i| ((i * 31) % 17) as f64 / 9.0 - 0.8).collect();
        let legendre = Legendre::new(lmax);
        let mut a = vec![0.0; n * k];
        for (i, row) in a.chunks_mut(k).enumerate() {
            sh::fill_row(&legendre, theta[i], phi[i], row, &mut vec![0.0; lmax + 1]);
        }
        let got = adjoint(&theta, &phi, &values, ncomp, lmax, &parallel::never).unwrap();
        for j in (0..k).step_by(7) {
            for c in 0..ncomp {
                let want: f64 = (0..n).map(|i| a[i * k + j] * values[i * ncomp + c]).sum();
                assert!((got[j * ncomp + c] - want).abs() < 1e-12, "lmax {lmax} j {j}: {} vs {want}", got[j * ncomp + c]);
            }
        }
    }
}
