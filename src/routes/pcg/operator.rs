//! `AᵀWA` as a matrix-free operator on the moments' quadrature grid (see the parent module).

use super::*;

/// Points per ring: enough to integrate `f·μ·cos(mφ)` (frequency ≤ 4·lmax) exactly, rounded
/// up to a 2·3·5-smooth length for the FFT.
pub(super) fn phi_points(lmax: usize) -> usize {
    let mut n = (4 * lmax + 1).max(2);
    loop {
        let mut r = n;
        for p in [2, 3, 5] {
            while r % p == 0 {
                r /= p;
            }
        }
        if r == 1 {
            return n;
        }
        n += 1;
    }
}

/// `AᵀWA` as an operator, from the moments of the sample measure.
pub struct GramOperator {
    pub(super) lmax: usize,
    /// Northern rings (half of the `2·lmax + 2`).
    pub(super) half: usize,
    pub(super) nphi: usize,
    /// Per order m: `P̄_lm(x_r)` for `l − m` even (rows) × northern rings (columns), and odd.
    pub(super) even: Vec<Mat<f64>>,
    pub(super) odd: Vec<Mat<f64>>,
    /// Per ring pair p: μ on the northern ring then on its mirror, `nphi` each, scaled by
    /// the ring's Gauss–Legendre weight and `2π/nphi` so the analysis is a plain sum.
    pub(super) mu: Vec<f64>,
    /// Per ring (all `2·half`, Gauss–Legendre order): the weight times the Fourier
    /// coefficients of μ, `alpha[M]` (cos) and `beta[M]` (sin), M ≤ 2·lmax.
    pub(super) ring_alpha: Vec<Vec<f64>>,
    pub(super) ring_beta: Vec<Vec<f64>>,
    pub(super) forward: Arc<dyn Fft<f64>>,
    pub(super) inverse: Arc<dyn Fft<f64>>,
}

impl GramOperator {
    /// Build the operator for moments `s` (j-ordered, degree `2·lmax`).
    pub fn new(moments: &[f64], lmax: usize) -> Self {
        let top = 2 * lmax;
        debug_assert_eq!(moments.len(), sh::num_coefficients(top));
        let rings = 2 * lmax + 2;
        let half = rings / 2;
        let nphi = phi_points(lmax);
        let (nodes, weights) = gauss_legendre(rings);
        let mut planner = FftPlanner::<f64>::new();
        let forward = planner.plan_fft_forward(nphi);
        let inverse = planner.plan_fft_inverse(nphi);

        // Basis columns are needed on the northern rings only (the southern follow by parity).
        let mut per_ring = crate::routes::moments::mu_rings(moments, lmax, &nodes, |r| r < half);
        for (ring, &weight) in per_ring.iter_mut().zip(&weights) {
            ring.alpha.iter_mut().chain(ring.beta.iter_mut()).for_each(|v| *v *= weight);
        }
        let mut offsets = Vec::with_capacity(lmax + 1);
        let mut next = 0;
        for m in 0..=lmax {
            offsets.push(next);
            next += lmax + 1 - m;
        }
        let mut even = Vec::with_capacity(lmax + 1);
        let mut odd = Vec::with_capacity(lmax + 1);
        for m in 0..=lmax {
            let len = lmax + 1 - m;
            let at = |i: usize, p: usize| per_ring[p].columns[offsets[m] + i];
            even.push(Mat::from_fn(len.div_ceil(2), half, |i, p| at(2 * i, p)));
            odd.push(Mat::from_fn(len / 2, half, |i, p| at(2 * i + 1, p)));
        }
        // μ on each ring by one inverse FFT of its (weighted) Fourier coefficients.
        let scale = 2.0 * PI / nphi as f64;
        let mut mu = vec![0.0; rings * nphi];
        parallel::install(|| {
            mu.par_chunks_mut(2 * nphi).enumerate().for_each_init(
                || (vec![Complex64::default(); nphi], vec![Complex64::default(); inverse.get_inplace_scratch_len()]),
                |(buffer, scratch), (p, out)| {
                    let (north, south) = (&per_ring[p], &per_ring[rings - 1 - p]);
                    buffer.fill(Complex64::default());
                    // Two real signals in one transform: north + i·south.
                    for mm in 0..=top {
                        let zn = Complex64::new(north.alpha[mm], -north.beta[mm]) * if mm == 0 { 1.0 } else { 0.5 };
                        let zs = Complex64::new(south.alpha[mm], -south.beta[mm]) * if mm == 0 { 1.0 } else { 0.5 };
                        buffer[mm] += zn + Complex64::i() * zs;
                        if mm > 0 {
                            buffer[nphi - mm] += zn.conj() + Complex64::i() * zs.conj();
                        }
                    }
                    inverse.process_with_scratch(buffer, scratch);
                    for (j, z) in buffer.iter().enumerate() {
                        out[j] = scale * z.re;
                        out[nphi + j] = scale * z.im;
                    }
                },
            )
        });
        let (ring_alpha, ring_beta) = per_ring.into_iter().map(|r| (r.alpha, r.beta)).unzip();
        GramOperator { lmax, half, nphi, even, odd, mu, ring_alpha, ring_beta, forward, inverse }
    }

    /// The degree of the series the operator acts on.
    pub fn lmax(&self) -> usize {
        self.lmax
    }

    /// `y = AᵀWA x` for row-major `k × ncomp` blocks.
    pub fn apply(&self, x: &[f64], ncomp: usize) -> Vec<f64> {
        let lmax = self.lmax;
        let k = sh::num_coefficients(lmax);
        debug_assert_eq!(x.len(), k * ncomp);
        let (half, nphi, width) = (self.half, self.nphi, 2 * ncomp);
        let lm1 = lmax + 1;
        parallel::install(|| {
            // 1. Per order: the Fourier coefficients of f on every ring, north and south.
            //    spectra[((p·2 + h)·2ncomp + col)·(lmax+1) + m], col < ncomp cos, else sin.
            let per_order: Vec<(Mat<f64>, Mat<f64>)> = (0..=lmax)
                .into_par_iter()
                .map(|m| {
                    let norm = if m == 0 { 1.0 } else { SQRT_2 };
                    let gather = |parity: usize, rows: usize| {
                        Mat::from_fn(rows, width, |i, col| {
                            let l = m + 2 * i + parity;
                            let signed = if col < ncomp { m as i64 } else { -(m as i64) };
                            if m == 0 && col >= ncomp {
                                0.0
                            } else {
                                norm * x[sh::index(l, signed) * ncomp + col % ncomp]
                            }
                        })
                    };
                    let (pe, po) = (self.even[m].as_ref(), self.odd[m].as_ref());
                    let mut fe = Mat::<f64>::zeros(half, width);
                    let mut fo = Mat::<f64>::zeros(half, width);
                    product(fe.as_mut(), pe.transpose(), gather(0, pe.nrows()).as_ref());
                    if po.nrows() > 0 {
                        product(fo.as_mut(), po.transpose(), gather(1, po.nrows()).as_ref());
                    }
                    (fe, fo)
                })
                .collect();
            let mut spectra = vec![0.0; half * 2 * width * lm1];
            for (m, (fe, fo)) in per_order.iter().enumerate() {
                for p in 0..half {
                    for col in 0..width {
                        let (e, o) = (fe[(p, col)], fo[(p, col)]);
                        spectra[((p * 2) * width + col) * lm1 + m] = e + o;
                        spectra[((p * 2 + 1) * width + col) * lm1 + m] = e - o;
                    }
                }
            }
            // 2. Per ring pair and component: to the grid, times μ, and back.
            let mut coefficients = vec![0.0; half * 2 * width * lm1];
            coefficients.par_chunks_mut(2 * width * lm1).enumerate().for_each_init(
                || {
                    let scratch = self.forward.get_inplace_scratch_len().max(self.inverse.get_inplace_scratch_len());
                    (vec![Complex64::default(); nphi], vec![Complex64::default(); scratch])
                },
                |(buffer, scratch), (p, out)| {
                    let mu_north = &self.mu[2 * p * nphi..(2 * p + 1) * nphi];
                    let mu_south = &self.mu[(2 * p + 1) * nphi..(2 * p + 2) * nphi];
                    for c in 0..ncomp {
                        let spectrum = |h: usize, col: usize| {
                            let at = ((p * 2 + h) * width + col) * lm1;
                            &spectra[at..at + lm1]
                        };
                        let (an, bn, as_, bs) = (spectrum(0, c), spectrum(0, ncomp + c), spectrum(1, c), spectrum(1, ncomp + c));
                        buffer.fill(Complex64::default());
                        for m in 0..=lmax {
                            let f = if m == 0 { 1.0 } else { 0.5 };
                            let zn = Complex64::new(an[m], -bn[m]) * f;
                            let zs = Complex64::new(as_[m], -bs[m]) * f;
                            buffer[m] += zn + Complex64::i() * zs;
                            if m > 0 {
                                buffer[nphi - m] += zn.conj() + Complex64::i() * zs.conj();
                            }
                        }
                        self.inverse.process_with_scratch(buffer, scratch);
                        for (j, z) in buffer.iter_mut().enumerate() {
                            *z = Complex64::new(z.re * mu_north[j], z.im * mu_south[j]);
                        }
                        self.forward.process_with_scratch(buffer, scratch);
                        for m in 0..=lmax {
                            let w = buffer[m];
                            let v = buffer[(nphi - m) % nphi].conj();
                            let (gn, gs) = (0.5 * (w + v), 0.5 * (w - v) * Complex64::new(0.0, -1.0));
                            // ∫ g cos mφ = Re G[m] and ∫ g sin mφ = −Im G[m] (scales are in μ).
                            out[(0 * width + c) * lm1 + m] = gn.re;
                            out[(0 * width + ncomp + c) * lm1 + m] = -gn.im;
                            out[(width + c) * lm1 + m] = gs.re;
                            out[(width + ncomp + c) * lm1 + m] = -gs.im;
                        }
                    }
                },
            );
            // 3. Per order: analyse back onto the coefficients.
            let per_order: Vec<(Mat<f64>, Mat<f64>)> = (0..=lmax)
                .into_par_iter()
                .map(|m| {
                    let (pe, po) = (self.even[m].as_ref(), self.odd[m].as_ref());
                    let sums = |sign: f64| {
                        Mat::from_fn(half, width, |p, col| {
                            coefficients[((p * 2) * width + col) * lm1 + m] + sign * coefficients[((p * 2 + 1) * width + col) * lm1 + m]
                        })
                    };
                    let mut ye = Mat::<f64>::zeros(pe.nrows(), width);
                    let mut yo = Mat::<f64>::zeros(po.nrows(), width);
                    product(ye.as_mut(), pe, sums(1.0).as_ref());
                    if po.nrows() > 0 {
                        product(yo.as_mut(), po, sums(-1.0).as_ref());
                    }
                    (ye, yo)
                })
                .collect();
            let mut y = vec![0.0; k * ncomp];
            for (m, (ye, yo)) in per_order.iter().enumerate() {
                let norm = if m == 0 { 1.0 } else { SQRT_2 };
                for i in 0..lm1 - m {
                    let l = m + i;
                    let (block, row) = if i % 2 == 0 { (ye, i / 2) } else { (yo, i / 2) };
                    for c in 0..ncomp {
                        y[sh::index(l, m as i64) * ncomp + c] = norm * block[(row, c)];
                        if m > 0 {
                            y[sh::index(l, -(m as i64)) * ncomp + c] = norm * block[(row, ncomp + c)];
                        }
                    }
                }
            }
            y
        })
    }

    /// `P̄_lm(x_r)` for l = m..=lmax (rows) over all rings in Gauss–Legendre order.
    pub(super) fn full_table(&self, m: usize, lmin: usize) -> Mat<f64> {
        let rings = 2 * self.half;
        Mat::from_fn(self.lmax + 1 - lmin, rings, |i, r| {
            let i = i + lmin - m;
            let (p, sign) = if r < self.half { (r, 1.0) } else { (rings - 1 - r, if i % 2 == 0 { 1.0 } else { -1.0 }) };
            sign * if i % 2 == 0 { self.even[m][(i / 2, p)] } else { self.odd[m][(i / 2, p)] }
        })
    }

    /// The exact block of `AᵀWA` for order `m`: rows and columns are the cos functions of
    /// degrees lmin..=lmax (`lmin ≥ m`), then (for m > 0) the sin functions.
    pub fn order_block(&self, m: usize, lmin: usize) -> Mat<f64> {
        let table = self.full_table(m, lmin);
        let (len, rings) = (table.nrows(), table.ncols());
        // ∫ cos² (or sin², cos·sin) against μ on a ring: the φ-mean of μ and its 2m harmonic.
        let weighting = |pick: fn(f64, f64, f64) -> f64| {
            let mut scaled = table.clone();
            for r in 0..rings {
                let (a0, a2, b2) = if m == 0 {
                    (self.ring_alpha[r][0], 0.0, 0.0)
                } else {
                    (self.ring_alpha[r][0], self.ring_alpha[r][2 * m], self.ring_beta[r][2 * m])
                };
                let d = pick(a0, a2, b2);
                for i in 0..len {
                    scaled[(i, r)] *= d;
                }
            }
            let mut out = Mat::<f64>::zeros(len, len);
            product(out.as_mut(), scaled.as_ref(), table.transpose());
            out
        };
        if m == 0 {
            return weighting(|a0, _, _| 2.0 * PI * a0);
        }
        let cc = weighting(|a0, a2, _| 2.0 * PI * a0 + PI * a2);
        let ss = weighting(|a0, a2, _| 2.0 * PI * a0 - PI * a2);
        let cs = weighting(|_, _, b2| PI * b2);
        Mat::from_fn(2 * len, 2 * len, |i, j| match (i < len, j < len) {
            (true, true) => cc[(i, j)],
            (false, false) => ss[(i - len, j - len)],
            (true, false) => cs[(i, j - len)],
            (false, true) => cs[(j, i - len)],
        })
    }
}

impl GramOperator {
    /// The diagonal of [`GramOperator::order_block`] without the rest of the block.
    pub fn order_diagonal(&self, m: usize, lmin: usize) -> Vec<f64> {
        let table = self.full_table(m, lmin);
        let weight = |r: usize, sign: f64| {
            if m == 0 {
                2.0 * PI * self.ring_alpha[r][0]
            } else {
                2.0 * PI * self.ring_alpha[r][0] + sign * PI * self.ring_alpha[r][2 * m]
            }
        };
        let signs: &[f64] = if m == 0 { &[1.0] } else { &[1.0, -1.0] };
        signs
            .iter()
            .flat_map(|&sign| {
                let table = &table;
                (0..table.nrows()).map(move |i| (0..table.ncols()).map(|r| table[(i, r)] * table[(i, r)] * weight(r, sign)).sum())
            })
            .collect()
    }
}

/// `out = a · b`, sequential (callers parallelise over orders or rings).
pub(super) fn product(out: faer::MatMut<'_, f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
    faer::linalg::matmul::matmul(out, Accum::Replace, a, b, 1.0, Par::Seq);
}

/// The coefficient indices of order `m`'s block, in [`GramOperator::order_block`]'s order.
pub(super) fn block_indices(m: usize, lmin: usize, lmax: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (lmin..=lmax).map(|l| sh::index(l, m as i64)).collect();
    if m > 0 {
        out.extend((lmin..=lmax).map(|l| sh::index(l, -(m as i64))));
    }
    out
}
