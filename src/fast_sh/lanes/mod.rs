//! The Legendre recurrence for several directions at once.
//!
//! One direction's recurrence in `l` is a chain of dependent multiply-adds, so it runs at
//! the latency of the FPU, not its throughput. Running [`LANES`] independent directions
//! side by side in fixed-size arrays lets the compiler keep every lane in one SIMD
//! register and fills the pipeline. The arithmetic per lane is the scalar recurrence of
//! [`Legendre::for_each_column`]: same seeds, same `u = 1 − cos θ` form, same parity for
//! the south; lanes whose sectoral seed leaves the double range fall back to the scalar
//! extended-range code for that order.
//!
//! On top of it: [`synthesize`] (series at directions) and [`adjoint`] (`Aᵀv`), neither
//! of which forms the `n × k` matrix.

mod adjoint;
mod synthesis;
#[cfg(test)]
mod tests;

pub use adjoint::*;
pub use synthesis::*;

use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::memory;
use crate::parallel;
use crate::parallel::Interrupt;
use crate::sh::{self, Legendre, SCALE_DOWN, SCALE_EXP, SCALE_UP};
use std::f64::consts::{PI, SQRT_2};

/// Directions per batch.
pub const LANES: usize = 8;

/// Batches of [`LANES`] points per parallel run of the adjoint: its accumulators are
/// zeroed and summed once per run, about 3% of the run's multiply-adds at 16.
const BATCHES_PER_RUN: usize = 16;
/// One value per lane.
pub type Lanes = [f64; LANES];

/// Per-lane state of the sectoral recurrence and the azimuthal rotation.
struct BatchState {
    u: Lanes,
    s: Lanes,
    seed: Lanes,
    seed_exp: [i32; LANES],
    south: [bool; LANES],
    any_south: bool,
    parity: Lanes,
}

impl BatchState {
    #[inline(always)]
    fn new(theta: &Lanes) -> Self {
        let mut state = BatchState {
            u: [0.0; LANES],
            s: [0.0; LANES],
            seed: [1.0 / (4.0 * PI).sqrt(); LANES],
            seed_exp: [0; LANES],
            south: [false; LANES],
            any_south: false,
            parity: [1.0; LANES],
        };
        for t in 0..LANES {
            let south = theta[t] > std::f64::consts::FRAC_PI_2;
            let north_theta = if south { PI - theta[t] } else { theta[t] };
            let (sh, ch) = (0.5 * north_theta).sin_cos();
            state.u[t] = 2.0 * sh * sh;
            state.s[t] = (2.0 * sh * ch).abs();
            state.south[t] = south;
            state.parity[t] = if south { -1.0 } else { 1.0 };
            state.any_south |= south;
        }
        state
    }
}

/// Walk the orders `m = 0..=lmax` for [`LANES`] polar angles at once, handing
/// `visit(m, column)` the column `column[i][t] = P̄_{m+i,m}(cos θ_t)`.
///
/// `scratch` must hold `lmax + 1` lanes, `spare` `lmax + 1` values.
#[inline(always)]
pub fn for_each_column(
    legendre: &Legendre,
    theta: &Lanes,
    scratch: &mut [Lanes],
    spare: &mut [f64],
    mut visit: impl FnMut(usize, &[Lanes]),
) {
    let mut state = BatchState::new(theta);
    for m in 0..=legendre.lmax() {
        visit(m, state.column(legendre, m, scratch, spare));
    }
}

impl BatchState {
    /// Step the sectoral seeds from order `m − 1` to `m ≥ 1`; true when every lane's seed
    /// is in the double range (no extended-range lane).
    #[inline(always)]
    fn advance_seed(&mut self, legendre: &Legendre, m: usize) -> bool {
        let step = legendre.sectoral[m];
        let mut in_range = true;
        for t in 0..LANES {
            self.seed[t] *= step * self.s[t];
            if self.seed[t] != 0.0 && self.seed[t].abs() < SCALE_DOWN {
                self.seed[t] *= SCALE_UP;
                self.seed_exp[t] -= SCALE_EXP;
            }
            in_range &= self.seed_exp[t] == 0;
        }
        in_range
    }

    /// Order `m`'s column lane by lane with the scalar extended-range recurrence (before
    /// the southern parity).
    #[cold]
    fn scaled_column(&self, legendre: &Legendre, m: usize, column: &mut [Lanes], spare: &mut [f64]) {
        let len = column.len();
        for t in 0..LANES {
            legendre.fill_column(m, self.u[t], self.seed[t], self.seed_exp[t], &mut spare[..len]);
            for (row, &v) in column.iter_mut().zip(spare.iter()) {
                row[t] = v;
            }
        }
    }

    /// The column of order `m`; call for `m = 0, 1, …, lmax` in turn.
    #[inline(always)]
    fn column<'s>(&mut self, legendre: &Legendre, m: usize, scratch: &'s mut [Lanes], spare: &mut [f64]) -> &'s [Lanes] {
        let len = legendre.lmax() + 1 - m;
        let column = &mut scratch[..len];
        if m == 0 {
            zonal(legendre, &self.u, column);
        } else if self.advance_seed(legendre, m) {
            tesseral(legendre, m, &self.u, &self.seed, column);
        } else {
            self.scaled_column(legendre, m, column, spare);
        }
        if self.any_south {
            for row in column.iter_mut().skip(1).step_by(2) {
                for t in 0..LANES {
                    row[t] *= self.parity[t];
                }
            }
        }
        column
    }
}

#[inline(always)]
fn zonal(legendre: &Legendre, u: &Lanes, out: &mut [Lanes]) {
    let mut p = [1.0; LANES];
    let mut d = [0.0; LANES];
    out[0] = [legendre.zonal_norm[0]; LANES];
    for l in 1..out.len() {
        let lf = l as f64;
        let (a, b, norm) = ((lf - 1.0) / lf, (2.0 * lf - 1.0) / lf, legendre.zonal_norm[l]);
        let row = &mut out[l];
        for t in 0..LANES {
            d[t] = a * d[t] - b * u[t] * p[t];
            p[t] += d[t];
            row[t] = norm * p[t];
        }
    }
}

#[inline(always)]
fn tesseral(legendre: &Legendre, m: usize, u: &Lanes, seed: &Lanes, out: &mut [Lanes]) {
    let n = out.len();
    let ab = &legendre.ab[legendre.offsets[m]..legendre.offsets[m] + n];
    let mut p2 = *seed;
    out[0] = p2;
    if n == 1 {
        return;
    }
    let first = legendre.first[m];
    let mut p1 = [0.0; LANES];
    for t in 0..LANES {
        p1[t] = first * (p2[t] - u[t] * p2[t]);
    }
    out[1] = p1;
    for (row, &(a, b)) in out[2..].iter_mut().zip(&ab[2..]) {
        let mut p = [0.0; LANES];
        for t in 0..LANES {
            p[t] = a * ((p1[t] - b * p2[t]) - u[t] * p1[t]);
        }
        p2 = p1;
        p1 = p;
        *row = p;
    }
}

/// `cos(mφ)`, `sin(mφ)` per lane for successive `m`, by rotation, re-seeded exactly every
/// 32 orders so the drift stays below a few tens of ulps at any order.
struct Rotation {
    phi: Lanes,
    step: (Lanes, Lanes),
    cos: Lanes,
    sin: Lanes,
}

impl Rotation {
    #[inline(always)]
    fn new(phi: &Lanes) -> Self {
        let mut step = ([0.0; LANES], [0.0; LANES]);
        for t in 0..LANES {
            let (s, c) = phi[t].sin_cos();
            step.0[t] = c;
            step.1[t] = s;
        }
        Rotation { phi: *phi, step, cos: [1.0; LANES], sin: [0.0; LANES] }
    }

    /// Advance from order `m − 1` to `m`.
    #[inline(always)]
    fn advance(&mut self, m: usize) {
        if m % 32 == 0 {
            for t in 0..LANES {
                let (s, c) = (m as f64 * self.phi[t]).sin_cos();
                self.cos[t] = c;
                self.sin[t] = s;
            }
        } else {
            for t in 0..LANES {
                let c = self.cos[t] * self.step.0[t] - self.sin[t] * self.step.1[t];
                self.sin[t] = self.sin[t] * self.step.0[t] + self.cos[t] * self.step.1[t];
                self.cos[t] = c;
            }
        }
    }
}

fn load(values: &[f64], start: usize, pad: f64) -> Lanes {
    let mut out = [pad; LANES];
    for (t, slot) in out.iter_mut().enumerate() {
        if let Some(&v) = values.get(start + t) {
            *slot = v;
        }
    }
    out
}
