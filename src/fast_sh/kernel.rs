//! The "exponential of semicircle" spreading kernel of Barnett, Magland & af Klinteberg
//! (2019), `φ(z) = exp(β (√(1 − z²) − 1))` on `|z| ≤ 1`, for a grid oversampled two or
//! four times ([`Oversampling`]).
//!
//! The kernel is `width` grid cells wide. A point at grid coordinate `x` touches the cells
//! `i0 .. i0 + width` with `i0 = ⌈x − width/2⌉`; the weight of cell `i0 + j` depends only
//! on `j` and the fraction `δ = i0 − (x − width/2) ∈ [0, 1)`. Each of those `width`
//! functions of `δ` is smooth, so it is stored as one polynomial and evaluated by Horner
//! with all taps side by side (vertical, SIMD-friendly), instead of `width` calls to
//! `exp` and `sqrt` per point and dimension.

use std::f64::consts::PI;

use crate::fast_sh::quadrature::gauss_legendre;

/// The widest kernel: about 1e-15 relative, where double rounding takes over.
pub const MAX_WIDTH: usize = 16;

/// How many times finer than the modes the NUFFT grid is in each dimension. A finer grid
/// lets a narrower kernel reach the same accuracy (FINUFFT's trade): fewer grid cells per
/// point, more cells per FFT. It pays when the points outnumber the grid cells by far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Oversampling {
    /// σ = 2, the usual choice and the synthesis's.
    Two,
    /// σ = 4, for spreading many points.
    Four,
}

impl Oversampling {
    /// The factor σ.
    pub fn factor(self) -> usize {
        match self {
            Oversampling::Two => 2,
            Oversampling::Four => 4,
        }
    }
}

/// Spreading kernel and its tables for one width.
#[derive(Debug, Clone)]
pub struct Kernel {
    width: usize,
    beta: f64,
    /// Horner coefficients, highest degree first: `coefficients[d][j]` for tap `j`.
    coefficients: Vec<[f64; MAX_WIDTH]>,
    /// The same polynomials split as `E(y²) + y·O(y²)`, highest first: two independent
    /// Horner chains of half the length, so the evaluation waits half as long on
    /// multiply-add latency (it is latency-bound: every tap's chain is short and wide).
    even: Vec<[f64; MAX_WIDTH]>,
    odd: Vec<[f64; MAX_WIDTH]>,
}

impl Kernel {
    /// The kernel `width` cells wide (2 ≤ width ≤ [`MAX_WIDTH`]) for a grid oversampled
    /// `oversampling` times.
    pub fn new(width: usize, oversampling: Oversampling) -> Self {
        assert!((2..=MAX_WIDTH).contains(&width), "kernel width {width} out of range");
        // FINUFFT's β = γ π w (1 − 1/(2σ)) with γ ≈ 0.976: 2.30 w for σ = 2.
        let per_cell = match oversampling {
            Oversampling::Two => 2.30,
            Oversampling::Four => 2.30 * (7.0 / 8.0) / (3.0 / 4.0),
        };
        let beta = per_cell * width as f64;
        let mut kernel = Kernel { width, beta, coefficients: Vec::new(), even: Vec::new(), odd: Vec::new() };
        kernel.coefficients = kernel.fit_polynomials();
        kernel.mirror_taps();
        // coefficients[i] multiplies y^(top − i).
        let top = kernel.coefficients.len() - 1;
        let (mut even, mut odd) = (Vec::new(), Vec::new());
        for (i, row) in kernel.coefficients.iter().enumerate() {
            if (top - i) % 2 == 0 {
                even.push(*row)
            } else {
                odd.push(*row)
            }
        }
        if odd.is_empty() {
            odd.push([0.0; MAX_WIDTH]);
        }
        kernel.even = even;
        kernel.odd = odd;
        kernel
    }

    /// The kernel width for `tolerance` on a grid oversampled twice, for both transforms'
    /// bounds (`super` module docs): FINUFFT's rule (one cell per digit, plus one) makes
    /// the error about `tolerance`, up to 3× above it measured; one more cell buys the
    /// digit that makes it a bound. Capped at [`MAX_WIDTH`].
    pub fn width_for(tolerance: f64) -> usize {
        let digits = (10.0 / tolerance).log10().ceil() + 1.0;
        (digits.max(2.0) as usize).min(MAX_WIDTH)
    }

    /// The kernel width for the *adjoint's* bound to `tolerance` on a grid oversampled
    /// four times, where each cell buys about 1.2 digits: the width with
    /// `1.2·w − 0.8 ≥ log10(3/ε)` digits, so every entry of the error matrix `Ã − A` stays
    /// at least 3× under `ε·√(k/4π)` (measured in `super::tests`). The synthesis's bound
    /// sums a whole row of those errors, so it keeps the twice-oversampled rule.
    pub fn wide_adjoint_width_for(tolerance: f64) -> usize {
        let width = (((3.0 / tolerance).log10() + 0.8) / 1.2).ceil();
        (width.max(2.0) as usize).min(MAX_WIDTH)
    }

    /// Multiply-adds per point and component of a spread or gather: `width` rows of the
    /// taps rounded up to whole 4-lane vectors (`nufft`'s padded lanes).
    pub fn taps_per_point(width: usize) -> usize {
        width * width.div_ceil(4) * 4
    }

    /// Cells covered by the kernel.
    pub fn width(&self) -> usize {
        self.width
    }

    /// `φ(z)`, exactly (by `exp` and `sqrt`).
    pub fn value(&self, z: f64) -> f64 {
        if z.abs() > 1.0 {
            0.0
        } else {
            (self.beta * ((1.0 - z * z).sqrt() - 1.0)).exp()
        }
    }

    /// The exact weight of tap `j` at fraction `delta`.
    fn tap(&self, j: usize, delta: f64) -> f64 {
        let w = self.width as f64;
        self.value(2.0 * (j as f64 + delta - 0.5 * w) / w)
    }

    /// Chebyshev interpolation of each tap on `δ ∈ [0, 1]` (as `y = 2δ − 1 ∈ [−1, 1]`),
    /// rewritten in monomials of `y`: the lowest degree (from `w + 1`) within twice the
    /// floor `e^-β` that the square root at the semicircle's ends sets (it stalls there).
    /// Monomials are safe: every tap is analytic well beyond the unit interval except at
    /// those ends, where the kernel is itself about `e^-β`.
    fn fit_polynomials(&self) -> Vec<[f64; MAX_WIDTH]> {
        // Past width 13 the error reaches the rounding of the monomial evaluation itself
        // (5e-15 to 1e-14, measured) before e^-β; chasing that noise with higher degrees
        // only made every point's weights dearer (width 15 went to degree 19 for 5.7e-15
        // instead of degree 16 for 8.4e-15).
        let floor = 2.0 * (-self.beta).exp() + 1e-14;
        let mut best: Option<(f64, Vec<[f64; MAX_WIDTH]>)> = None;
        for degree in (self.width + 1)..=(self.width + 10) {
            let coefficients = self.fit_degree(degree);
            let error = self.fit_error(&coefficients);
            if best.as_ref().is_none_or(|(e, _)| error < *e) {
                best = Some((error, coefficients));
            }
            if error <= floor {
                break;
            }
        }
        best.expect("at least one degree is tried").1
    }

    /// Make the taps exactly mirror images: tap `w − 1 − j` at `y` is tap `j` at `−y`,
    /// as it is for the exact kernel (φ is even). [`Kernel::padded_weights`] evaluates only
    /// the first half of the taps and reads the rest off the same sums, so the tables must
    /// agree with that to the last bit; the fit alone leaves them a rounding apart.
    fn mirror_taps(&mut self) {
        let (w, top) = (self.width, self.coefficients.len() - 1);
        for (i, row) in self.coefficients.iter_mut().enumerate() {
            let sign = if (top - i) % 2 == 0 { 1.0 } else { -1.0 };
            for j in 0..w / 2 {
                row[w - 1 - j] = sign * row[j];
            }
            if w % 2 == 1 && sign < 0.0 {
                // The middle tap is its own mirror image: an even polynomial.
                row[w / 2] = 0.0;
            }
        }
    }

    /// The largest difference between the polynomials and the exact taps, sampled.
    fn fit_error(&self, coefficients: &[[f64; MAX_WIDTH]]) -> f64 {
        (0..=400)
            .map(|s| {
                let delta = s as f64 / 400.0;
                let got = horner(coefficients, 2.0 * delta - 1.0);
                (0..self.width).map(|j| (got[j] - self.tap(j, delta)).abs()).fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
    }

    fn fit_degree(&self, degree: usize) -> Vec<[f64; MAX_WIDTH]> {
        let count = degree + 1;
        // Chebyshev coefficients c_k of each tap from its values at the Chebyshev nodes.
        let nodes: Vec<f64> = (0..count).map(|r| (PI * (r as f64 + 0.5) / count as f64).cos()).collect();
        // Monomial coefficients of T_k, by T_{k+1} = 2y T_k − T_{k−1}.
        let mut cheb = vec![vec![0.0; count]; count];
        cheb[0][0] = 1.0;
        if count > 1 {
            cheb[1][1] = 1.0;
        }
        for k in 2..count {
            for d in 0..count {
                let up = if d > 0 { 2.0 * cheb[k - 1][d - 1] } else { 0.0 };
                cheb[k][d] = up - cheb[k - 2][d];
            }
        }
        let mut monomial = vec![[0.0; MAX_WIDTH]; count];
        for j in 0..self.width {
            let values: Vec<f64> = nodes.iter().map(|&y| self.tap(j, 0.5 * (y + 1.0))).collect();
            for k in 0..count {
                let scale = if k == 0 { 1.0 } else { 2.0 } / count as f64;
                let ck = scale * values.iter().zip(&nodes).map(|(v, &y)| v * (k as f64 * y.acos()).cos()).sum::<f64>();
                for d in 0..count {
                    monomial[d][j] += ck * cheb[k][d];
                }
            }
        }
        monomial.reverse();
        monomial
    }

    /// The first cell and the `width` weights of a point at grid coordinate `x`.
    #[inline(always)]
    pub fn weights<const W: usize>(&self, x: f64) -> (i64, [f64; W]) {
        self.padded_weights::<W, W>(x)
    }

    /// [`Kernel::weights`] for a kernel `W` cells wide, zero-padded to `P ≥ W` lanes so
    /// the loops over them are whole SIMD vectors.
    #[inline(always)]
    pub fn padded_weights<const W: usize, const P: usize>(&self, x: f64) -> (i64, [f64; P]) {
        let start = x - 0.5 * W as f64;
        let first = start.ceil();
        let delta = (first - start).clamp(0.0, 1.0);
        let y = 2.0 * delta - 1.0;
        let z = y * y;
        // Only the first ⌈W/2⌉ taps are evaluated (rounded up to half the padded lanes,
        // whole vectors when P is): tap W − 1 − j is tap j at −y (see `mirror_taps`),
        // which is E(y²) − y·O(y²) from the same two sums. That halves the multiply-adds,
        // the largest per-point cost of the spreading.
        // mul_add becomes one FMA instruction in the callers compiled for FMA.
        let half = (P / 2).max(W.div_ceil(2)).min(P);
        let mut e = [0.0; P];
        let mut o = [0.0; P];
        e[..half].copy_from_slice(&self.even[0][..half]);
        o[..half].copy_from_slice(&self.odd[0][..half]);
        for row in &self.even[1..] {
            for j in 0..half {
                e[j] = e[j].mul_add(z, row[j]);
            }
        }
        for row in &self.odd[1..] {
            for j in 0..half {
                o[j] = o[j].mul_add(z, row[j]);
            }
        }
        let mut taps = [0.0; P];
        for j in 0..half.min(W) {
            taps[j] = o[j].mul_add(y, e[j]);
        }
        for j in half..W {
            taps[j] = (-o[W - 1 - j]).mul_add(y, e[W - 1 - j]);
        }
        (first as i64, taps)
    }

    /// `ψ̂(ξ) = ∫ ψ(d) cos(ξ d) dd` of the kernel as evaluated, the piecewise polynomial
    /// of [`Kernel::weights`] (`d` in cells, `|d| ≤ w/2`), for each angular frequency `ξ`
    /// (radians per cell), by Gauss–Legendre quadrature on each cell. Deconvolving by the
    /// transform of the kernel actually used, rather than of `φ`, keeps the polynomial
    /// fit's own error (about e^-β, at the semicircle's ends) out of the result to first
    /// order.
    pub fn fourier(&self, frequencies: &[f64]) -> Vec<f64> {
        let (nodes, weights) = gauss_legendre(self.coefficients.len() / 2 + 24);
        let w = self.width;
        // (distance d, weight × ψ(d)) at every node of every cell.
        let mut samples = Vec::with_capacity(w * nodes.len());
        for (&y, &q) in nodes.iter().zip(&weights) {
            let taps = horner(&self.coefficients, y);
            let delta = 0.5 * (y + 1.0);
            for (j, &value) in taps.iter().enumerate().take(w) {
                samples.push((j as f64 + delta - 0.5 * w as f64, 0.5 * q * value));
            }
        }
        frequencies.iter().map(|&xi| samples.iter().map(|&(d, v)| v * (xi * d).cos()).sum::<f64>()).collect()
    }
}

fn horner(coefficients: &[[f64; MAX_WIDTH]], y: f64) -> [f64; MAX_WIDTH] {
    let mut acc = coefficients[0];
    for row in &coefficients[1..] {
        for j in 0..MAX_WIDTH {
            acc[j] = acc[j] * y + row[j];
        }
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<const W: usize>(kernel: &Kernel) -> f64 {
        let mut worst: f64 = 0.0;
        for s in 0..997 {
            let x = 3.0 + s as f64 / 997.0 * 1.37;
            let (first, got) = kernel.weights::<W>(x);
            // The support is covered: the cells just outside are out of reach.
            assert!(x - (first - 1) as f64 >= 0.5 * W as f64 - 1e-12);
            assert!((first + W as i64) as f64 - x >= 0.5 * W as f64 - 1e-12);
            for (j, &v) in got.iter().enumerate() {
                let d = (first + j as i64) as f64 - x;
                worst = worst.max((v - kernel.value(2.0 * d / W as f64)).abs());
            }
        }
        worst
    }

    #[test]
    fn horner_tables_match_the_exact_kernel_to_its_edge_value() {
        for oversampling in [Oversampling::Two, Oversampling::Four] {
            let kernels: Vec<Kernel> = [2, 5, 8, 11, 14, 16].iter().map(|&w| Kernel::new(w, oversampling)).collect();
            let errors = [
                check::<2>(&kernels[0]),
                check::<5>(&kernels[1]),
                check::<8>(&kernels[2]),
                check::<11>(&kernels[3]),
                check::<14>(&kernels[4]),
                check::<16>(&kernels[5]),
            ];
            for (kernel, error) in kernels.iter().zip(errors) {
                let edge = (-kernel.beta).exp();
                assert!(error <= 3.0 * edge + 1e-14, "{oversampling:?} width {}: {error:e} vs edge {edge:e}", kernel.width);
            }
        }
    }

    #[test]
    fn fourier_transform_matches_a_fine_midpoint_rule_on_the_polynomials() {
        let kernel = Kernel::new(12, Oversampling::Four);
        let xi = [0.0, 0.3, 1.1, 1.6];
        let got = kernel.fourier(&xi);
        for (i, &f) in xi.iter().enumerate() {
            // Midpoints of 20,000 sub-cells per cell.
            let per = 20_000;
            let mut total = 0.0;
            for s in 0..per {
                let delta = (s as f64 + 0.5) / per as f64;
                let (first, taps) = kernel.weights::<12>(6.0 - delta);
                for (j, &v) in taps.iter().enumerate() {
                    let d = (first + j as i64) as f64 - (6.0 - delta);
                    total += v * (f * d).cos() / per as f64;
                }
            }
            assert!((got[i] - total).abs() < 1e-9 * total.abs(), "{} vs {total}", got[i]);
        }
    }
}
