use super::spectrum::{eigen, eigen_now, weighted_norm_squared};
use super::*;

use crate::test_support::fibonacci as directions;

#[test]
fn the_eigendecomposition_is_abandoned_at_once_when_interrupted() {
    let n = 700;
    let matrix = Mat::<f64>::from_fn(n, n, |i, j| 1.0 / (1.0 + i.abs_diff(j) as f64) + if i == j { n as f64 } else { 0.0 });
    let (values, vectors) = eigen(matrix.clone(), &fit::never).unwrap();
    let (want_values, want_vectors) = parallel::install(|| eigen_now(matrix.as_ref())).unwrap();
    assert_eq!(values, want_values);
    assert_eq!(vectors, want_vectors);
    // An interrupt already set stops it before the solve starts.
    assert_eq!(eigen(matrix, &|| true).unwrap_err(), ShrsError::Interrupted);
    // One that comes during the solve is heard at the next poll, one EIGEN_POLL in: long
    // before a 1,600² solve ends even on a fast idle machine (a 700² one took under 50 ms
    // here). How long it takes is measured in docs/reliability.md, not here.
    let n = 1600;
    let big = Mat::<f64>::from_fn(n, n, |i, j| 1.0 / (1.0 + i.abs_diff(j) as f64) + if i == j { n as f64 } else { 0.0 });
    let polls = std::sync::atomic::AtomicUsize::new(0);
    let later = || polls.fetch_add(1, std::sync::atomic::Ordering::Relaxed) >= 1;
    assert_eq!(eigen(big, &later).unwrap_err(), ShrsError::Interrupted);
    assert_eq!(polls.load(std::sync::atomic::Ordering::Relaxed), 2);
}

#[test]
fn spectral_scores_match_direct_solves() {
    let lmax = 6;
    let (theta, phi) = directions(300);
    let radii: Vec<f64> = theta
        .iter()
        .zip(&phi)
        .enumerate()
        .map(|(i, (t, p))| 2.0 + 0.3 * t.cos() * p.sin() + 0.05 * ((i * 7919) % 13) as f64 / 13.0)
        .collect();
    let weights: Vec<f64> = (0..300).map(|i| if i % 10 == 0 { 0.0 } else { 0.5 + (i % 3) as f64 }).collect();
    for weights in [None, Some(&weights[..])] {
        for regulariser in [Regulariser::LaplaceBeltrami, Regulariser::Identity] {
            let samples = Samples { theta: &theta, phi: &phi, values: &radii, ncomp: 1, weights };
            let system = NormalEquations::assemble(&samples, lmax, &fit::never).unwrap();
            let spectrum = Spectrum::new(&system, &samples, lmax, regulariser).unwrap();
            for nu in [1e-6, 1e-3, 0.1] {
                let options = FitOptions { lmax, nu, regulariser };
                let x = system.solve(&options).unwrap().coefficients;
                let fitted = fit::synthesize(&theta, &phi, &x, 1, lmax).unwrap();
                let w = |i: usize| weights.map_or(1.0, |w| w[i]);
                let rss: f64 = (0..300).map(|i| w(i) * (radii[i] - fitted[i]).powi(2)).sum();
                let pen: f64 = x.iter().enumerate().map(|(j, v)| regulariser.penalty(sh::degree(j)) * v * v).sum();
                assert!((spectrum.rss(nu) - rss).abs() <= 1e-9 * rss.max(1e-12), "rss {} vs {rss}", spectrum.rss(nu));
                assert!((spectrum.penalty_squared(nu) - pen).abs() <= 1e-8 * pen.max(1e-12));
                // trace H by probing with unit right-hand sides is too slow here; check its limits instead.
                let dof = spectrum.dof(nu);
                assert!(dof > 1.0 - 1e-12 && dof < 49.0 + 1e-12);
            }
            assert!((spectrum.dof(1e-14) - 49.0).abs() < 1e-3);
            let floor = if regulariser == Regulariser::LaplaceBeltrami { 1.0 } else { 0.0 };
            assert!((spectrum.dof(1e14) - floor).abs() < 1e-3);
        }
    }
}

/// The kernel form must give the primal form's scores, with fewer and with more points
/// than coefficients.
#[test]
fn kernel_form_matches_the_primal_form() {
    for (n, lmax) in [(70usize, 10usize), (400, 8)] {
        let (theta, phi) = directions(n);
        let radii: Vec<f64> = theta.iter().zip(&phi).map(|(t, p)| 1.5 + 0.2 * (2.0 * t).cos() + 0.1 * (3.0 * p).sin() * t.sin()).collect();
        let weights: Vec<f64> = (0..n).map(|i| if i % 7 == 0 { 0.0 } else { 1.0 + (i % 4) as f64 * 0.25 }).collect();
        for regulariser in [Regulariser::LaplaceBeltrami, Regulariser::Identity] {
            let samples = Samples { theta: &theta, phi: &phi, values: &radii, ncomp: 1, weights: Some(&weights) };
            let system = NormalEquations::assemble(&samples, lmax, &fit::never).unwrap();
            let primal = Spectrum::new(&system, &samples, lmax, regulariser).unwrap();
            let kernel = Spectrum::from_kernel(&samples, lmax, regulariser).unwrap();
            assert!((primal.nu_scale() - kernel.nu_scale()).abs() < 1e-10 * primal.nu_scale());
            for nu in [1e-5, 1e-3, 0.1, 10.0] {
                // Absolute slack for round-off in RSS(0) = ‖b‖² − Σ…, relative to ‖b‖².
                let slack = 1e-11 * weighted_norm_squared(&samples);
                let close =
                    |a: f64, b: f64, what: &str| assert!((a - b).abs() <= 1e-7 * a.abs() + slack, "{what} {a} vs {b} (n {n}, nu {nu})");
                close(primal.rss(nu), kernel.rss(nu), "rss");
                close(primal.penalty_squared(nu), kernel.penalty_squared(nu), "penalty");
                close(primal.dof(nu), kernel.dof(nu), "dof");
            }
        }
    }
}

#[test]
fn gcv_recovers_the_noise_level_roughly() {
    // A smooth series plus deterministic pseudo-noise: the GCV fit must beat both
    // extremes on the noise-free truth.
    let lmax = 12;
    let (theta, phi) = directions(1200);
    let k = sh::num_coefficients(lmax);
    let truth: Vec<f64> = (0..k)
        .map(|j| {
            if j == 0 {
                6.0
            } else if sh::degree(j) <= 4 {
                0.2 / (1 + j) as f64
            } else {
                0.0
            }
        })
        .collect();
    let clean = fit::synthesize(&theta, &phi, &truth, 1, lmax).unwrap();
    let mut state = 12345u64;
    let noisy: Vec<f64> = clean
        .iter()
        .map(|c| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            c + 0.02 * (((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5)
        })
        .collect();
    let samples = Samples::radial(&theta, &phi, &noisy);
    let (fit_gcv, search, _) = fit_auto(&samples, lmax, Regulariser::LaplaceBeltrami, Criterion::Gcv, 30, &fit::never).unwrap();
    let error = |x: &[f64]| {
        let f = fit::synthesize(&theta, &phi, x, 1, lmax).unwrap();
        f.iter().zip(&clean).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
    };
    let (ls, _) = crate::routes::fit(&samples, &FitOptions { lmax, nu: 0.0, regulariser: Regulariser::None }, None, &fit::never).unwrap();
    assert!(error(&fit_gcv.coefficients) < 0.5 * error(&ls.coefficients));
    assert!(search.dof > 1.0 && search.dof < k as f64);
    assert_eq!(search.nus.len(), 30);
    // With i.i.d. noise on near-uniform directions, leave-one-out and GCV agree.
    let (fit_loo, loo, _) = fit_auto(&samples, lmax, Regulariser::LaplaceBeltrami, Criterion::Loo, 30, &fit::never).unwrap();
    assert!(error(&fit_loo.coefficients) < 0.5 * error(&ls.coefficients));
    assert!(loo.nu > search.nu / 4.0 && loo.nu < search.nu * 4.0, "loo {} gcv {}", loo.nu, search.nu);
    let (_, lcurve, _) = fit_auto(&samples, lmax, Regulariser::LaplaceBeltrami, Criterion::LCurve, 30, &fit::never).unwrap();
    assert!(lcurve.nu > search.nus[0] && lcurve.nu < search.nus[29]);
}

/// Leave-one-out scores from the spectrum must equal brute force: refit without each
/// point in turn and predict it. Primal (n > k) and kernel (n < k) forms, both penalties.
#[test]
fn leave_one_out_scores_equal_refits_without_each_point() {
    for (n, lmax, nc) in [(120usize, 5usize, 1usize), (30, 6, 1), (100, 4, 3), (24, 5, 3)] {
        let (theta, phi) = directions(n);
        let radii: Vec<f64> = theta
            .iter()
            .zip(&phi)
            .enumerate()
            .flat_map(|(i, (t, p))| (0..nc).map(move |c| (i, c, t, p)))
            .map(|(i, c, t, p)| {
                2.0 + 0.3 * (2.0 * t + c as f64).cos() + 0.2 * (p + c as f64).sin() * t.sin() + 0.03 * ((i * 7919 + c) % 17) as f64 / 17.0
            })
            .collect();
        let weights: Vec<f64> = (0..n).map(|i| if i % 11 == 3 { 0.0 } else { 0.5 + (i % 4) as f64 * 0.5 }).collect();
        for regulariser in [Regulariser::LaplaceBeltrami, Regulariser::Identity] {
            let samples = Samples { theta: &theta, phi: &phi, values: &radii, ncomp: nc, weights: Some(&weights) };
            let system = NormalEquations::assemble(&samples, lmax, &fit::never).unwrap();
            let spectrum = if n < sh::num_coefficients(lmax) {
                Spectrum::kernel(&samples, lmax, regulariser, true, &fit::never).unwrap()
            } else {
                Spectrum::primal(&system, &samples, lmax, regulariser, true, &fit::never).unwrap()
            };
            let nus = [1e-4, 1e-2, 1.0];
            let scores = spectrum.loo_scores(&samples, &nus, &fit::never).unwrap();
            for (nu, score) in nus.iter().zip(&scores) {
                let options = FitOptions { lmax, nu: *nu, regulariser };
                let (mut total, mut count) = (0.0, 0);
                for i in (0..n).filter(|&i| weights[i] > 0.0) {
                    let mut without = weights.clone();
                    without[i] = 0.0;
                    let s = Samples { weights: Some(&without), ..samples };
                    let x = NormalEquations::assemble(&s, lmax, &fit::never).unwrap().solve(&options).unwrap().coefficients;
                    let predicted = fit::synthesize(&theta[i..=i], &phi[i..=i], &x, nc, lmax).unwrap();
                    total += (0..nc).map(|c| (radii[i * nc + c] - predicted[c]).powi(2)).sum::<f64>().sqrt();
                    count += 1;
                }
                let brute = total / count as f64;
                assert!((score - brute).abs() <= 1e-8 * brute, "n {n} nc {nc} nu {nu} {regulariser:?}: {score} vs {brute}");
                // And the GCV score sums the components' residuals over one trace.
                let dof = spectrum.dof(*nu);
                let fitted = system.solve(&options).unwrap().coefficients;
                let values = fit::synthesize(&theta, &phi, &fitted, nc, lmax).unwrap();
                let rss: f64 = (0..n * nc).map(|j| weights[j / nc] * (radii[j] - values[j]).powi(2)).sum();
                let m = weights.iter().filter(|w| **w > 0.0).count() as f64;
                if m - dof >= 0.5 {
                    let gcv = m * rss / (m - dof).powi(2);
                    assert!((spectrum.gcv(*nu) - gcv).abs() <= 1e-7 * gcv, "gcv {} vs {gcv}", spectrum.gcv(*nu));
                } else {
                    // Interpolating (n < k, tiny ν): scored infinite by design.
                    assert!(spectrum.gcv(*nu).is_infinite());
                }
            }
        }
    }
}

#[test]
fn no_penalty_means_no_nu_to_choose() {
    let (theta, phi) = directions(50);
    let r = vec![1.0; 50];
    let samples = Samples::radial(&theta, &phi, &r);
    let err = fit_auto(&samples, 3, Regulariser::None, Criterion::Gcv, 30, &fit::never).unwrap_err();
    assert!(matches!(err, ShrsError::InvalidParameter { name: "regulariser", .. }));
}
