//! Real orthonormal spherical harmonics.
//!
//! # Conventions
//! * Index: coefficient `j = l² + l + m` for degree `l ≥ 0` and order `-l ≤ m ≤ l`, so all
//!   coefficients of degree `l` are contiguous and a fit at a lower `lmax` is a leading
//!   slice of one at a higher `lmax`. There are `k = (lmax + 1)²` of them.
//! * Normalisation: orthonormal on the unit sphere, `∫ Y_j Y_j' dΩ = δ_jj'`.
//! * No Condon–Shortley phase: `P̄_lm ≥ 0` near the north pole for every `m`.
//! * Real functions, with `θ` the polar angle from +z and `φ` the azimuth from +x:
//!   - `m > 0`: `Y_lm = √2 · P̄_lm(cos θ) · cos(mφ)`
//!   - `m = 0`: `Y_l0 = P̄_l0(cos θ)`
//!   - `m < 0`: `Y_lm = √2 · P̄_l|m|(cos θ) · sin(|m|φ)`
//!
//!   where `P̄_lm = √((2l+1)/(4π) · (l−m)!/(l+m)!) · P_lm` is computed by recurrence, never
//!   with factorials. (The paper's eq. 4 writes `sin(mφ)` for `m ≥ 0`, which would make
//!   every `m = 0` function zero; this is the standard definition instead.)
//!
//! # Stability
//! `P̄_lm` comes from the recurrence on normalised values: the sectoral seed
//! `P̄_mm = √((2m+1)/(2m)) · sin θ · P̄_{m−1,m−1}`, then the three-term recurrence in `l`.
//! Near the poles the seed `sin^m θ` underflows long before the values it leads to become
//! negligible, so the seed and the start of the `l` recurrence are carried in scaled
//! (extended-range) form, `value = mantissa · 2^exponent`, as in Holmes & Featherstone
//! (2002). This keeps the basis accurate to `lmax` in the thousands.

use std::f64::consts::PI;

/// Number of coefficients for a series up to degree `lmax`: `(lmax + 1)²`.
#[inline]
pub fn num_coefficients(lmax: usize) -> usize {
    (lmax + 1) * (lmax + 1)
}

/// The coefficient index `j = l² + l + m`.
#[inline]
pub fn index(l: usize, m: i64) -> usize {
    debug_assert!(m.unsigned_abs() as usize <= l);
    ((l * l + l) as i64 + m) as usize
}

/// The degree `l` of coefficient `j`.
#[inline]
pub fn degree(j: usize) -> usize {
    let mut l = (j as f64).sqrt() as usize;
    while l * l > j {
        l -= 1;
    }
    while (l + 1) * (l + 1) <= j {
        l += 1;
    }
    l
}

/// The order `m` of coefficient `j`.
#[inline]
pub fn order(j: usize) -> i64 {
    let l = degree(j);
    j as i64 - (l * l + l) as i64
}

pub(crate) const SCALE_EXP: i32 = 400;
// 2^400 and 2^-400: far from overflow/underflow, and exact powers of two, so rescaling
// loses nothing.
pub(crate) const SCALE_UP: f64 = f64::from_bits(((1023 + SCALE_EXP) as u64) << 52);
pub(crate) const SCALE_DOWN: f64 = f64::from_bits(((1023 - SCALE_EXP) as u64) << 52);

#[inline]
fn unscale(value: f64, exponent: i32) -> f64 {
    match exponent {
        0 => value,
        e if e == -SCALE_EXP => value * SCALE_DOWN,
        // |value| < 2^400 · 2^-800: below anything that can matter beside O(1) terms.
        _ => 0.0,
    }
}

/// Recurrence coefficients for the normalised associated Legendre functions up to `lmax`.
///
/// Build one per `lmax` and share it between threads; it holds `O(lmax²)` numbers.
#[derive(Debug, Clone)]
pub struct Legendre {
    lmax: usize,
    /// Start of order `m`'s column in `ab`.
    pub(crate) offsets: Vec<usize>,
    /// For each (m, l ≥ m + 2): (a_lm, b_lm) of `P̄_lm = a (x P̄_{l−1,m} − b P̄_{l−2,m})`.
    pub(crate) ab: Vec<(f64, f64)>,
    /// `√((2m+1)/(2m))`, the sectoral step, indexed by m (entry 0 unused).
    pub(crate) sectoral: Vec<f64>,
    /// `√(2m+3)`, the first step off the sectoral, indexed by m.
    pub(crate) first: Vec<f64>,
    /// `√((2l+1)/(4π))`, the normalisation of the zonal functions, indexed by l.
    pub(crate) zonal_norm: Vec<f64>,
}

impl Legendre {
    /// Tables for degrees `0..=lmax`.
    pub fn new(lmax: usize) -> Self {
        let mut offsets = Vec::with_capacity(lmax + 1);
        let mut ab = Vec::with_capacity(num_coefficients(lmax) / 2 + lmax + 1);
        for m in 0..=lmax {
            offsets.push(ab.len());
            let mf = m as f64;
            for l in m..=lmax {
                let lf = l as f64;
                if l < m + 2 {
                    ab.push((0.0, 0.0));
                } else {
                    let a = ((4.0 * lf * lf - 1.0) / (lf * lf - mf * mf)).sqrt();
                    let lm1 = lf - 1.0;
                    let b = ((lm1 * lm1 - mf * mf) / (4.0 * lm1 * lm1 - 1.0)).sqrt();
                    ab.push((a, b));
                }
            }
        }
        let sectoral = (0..=lmax).map(|m| if m == 0 { 0.0 } else { ((2 * m + 1) as f64 / (2 * m) as f64).sqrt() }).collect();
        let first = (0..=lmax).map(|m| ((2 * m + 3) as f64).sqrt()).collect();
        let zonal_norm = (0..=lmax).map(|l| ((2 * l + 1) as f64 / (4.0 * PI)).sqrt()).collect();
        Legendre { lmax, offsets, ab, sectoral, first, zonal_norm }
    }

    /// The largest degree these tables cover.
    pub fn lmax(&self) -> usize {
        self.lmax
    }

    /// Walk the orders `m = 0..=lmax` at polar angle `theta`, handing each column
    /// `[P̄_mm(cos θ), P̄_{m+1,m}(cos θ), …, P̄_{lmax,m}(cos θ)]` to `visit(m, column)`.
    ///
    /// `scratch` must hold at least `lmax + 1` values.
    ///
    /// Near the poles `P̄_lm(cos θ)` is ill-conditioned in `cos θ` (its derivative there
    /// grows like `l²`), so rounding `cos θ` to a double alone costs `l² ε / 2` (2e-10 at
    /// l = 2000). The recurrences therefore run on `u = 1 − cos θ = 2 sin²(θ/2)`, which is
    /// exact to `ε` relative, in the northern hemisphere; southern angles use the parity
    /// `P̄_lm(−x) = (−1)^(l+m) P̄_lm(x)`.
    #[inline]
    pub fn for_each_column(&self, theta: f64, scratch: &mut [f64], mut visit: impl FnMut(usize, &[f64])) {
        let lmax = self.lmax;
        let south = theta > std::f64::consts::FRAC_PI_2;
        let north_theta = if south { PI - theta } else { theta };
        let (sh, ch) = (0.5 * north_theta).sin_cos();
        let u = 2.0 * sh * sh;
        let s = (2.0 * sh * ch).abs();
        let mut seed = 1.0 / (4.0 * PI).sqrt();
        let mut seed_exp = 0i32;
        for m in 0..=lmax {
            if m > 0 {
                seed *= self.sectoral[m] * s;
                if seed == 0.0 {
                    // sin θ = 0 (a pole): every order m ≥ 1 vanishes there.
                    scratch[..lmax + 1 - m].fill(0.0);
                    for mm in m..=lmax {
                        visit(mm, &scratch[..lmax + 1 - mm]);
                    }
                    return;
                }
                if seed.abs() < SCALE_DOWN {
                    seed *= SCALE_UP;
                    seed_exp -= SCALE_EXP;
                }
            }
            let column = &mut scratch[..lmax + 1 - m];
            self.fill_column(m, u, seed, seed_exp, column);
            if south {
                column.iter_mut().skip(1).step_by(2).for_each(|v| *v = -*v);
            }
            visit(m, column);
        }
    }

    /// The zonal column `P̄_l0(1 − u)` by Bonnet's recurrence on the unnormalised `P_l`,
    /// carried as differences `d_l = P_l − P_{l−1}` so that nothing cancels near `u = 0`.
    #[inline]
    fn fill_zonal(&self, u: f64, out: &mut [f64]) {
        let mut p = 1.0;
        let mut d = 0.0;
        out[0] = self.zonal_norm[0];
        for l in 1..out.len() {
            let lf = l as f64;
            d = ((lf - 1.0) * d - (2.0 * lf - 1.0) * u * p) / lf;
            p += d;
            out[l] = self.zonal_norm[l] * p;
        }
    }

    #[inline]
    pub(crate) fn fill_column(&self, m: usize, u: f64, seed: f64, seed_exp: i32, out: &mut [f64]) {
        if m == 0 {
            return self.fill_zonal(u, out);
        }
        let n = out.len();
        let ab = &self.ab[self.offsets[m]..self.offsets[m] + n];
        let mut exp = seed_exp;
        let mut p1 = seed;
        out[0] = unscale(p1, exp);
        if n == 1 {
            return;
        }
        // x·p = p − u·p: x = 1 − u is never formed, so u keeps its full precision.
        let mut p = self.first[m] * (p1 - u * p1);
        out[1] = unscale(p, exp);
        let mut p2 = p1;
        p1 = p;
        let mut i = 2;
        // Scaled phase: only while the true values are below the double range.
        while exp < 0 && i < n {
            let (a, b) = ab[i];
            p = a * ((p1 - b * p2) - u * p1);
            p2 = p1;
            p1 = p;
            if p.abs() >= SCALE_UP {
                p1 *= SCALE_DOWN;
                p2 *= SCALE_DOWN;
                exp += SCALE_EXP;
            }
            out[i] = unscale(p1, exp);
            i += 1;
        }
        for (slot, &(a, b)) in out[i..].iter_mut().zip(&ab[i..]) {
            p = a * ((p1 - b * p2) - u * p1);
            p2 = p1;
            p1 = p;
            *slot = p;
        }
    }
}

/// Fill `row[0..k]` with every real SH `Y_j(θ, φ)` for `j < (lmax + 1)²`.
///
/// `scratch` must hold at least `lmax + 1` values.
pub fn fill_row(legendre: &Legendre, theta: f64, phi: f64, row: &mut [f64], scratch: &mut [f64]) {
    let lmax = legendre.lmax();
    legendre.for_each_column(theta, scratch, |m, column| {
        if m == 0 {
            for (i, &p) in column.iter().enumerate() {
                let l = i;
                row[l * l + l] = p;
            }
        } else {
            let (sin_m, cos_m) = (m as f64 * phi).sin_cos();
            let (c, sn) = (std::f64::consts::SQRT_2 * cos_m, std::f64::consts::SQRT_2 * sin_m);
            for (i, &p) in column.iter().enumerate() {
                let l = m + i;
                let centre = l * l + l;
                row[centre + m] = c * p;
                row[centre - m] = sn * p;
            }
        }
    });
    debug_assert!(row.len() >= num_coefficients(lmax));
}

/// Evaluate `ncomp` series at one direction: `out[c] = Σ_j coeffs[j·ncomp + c] · Y_j(θ, φ)`.
///
/// `coeffs` is row-major `k × ncomp`; `acc` must hold `2·ncomp` values and `scratch`
/// `lmax + 1`.
#[inline]
pub fn synthesize_point(
    legendre: &Legendre,
    theta: f64,
    phi: f64,
    coeffs: &[f64],
    ncomp: usize,
    out: &mut [f64],
    scratch: &mut [f64],
    acc: &mut [f64],
) {
    out[..ncomp].fill(0.0);
    legendre.for_each_column(theta, scratch, |m, column| {
        let (cos_acc, sin_acc) = acc[..2 * ncomp].split_at_mut(ncomp);
        cos_acc.fill(0.0);
        sin_acc.fill(0.0);
        for (i, &p) in column.iter().enumerate() {
            let l = m + i;
            let centre = l * l + l;
            let cos_row = &coeffs[(centre + m) * ncomp..(centre + m + 1) * ncomp];
            for c in 0..ncomp {
                cos_acc[c] += p * cos_row[c];
            }
            if m > 0 {
                let sin_row = &coeffs[(centre - m) * ncomp..(centre - m + 1) * ncomp];
                for c in 0..ncomp {
                    sin_acc[c] += p * sin_row[c];
                }
            }
        }
        if m == 0 {
            for c in 0..ncomp {
                out[c] += cos_acc[c];
            }
        } else {
            let (sin_m, cos_m) = (m as f64 * phi).sin_cos();
            for c in 0..ncomp {
                out[c] += std::f64::consts::SQRT_2 * (cos_m * cos_acc[c] + sin_m * sin_acc[c]);
            }
        }
    });
}

/// Unit direction of `(θ, φ)` (colatitude, longitude), the point on the sphere the basis is
/// evaluated at.
#[inline]
pub fn direction(theta: f64, phi: f64) -> glam::DVec3 {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    glam::DVec3::new(st * cp, st * sp, ct)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_round_trips() {
        for l in 0..40usize {
            for m in -(l as i64)..=(l as i64) {
                let j = index(l, m);
                assert_eq!(degree(j), l);
                assert_eq!(order(j), m);
            }
        }
    }

    #[test]
    fn low_degrees_match_closed_forms() {
        let legendre = Legendre::new(2);
        let (theta, phi) = (0.7f64, 1.3f64);
        let mut row = vec![0.0; 9];
        let mut scratch = vec![0.0; 3];
        fill_row(&legendre, theta, phi, &mut row, &mut scratch);
        let (x, y, z) = (theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
        let c1 = (3.0 / (4.0 * PI)).sqrt();
        let c2 = (15.0 / (4.0 * PI)).sqrt();
        let expect = [
            0.5 / PI.sqrt(),
            c1 * y,
            c1 * z,
            c1 * x,
            c2 * x * y,
            c2 * y * z,
            (5.0 / (16.0 * PI)).sqrt() * (3.0 * z * z - 1.0),
            c2 * x * z,
            0.5 * c2 * (x * x - y * y),
        ];
        for (got, want) in row.iter().zip(expect) {
            assert!((got - want).abs() < 1e-14, "{got} vs {want}");
        }
    }

    #[test]
    fn addition_theorem_holds_at_every_degree_to_2000_even_at_the_poles() {
        let lmax = 2000;
        let legendre = Legendre::new(lmax);
        let k = num_coefficients(lmax);
        let mut row = vec![0.0; k];
        let mut scratch = vec![0.0; lmax + 1];
        let mut thetas: Vec<f64> = (0..12).map(|i| 1e-8 * 10f64.powf(i as f64 * 0.6)).collect();
        thetas.extend((1..12).map(|i| PI * i as f64 / 12.0));
        thetas.extend(thetas.clone().iter().map(|t| PI - t));
        thetas.extend([0.0, PI]);
        for &theta in &thetas {
            fill_row(&legendre, theta, 0.37, &mut row, &mut scratch);
            for l in 0..=lmax {
                let sum: f64 = row[l * l..(l + 1) * (l + 1)].iter().map(|v| v * v).sum();
                let want = (2 * l + 1) as f64 / (4.0 * PI);
                assert!(((sum - want) / want).abs() < 1e-10, "l={l} theta={theta}: {sum} vs {want}");
            }
        }
    }

    #[test]
    fn synthesis_equals_row_dot_coefficients() {
        let lmax = 25;
        let legendre = Legendre::new(lmax);
        let k = num_coefficients(lmax);
        let coeffs: Vec<f64> = (0..2 * k).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0).collect();
        let mut row = vec![0.0; k];
        let mut scratch = vec![0.0; lmax + 1];
        let mut acc = vec![0.0; 4];
        let mut out = [0.0; 2];
        for &(theta, phi) in &[(0.1, 0.2), (1.4, -2.0), (3.0, 3.1)] {
            fill_row(&legendre, theta, phi, &mut row, &mut scratch);
            synthesize_point(&legendre, theta, phi, &coeffs, 2, &mut out, &mut scratch, &mut acc);
            for c in 0..2 {
                let direct: f64 = (0..k).map(|j| row[j] * coeffs[j * 2 + c]).sum();
                assert!((direct - out[c]).abs() < 1e-12);
            }
        }
    }
}
