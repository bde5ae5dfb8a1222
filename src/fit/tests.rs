use super::*;

use crate::test_support::fibonacci as fibonacci_directions;

#[test]
fn unit_scale_is_a_nearby_power_of_two_at_every_magnitude() {
    for largest in [5e-324, 1e-320, 2.2e-308, 1e-158, 0.75, 1.0, 3.0, 1e155, 1e307, f64::MAX] {
        let s = unit_scale([0.0, -largest, largest / 3.0]);
        // A power of two: no mantissa bits (normal), or a single bit (subnormal).
        let bits = s.to_bits();
        let power_of_two = if s >= f64::MIN_POSITIVE { bits & ((1u64 << 52) - 1) == 0 } else { bits.count_ones() == 1 };
        assert!(power_of_two, "{largest}: {s} is not a power of two");
        let ratio = largest / s;
        assert!((0.49..4.01).contains(&ratio), "{largest}: scale {s}, ratio {ratio}");
    }
    assert_eq!(unit_scale([0.0, 0.0]), 1.0);
    assert_eq!(unit_scale([]), 1.0);
    assert_eq!(unit_scale([f64::INFINITY]), 1.0);
}

#[test]
fn synthesis_in_units_of_the_largest_coefficient_keeps_the_bits_and_the_range() {
    // Exact and fast routes alike: scaling by a power of two commutes with every rounding.
    for (lmax, n) in [(8, 600), (60, 20_000)] {
        let k = sh::num_coefficients(lmax);
        let series: Vec<f64> = (0..k).map(|j| if j == 0 { 7.0 } else { ((j * 37) % 11) as f64 / 40.0 - 0.1 }).collect();
        let (theta, phi) = fibonacci_directions(n);
        for tolerance in [None, Some(0.0), Some(1e-12)] {
            let plain = match tolerance {
                None => crate::fast_sh::auto_synthesize(&theta, &phi, &series, 1, lmax),
                Some(t) => crate::fast_sh::synthesize(&theta, &phi, &series, 1, lmax, t),
            }
            .unwrap();
            assert_eq!(synthesize_with(&theta, &phi, &series, 1, lmax, tolerance).unwrap(), plain);
            // A series at 1e307 neither overflows in its sums nor loses its bits.
            let huge: Vec<f64> = series.iter().map(|c| c * 2f64.powi(1018)).collect();
            let values = synthesize_with(&theta, &phi, &huge, 1, lmax, tolerance).unwrap();
            assert!(values.iter().zip(&plain).all(|(v, p)| *v == p * 2f64.powi(1018)), "lmax {lmax}, {tolerance:?}");
        }
    }
}
