//! Every route gives the same bits on 1, 2 and 7 threads, and twice in a row: the
//! reductions split their work by the input's size only and add the parts in a fixed
//! order (`parallel::ordered_sum`, the spread's strips, faer on a fixed split).

use std::sync::Mutex;

use crate::fit::{never, FitOptions, Regulariser, Samples};
use crate::parallel;
use crate::routes::test_support::{directions, radii};
use crate::routes::{fit_with, pcg, Route};

/// The pool is global: tests that resize it take turns.
static POOL: Mutex<()> = Mutex::new(());

/// `run` on 1, 2, 7 and again 2 threads; every result must have the same bits as the
/// first. Sizes are chosen by the callers so that each kernel takes its parallel path.
fn same_bits_on_any_pool<T: PartialEq + std::fmt::Debug>(what: &str, run: impl Fn() -> T) {
    let _turn = POOL.lock().unwrap_or_else(|p| p.into_inner());
    let before = parallel::num_threads();
    let mut results = Vec::new();
    for threads in [1, 2, 7, 2] {
        parallel::set_num_threads(threads).unwrap();
        results.push((threads, run()));
    }
    parallel::set_num_threads(before).unwrap();
    for (threads, result) in &results[1..] {
        assert!(*result == results[0].1, "{what}: {threads} threads differ from 1 thread");
    }
}

/// Coefficients and residuals as raw bits, so that equal means identical (and NaN fails).
fn bits(values: &[f64]) -> Vec<u64> {
    values.iter().map(|v| v.to_bits()).collect()
}

fn route_bits(route: Route, n: usize, lmax: usize, nu: f64, ncomp: usize) -> Vec<u64> {
    let (theta, phi) = directions(n, 7);
    let r = radii(&theta, &phi);
    let values: Vec<f64> = r.iter().flat_map(|&v| (0..ncomp).map(move |c| v * (1.0 + 0.1 * c as f64))).collect();
    let weights: Vec<f64> = (0..n).map(|i| 0.5 + (i % 7) as f64 / 7.0).collect();
    let samples = Samples { theta: &theta, phi: &phi, values: &values, ncomp, weights: Some(&weights) };
    let options = FitOptions { lmax, nu, regulariser: Regulariser::LaplaceBeltrami };
    let (fit, taken) = fit_with(&samples, &options, Some(route), &pcg::Settings::default(), &never).unwrap();
    assert_eq!(taken, route);
    let mut out = bits(&fit.coefficients);
    out.extend(bits(&fit.residuals));
    out.push(fit.condition_estimate.to_bits());
    out
}

#[test]
fn normal_equations_give_the_same_bits_on_any_thread_count() {
    // k = 1681 exceeds faer's threshold for parallel GEMM and Cholesky.
    same_bits_on_any_pool("normal equations", || route_bits(Route::NormalEquations, 6000, 40, 1e-4, 1));
}

#[test]
fn gram_from_moments_gives_the_same_bits_on_any_thread_count() {
    // lmax 10: moments at degree 20 by the exact batched adjoint (many runs of batches);
    // lmax 40 with 60,000 points: the fast adjoint's spread and torus.
    same_bits_on_any_pool("gram-moments, exact adjoint", || route_bits(Route::GramFromMoments, 20_000, 10, 1e-4, 1));
    same_bits_on_any_pool("gram-moments, fast adjoint", || route_bits(Route::GramFromMoments, 60_000, 40, 1e-4, 3));
}

#[test]
fn conjugate_gradients_give_the_same_bits_on_any_thread_count() {
    same_bits_on_any_pool("pcg", || route_bits(Route::ConjugateGradient, 60_000, 40, 1e-4, 1));
    same_bits_on_any_pool("pcg, three components", || route_bits(Route::ConjugateGradient, 3000, 40, 1e-4, 3));
}

#[test]
fn the_kernel_form_gives_the_same_bits_on_any_thread_count() {
    same_bits_on_any_pool("kernel form", || route_bits(Route::KernelForm, 2500, 60, 1e-3, 1));
}

#[test]
fn fast_synthesis_and_adjoint_give_the_same_bits_on_any_thread_count() {
    let (lmax, n, ncomp) = (60, 50_000, 2);
    let (theta, phi) = directions(n, 3);
    let coefficients = super::test_support::random(crate::sh::num_coefficients(lmax) * ncomp, 5);
    let values = super::test_support::random(n * ncomp, 6);
    same_bits_on_any_pool("fast synthesis", || bits(&crate::fast_sh::synthesize(&theta, &phi, &coefficients, ncomp, lmax, 1e-12).unwrap()));
    same_bits_on_any_pool("fast adjoint", || bits(&crate::fast_sh::adjoint(&theta, &phi, &values, ncomp, lmax, 1e-12, &never).unwrap()));
    same_bits_on_any_pool("fast adjoint blocks", || {
        let blocks =
            crate::fast_sh::adjoint_blocks(&theta, &phi, &[(&values[..n], 1, 2 * lmax), (&values, ncomp, lmax)], 1e-12, &never).unwrap();
        blocks.iter().flat_map(|b| bits(b)).collect::<Vec<u64>>()
    });
    same_bits_on_any_pool("exact adjoint", || bits(&crate::fast_sh::adjoint(&theta, &phi, &values, ncomp, 20, 0.0, &never).unwrap()));
}

#[test]
fn the_nu_rules_give_the_same_bits_on_any_thread_count() {
    use crate::nu_select::{fit_auto, Criterion};
    for (n, lmax) in [(4000, 30), (900, 40)] {
        let (theta, phi) = directions(n, 11);
        let r = radii(&theta, &phi);
        let samples = Samples::radial(&theta, &phi, &r);
        for criterion in [Criterion::Gcv, Criterion::LCurve, Criterion::Loo] {
            same_bits_on_any_pool(&format!("{} at n = {n}", criterion.name()), || {
                let (fit, search, _) = fit_auto(&samples, lmax, Regulariser::LaplaceBeltrami, criterion, 25, &never).unwrap();
                let mut out = bits(&fit.coefficients);
                out.push(search.nu.to_bits());
                out.extend(bits(&search.scores));
                out
            });
        }
    }
}

#[test]
fn the_spherical_map_and_its_cartesian_fit_give_the_same_bits_on_any_thread_count() {
    use crate::spherical_map::{spherical_map, MapOptions};
    let sphere = crate::sphere::icosphere(4).unwrap();
    // A lopsided, bumpy sphere, so the map has real work to do.
    let points: Vec<[f64; 3]> = sphere
        .vertices
        .iter()
        .map(|v| {
            let s = 1.0 + 0.4 * v[0].max(0.0).powi(3) + 0.05 * (5.0 * v[1]).sin();
            [s * v[0] * 1.5, s * v[1], s * v[2]]
        })
        .collect();
    same_bits_on_any_pool("spherical map and Cartesian fit", || {
        let map = spherical_map(&points, &sphere.faces, &MapOptions::default(), &never).unwrap();
        let (theta, phi): (Vec<f64>, Vec<f64>) = map.points.iter().map(|u| (u[2].clamp(-1.0, 1.0).acos(), u[1].atan2(u[0]))).unzip();
        let values: Vec<f64> = points.iter().flatten().copied().collect();
        let samples = Samples { theta: &theta, phi: &phi, values: &values, ncomp: 3, weights: None };
        let options = FitOptions { lmax: 30, nu: 1e-4, regulariser: Regulariser::LaplaceBeltrami };
        let (fit, _) = crate::routes::fit(&samples, &options, None, &never).unwrap();
        let mut out: Vec<u64> = map.points.iter().flatten().map(|v| v.to_bits()).collect();
        out.extend(bits(&fit.coefficients));
        out
    });
}
