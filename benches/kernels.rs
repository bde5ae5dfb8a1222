//! Criterion benchmarks of the Rust kernels behind a fit.
//!
//! Run all: `cargo bench --bench kernels`; one group: `cargo bench --bench kernels -- adjoint`.
//! The machine is shared, so compare ratios within one run, not absolute times.
//!
//! Groups:
//! * `cholesky`: faer's blocked parallel Cholesky against nalgebra's at k = 3721 (lmax 60)
//!   and 10201 (lmax 100).
//! * `basis`: building rows of A (the reference route's inner kernel).
//! * `adjoint`: `Aᵀv` without A (moments of the samples, the moment route's inner kernel).
//! * `gram_from_moments`: the exact-quadrature assembly of AᵀWA at lmax 30 and 60.
//! * `fit_routes`: whole solves by each route on one problem.
//! * `synthesis`: evaluating a series at scattered directions (whichever route
//!   `fit::synthesize` picks).
//! * `fast_sh`: the exact batched recurrence against the torus-FFT + NUFFT route
//!   (`shrs::fast_sh`) at 163,842 directions, synthesis and adjoint, lmax 60 and 100.
//! * `pcg_operator`: one matrix-free product `AᵀWA x` of the CG route against the dense
//!   product with the moment-assembled `AᵀWA`, at lmax 60 and 100.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use faer::Mat;
use shrs::fit::{self, FitOptions, NormalEquations, Regulariser, Samples};
use shrs::routes::{self, moments, Route};

fn directions(n: usize) -> (Vec<f64>, Vec<f64>) {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let wobble = 0.3 * ((i * 7919) % 101) as f64 / 101.0;
            (
                (z.acos() + 1e-3 * wobble).min(std::f64::consts::PI),
                (golden * i as f64 + wobble).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI,
            )
        })
        .unzip()
}

fn radii(theta: &[f64], phi: &[f64]) -> Vec<f64> {
    theta.iter().zip(phi).map(|(t, p)| 1.0 + 0.3 * (2.0 * t).cos() * p.sin() + 0.05 * (7.0 * t).sin() * (5.0 * p).cos()).collect()
}

/// A well-conditioned SPD matrix without an O(k³) product: symmetric, diagonally dominant.
fn symmetric(k: usize) -> Mat<f64> {
    Mat::from_fn(k, k, |i, j| {
        let (lo, hi) = (i.min(j), i.max(j));
        if i == j {
            k as f64
        } else {
            (((lo * 31 + hi * 17) % 97) as f64 / 97.0 - 0.5) * 0.5
        }
    })
}

fn cholesky(c: &mut Criterion) {
    let mut group = c.benchmark_group("cholesky");
    group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(5));
    for k in [3721usize, 10201] {
        let a = symmetric(k);
        group.bench_with_input(BenchmarkId::new("faer", k), &a, |b, a| {
            b.iter(|| shrs::parallel::install(|| black_box(a.llt(faer::Side::Lower).unwrap())))
        });
        let na = nalgebra::DMatrix::from_fn(k, k, |i, j| a[(i, j)]);
        group.bench_with_input(BenchmarkId::new("nalgebra", k), &na, |b, na| {
            b.iter(|| black_box(nalgebra::Cholesky::new(na.clone()).unwrap()))
        });
    }
    group.finish();
}

fn basis_and_adjoint(c: &mut Criterion) {
    let mut group = c.benchmark_group("basis");
    group.sample_size(10);
    let (theta, phi) = directions(20_000);
    for lmax in [60usize, 120] {
        group.bench_function(BenchmarkId::new("basis_matrix", lmax), |b| {
            b.iter(|| black_box(fit::basis_matrix(&theta[..2000], &phi[..2000], lmax).unwrap()))
        });
    }
    group.finish();
    let mut group = c.benchmark_group("adjoint");
    group.sample_size(10);
    let ones = vec![1.0; theta.len()];
    for lmax in [60usize, 120] {
        group.bench_function(BenchmarkId::new("adjoint_20000", lmax), |b| {
            b.iter(|| black_box(routes::adjoint(&theta, &phi, &ones, 1, lmax, &fit::never).unwrap()))
        });
    }
    group.finish();
}

fn gram_from_moments(c: &mut Criterion) {
    let mut group = c.benchmark_group("gram_from_moments");
    group.sample_size(10);
    let (theta, phi) = directions(5000);
    let ones = vec![1.0; theta.len()];
    for lmax in [30usize, 60] {
        let moments_vector = routes::adjoint(&theta, &phi, &ones, 1, 2 * lmax, &fit::never).unwrap();
        group.bench_function(BenchmarkId::new("quadrature", lmax), |b| {
            b.iter(|| black_box(moments::gram_from_moments(&moments_vector, lmax, &fit::never).unwrap()))
        });
    }
    group.finish();
}

fn fit_routes(c: &mut Criterion) {
    let mut group = c.benchmark_group("fit_routes");
    group.sample_size(10).measurement_time(Duration::from_secs(5));
    let lmax = 40;
    let options = FitOptions::new(lmax, 5e-5, Regulariser::LaplaceBeltrami);
    for n in [1000usize, 20_000] {
        let (theta, phi) = directions(n);
        let r = radii(&theta, &phi);
        let samples = Samples::radial(&theta, &phi, &r);
        for route in Route::ALL {
            if route == Route::KernelForm && n > 5000 {
                continue; // n³ work: not this route's regime
            }
            group.bench_function(BenchmarkId::new(route.name(), n), |b| {
                b.iter(|| black_box(routes::solve(route, &samples, &options, &fit::never).unwrap()))
            });
        }
    }
    group.finish();
    // Keep the reference assembly alone too: it is what the other routes replace.
    let mut group = c.benchmark_group("assembly");
    group.sample_size(10);
    let (theta, phi) = directions(20_000);
    let r = radii(&theta, &phi);
    let samples = Samples::radial(&theta, &phi, &r);
    group.bench_function("normal_equations_20000_lmax40", |b| {
        b.iter(|| black_box(NormalEquations::assemble(&samples, 40, &fit::never).unwrap()))
    });
    group.bench_function("moments_20000_lmax40", |b| b.iter(|| black_box(moments::assemble(&samples, 40, &fit::never).unwrap())));
    group.finish();
}

fn synthesis(c: &mut Criterion) {
    let mut group = c.benchmark_group("synthesis");
    group.sample_size(10);
    let (theta, phi) = directions(40_962);
    for lmax in [60usize, 100] {
        let k = shrs::sh::num_coefficients(lmax);
        let coefficients: Vec<f64> = (0..k).map(|j| 1.0 / (1.0 + j as f64)).collect();
        group.bench_function(BenchmarkId::new("synthesize_40962", lmax), |b| {
            b.iter(|| black_box(fit::synthesize(&theta, &phi, &coefficients, 1, lmax).unwrap()))
        });
    }
    group.finish();
}

fn fast_sh(c: &mut Criterion) {
    let mut group = c.benchmark_group("fast_sh");
    group.sample_size(10);
    let (theta, phi) = directions(163_842);
    let ones = vec![1.0; theta.len()];
    for lmax in [60usize, 100] {
        let k = shrs::sh::num_coefficients(lmax);
        let coefficients: Vec<f64> = (0..k).map(|j| 1.0 / (1.0 + j as f64)).collect();
        group.bench_function(BenchmarkId::new("synthesize_exact", lmax), |b| {
            b.iter(|| black_box(shrs::fast_sh::lanes::synthesize(&theta, &phi, &coefficients, 1, lmax)))
        });
        for tolerance in [1e-10, 1e-13] {
            group.bench_function(BenchmarkId::new(format!("synthesize_fast_{tolerance:e}"), lmax), |b| {
                b.iter(|| black_box(shrs::fast_sh::synthesize(&theta, &phi, &coefficients, 1, lmax, tolerance).unwrap()))
            });
        }
        group.bench_function(BenchmarkId::new("adjoint_exact", lmax), |b| {
            b.iter(|| black_box(shrs::fast_sh::lanes::adjoint(&theta, &phi, &ones, 1, lmax, &fit::never).unwrap()))
        });
        group.bench_function(BenchmarkId::new("adjoint_fast_1e-13", lmax), |b| {
            b.iter(|| black_box(shrs::fast_sh::adjoint(&theta, &phi, &ones, 1, lmax, 1e-13, &fit::never).unwrap()))
        });
    }
    group.finish();
}

fn pcg_operator(c: &mut Criterion) {
    let mut group = c.benchmark_group("pcg_operator");
    group.sample_size(10);
    let (theta, phi) = directions(20_000);
    let weights = vec![1.0; theta.len()];
    for lmax in [60usize, 100] {
        let moments = routes::adjoint(&theta, &phi, &weights, 1, 2 * lmax, &fit::never).unwrap();
        let op = routes::pcg::GramOperator::new(&moments, lmax);
        let gram = moments::gram_from_moments(&moments, lmax, &fit::never).unwrap();
        let k = (lmax + 1) * (lmax + 1);
        let x: Vec<f64> = (0..k).map(|j| 1.0 / (1.0 + j as f64)).collect();
        let column = Mat::from_fn(k, 1, |j, _| x[j]);
        group.bench_function(BenchmarkId::new("matrix_free", lmax), |b| b.iter(|| black_box(op.apply(&x, 1))));
        group.bench_function(BenchmarkId::new("dense_gram", lmax), |b| b.iter(|| black_box(&gram * &column)));
    }
    group.finish();
}

criterion_group!(benches, cholesky, basis_and_adjoint, gram_from_moments, fit_routes, synthesis, fast_sh, pcg_operator);
criterion_main!(benches);
