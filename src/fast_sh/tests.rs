//! The fast route against the exact recurrence, to the documented bounds.

use std::f64::consts::PI;

use super::lanes as batch;
use super::*;
use crate::parallel;

use crate::test_support::random;

/// Uniform, clustered and polar directions, exactly θ = 0 and π among them.
fn directions(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let u = random(3 * n, seed);
    let mut theta = Vec::with_capacity(n + 6);
    let mut phi = Vec::with_capacity(n + 6);
    for i in 0..n {
        let (a, b, c) = (u[3 * i], u[3 * i + 1], u[3 * i + 2]);
        let (t, p) = match i % 3 {
            0 => (a.clamp(-1.0, 1.0).acos(), PI * (b + 1.0)),
            // A tight cluster.
            1 => (1.1 + 1e-3 * a, 2.0 + 1e-3 * b),
            // Within 1e-3 of a pole.
            _ => (if c > 0.0 { 1e-3 * a.abs() } else { PI - 1e-3 * a.abs() }, PI * (b + 1.0)),
        };
        theta.push(t);
        phi.push(p);
    }
    for (t, p) in [(0.0, 0.0), (0.0, 4.0), (PI, 1.0), (PI, 6.283185307179586), (PI / 2.0, -0.5), (1e-300, 3.0)] {
        theta.push(t);
        phi.push(p);
    }
    (theta, phi)
}

fn bound_scale(x: &[f64], ncomp: usize, c: usize, k: usize) -> f64 {
    let norm: f64 = (0..k).map(|j| x[j * ncomp + c].powi(2)).sum::<f64>().sqrt();
    norm * (k as f64 / (4.0 * PI)).sqrt()
}

#[test]
fn synthesis_meets_its_bound_against_the_exact_recurrence() {
    for (lmax, n) in [(0, 50), (1, 200), (7, 500), (60, 1500), (100, 1200)] {
        let k = sh::num_coefficients(lmax);
        let ncomp = if lmax == 7 { 3 } else { 1 };
        let (theta, phi) = directions(n, lmax as u64 + 3);
        let x = random(k * ncomp, 17 + lmax as u64);
        let exact = batch::synthesize(&theta, &phi, &x, ncomp, lmax);
        for tolerance in [1e-4, 1e-8, 1e-11, 1e-13, DEFAULT_TOLERANCE, MIN_TOLERANCE] {
            let got = synthesize(&theta, &phi, &x, ncomp, lmax, tolerance).unwrap();
            for c in 0..ncomp {
                let scale = bound_scale(&x, ncomp, c, k);
                let worst = (0..theta.len()).map(|i| (got[i * ncomp + c] - exact[i * ncomp + c]).abs()).fold(0.0, f64::max);
                eprintln!("synthesis lmax {lmax} tol {tolerance:e}: {:.2e} of the bound", worst / scale);
                assert!(worst <= tolerance * scale, "lmax {lmax} tol {tolerance}: {worst} > {}", tolerance * scale);
            }
        }
    }
}

#[test]
fn adjoint_meets_its_bound_and_is_the_transpose() {
    for (lmax, n) in [(0, 40), (1, 300), (7, 400), (60, 1500), (100, 900)] {
        let k = sh::num_coefficients(lmax);
        let ncomp = if lmax == 1 { 2 } else { 1 };
        let (theta, phi) = directions(n, 100 + lmax as u64);
        let v = random(theta.len() * ncomp, 5 + lmax as u64);
        let x = random(k * ncomp, 9 + lmax as u64);
        let exact = batch::adjoint(&theta, &phi, &v, ncomp, lmax, &parallel::never).unwrap();
        for tolerance in [1e-6, 1e-10, 1e-13, DEFAULT_TOLERANCE, MIN_TOLERANCE] {
            let got = adjoint(&theta, &phi, &v, ncomp, lmax, tolerance, &parallel::never).unwrap();
            for c in 0..ncomp {
                let l1: f64 = (0..theta.len()).map(|i| v[i * ncomp + c].abs()).sum();
                let scale = l1 * (k as f64 / (4.0 * PI)).sqrt();
                let worst = (0..k).map(|j| (got[j * ncomp + c] - exact[j * ncomp + c]).abs()).fold(0.0, f64::max);
                eprintln!("adjoint lmax {lmax} tol {tolerance:e}: {:.2e} of the bound", worst / scale);
                assert!(worst <= tolerance * scale, "lmax {lmax} tol {tolerance}: {worst} > {}", tolerance * scale);
            }
            // <S x, v> = <x, Sᵀ v> for the fast pair itself, to rounding.
            let sx = synthesize(&theta, &phi, &x, ncomp, lmax, tolerance).unwrap();
            let lhs: f64 = sx.iter().zip(&v).map(|(a, b)| a * b).sum();
            let rhs: f64 = x.iter().zip(&got).map(|(a, b)| a * b).sum();
            let size = sx.iter().zip(&v).map(|(a, b)| (a * b).abs()).sum::<f64>();
            assert!((lhs - rhs).abs() <= 1e-13 * size, "lmax {lmax} tol {tolerance}: {lhs} vs {rhs}");
        }
    }
}

#[test]
fn zero_tolerance_is_the_exact_route_and_bad_tolerances_are_refused() {
    let (theta, phi) = directions(30, 1);
    let x = random(16, 2);
    let exact = batch::synthesize(&theta, &phi, &x, 1, 3);
    assert_eq!(synthesize(&theta, &phi, &x, 1, 3, 0.0).unwrap(), exact);
    for bad in [-1e-6, 1e-14, f64::NAN, 1.0, f64::INFINITY] {
        let error = synthesize(&theta, &phi, &x, 1, 3, bad).unwrap_err();
        assert!(error.to_string().contains("tolerance"), "{error}");
    }
}

#[test]
fn no_points_give_zero_coefficients() {
    let got = adjoint(&[], &[], &[], 1, 5, 1e-10, &parallel::never).unwrap();
    assert_eq!(got, vec![0.0; 36]);
    assert!(synthesize(&[], &[], &random(36, 1), 1, 5, 1e-10).unwrap().is_empty());
}

#[test]
fn blocks_at_several_degrees_meet_the_adjoint_bound_against_the_exact_recurrence() {
    // The pairing a fit uses (moments at 2·lmax, right-hand sides at lmax) and a
    // three-block mix, including a block at degree 0.
    let (theta, phi) = directions(1200, 77);
    let n = theta.len();
    let cases: [&[(usize, usize)]; 2] = [&[(1, 80), (2, 40)], &[(3, 7), (1, 0), (2, 31)]];
    for case in cases {
        let values: Vec<Vec<f64>> = case.iter().enumerate().map(|(b, &(ncomp, _))| random(n * ncomp, 40 + b as u64)).collect();
        let blocks: Vec<(&[f64], usize, usize)> = case.iter().zip(&values).map(|(&(ncomp, lmax), v)| (&v[..], ncomp, lmax)).collect();
        for tolerance in [1e-10, DEFAULT_TOLERANCE] {
            let got = adjoint_blocks(&theta, &phi, &blocks, tolerance, &parallel::never).unwrap();
            assert_eq!(got.len(), blocks.len());
            for (&(v, ncomp, lmax), got) in blocks.iter().zip(&got) {
                let k = sh::num_coefficients(lmax);
                assert_eq!(got.len(), k * ncomp);
                let exact = batch::adjoint(&theta, &phi, v, ncomp, lmax, &parallel::never).unwrap();
                for c in 0..ncomp {
                    let l1: f64 = (0..n).map(|i| v[i * ncomp + c].abs()).sum();
                    let scale = l1 * (k as f64 / (4.0 * PI)).sqrt();
                    let worst = (0..k).map(|j| (got[j * ncomp + c] - exact[j * ncomp + c]).abs()).fold(0.0, f64::max);
                    assert!(worst <= tolerance * scale, "lmax {lmax} tol {tolerance}: {worst} > {}", tolerance * scale);
                }
            }
        }
    }
    // Zero tolerance is the exact route, block by block.
    let v = random(n, 3);
    let got = adjoint_blocks(&theta, &phi, &[(&v, 1, 9)], 0.0, &parallel::never).unwrap();
    let exact = batch::adjoint(&theta, &phi, &v, 1, 9, &parallel::never).unwrap();
    // Equal up to the order of the recurrence's parallel sums.
    let size: f64 = v.iter().map(|x| x.abs()).sum();
    assert!(got[0].iter().zip(&exact).all(|(a, b)| (a - b).abs() <= 1e-13 * size));
}

/// The rows of `A` at the directions (the exact adjoint of each unit vector `e_i`).
fn exact_rows(theta: &[f64], phi: &[f64], lmax: usize) -> Vec<Vec<f64>> {
    (0..theta.len())
        .map(|i| {
            let mut unit = vec![0.0; theta.len()];
            unit[i] = 1.0;
            batch::adjoint(theta, phi, &unit, 1, lmax, &parallel::never).unwrap()
        })
        .collect()
}

/// The largest entry and the largest row norm of the error matrix `Ã − A` at the
/// directions, each over `√(k/4π)`, for the fast adjoint on `plan` against the `exact`
/// rows ([`exact_rows`]). Row `i` of `Ãᵀ` is the adjoint of the unit vector `e_i`; the
/// fast synthesis on the same plan is its exact transpose, so these rows are the
/// synthesis's as well.
fn error_matrix_extremes(theta: &[f64], phi: &[f64], exact: &[Vec<f64>], plan: &Plan) -> (f64, f64) {
    let (n, k) = (theta.len(), sh::num_coefficients(plan.lmax));
    let (mut entry, mut row): (f64, f64) = (0.0, 0.0);
    for (i, exact) in exact.iter().enumerate() {
        let mut unit = vec![0.0; n];
        unit[i] = 1.0;
        let fast = adjoint_on(plan, theta, phi, &unit, 1, &parallel::never).unwrap();
        let errors = fast.iter().zip(exact).map(|(a, b)| (a - b).abs());
        entry = entry.max(errors.clone().fold(0.0, f64::max));
        row = row.max(errors.map(|e| e * e).sum::<f64>().sqrt());
    }
    let scale = (k as f64 / (4.0 * PI)).sqrt();
    (entry / scale, row / scale)
}

/// The bounds are worst cases over the inputs; random inputs sit one to three digits
/// below them, so the error matrix itself is tested: its largest entry is the adjoint's
/// worst case (unit `‖v‖₁`), its largest row norm the synthesis's (unit `‖x‖₂`).
#[test]
fn the_error_matrix_meets_both_bounds_with_margin_on_each_grid() {
    let (theta, phi) = directions(60, 7);
    for lmax in [40, 120] {
        let exact = exact_rows(&theta, &phi, lmax);
        for tolerance in [1e-4, 1e-8, 1e-11, DEFAULT_TOLERANCE, MIN_TOLERANCE] {
            let two = Plan::get(lmax, width_for(tolerance).unwrap(), Oversampling::Two);
            let (entry, row) = error_matrix_extremes(&theta, &phi, &exact, &two);
            eprintln!("lmax {lmax} tol {tolerance:e} two (w {}): entry {entry:.2e} row {row:.2e}", two.width);
            assert!(2.5 * row <= tolerance, "lmax {lmax} tol {tolerance:e}: synthesis row error {row:e}");
            let four = Plan::get(lmax, kernel::Kernel::wide_adjoint_width_for(tolerance), Oversampling::Four);
            let (entry, _) = error_matrix_extremes(&theta, &phi, &exact, &four);
            eprintln!("lmax {lmax} tol {tolerance:e} four (w {}): entry {entry:.2e}", four.width);
            assert!(2.5 * entry <= tolerance, "lmax {lmax} tol {tolerance:e}: wide-grid adjoint entry error {entry:e}");
        }
    }
}

#[test]
fn the_adjoint_spreads_onto_the_wider_grid_only_for_many_points() {
    // At degree 120 the four-times grid holds about 500,000 cells.
    let narrow = (width_for(DEFAULT_TOLERANCE).unwrap(), Oversampling::Two);
    assert_eq!(adjoint_layout(10_000, 120, 2, DEFAULT_TOLERANCE).unwrap(), narrow);
    assert_eq!(adjoint_layout(134_000, 120, 2, DEFAULT_TOLERANCE).unwrap(), narrow);
    let wide = adjoint_layout(537_000, 120, 2, DEFAULT_TOLERANCE).unwrap();
    assert_eq!(wide, (12, Oversampling::Four));
    // Low degrees cross over at fewer points; nothing crosses below the grid's size.
    assert_eq!(adjoint_layout(40_000, 40, 1, DEFAULT_TOLERANCE).unwrap().1, Oversampling::Four);
    assert_eq!(adjoint_layout(1_000, 40, 1, DEFAULT_TOLERANCE).unwrap().1, Oversampling::Two);
}

/// Every degree a user can ask for up to 320, not only round ones: the FFT plans change
/// kind with the ring count (radix, Rader, Bluestein), and a scratch buffer sized for one
/// kind once panicked at 37 degrees up to 400. Few points keep it cheap; both grids
/// (`adjoint_blocks` spreads on the four-times grid for many points) are covered by the
/// tests above.
#[test]
fn every_degree_to_320_synthesises_and_adjoints_to_the_bound() {
    let (theta, phi) = directions(12, 7);
    let n = theta.len();
    for lmax in 0..=320usize {
        let k = sh::num_coefficients(lmax);
        let x = random(k, 1000 + lmax as u64);
        let v = random(n, 2000 + lmax as u64);
        let exact = batch::synthesize(&theta, &phi, &x, 1, lmax);
        let got = synthesize(&theta, &phi, &x, 1, lmax, DEFAULT_TOLERANCE).unwrap();
        let scale = bound_scale(&x, 1, 0, k);
        let worst = exact.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst <= DEFAULT_TOLERANCE * scale, "synthesis at lmax {lmax}: {worst:e} > {:e}", DEFAULT_TOLERANCE * scale);

        let exact = batch::adjoint(&theta, &phi, &v, 1, lmax, &parallel::never).unwrap();
        let got = adjoint(&theta, &phi, &v, 1, lmax, DEFAULT_TOLERANCE, &parallel::never).unwrap();
        let l1: f64 = v.iter().map(|a| a.abs()).sum();
        let scale = l1 * (k as f64 / (4.0 * PI)).sqrt();
        let worst = exact.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst <= DEFAULT_TOLERANCE * scale, "adjoint at lmax {lmax}: {worst:e} > {:e}", DEFAULT_TOLERANCE * scale);
    }
}
