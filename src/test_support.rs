//! Deterministic sample directions and values the unit tests share.

/// `count` pseudo-random values in [−1, 1), the same for every seed on every run.
pub fn random(count: usize, seed: u64) -> Vec<f64> {
    let mut state = seed.wrapping_mul(0x9E3779B97F4A7C15).wrapping_add(1);
    (0..count)
        .map(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

/// Fibonacci directions: evenly spread, the same every run.
pub fn fibonacci(n: usize) -> (Vec<f64>, Vec<f64>) {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            (z.acos(), (golden * i as f64).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI)
        })
        .unzip()
}

/// Jittered Fibonacci directions: irregular, but covering the sphere.
pub fn directions(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut uniform = move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 11) as f64) / (1u64 << 53) as f64 - 0.5
    };
    (0..n)
        .map(|i| {
            let z = (1.0 - 2.0 * (i as f64 + 0.5 + 0.4 * uniform()) / n as f64).clamp(-1.0, 1.0);
            let phi = (golden * i as f64 + 0.3 * uniform()).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
            (z.acos(), phi)
        })
        .unzip()
}

/// A smooth star-shaped radius function with some high-degree detail.
pub fn radii(theta: &[f64], phi: &[f64]) -> Vec<f64> {
    theta
        .iter()
        .zip(phi)
        .map(|(&t, &p)| {
            1.0 + 0.3 * (2.0 * t).cos() * p.sin() + 0.05 * (7.0 * t).sin() * (5.0 * p).cos() + 0.01 * (19.0 * p).sin() * t.sin()
        })
        .collect()
}

/// Relative max-norm difference.
pub fn relative_difference(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}
