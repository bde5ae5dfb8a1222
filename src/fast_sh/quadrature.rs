//! Gauss–Legendre quadrature on [−1, 1].

use std::f64::consts::PI;

/// Nodes `x_r` (descending) and weights `w_r` of the `count`-point Gauss–Legendre rule,
/// exact for polynomials of degree up to `2·count − 1`.
///
/// Newton's method on `P_count` from the asymptotic guess; the nodes are symmetric, so
/// only half are iterated and the rest mirrored, which makes the rule exactly symmetric.
pub fn gauss_legendre(count: usize) -> (Vec<f64>, Vec<f64>) {
    let mut nodes = vec![0.0; count];
    let mut weights = vec![0.0; count];
    let nf = count as f64;
    for i in 0..count.div_ceil(2) {
        let mut x = (PI * (i as f64 + 0.75) / (nf + 0.5)).cos();
        let mut derivative = 1.0;
        for _ in 0..100 {
            let (p, dp) = legendre_and_derivative(count, x);
            derivative = dp;
            let step = p / dp;
            x -= step;
            if step.abs() <= 1e-16 * x.abs().max(1.0) {
                break;
            }
        }
        let (_, dp) = legendre_and_derivative(count, x);
        derivative = if dp.is_finite() { dp } else { derivative };
        let w = 2.0 / ((1.0 - x * x) * derivative * derivative);
        nodes[i] = x;
        weights[i] = w;
        nodes[count - 1 - i] = -x;
        weights[count - 1 - i] = w;
    }
    if count % 2 == 1 {
        nodes[count / 2] = 0.0;
    }
    (nodes, weights)
}

/// `(P_n(x), P_n'(x))` by Bonnet's recurrence.
fn legendre_and_derivative(n: usize, x: f64) -> (f64, f64) {
    let (mut p0, mut p1) = (1.0, x);
    if n == 0 {
        return (1.0, 0.0);
    }
    for l in 2..=n {
        let lf = l as f64;
        let p2 = ((2.0 * lf - 1.0) * x * p1 - (lf - 1.0) * p0) / lf;
        p0 = p1;
        p1 = p2;
    }
    let nf = n as f64;
    (p1, nf * (x * p1 - p0) / (x * x - 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_polynomials_to_full_degree_exactly() {
        for count in [1usize, 2, 5, 40, 201, 401] {
            let (x, w) = gauss_legendre(count);
            assert!((w.iter().sum::<f64>() - 2.0).abs() < 1e-13);
            // ∫ x^d dx = 2/(d+1) for even d, 0 for odd d, up to d = 2·count − 1.
            for d in [2 * count - 2, 2 * count - 1, count] {
                let got: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(d as i32)).sum();
                let want = if d % 2 == 0 { 2.0 / (d as f64 + 1.0) } else { 0.0 };
                assert!((got - want).abs() < 1e-13, "count {count} degree {d}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn integrates_high_degree_legendre_products() {
        // ∫ P_a P_b dx = 2/(2a+1) δ_ab for a + b ≤ 2·count − 1, evaluated stably.
        let count = 301;
        let (x, w) = gauss_legendre(count);
        let p = |l: usize, x: f64| legendre_and_derivative(l, x).0;
        for (a, b) in [(300usize, 300usize), (300, 298), (150, 151), (299, 301)] {
            let got: f64 = x.iter().zip(&w).map(|(&x, w)| w * p(a, x) * p(b, x)).sum();
            let want = if a == b { 2.0 / (2.0 * a as f64 + 1.0) } else { 0.0 };
            assert!((got - want).abs() < 1e-14, "({a}, {b}): {got} vs {want}");
        }
    }
}
