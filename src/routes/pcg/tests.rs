use super::super::test_support::*;
use super::*;
use crate::fit::{self, Regulariser};

fn moments_of(theta: &[f64], phi: &[f64], weights: &[f64], lmax: usize) -> Vec<f64> {
    crate::routes::adjoint(theta, phi, weights, 1, 2 * lmax, &fit::never).unwrap()
}

fn test_vector(k: usize, ncomp: usize) -> Vec<f64> {
    (0..k * ncomp).map(|i| (((i * 7919) % 1013) as f64 / 1013.0 - 0.5) / (1.0 + sh::degree(i / ncomp) as f64)).collect()
}

#[test]
fn operator_equals_the_dense_gram_product() {
    let (theta, phi) = directions(700, 21);
    let weights: Vec<f64> = (0..700).map(|i| 0.3 + ((i * 11) % 7) as f64 / 3.0).collect();
    for lmax in [0usize, 1, 2, 7, 30] {
        let moments = moments_of(&theta, &phi, &weights, lmax);
        let gram = super::super::moments::gram_from_moments(&moments, lmax, &crate::fit::never).unwrap();
        let op = GramOperator::new(&moments, lmax);
        let k = sh::num_coefficients(lmax);
        for ncomp in [1usize, 3] {
            let x = test_vector(k, ncomp);
            let got = op.apply(&x, ncomp);
            let mut want = vec![0.0; k * ncomp];
            for a in 0..k {
                for b in 0..k {
                    for c in 0..ncomp {
                        want[a * ncomp + c] += gram[(a, b)] * x[b * ncomp + c];
                    }
                }
            }
            let diff = relative_difference(&got, &want);
            assert!(diff < 1e-12, "lmax {lmax} ncomp {ncomp}: {diff}");
        }
    }
}

#[test]
fn operator_is_exact_at_degree_100() {
    let (theta, phi) = directions(300, 8);
    let weights = vec![1.0; 300];
    let lmax = 100;
    let moments = moments_of(&theta, &phi, &weights, lmax);
    let gram = super::super::moments::gram_from_moments(&moments, lmax, &crate::fit::never).unwrap();
    let op = GramOperator::new(&moments, lmax);
    let k = sh::num_coefficients(lmax);
    let x = test_vector(k, 1);
    let got = op.apply(&x, 1);
    let want: Vec<f64> = (0..k).map(|a| (0..k).map(|b| gram[(a, b)] * x[b]).sum()).collect();
    let diff = relative_difference(&got, &want);
    assert!(diff < 1e-12, "{diff}");
}

#[test]
fn order_blocks_are_the_gram_matrix_entries() {
    let (theta, phi) = directions(500, 4);
    let weights: Vec<f64> = (0..500).map(|i| 1.0 + (i % 3) as f64).collect();
    let lmax = 9;
    let moments = moments_of(&theta, &phi, &weights, lmax);
    let gram = super::super::moments::gram_from_moments(&moments, lmax, &crate::fit::never).unwrap();
    let op = GramOperator::new(&moments, lmax);
    let scale = (0..gram.nrows()).map(|j| gram[(j, j)]).fold(0.0, f64::max);
    for m in 0..=lmax {
        let block = op.order_block(m, m);
        let indices = block_indices(m, m, lmax);
        for (i, &a) in indices.iter().enumerate() {
            for (j, &b) in indices.iter().enumerate() {
                assert!((block[(i, j)] - gram[(a, b)]).abs() < 1e-13 * scale, "m {m} ({a}, {b})");
            }
        }
    }
}

#[test]
fn lanczos_condition_of_a_known_spectrum() {
    // CG on diag(1, 2, …, 50) from b = ones: the Ritz values after 50 steps are exact.
    let n = 50;
    let a: Vec<f64> = (1..=n).map(|v| v as f64).collect();
    let (mut x, mut r) = (vec![0.0; n], vec![1.0; n]);
    let mut p = r.clone();
    let mut rr: f64 = r.iter().map(|v| v * v).sum();
    let (mut alphas, mut betas) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let q: Vec<f64> = p.iter().zip(&a).map(|(p, a)| p * a).collect();
        let alpha = rr / p.iter().zip(&q).map(|(p, q)| p * q).sum::<f64>();
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * q[i];
        }
        let rr_new: f64 = r.iter().map(|v| v * v).sum();
        alphas.push(alpha);
        betas.push(rr_new / rr);
        for i in 0..n {
            p[i] = r[i] + rr_new / rr * p[i];
        }
        rr = rr_new;
    }
    let kappa = lanczos_condition(&alphas, &betas);
    assert!((kappa - 50.0).abs() < 1e-6, "{kappa}");
}

#[test]
fn cg_matches_the_primal_solution_for_every_regulariser_weights_and_components() {
    let lmax = 14;
    let n = 1500;
    let (theta, phi) = directions(n, 9);
    let radii = radii(&theta, &phi);
    let three: Vec<f64> =
        theta.iter().zip(&phi).flat_map(|(t, p)| [t.sin() * p.cos(), t.sin() * p.sin() * 1.3, t.cos() + 0.1 * (5.0 * p).sin()]).collect();
    let weights: Vec<f64> = (0..n).map(|i| if i % 40 == 0 { 0.0 } else { 0.2 + ((i * 7) % 5) as f64 }).collect();
    for (values, ncomp) in [(&radii, 1usize), (&three, 3)] {
        for weighted in [false, true] {
            let samples = Samples { theta: &theta, phi: &phi, values, ncomp, weights: weighted.then_some(&weights[..]) };
            for (regulariser, nu) in [(Regulariser::None, 0.0), (Regulariser::Identity, 1e-2), (Regulariser::LaplaceBeltrami, 1e-5)] {
                let options = FitOptions { lmax, nu, regulariser };
                for preconditioner in [Preconditioner::Jacobi, Preconditioner::OrderBlocks, Preconditioner::LowDegreeDense] {
                    let settings = Settings { fallback: false, preconditioner, ..Settings::default() };
                    let got = solve(&samples, &options, &settings, &fit::never).unwrap();
                    let info = got.iterative.clone().unwrap();
                    let diff = relative_difference(&got.coefficients, &primal(&samples, &options));
                    assert!(diff < 1e-9, "{regulariser:?} weighted={weighted} ncomp={ncomp} {preconditioner:?}: {diff} ({info:?})");
                    // Below degree 24 the low-degree block is the whole matrix: one step.
                    let steps = if preconditioner == Preconditioner::LowDegreeDense { 1 } else { 2 };
                    assert!(info.iterations >= steps && info.error_bound <= ERROR_TARGET, "{info:?}");
                    assert!(info.error_bound <= info.relative_residual * info.condition, "{info:?}");
                    assert!(info.fallback.is_none());
                }
            }
        }
    }
}

#[test]
fn cg_is_exact_when_points_barely_outnumber_coefficients_with_a_penalty() {
    let lmax = 32;
    let k = sh::num_coefficients(lmax);
    let (theta, phi) = directions(k + 20, 13);
    let radii = radii(&theta, &phi);
    let samples = Samples::radial(&theta, &phi, &radii);
    let options = FitOptions { lmax, nu: 5e-5, regulariser: Regulariser::LaplaceBeltrami };
    let got = solve(&samples, &options, &Settings { fallback: false, ..Settings::default() }, &fit::never).unwrap();
    let diff = relative_difference(&got.coefficients, &primal(&samples, &options));
    assert!(diff < 1e-9, "{diff} {:?}", got.iterative);
    assert!(got.iterative.unwrap().iterations > 1);
}

#[test]
fn cg_with_the_default_preconditioner_above_its_dense_degree() {
    let lmax = 34;
    let (theta, phi) = directions(3000, 17);
    let values: Vec<f64> = radii(&theta, &phi).iter().flat_map(|r| [*r, 2.0 - r, 0.5 * r * r]).collect();
    let weights: Vec<f64> = (0..3000).map(|i| 0.5 + (i % 9) as f64 / 4.0).collect();
    let samples = Samples { theta: &theta, phi: &phi, values: &values, ncomp: 3, weights: Some(&weights) };
    for (regulariser, nu) in [(Regulariser::None, 0.0), (Regulariser::LaplaceBeltrami, 5e-5)] {
        let options = FitOptions { lmax, nu, regulariser };
        let got = solve(&samples, &options, &Settings { fallback: false, ..Settings::default() }, &fit::never).unwrap();
        let info = got.iterative.clone().unwrap();
        let diff = relative_difference(&got.coefficients, &primal(&samples, &options));
        assert!(diff < 1e-9, "{regulariser:?}: {diff} {info:?}");
        assert!(info.iterations > 1 && info.preconditioner == "low-degree-dense after jacobi", "{info:?}");
        // The same system with the dense block from the start: the same answer, in
        // fewer iterations than the probe and the rest together.
        let dense = Settings { fallback: false, preconditioner: Preconditioner::LowDegreeDense, ..Settings::default() };
        let direct = solve(&samples, &options, &dense, &fit::never).unwrap();
        assert!(relative_difference(&direct.coefficients, &got.coefficients) < 1e-9);
        let direct_iterations = direct.iterative.unwrap().iterations;
        assert!(direct_iterations < info.iterations && info.iterations <= direct_iterations + PROBE_ITERATIONS + 10, "{info:?}");
    }
}

#[test]
fn the_default_keeps_jacobi_on_near_uniform_directions_and_is_exact() {
    // Fibonacci directions: the Jacobi-preconditioned system is well conditioned, so
    // the probe keeps it and no dense block is built.
    let lmax = 30;
    let (theta, phi) = fibonacci(4000);
    let values = radii(&theta, &phi);
    let samples = Samples { theta: &theta, phi: &phi, values: &values, ncomp: 1, weights: None };
    for (regulariser, nu) in [(Regulariser::None, 0.0), (Regulariser::LaplaceBeltrami, 5e-5), (Regulariser::Identity, 1e-3)] {
        let options = FitOptions { lmax, nu, regulariser };
        let got = solve(&samples, &options, &Settings { fallback: false, ..Settings::default() }, &fit::never).unwrap();
        let info = got.iterative.clone().unwrap();
        assert_eq!(info.preconditioner, "jacobi", "{regulariser:?}: {info:?}");
        assert!(info.iterations as f64 <= JACOBI_ENOUGH, "{info:?}");
        let diff = relative_difference(&got.coefficients, &primal(&samples, &options));
        assert!(diff < 1e-9, "{regulariser:?}: {diff} {info:?}");
    }
}

#[test]
fn a_cap_too_small_fails_when_forced_and_falls_back_otherwise() {
    let lmax = 12;
    let (theta, phi) = directions(800, 2);
    let radii = radii(&theta, &phi);
    let samples = Samples::radial(&theta, &phi, &radii);
    let options = FitOptions { lmax, nu: 1e-5, regulariser: Regulariser::LaplaceBeltrami };
    let forced = Settings { max_iterations: 2, fallback: false, preconditioner: Preconditioner::Jacobi };
    match solve(&samples, &options, &forced, &fit::never) {
        Err(ShrsError::NotConverged { iterations: 2, relative_residual, .. }) => assert!(relative_residual > 0.0),
        other => panic!("expected NotConverged, got {other:?}"),
    }
    let lenient = Settings { fallback: true, ..forced };
    let got = solve(&samples, &options, &lenient, &fit::never).unwrap();
    let info = got.iterative.clone().unwrap();
    assert_eq!(info.iterations, 2);
    assert!(info.fallback.unwrap().contains("cap"));
    assert!(relative_difference(&got.coefficients, &primal(&samples, &options)) < 1e-9);
}

#[test]
fn a_crawling_system_is_abandoned_long_before_the_cap() {
    // Directions packed towards one pole: unregularised, the high degrees are barely
    // determined, and CG crawls the way it did on the unregularised mannequin.
    let (theta, phi) = directions(6000, 8);
    let theta: Vec<f64> = theta.iter().map(|t| t * t / PI * 0.98).collect();
    let radii = radii(&theta, &phi);
    let samples = Samples::radial(&theta, &phi, &radii);
    let options = FitOptions { lmax: 40, nu: 0.0, regulariser: Regulariser::None };
    let got = solve(&samples, &options, &Settings::default(), &fit::never).unwrap();
    let info = got.iterative.clone().unwrap();
    let reason = info.fallback.clone().expect("CG cannot certify this system");
    assert!(info.iterations < DEFAULT_MAX_ITERATIONS / 4, "{info:?}");
    assert!(reason.contains("rate since iteration") || reason.contains("condition estimate"), "{reason}");
    let direct = primal(&samples, &options);
    assert!(relative_difference(&got.coefficients, &direct) < 1e-6, "{}", relative_difference(&got.coefficients, &direct));
}

#[test]
fn the_projection_uses_the_latter_half_and_spares_a_fast_column() {
    // Falling ×0.5 per iteration since iteration 30: certified in a few more.
    assert_eq!(hopeless(&[(20, 1.0), (30, 1e-3)], 60, 1e-12, 10.0, 100, ERROR_TARGET), None);
    // Without a check in the first half, or before 40 iterations, no judgement.
    assert_eq!(hopeless(&[], 60, 1e-3, 10.0, 100, ERROR_TARGET), None);
    assert_eq!(hopeless(&[(40, 1.0)], 60, 1e-3, 10.0, 100, ERROR_TARGET), None);
    assert_eq!(hopeless(&[(10, 1.0)], 20, 0.99, 10.0, 100, ERROR_TARGET), None);
    // ×0.99 per iteration from 1e-3 to 1e-11 takes about 1,833 more: past twice 300.
    // The rate is read from the check at or before half the iterations (40 of 80).
    let checks = [(20, 1.0), (40, 1.0e-3 / 0.99f64.powi(40)), (60, 0.5)];
    let reason = hopeless(&checks, 80, 1e-3, 10.0, 300, ERROR_TARGET).unwrap();
    assert!(reason.contains("1833") && reason.contains("since iteration 40"), "{reason}");
    // A stalled residual can never get there.
    assert!(hopeless(&[(30, 1e-3)], 60, 1e-3, 10.0, 300, ERROR_TARGET).unwrap().contains("unboundedly"));
}

#[test]
fn an_interrupt_stops_the_iterations() {
    let (theta, phi) = directions(500, 3);
    let radii = radii(&theta, &phi);
    let samples = Samples::radial(&theta, &phi, &radii);
    let options = FitOptions { lmax: 10, nu: 0.0, regulariser: Regulariser::None };
    let polls = std::sync::atomic::AtomicUsize::new(0);
    // The two adjoints poll once each; fire on the first poll inside CG.
    let interrupt = || polls.fetch_add(1, std::sync::atomic::Ordering::Relaxed) >= 3;
    let err = solve(&samples, &options, &Settings::default(), &interrupt).unwrap_err();
    assert_eq!(err, ShrsError::Interrupted);
}

#[test]
fn the_grid_is_fft_friendly_and_large_enough() {
    for lmax in [0usize, 1, 5, 60, 100, 200] {
        let n = phi_points(lmax);
        assert!(n > 4 * lmax);
        assert!(n <= 4 * lmax + 1 + 4 * lmax / 10 + 3, "{lmax}: {n}");
    }
}
