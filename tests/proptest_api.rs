//! Property tests on the public Rust API: whatever arrays and parameters it is given, it
//! returns `Ok` or a typed `ShrsError`, and never panics (proptest reports a panic as a
//! failure). Cases per property: `PROPTEST_CASES` (default 64 here; CI keeps the default,
//! longer campaigns raise it, see docs/reliability.md).

use proptest::prelude::*;
use shrs::fit::{self, FitOptions, NormalEquations, Regulariser, Samples};
use shrs::{geometry, memory, quality, remesh, routes, sphere};

fn config() -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(64);
    ProptestConfig { cases, ..ProptestConfig::default() }
}

/// Mostly ordinary numbers, sometimes NaN, ±inf, huge or tiny ones.
fn any_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -4.0f64..4.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(f64::MAX),
        1 => Just(-1e300),
        1 => Just(1e-310),
        1 => Just(0.0),
        1 => proptest::num::f64::ANY,
    ]
}

/// Small working degrees, and degrees past every limit (overflowing (lmax + 1)²).
fn any_lmax() -> impl Strategy<Value = usize> {
    prop_oneof![
        8 => 0usize..10,
        1 => Just(fit::MAX_LMAX + 1),
        1 => Just(u32::MAX as usize),
        1 => Just((1usize << 32) - 1),
        1 => Just(usize::MAX),
    ]
}

/// Face indices: mostly in or near range, sometimes extreme.
fn any_index() -> BoxedStrategy<i64> {
    prop_oneof![8 => -3i64..40, 1 => Just(i64::MAX), 1 => Just(i64::MIN)].boxed()
}

fn any_regulariser() -> impl Strategy<Value = Regulariser> {
    prop_oneof![Just(Regulariser::None), Just(Regulariser::Identity), Just(Regulariser::LaplaceBeltrami)]
}

fn values(max_len: usize) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(any_value(), 0..max_len)
}

fn points(max_len: usize) -> impl Strategy<Value = Vec<[f64; 3]>> {
    prop::collection::vec([any_value(), any_value(), any_value()], 0..max_len)
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn fit_never_panics(
        theta in values(40), phi in values(40), vals in values(90), ncomp in 0usize..4,
        weights in prop::option::of(values(40)), lmax in any_lmax(), nu in any_value(),
        regulariser in any_regulariser(),
    ) {
        let samples = Samples { theta: &theta, phi: &phi, values: &vals, ncomp, weights: weights.as_deref() };
        let _ = routes::fit(&samples, &FitOptions::new(lmax, nu, regulariser), None, &fit::never);
    }

    #[test]
    fn consistent_fits_never_panic(
        n in 1usize..60, lmax in 0usize..8, nu in any_value(), regulariser in any_regulariser(),
        seed in any::<u64>(), bad in prop::option::of((0usize..60, any_value())),
    ) {
        // Matching lengths, so the solve itself (not the checks) sees odd data.
        let mut state = seed | 1;
        let mut next = || { state ^= state << 13; state ^= state >> 7; state ^= state << 17; (state >> 11) as f64 / (1u64 << 53) as f64 };
        let theta: Vec<f64> = (0..n).map(|_| std::f64::consts::PI * next()).collect();
        let phi: Vec<f64> = (0..n).map(|_| 6.0 * next() - 3.0).collect();
        let mut radii: Vec<f64> = (0..n).map(|_| 1.0 + next()).collect();
        if let Some((i, v)) = bad { radii[i % n] = v; }
        let samples = Samples::radial(&theta, &phi, &radii);
        let options = FitOptions::new(lmax, nu, regulariser);
        if let Ok((result, _)) = routes::fit(&samples, &options, None, &fit::never) {
            prop_assert!(result.coefficients.iter().all(|c| c.is_finite()));
            prop_assert!(result.residuals.iter().all(|r| r.is_finite()));
        }
        if let Ok(system) = NormalEquations::assemble(&samples, lmax, &fit::never) {
            for l in [0, lmax, lmax + 1, usize::MAX] {
                let _ = system.solve(&FitOptions::new(l, nu, regulariser));
            }
        }
        let _ = routes::sweep(&samples, &[lmax, 0, lmax + 3], &[nu, 0.0], regulariser, &fit::never);
        let _ = routes::sweep(&samples, &[], &[nu], regulariser, &fit::never);
    }

    #[test]
    fn evaluation_never_panics(
        theta in values(30), phi in values(30), coefficients in values(120), ncomp in 0usize..4,
        lmax in any_lmax(), centre in [any_value(), any_value(), any_value()], directions in points(20),
    ) {
        let _ = fit::synthesize(&theta, &phi, &coefficients, ncomp, lmax);
        let _ = fit::basis_matrix(&theta, &phi, lmax);
        let _ = remesh::radial_surface(&coefficients, lmax, centre, &directions);
        let _ = fit::normal_equations_bytes(theta.len(), lmax, ncomp);
    }

    #[test]
    fn geometry_never_panics(
        pts in points(30), centre in [any_value(), any_value(), any_value()],
        faces in prop::collection::vec([any_index(), any_index(), any_index()], 0..30),
    ) {
        let _ = geometry::spherical_coordinates(&pts, centre);
        let _ = geometry::validate_points(&pts, "mesh");
        if let Ok(checked) = geometry::validate_faces(&faces, pts.len()) {
            let _ = geometry::vertex_areas(&pts, &checked);
            let _ = geometry::area_centroid(&pts, &checked);
            let _ = geometry::radial_folds(&pts, &checked, centre);
            let _ = quality::mesh_defects(&pts, &checked);
        }
        let _ = geometry::vertex_centroid(&pts);
    }

    #[test]
    fn spheres_never_panic(
        level in prop_oneof![0u32..4, Just(sphere::MAX_ICOSPHERE_SUBDIVISIONS + 1), Just(u32::MAX)],
        n_lat in prop_oneof![0usize..12, Just(60_000), Just(usize::MAX)],
        n_lon in prop_oneof![0usize..12, Just(60_000), Just(usize::MAX)],
    ) {
        let _ = sphere::icosphere(level);
        // 60,000² vertices fit 32-bit indices but not this machine: refused before allocation.
        let _ = sphere::uv_sphere(n_lat, n_lon);
        let _ = sphere::icosphere_counts(level);
        let _ = sphere::icosphere_bytes(level);
    }

    #[test]
    fn text_parsers_never_panic(text in ".{0,12}", digits in "[0-9.]{0,400}[KMGTkmgtiB ]{0,4}") {
        let _ = memory::parse_size(&text);
        let _ = memory::parse_size(&digits);
        let _ = Regulariser::from_name(&text);
    }
}

#[test]
fn absurd_degrees_are_parameter_errors_not_overflows() {
    for lmax in [fit::MAX_LMAX + 1, (1usize << 32) - 1, usize::MAX] {
        // (2^32)² wraps to 0 in 64-bit arithmetic: an empty coefficient slice must not pass.
        let err = fit::synthesize(&[0.5], &[0.5], &[], 1, lmax).unwrap_err();
        assert_eq!(err.kind(), shrs::ErrorKind::Parameter, "{err}");
        assert_eq!(fit::normal_equations_bytes(10, lmax, 1), u64::MAX);
    }
}
