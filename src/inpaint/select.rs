//! Settings chosen for the holes: cut synthetic holes like the real ones out of the data
//! beside them, fit without their vertices, fill them as a real hole is filled (the fit
//! plus the rim correction, over the input's own edges), and score the fill against the
//! removed vertices. The rules that score only the data (leave-one-out, GCV) never see a
//! hole, so they are not used here.

use glam::DVec3;
use rayon::prelude::*;

use super::fair;
use crate::error::{Result, ShrsError};
use crate::fit::{FitOptions, Interrupt, Regulariser, Samples};

/// One scored setting.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Degree (0 for the fairing fill, which uses no fit).
    pub lmax: usize,
    /// Scale-free ν (NaN for the fairing fill).
    pub nu: f64,
    /// `"sh"` or `"fair"`.
    pub shape: &'static str,
    /// Mean distance from the synthetic fills to the removed vertices, over the synthetic
    /// holes, relative to the bounding-box diagonal.
    pub error: f64,
    /// The same over each real hole's own synthetic holes (NaN for a hole that has none).
    pub per_hole: Vec<f64>,
}

/// Degrees tried when `lmax` is not given: enough for the shape across a hole of 10–30°
/// (the rim correction brings in the detail at its edge), and cheap to solve. On the
/// bench's meshes a first grid of 10, 20, 30 never chose 30, whose assembly cost most of
/// the time (`AᵀWA` grows as lmax⁴).
pub const LMAX_GRID: [usize; 3] = [10, 15, 20];
/// Scale-free ν tried when `nu` is not given: cut-off degrees `ν^(-1/4)` of about 32 to 2
/// (grids that stopped at 1e-3, then 1e-2, chose their edge on 3–5 of the bench's 10 cases).
pub const NU_GRID: [f64; 6] = [1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1];
/// Synthetic holes cut per real hole, at most.
const PER_HOLE: usize = 4;
/// Synthetic holes in all, at most.
const MAX_SYNTHETIC: usize = 16;

/// Adjacency of every vertex, compressed.
pub(crate) struct Adjacency {
    start: Vec<usize>,
    list: Vec<u32>,
}

impl Adjacency {
    pub(crate) fn new(faces: &[[u32; 3]], n: usize) -> Adjacency {
        let mut pairs: Vec<(u32, u32)> =
            faces.iter().flat_map(|f| (0..3).flat_map(move |k| [(f[k], f[(k + 1) % 3]), (f[(k + 1) % 3], f[k])])).collect();
        pairs.sort_unstable();
        pairs.dedup();
        let mut start = vec![0usize; n + 1];
        for &(a, _) in &pairs {
            start[a as usize + 1] += 1;
        }
        for v in 0..n {
            start[v + 1] += start[v];
        }
        Adjacency { start, list: pairs.into_iter().map(|(_, b)| b).collect() }
    }

    pub(crate) fn of(&self, v: u32) -> &[u32] {
        &self.list[self.start[v as usize]..self.start[v as usize + 1]]
    }
}

/// A hole's axis (mean direction of its loop from the centre) and angular radius.
pub(crate) fn axis_and_radius(ring: &[u32], points: &[[f64; 3]], centre: DVec3) -> (DVec3, f64) {
    let dirs: Vec<DVec3> = ring.iter().map(|&v| (DVec3::from_array(points[v as usize]) - centre).normalize_or_zero()).collect();
    let axis = dirs.iter().sum::<DVec3>().normalize_or_zero();
    let radius = dirs.iter().map(|d| d.dot(axis).clamp(-1.0, 1.0).acos()).fold(0.0, f64::max);
    (axis, radius.clamp(1f64.to_radians(), 60f64.to_radians()))
}

/// Vertex sets of synthetic holes, each with the real hole it stands for: caps of each
/// real hole's angular radius, centred 2.5 radii away from it in four directions, that hold
/// no boundary vertex, do not meet each other and have at least six vertices.
pub(crate) fn synthetic_holes(
    points: &[[f64; 3]],
    centre: DVec3,
    rings: &[Vec<u32>],
    on_loop: &[bool],
    used: &[bool],
) -> Vec<(usize, Vec<u32>)> {
    let dirs: Vec<DVec3> = points.iter().map(|p| (DVec3::from_array(*p) - centre).normalize_or_zero()).collect();
    let mut taken = vec![false; points.len()];
    let mut holes = Vec::new();
    for (owner, ring) in rings.iter().enumerate() {
        let (axis, radius) = axis_and_radius(ring, points, centre);
        let e1 = axis.any_orthonormal_vector();
        let e2 = axis.cross(e1);
        let away = (2.5 * radius).min(std::f64::consts::FRAC_PI_2);
        let mut cut = 0;
        for side in [e1, e2, -e1, -e2] {
            if cut == PER_HOLE || holes.len() == MAX_SYNTHETIC {
                break;
            }
            let middle = axis * away.cos() + side * away.sin();
            let cos = radius.cos();
            let cap: Vec<u32> = (0..points.len()).filter(|&v| used[v] && dirs[v].dot(middle) > cos).map(|v| v as u32).collect();
            if cap.len() < 6 || cap.iter().any(|&v| on_loop[v as usize] || taken[v as usize]) {
                continue;
            }
            cap.iter().for_each(|&v| taken[v as usize] = true);
            holes.push((owner, cap));
            cut += 1;
        }
    }
    holes
}

/// A synthetic hole's fairing system: its vertices (`order[..m]`), its first ring (rows
/// used) and second ring (known only), and the graph Laplacian's rows of the first two.
struct Cap {
    order: Vec<u32>,
    m: usize,
    rows: Vec<fair::Row>,
}

/// The cap's system, with the graph Laplacian where a real patch's second solve has
/// cotangent weights: weights from the cap's own triangles would leak the truth the fill is
/// scored against, and weights taken on a first fill, as a real patch's are, cost a second
/// solve per cap and chose worse settings on the bench (mannequin 25°: fill error 1.76 against
/// 0.98 with these rows; the rest within 7%).
fn cap_system(cap: &[u32], adjacency: &Adjacency) -> Result<Cap> {
    let mut local: std::collections::HashMap<u32, usize> = cap.iter().enumerate().map(|(i, &v)| (v, i)).collect();
    let m = cap.len();
    let mut order: Vec<u32> = cap.to_vec();
    let mut first_ring_end = m;
    for pass in 0..2 {
        let (from, to) = if pass == 0 { (0, m) } else { (m, first_ring_end) };
        for i in from..to {
            for &w in adjacency.of(order[i]) {
                local.entry(w).or_insert_with(|| {
                    order.push(w);
                    order.len() - 1
                });
            }
        }
        if pass == 0 {
            first_ring_end = order.len();
            if first_ring_end == m {
                return Err(ShrsError::Internal("a synthetic hole covers a whole component".into()));
            }
        }
    }
    let neighbours: Vec<Vec<usize>> =
        order[..first_ring_end].iter().map(|&v| adjacency.of(v).iter().filter_map(|w| local.get(w).copied()).collect()).collect();
    let rows = fair::uniform_rows(&neighbours);
    Ok(Cap { order, m, rows })
}

/// The fill error of one synthetic hole for every candidate at once: `shaped[c]` is the
/// surface candidate `c` follows at `cap.order`. The fairing matrix depends only on the
/// cap's edges, so one factorisation serves every candidate (one column triple each).
fn fill_errors(cap: &Cap, points: &[[f64; 3]], shaped: &[Vec<DVec3>]) -> Result<Vec<f64>> {
    let columns = 3 * shaped.len();
    let rows = cap.order.len() - cap.m;
    let mut known = vec![0.0; rows * columns];
    for (j, &v) in cap.order[cap.m..].iter().enumerate() {
        let p = DVec3::from_array(points[v as usize]);
        for (c, shape) in shaped.iter().enumerate() {
            known[j * columns + 3 * c..j * columns + 3 * c + 3].copy_from_slice(&(p - shape[cap.m + j]).to_array());
        }
    }
    let d = fair::biharmonic(cap.m, &cap.rows, &known, columns)?;
    Ok((0..shaped.len())
        .map(|c| {
            (0..cap.m)
                .map(|i| {
                    let fill = shaped[c][i] + DVec3::from_slice(&d[i * columns + 3 * c..i * columns + 3 * c + 3]);
                    (fill - DVec3::from_array(points[cap.order[i] as usize])).length()
                })
                .sum::<f64>()
                / cap.m as f64
        })
        .collect())
}

/// Score every candidate on the synthetic holes (`caps`, each with its real hole; `holes`
/// real holes in all); `samples` are the fit's (the caller's weights), with directions
/// from `centre`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn score(
    caps: &[(usize, Vec<u32>)],
    holes: usize,
    points: &[[f64; 3]],
    adjacency: &Adjacency,
    samples: &Samples<'_>,
    lmaxes: &[usize],
    nus: &[f64],
    diagonal: f64,
    centre: DVec3,
    interrupt: Interrupt<'_>,
) -> Result<Vec<Candidate>> {
    let mut weights = samples.weights.map_or_else(|| vec![1.0; samples.len()], <[f64]>::to_vec);
    caps.iter().flat_map(|(_, cap)| cap).for_each(|&v| weights[v as usize] = 0.0);
    let held_out = Samples { weights: Some(&weights), ..*samples };
    let top = *lmaxes.iter().max().ok_or_else(|| ShrsError::param("lmax", "no degree to try"))?;
    let (system, _) = crate::routes::assemble_normal_equations(&held_out, top, interrupt)?;
    let weight_sum: f64 = weights.iter().sum();
    // The fairing fill (no series) first, then every fit of the grid; a fit that cannot be
    // solved scores infinity.
    let mut out = vec![Candidate { lmax: 0, nu: f64::NAN, shape: "fair", error: 0.0, per_hole: Vec::new() }];
    let grid: Vec<(usize, f64)> = lmaxes.iter().flat_map(|&lmax| nus.iter().map(move |&nu| (lmax, nu))).collect();
    // The fits are independent (one factorisation each, of a submatrix of one assembly).
    let solved = crate::parallel::install(|| {
        grid.par_iter()
            .map(|&(lmax, nu)| {
                if interrupt() {
                    return Err(ShrsError::Interrupted);
                }
                let options = FitOptions { lmax, nu: super::raw_nu(nu, weight_sum), regulariser: Regulariser::LaplaceBeltrami };
                match system.solve_interruptible(&options, interrupt) {
                    Ok(solution) => Ok(Some(solution.coefficients)),
                    Err(e) if e.kind() == crate::ErrorKind::Solve => Ok(None),
                    Err(e) => Err(e),
                }
            })
            .collect::<Result<Vec<_>>>()
    })?;
    let mut series: Vec<Option<Vec<f64>>> = vec![None];
    series.extend(solved);
    out.extend(grid.iter().map(|&(lmax, nu)| Candidate { lmax, nu, shape: "sh", error: 0.0, per_hole: Vec::new() }));
    let width = crate::sh::num_coefficients(top);
    // Every candidate's coefficients as the columns of one matrix (zero past its degree).
    let coefficients = faer::Mat::<f64>::from_fn(width, out.len(), |j, c| match &series[c] {
        Some(coefficients) if j < coefficients.len() => coefficients[j],
        _ => 0.0,
    });
    let one = |cap: &[u32]| -> Result<Vec<f64>> {
        let cap = cap_system(cap, adjacency)?;
        // One basis matrix at the top degree serves every candidate: the coefficients are
        // ordered by degree, so a lower degree's series is a prefix.
        let units: Vec<DVec3> = cap.order.iter().map(|&v| (DVec3::from_array(points[v as usize]) - centre).normalize_or_zero()).collect();
        let (theta, phi): (Vec<f64>, Vec<f64>) = units.iter().map(|u| (u.x.hypot(u.y).atan2(u.z), u.y.atan2(u.x))).unzip();
        let basis = crate::fit::basis_matrix(&theta, &phi, top)?;
        // Every candidate's radii at once, as one product with the basis.
        let basis = faer::MatRef::from_row_major_slice(&basis, units.len(), width);
        let mut radii = faer::Mat::<f64>::zeros(units.len(), out.len());
        // Sequential, so the products' rounding cannot depend on the thread count.
        faer::linalg::matmul::matmul(radii.as_mut(), faer::Accum::Replace, basis, coefficients.as_ref(), 1.0, faer::Par::Seq);
        let shaped = (0..out.len())
            .map(|c| match series[c] {
                Some(_) => units.iter().enumerate().map(|(i, &u)| centre + u * radii[(i, c)]).collect(),
                None => vec![DVec3::ZERO; cap.order.len()],
            })
            .collect::<Vec<_>>();
        fill_errors(&cap, points, &shaped)
    };
    // The synthetic holes are independent, and each is computed the same way on any thread.
    let per_cap = crate::parallel::install(|| caps.par_iter().map(|(_, cap)| one(cap)).collect::<Result<Vec<_>>>())?;
    let errors: Vec<Vec<f64>> = (0..out.len())
        .map(|c| per_cap.iter().map(|e| if c > 0 && series[c].is_none() { f64::INFINITY } else { e[c] / diagonal }).collect())
        .collect();
    for (candidate, errors) in out.iter_mut().zip(&errors) {
        candidate.error = errors.iter().sum::<f64>() / caps.len() as f64;
        candidate.per_hole = (0..holes)
            .map(|h| {
                let own: Vec<f64> = caps.iter().zip(errors).filter(|((o, _), _)| *o == h).map(|(_, &e)| e).collect();
                if own.is_empty() {
                    f64::NAN
                } else {
                    own.iter().sum::<f64>() / own.len() as f64
                }
            })
            .collect();
    }
    Ok(out)
}
