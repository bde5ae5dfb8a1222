//! 2-D non-uniform FFT between the torus modes `|p|, |q| ≤ lmax` and scattered points
//! `(θ, φ)` with `θ ∈ [0, π]`: type 2 (modes → points, a gather) and its exact adjoint,
//! type 1 (points → modes, a scatter).
//!
//! The modes, divided by the kernel's Fourier transform, are placed on a grid oversampled
//! two or four times in each direction ([`Oversampling`]) and inverse-FFT'd; each point
//! then sums `w × w` grid values weighted by the spreading kernel ([`super::kernel`]). Because the modes of a real
//! series are Hermitian (`g_{−p,−q} = conj g_pq`), the fine grid is real, so the gather
//! and scatter run on real numbers. Only the rows covering `θ ∈ [0, π]` plus the kernel's
//! reach are ever formed: the points never leave the sphere's half of the torus.
//!
//! The grid is kept padded (rows `row_lo ..`, columns `col_lo ..`, wrapping around the
//! torus) so the inner loops never reduce indices modulo the period.

use std::f64::consts::PI;
use std::sync::Arc;

use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};

use super::kernel::{Kernel, Oversampling};
use crate::parallel::{bucket_starts, SharedSlice};

/// Points per parallel work item of the gather.
const CHUNK: usize = 2048;

/// Sorted points per part of the spread ([`Nufft::spread`]): enough that a part's strip
/// of rows (a few bands of 8, plus the kernel's width) is small beside its taps, few
/// enough that 10,000 points still make three parts.
const SPREAD_PART: usize = 4096;

/// The NUFFT plan for one degree and kernel width.
pub struct Nufft {
    lmax: usize,
    n1: usize,
    n2: usize,
    kernel: Kernel,
    /// `1/ψ̂` per mode index `p + lmax` (θ) and `q + lmax` (φ).
    deconv_theta: Vec<f64>,
    deconv_phi: Vec<f64>,
    fft1_forward: Arc<dyn Fft<f64>>,
    fft1_inverse: Arc<dyn Fft<f64>>,
    fft2_forward: Arc<dyn Fft<f64>>,
    fft2_inverse: Arc<dyn Fft<f64>>,
    row_lo: i64,
    rows: usize,
    col_lo: i64,
    cols: usize,
}

/// Scattered points in grid coordinates, sorted into cache-friendly order.
pub struct Points {
    /// Original index of each sorted point.
    order: Vec<usize>,
    /// Sorted position of each original point (the inverse of `order`), so the gather
    /// can put its results back in parallel.
    rank: Vec<usize>,
    x: Vec<f64>,
    y: Vec<f64>,
}

impl Points {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }
}

/// The smallest even `n ≥ at_least` whose only prime factors are 2, 3, 5 and 7 (fast
/// FFT lengths).
fn smooth_length(at_least: usize) -> usize {
    let mut n = at_least.max(2);
    loop {
        if n % 2 == 0 {
            let mut r = n;
            for f in [2, 3, 5, 7] {
                while r % f == 0 {
                    r /= f;
                }
            }
            if r == 1 {
                return n;
            }
        }
        n += 1;
    }
}

/// The sizes of a plan's grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// FFT length in each dimension (the torus period in cells).
    pub period: usize,
    /// Rows of the padded grid actually formed.
    pub rows: usize,
    /// Its columns.
    pub cols: usize,
}

impl Layout {
    /// The grid for modes up to `lmax`, a kernel `width` cells wide and `oversampling`.
    pub fn new(lmax: usize, width: usize, oversampling: Oversampling) -> Self {
        let side = 2 * lmax + 1;
        // Never fewer cells than twice the kernel, so its reach wraps the torus at most once.
        let period = smooth_length((oversampling.factor() * side).max(2 * width + 2));
        // The rows covering θ ∈ [0, π] plus the kernel's reach; the columns wrap the whole
        // period, with room for the reach plus its padding to whole SIMD vectors.
        Layout { period, rows: period / 2 + width + 3, cols: period + width + 7 }
    }

    /// Cells of one padded grid.
    pub fn cells(&self) -> usize {
        self.rows * self.cols
    }
}

impl Nufft {
    /// Plan for modes up to `lmax` with a kernel `width` cells wide on a grid oversampled
    /// `oversampling` times.
    pub fn new(lmax: usize, width: usize, oversampling: Oversampling, planner: &mut FftPlanner<f64>) -> Self {
        let side = 2 * lmax + 1;
        let kernel = Kernel::new(width, oversampling);
        let layout = Layout::new(lmax, width, oversampling);
        let (n1, n2) = (layout.period, layout.period);
        let deconv = |n: usize| -> Vec<f64> {
            let h = 2.0 * PI / n as f64;
            let xi: Vec<f64> = (0..side).map(|i| (i as f64 - lmax as f64) * h).collect();
            kernel.fourier(&xi).into_iter().map(|f| 1.0 / f).collect()
        };
        let (deconv_theta, deconv_phi) = (deconv(n1), deconv(n2));
        let half_w = (width / 2) as i64;
        Nufft {
            lmax,
            n1,
            n2,
            deconv_theta,
            deconv_phi,
            fft1_forward: planner.plan_fft_forward(n1),
            fft1_inverse: planner.plan_fft_inverse(n1),
            fft2_forward: planner.plan_fft_forward(n2),
            fft2_inverse: planner.plan_fft_inverse(n2),
            row_lo: -half_w - 1,
            rows: layout.rows,
            col_lo: -half_w - 1,
            cols: layout.cols,
            kernel,
        }
    }

    /// Kernel width in cells.
    pub fn width(&self) -> usize {
        self.kernel.width()
    }

    /// Cells of one padded grid.
    pub fn cells(&self) -> usize {
        self.rows * self.cols
    }

    fn side(&self) -> usize {
        2 * self.lmax + 1
    }

    /// Map directions onto the grid: `θ` is folded into `[0, π]` by `acos(cos θ)` and `φ`
    /// reduced modulo 2π, the same reading as the exact recurrence. Points are ordered by
    /// tiles of the grid so neighbouring points share cache lines.
    pub fn points(&self, theta: &[f64], phi: &[f64]) -> Points {
        let n = theta.len();
        let (s1, s2) = (self.n1 as f64 / (2.0 * PI), self.n2 as f64 / (2.0 * PI));
        let tau = 2.0 * PI;
        let tiles_per_row = self.n2 / 32 + 2;
        let tiles = (self.n1 / 2 / 8 + 2) * tiles_per_row;
        // (x, y, tile) per point.
        let mapped: Vec<(f64, f64, u32)> = theta
            .par_iter()
            .zip(phi)
            .with_min_len(CHUNK)
            .map(|(&t, &p)| {
                // fmod is slow; directions are almost always in range already.
                let mut t = if (0.0..=PI).contains(&t) { t } else { t.rem_euclid(tau) };
                if t > PI {
                    t = tau - t;
                }
                let p = if (0.0..tau).contains(&p) {
                    p
                } else if (-PI..0.0).contains(&p) {
                    p + tau
                } else {
                    p.rem_euclid(tau)
                };
                // p + 2π can round up to 2π itself; the padded grid has room for it.
                let (x, y) = (t * s1, p * s2);
                (x, y, ((x as usize / 8) * tiles_per_row + (y as usize / 32)) as u32)
            })
            .collect();
        // Counting sort by tiles of 8 rows × 32 columns, so neighbouring points share
        // cache lines of the grid. Parallel and stable: each contiguous part of the input
        // counts its own tiles, and writes its points after those of earlier parts.
        let part_len = n.div_ceil(4 * rayon::current_num_threads()).max(CHUNK);
        let starts = bucket_starts(&mapped, part_len, tiles, |&(_, _, tile)| tile as usize);
        let mut order = vec![0usize; n];
        let mut rank = vec![0usize; n];
        let order_out = SharedSlice(order.as_mut_ptr());
        mapped.par_chunks(part_len).zip(rank.par_chunks_mut(part_len)).zip(starts).enumerate().for_each(
            |(part, ((points, ranks), mut slots))| {
                let order_out = &order_out;
                for (offset, &(_, _, tile)) in points.iter().enumerate() {
                    let slot = &mut slots[tile as usize];
                    // SAFETY: the slots of all parts and tiles are disjoint ranges of 0..n
                    // (prefix sums of the counts), so every index is written exactly once.
                    unsafe { order_out.write(*slot, part * part_len + offset) };
                    ranks[offset] = *slot;
                    *slot += 1;
                }
            },
        );
        // One pass for both coordinates: on half a million points the records no longer
        // fit in cache, and each pass over them in sorted order is a random read.
        let (x, y) = order.par_iter().with_min_len(CHUNK).map(|&i| (mapped[i].0, mapped[i].1)).unzip();
        Points { order, rank, x, y }
    }

    /// The padded real grid of one component's modes (`side × side`, row `q`).
    pub fn grid(&self, modes: &[Complex64]) -> Vec<f64> {
        let (side, lmax, n1, n2) = (self.side(), self.lmax, self.n1, self.n2);
        // Deconvolve, embed in θ, inverse FFT along θ: columns[q][a].
        let mut columns = vec![Complex64::new(0.0, 0.0); side * n1];
        columns.par_chunks_mut(n1).enumerate().for_each_init(
            || vec![Complex64::new(0.0, 0.0); self.fft1_inverse.get_inplace_scratch_len()],
            |scratch, (row, out)| {
                let dq = self.deconv_phi[row];
                for col in 0..side {
                    let p = col as i64 - lmax as i64;
                    out[p.rem_euclid(n1 as i64) as usize] = modes[row * side + col] * (dq * self.deconv_theta[col]);
                }
                self.fft1_inverse.process_with_scratch(out, scratch);
            },
        );
        let mut grid = vec![0.0; self.cells()];
        grid.par_chunks_mut(self.cols).enumerate().for_each_init(
            || (vec![Complex64::new(0.0, 0.0); n2], vec![Complex64::new(0.0, 0.0); self.fft2_inverse.get_inplace_scratch_len()]),
            |(buffer, scratch), (r, out)| {
                let a = (r as i64 + self.row_lo).rem_euclid(n1 as i64) as usize;
                buffer.fill(Complex64::new(0.0, 0.0));
                for row in 0..side {
                    let q = row as i64 - lmax as i64;
                    buffer[q.rem_euclid(n2 as i64) as usize] = columns[row * n1 + a];
                }
                self.fft2_inverse.process_with_scratch(buffer, scratch);
                for (c, slot) in out.iter_mut().enumerate() {
                    *slot = buffer[(c as i64 + self.col_lo).rem_euclid(n2 as i64) as usize].re;
                }
            },
        );
        grid
    }

    /// The exact adjoint of [`Nufft::grid`] (real inner product): one component's modes
    /// from a padded real grid.
    pub fn modes(&self, grid: &[f64]) -> Vec<Complex64> {
        let (side, lmax, n1, n2) = (self.side(), self.lmax, self.n1, self.n2);
        let transformed: Vec<(usize, Vec<Complex64>)> = grid
            .par_chunks(self.cols)
            .enumerate()
            .map_init(
                || (vec![Complex64::new(0.0, 0.0); n2], vec![Complex64::new(0.0, 0.0); self.fft2_forward.get_inplace_scratch_len()]),
                |(buffer, scratch), (r, row)| {
                    let a = (r as i64 + self.row_lo).rem_euclid(n1 as i64) as usize;
                    buffer.fill(Complex64::new(0.0, 0.0));
                    for (c, &v) in row.iter().enumerate() {
                        buffer[(c as i64 + self.col_lo).rem_euclid(n2 as i64) as usize].re += v;
                    }
                    self.fft2_forward.process_with_scratch(buffer, scratch);
                    let picked = (0..side).map(|row| buffer[(row as i64 - lmax as i64).rem_euclid(n2 as i64) as usize]).collect();
                    (a, picked)
                },
            )
            .collect();
        let mut columns = vec![Complex64::new(0.0, 0.0); side * n1];
        for (a, picked) in &transformed {
            for (row, &v) in picked.iter().enumerate() {
                columns[row * n1 + a] += v;
            }
        }
        let mut modes = vec![Complex64::new(0.0, 0.0); side * side];
        modes.par_chunks_mut(side).zip(columns.par_chunks_mut(n1)).enumerate().for_each_init(
            || vec![Complex64::new(0.0, 0.0); self.fft1_forward.get_inplace_scratch_len()],
            |scratch, (row, (out, column))| {
                self.fft1_forward.process_with_scratch(column, scratch);
                let dq = self.deconv_phi[row];
                for (col, slot) in out.iter_mut().enumerate() {
                    let p = col as i64 - lmax as i64;
                    *slot = column[p.rem_euclid(n1 as i64) as usize] * (dq * self.deconv_theta[col]);
                }
            },
        );
        modes
    }

    /// Type 2: the values at every point (row-major `n × ncomp`, original order) of the
    /// grids of `ncomp` components.
    pub fn gather(&self, grids: &[Vec<f64>], points: &Points) -> Vec<f64> {
        let ncomp = grids.len();
        let mut sorted = vec![0.0; points.len() * ncomp];
        sorted.par_chunks_mut(CHUNK * ncomp).enumerate().for_each(|(chunk, out)| {
            let start = chunk * CHUNK;
            let end = start + out.len() / ncomp;
            gather_dispatch(self, grids, &points.x[start..end], &points.y[start..end], out);
        });
        let mut values = vec![0.0; points.len() * ncomp];
        values.par_chunks_mut(ncomp).zip(&points.rank).with_min_len(CHUNK).for_each(|(out, &s)| {
            out.copy_from_slice(&sorted[s * ncomp..(s + 1) * ncomp]);
        });
        values
    }

    /// Type 1: the padded grids of `ncomp` components spread from the values at every
    /// point (row-major `n × ncomp`, original order).
    ///
    /// The sorted points go in fixed parts of `SPREAD_PART`; each part spreads into its
    /// own strip of rows (the points are sorted by bands of rows, so a part's strip is a
    /// few bands plus the kernel's reach), and the strips are added into the grid in part
    /// order. The parts depend on `n` alone, so the sums have the same bits for any
    /// thread count; per-thread grids summed as the threads finish did not.
    pub fn spread(&self, values: &[f64], ncomp: usize, points: &Points) -> Vec<Vec<f64>> {
        let n = points.len();
        let (cols, rows) = (self.cols, self.rows);
        let width = self.kernel.width();
        let first_row = |x: f64| (x - 0.5 * width as f64).ceil() as i64 - self.row_lo;
        let strips: Vec<(usize, usize, Vec<Vec<f64>>)> = (0..n.div_ceil(SPREAD_PART))
            .into_par_iter()
            .map(|part| {
                let (start, end) = (part * SPREAD_PART, ((part + 1) * SPREAD_PART).min(n));
                let xs = &points.x[start..end];
                let (low, high) = xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
                let top = first_row(low).clamp(0, rows as i64) as usize;
                let bottom = (first_row(high) + width as i64).clamp(top as i64, rows as i64) as usize;
                let mut grids = vec![vec![0.0; (bottom - top) * cols]; ncomp];
                let mut local = Vec::with_capacity((end - start) * ncomp);
                for &i in &points.order[start..end] {
                    local.extend_from_slice(&values[i * ncomp..(i + 1) * ncomp]);
                }
                spread_dispatch(self, &mut grids, xs, &points.y[start..end], &local, self.row_lo + top as i64);
                (top, bottom, grids)
            })
            .collect();
        (0..ncomp)
            .map(|c| {
                let mut grid = vec![0.0; self.cells()];
                grid.par_chunks_mut(cols).enumerate().for_each(|(row, out)| {
                    for (top, bottom, strip) in &strips {
                        if (*top..*bottom).contains(&row) {
                            let from = &strip[c][(row - top) * cols..(row - top + 1) * cols];
                            out.iter_mut().zip(from).for_each(|(x, y)| *x += y);
                        }
                    }
                });
                grid
            })
            .collect()
    }
}

/// The kernel weights, out of line: inlined, the two points' Horner chains interleave,
/// run out of vector registers and spill (measured slower).
#[inline(always)]
fn weights<const W: usize, const P: usize, const FMA: bool>(kernel: &Kernel, x: f64) -> (i64, [f64; P]) {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: FMA is true only in code compiled for, and run on, AVX2 + FMA CPUs.
        return unsafe { weights_fma::<W, P>(kernel, x) };
    }
    weights_plain::<W, P>(kernel, x)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
unsafe fn weights_fma<const W: usize, const P: usize>(kernel: &Kernel, x: f64) -> (i64, [f64; P]) {
    kernel.padded_weights::<W, P>(x)
}

#[inline(never)]
fn weights_plain<const W: usize, const P: usize>(kernel: &Kernel, x: f64) -> (i64, [f64; P]) {
    kernel.padded_weights::<W, P>(x)
}

// Columns run over P ≥ W lanes (W rounded up to whole 4-wide vectors, padded with zero
// weights); rows over the W taps only.
#[inline(always)]
fn gather_body<const W: usize, const P: usize, const FMA: bool>(plan: &Nufft, grids: &[Vec<f64>], xs: &[f64], ys: &[f64], out: &mut [f64]) {
    let ncomp = grids.len();
    let cols = plan.cols;
    for (i, (&x, &y)) in xs.iter().zip(ys).enumerate() {
        let (fx, kx) = weights::<W, P, FMA>(&plan.kernel, x);
        let (fy, ky) = weights::<W, P, FMA>(&plan.kernel, y);
        let r0 = (fx - plan.row_lo) as usize;
        let c0 = (fy - plan.col_lo) as usize;
        for (c, grid) in grids.iter().enumerate() {
            let mut t = [0.0; P];
            for j in 0..W {
                let row = &grid[(r0 + j) * cols + c0..(r0 + j) * cols + c0 + P];
                let kj = kx[j];
                for b in 0..P {
                    t[b] = kj.mul_add(row[b], t[b]);
                }
            }
            let mut total = 0.0;
            for b in 0..P {
                total = t[b].mul_add(ky[b], total);
            }
            out[i * ncomp + c] = total;
        }
    }
}

#[inline(always)]
fn spread_body<const W: usize, const P: usize, const FMA: bool>(
    plan: &Nufft,
    grids: &mut [Vec<f64>],
    xs: &[f64],
    ys: &[f64],
    values: &[f64],
    row_lo: i64,
) {
    let ncomp = grids.len();
    let cols = plan.cols;
    for (i, (&x, &y)) in xs.iter().zip(ys).enumerate() {
        let (fx, kx) = weights::<W, P, FMA>(&plan.kernel, x);
        let (fy, ky) = weights::<W, P, FMA>(&plan.kernel, y);
        let r0 = (fx - row_lo) as usize;
        let c0 = (fy - plan.col_lo) as usize;
        for (c, grid) in grids.iter_mut().enumerate() {
            let v = values[i * ncomp + c];
            for j in 0..W {
                let row = &mut grid[(r0 + j) * cols + c0..(r0 + j) * cols + c0 + P];
                let vk = v * kx[j];
                for b in 0..P {
                    row[b] = vk.mul_add(ky[b], row[b]);
                }
            }
        }
    }
}

macro_rules! width_dispatch {
    ($name:ident, $body:ident, $avx:ident, ($($arg:ident: $ty:ty),*)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $avx<const W: usize, const P: usize>(plan: &Nufft, $($arg: $ty),*) {
            $body::<W, P, true>(plan, $($arg),*)
        }

        fn $name(plan: &Nufft, $($arg: $ty),*) {
            fn run<const W: usize, const P: usize>(plan: &Nufft, $($arg: $ty),*) {
                #[cfg(target_arch = "x86_64")]
                {
                    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                        // SAFETY: the CPU supports the features the function is compiled for.
                        return unsafe { $avx::<W, P>(plan, $($arg),*) };
                    }
                }
                $body::<W, P, false>(plan, $($arg),*)
            }
            match plan.kernel.width() {
                2 => run::<2, 4>(plan, $($arg),*),
                3 => run::<3, 4>(plan, $($arg),*),
                4 => run::<4, 4>(plan, $($arg),*),
                5 => run::<5, 8>(plan, $($arg),*),
                6 => run::<6, 8>(plan, $($arg),*),
                7 => run::<7, 8>(plan, $($arg),*),
                8 => run::<8, 8>(plan, $($arg),*),
                9 => run::<9, 12>(plan, $($arg),*),
                10 => run::<10, 12>(plan, $($arg),*),
                11 => run::<11, 12>(plan, $($arg),*),
                12 => run::<12, 12>(plan, $($arg),*),
                13 => run::<13, 16>(plan, $($arg),*),
                14 => run::<14, 16>(plan, $($arg),*),
                15 => run::<15, 16>(plan, $($arg),*),
                _ => run::<16, 16>(plan, $($arg),*),
            }
        }
    };
}

width_dispatch!(gather_dispatch, gather_body, gather_avx2, (grids: &[Vec<f64>], xs: &[f64], ys: &[f64], out: &mut [f64]));
width_dispatch!(spread_dispatch, spread_body, spread_avx2, (grids: &mut [Vec<f64>], xs: &[f64], ys: &[f64], values: &[f64], row_lo: i64));

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_lengths_are_even_and_smooth() {
        assert_eq!(smooth_length(402), 420);
        assert_eq!(smooth_length(3), 4);
        assert_eq!(smooth_length(22), 24);
    }

    #[test]
    fn the_point_sort_is_a_stable_tile_order_with_its_inverse() {
        let mut planner = FftPlanner::new();
        let plan = Nufft::new(40, 12, Oversampling::Two, &mut planner);
        // Enough points for many parallel parts, with out-of-range angles folded in.
        let n = 50_000;
        let theta: Vec<f64> = (0..n).map(|i| ((i * 7919) % 10007) as f64 / 10007.0 * 7.0 - 0.3).collect();
        let phi: Vec<f64> = (0..n).map(|i| ((i * 104729) % 9973) as f64 / 9973.0 * 20.0 - 10.0).collect();
        let points = plan.points(&theta, &phi);
        let tiles_per_row = plan.n2 / 32 + 2;
        let tile = |s: usize| (points.x[s] as usize / 8) * tiles_per_row + points.y[s] as usize / 32;
        let mut seen = vec![false; n];
        for s in 0..n {
            let i = points.order[s];
            assert!(!seen[i]);
            seen[i] = true;
            assert_eq!(points.rank[i], s);
            if s > 0 {
                let (a, b) = (tile(s - 1), tile(s));
                assert!(a < b || (a == b && points.order[s - 1] < i), "position {s}");
            }
        }
    }

    /// Type 2 against the direct sum for a random Hermitian set of modes.
    #[test]
    fn type_two_matches_the_direct_sum() {
        let lmax = 9;
        let side = 2 * lmax + 1;
        let mut planner = FftPlanner::new();
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut modes = vec![Complex64::new(0.0, 0.0); side * side];
        for row in 0..side {
            for col in 0..side {
                let (mirror_row, mirror_col) = (side - 1 - row, side - 1 - col);
                if (row, col) <= (mirror_row, mirror_col) {
                    let v = Complex64::new(next(), next());
                    modes[row * side + col] = v;
                    modes[mirror_row * side + mirror_col] = v.conj();
                }
            }
        }
        let c = lmax * side + lmax;
        modes[c].im = 0.0;
        let theta: Vec<f64> = (0..300).map(|i| PI * (i as f64 / 299.0)).collect();
        let phi: Vec<f64> = (0..300).map(|i| (i as f64 * 2.399).rem_euclid(2.0 * PI)).collect();
        let total: f64 = modes.iter().map(|v| v.norm()).sum();
        for (width, oversampling) in
            [(4, Oversampling::Two), (8, Oversampling::Two), (12, Oversampling::Two), (16, Oversampling::Two), (12, Oversampling::Four)]
        {
            let plan = Nufft::new(lmax, width, oversampling, &mut planner);
            let points = plan.points(&theta, &phi);
            let got = plan.gather(&[plan.grid(&modes)], &points);
            let mut worst: f64 = 0.0;
            for i in 0..theta.len() {
                let mut exact = Complex64::new(0.0, 0.0);
                for row in 0..side {
                    for col in 0..side {
                        let (q, p) = (row as f64 - lmax as f64, col as f64 - lmax as f64);
                        exact += modes[row * side + col] * Complex64::from_polar(1.0, p * theta[i] + q * phi[i]);
                    }
                }
                worst = worst.max((got[i] - exact.re).abs());
            }
            let tolerance = 10f64.powi(2 - width as i32).max(1e-14);
            assert!(worst < tolerance * total, "width {width}: error {worst} vs total {total}");
        }
    }
}
