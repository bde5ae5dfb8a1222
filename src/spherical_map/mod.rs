//! A bijective, area-balanced map of a closed genus-0 mesh onto the unit sphere.
//!
//! The radial fit needs a star-shaped surface; this map does not. It is built in three
//! steps (see `docs/nonstar.md` for the reasons):
//!
//! 1. cut one face out of the (hole-capped) mesh, which leaves a topological disc whose
//!    boundary is that face's triangle;
//! 2. embed the disc in the plane by a convex-combination (Tutte–Floater) map: every
//!    interior vertex is the weighted mean of its neighbours, with positive weights
//!    started from the cotangent weights (so the first map is close to conformal). With a
//!    convex boundary and positive weights the planar map is a bijection with no flipped
//!    triangle (Floater 2003), and inverse stereographic projection carries it onto the
//!    sphere without flips;
//! 3. reweight to equalise area: each triangle's spring weights are scaled by a power of
//!    its ratio of sphere-area share to mesh-area share (after Yoshizawa, Belyaev & Seidel,
//!    2004, "A fast and simple stretch-minimizing mesh parameterization"), so squeezed
//!    limbs get weak springs and open up, and re-solve. Every iterate is again a
//!    convex-combination map, so bijectivity is kept throughout; the best flip-free
//!    iterate wins.
//!
//! Each step is one sparse Cholesky solve (faer) with two right-hand sides; the symbolic
//! factorisation is computed once.

// `!(x > 0.0)` is deliberate throughout: NaN must count as degenerate.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod locate;
pub mod topology;

use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{Pair, SparseColMat, SymbolicSparseColMat};
use faer::{Mat, Side};
use glam::DVec3;
use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::fit::Interrupt;
use crate::geometry;
use crate::parallel;

/// Settings of [`spherical_map`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapOptions {
    /// Area-correction steps after the first (near-conformal) map; 0 gives that map.
    pub max_iterations: usize,
    /// Exponent γ of the weight update `w ← w · ratioᵞ`; larger is faster but can oscillate.
    pub stiffness_exponent: f64,
    /// The cut face's triangle in the plane has RMS corner radius `boundary_scale · √F`,
    /// which makes the cap it becomes on the sphere about as small as one face.
    pub boundary_scale: f64,
}

impl Default for MapOptions {
    fn default() -> Self {
        MapOptions { max_iterations: 60, stiffness_exponent: 0.3, boundary_scale: 0.25 }
    }
}

impl MapOptions {
    fn validate(&self) -> Result<()> {
        if !(self.stiffness_exponent.is_finite() && self.stiffness_exponent > 0.0 && self.stiffness_exponent <= 1.0) {
            return Err(ShrsError::param("stiffness_exponent", format!("{} must be in (0, 1]", self.stiffness_exponent)));
        }
        if !(self.boundary_scale.is_finite() && self.boundary_scale > 0.0) {
            return Err(ShrsError::param("boundary_scale", format!("{} must be > 0", self.boundary_scale)));
        }
        Ok(())
    }
}

const UNTANGLE_PASSES: usize = 10;

/// How unevenly a map spreads area: per face, `ratio = (sphere-area share) / (mesh-area share)`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AreaDistortion {
    /// 5th percentile of the ratio.
    pub p5: f64,
    /// 95th percentile of the ratio.
    pub p95: f64,
    /// Mean of `|ln ratio|` over faces (0 for an area-preserving map).
    pub mean_abs_log: f64,
}

/// The result of [`spherical_map`].
#[derive(Debug, Clone)]
pub struct SphericalMap {
    /// A unit vector per input vertex (duplicates by position share one).
    pub points: Vec<[f64; 3]>,
    /// Unit vectors of the welded vertices.
    pub welded_points: Vec<[f64; 3]>,
    /// Per input vertex, its welded index.
    pub vertex_map: Vec<u32>,
    /// Faces of the closed, welded mesh: input faces first, then hole fillers.
    pub faces: Vec<[u32; 3]>,
    /// `faces[original_faces..]` cap holes.
    pub original_faces: usize,
    /// Boundary loops capped.
    pub holes: usize,
    /// Faces whose orientation is reversed on the sphere (0 for a bijective map).
    pub flipped: usize,
    /// Distortion of the returned map (all faces, fillers included).
    pub distortion: AreaDistortion,
    /// Distortion of the first, near-conformal map.
    pub conformal_distortion: AreaDistortion,
    /// Area-correction steps run, and the one returned.
    pub iterations: usize,
    /// The step returned (0 is the near-conformal map).
    pub best_iteration: usize,
}

/// A sum carried as an unevaluated pair `hi + lo` (Neumaier/TwoSum), about 106 bits.
#[derive(Debug, Clone, Copy, Default)]
struct Compensated {
    hi: f64,
    lo: f64,
}

impl Compensated {
    #[inline]
    fn add(&mut self, value: f64, tail: f64) {
        let sum = self.hi + value;
        let v = sum - self.hi;
        let error = (self.hi - (sum - v)) + (value - v);
        self.hi = sum;
        self.lo += error + tail;
    }

    #[inline]
    fn value(&self) -> f64 {
        self.hi + self.lo
    }
}

/// Triangle areas.
fn face_areas(points: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<f64> {
    faces
        .par_iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| DVec3::from_array(points[i as usize]));
            0.5 * (b - a).cross(c - a).length()
        })
        .collect()
}

/// Orientation of each spherical triangle: `det(a, b, c)`, positive when counter-clockwise
/// seen from outside.
fn orientations(points: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<f64> {
    faces
        .par_iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| DVec3::from_array(points[i as usize]));
            a.dot(b.cross(c))
        })
        .collect()
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let position = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (position.floor() as usize, position.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (position - lo as f64)
}

/// Per-face ratio of sphere-area share to mesh-area share, over the faces `keep` selects.
fn area_ratios(sphere_areas: &[f64], mesh_areas: &[f64], keep: impl Fn(usize) -> bool + Sync) -> Vec<f64> {
    let (s, m) = (0..sphere_areas.len())
        .filter(|&f| keep(f))
        .fold((0.0, 0.0), |(s, m), f| (s + sphere_areas[f], m + mesh_areas[f]));
    (0..sphere_areas.len())
        .into_par_iter()
        .map(|f| if keep(f) { (sphere_areas[f] / s) / (mesh_areas[f] / m) } else { 1.0 })
        .collect()
}

fn summarise(ratios: &[f64]) -> AreaDistortion {
    let mut sorted: Vec<f64> = ratios.to_vec();
    sorted.sort_unstable_by(|a, b| a.total_cmp(b));
    let mean_abs_log = ratios.iter().map(|r| r.ln().abs()).sum::<f64>() / ratios.len().max(1) as f64;
    AreaDistortion { p5: percentile(&sorted, 0.05), p95: percentile(&sorted, 0.95), mean_abs_log }
}

/// Area distortion of a map `sphere` (unit vectors) of a mesh `points` with `faces`.
pub fn area_distortion(points: &[[f64; 3]], sphere: &[[f64; 3]], faces: &[[u32; 3]]) -> AreaDistortion {
    let floor = f64::MIN_POSITIVE;
    let mesh: Vec<f64> = face_areas(points, faces).into_iter().map(|a| a.max(floor)).collect();
    let sphere: Vec<f64> = face_areas(sphere, faces).into_iter().map(|a| a.max(floor)).collect();
    summarise(&area_ratios(&sphere, &mesh, |_| true))
}

/// Faces whose orientation on the sphere is reversed or degenerate.
pub fn flipped_faces(sphere: &[[f64; 3]], faces: &[[u32; 3]]) -> usize {
    orientations(sphere, faces).iter().filter(|&&d| !(d > 0.0)).count()
}

/// Unfold isolated flipped triangles by moving their corners to the mean of their 1-rings.
///
/// The planar map is flip-free, but stereographic projection bends straight edges into
/// circles, so a planar sliver can come out reversed as a chord triangle on the sphere.
/// A corner moves only if that reduces the flipped faces around it. Returns the faces
/// still flipped.
fn untangle(sphere: &mut [[f64; 3]], faces: &[[u32; 3]], skip: usize, vertex_faces: &(Vec<u32>, Vec<u32>)) -> usize {
    let (start, around) = vertex_faces;
    let det = |s: &[[f64; 3]], f: usize, moved: usize, at: DVec3| {
        let [a, b, c] = faces[f].map(|i| if i as usize == moved { at } else { DVec3::from_array(s[i as usize]) });
        a.dot(b.cross(c))
    };
    let flipped = |s: &[[f64; 3]]| (0..faces.len()).filter(|&f| f != skip && !(det(s, f, usize::MAX, DVec3::ZERO) > 0.0)).collect::<Vec<_>>();
    let mut bad = flipped(sphere);
    for _ in 0..UNTANGLE_PASSES {
        if bad.is_empty() {
            break;
        }
        for &f in &bad {
            for &v in &faces[f] {
                let v = v as usize;
                let ring = &around[start[v] as usize..start[v + 1] as usize];
                let mean = ring
                    .iter()
                    .flat_map(|&g| faces[g as usize])
                    .filter(|&w| w as usize != v)
                    .fold(DVec3::ZERO, |acc, w| acc + DVec3::from_array(sphere[w as usize]));
                let candidate = mean.normalize_or_zero();
                if candidate == DVec3::ZERO {
                    continue;
                }
                let count = |at: DVec3| ring.iter().filter(|&&g| g as usize != skip && !(det(sphere, g as usize, v, at) > 0.0)).count();
                if count(candidate) < count(DVec3::from_array(sphere[v])) {
                    sphere[v] = candidate.to_array();
                }
            }
        }
        bad = flipped(sphere);
    }
    bad.len()
}

/// The inverse stereographic projection of plane point `(x, y)` onto the unit sphere.
#[inline]
fn from_plane(x: f64, y: f64) -> [f64; 3] {
    let r2 = x * x + y * y;
    [2.0 * x / (1.0 + r2), 2.0 * y / (1.0 + r2), (r2 - 1.0) / (1.0 + r2)]
}

/// Cotangent of the angle at `p` in triangle `(p, q, r)`.
fn cot(p: DVec3, q: DVec3, r: DVec3) -> f64 {
    let (u, v) = (q - p, r - p);
    u.dot(v) / u.cross(v).length().max(f64::MIN_POSITIVE)
}

/// The face to cut: a well-shaped one of at least median area, so that its cap is a
/// small, round hole in the plane's boundary.
fn cut_face(points: &[[f64; 3]], faces: &[[u32; 3]], candidates: usize, areas: &[f64]) -> usize {
    let mut sorted: Vec<f64> = areas[..candidates].to_vec();
    sorted.sort_unstable_by(|a, b| a.total_cmp(b));
    let median = sorted[sorted.len() / 2];
    (0..candidates)
        .filter(|&f| areas[f] >= median)
        .map(|f| {
            let [a, b, c] = faces[f].map(|i| DVec3::from_array(points[i as usize]));
            let e = [(b - a).length(), (c - b).length(), (a - c).length()];
            let ratio = e.iter().cloned().fold(0.0, f64::max) / e.iter().cloned().fold(f64::INFINITY, f64::min);
            (ratio, f)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map_or(0, |(_, f)| f)
}

/// Map a genus-0 triangle mesh (holes allowed; they are capped by fans) bijectively onto
/// the unit sphere with balanced area. `faces` must be consistently oriented.
///
/// Fails with [`ShrsError::NonManifoldMesh`] or [`ShrsError::NotGenusZero`] if the mesh
/// is not one genus-0 surface, and with [`ShrsError::Interrupted`] when `interrupt` fires
/// (polled once per step).
pub fn spherical_map(points: &[[f64; 3]], faces: &[[u32; 3]], options: &MapOptions, interrupt: Interrupt<'_>) -> Result<SphericalMap> {
    options.validate()?;
    geometry::validate_points(points, "mesh")?;
    let (welded, vertex_map) = topology::weld(points);
    let welded_faces: Vec<[u32; 3]> = faces.iter().map(|f| f.map(|v| vertex_map[v as usize])).collect();
    let closed = topology::close(&welded_faces, welded.len())?;
    parallel::install(|| map_closed(&welded, closed, vertex_map, options, interrupt))
}

fn map_closed(
    welded: &[[f64; 3]],
    closed: topology::Closed,
    vertex_map: Vec<u32>,
    options: &MapOptions,
    interrupt: Interrupt<'_>,
) -> Result<SphericalMap> {
    let faces = &closed.faces;
    let n = welded.len();
    let nf = faces.len();
    let raw_areas = face_areas(welded, faces);
    let total: f64 = raw_areas.iter().sum();
    if !(total > 0.0) {
        return Err(ShrsError::param("mesh", "all faces have zero area, so there is no surface to map"));
    }
    // Degenerate faces still need a share of the sphere, or their ratios are undefined.
    let floor = 1e-9 * total / nf as f64;
    let mesh_areas: Vec<f64> = raw_areas.iter().map(|&a| a.max(floor)).collect();

    let cut = cut_face(welded, faces, closed.original_faces, &mesh_areas);
    let boundary = faces[cut];
    let p = |i: u32| DVec3::from_array(welded[i as usize]);
    // The cut triangle keeps its shape in the plane, scaled and centred.
    let (pa, pb, pc) = (p(boundary[0]), p(boundary[1]), p(boundary[2]));
    let (lab, lac) = ((pb - pa).length(), (pc - pa).length());
    let cos = ((pb - pa).dot(pc - pa) / (lab * lac)).clamp(-1.0, 1.0);
    let mut corners = [[0.0, 0.0], [lab, 0.0], [lac * cos, lac * (1.0 - cos * cos).sqrt()]];
    let mean = [(corners[0][0] + corners[1][0] + corners[2][0]) / 3.0, (corners[0][1] + corners[1][1] + corners[2][1]) / 3.0];
    corners.iter_mut().for_each(|c| {
        c[0] -= mean[0];
        c[1] -= mean[1];
    });
    let rms = (corners.iter().map(|c| c[0] * c[0] + c[1] * c[1]).sum::<f64>() / 3.0).sqrt();
    if !(rms > 0.0) {
        return Err(ShrsError::Internal("the cut face is degenerate".into()));
    }
    let scale = options.boundary_scale * (nf as f64).sqrt() / rms;
    corners.iter_mut().for_each(|c| {
        c[0] *= scale;
        c[1] *= scale;
    });

    // Unknowns: every vertex but the three on the cut.
    const FIXED: u32 = u32::MAX;
    const REFINEMENT_STEPS: usize = 2;
    let vertex_faces =
        locate::csr(n, faces.iter().enumerate().flat_map(|(f, t)| t.iter().map(move |&v| (v as usize, f as u32))));
    const WEIGHT_RANGE: f64 = 1e12;
    let mut unknown = vec![0u32; n];
    let mut count = 0u32;
    for (v, slot) in unknown.iter_mut().enumerate() {
        if boundary.contains(&(v as u32)) {
            *slot = FIXED;
        } else {
            *slot = count;
            count += 1;
        }
    }
    let nu = count as usize;

    // Positive spring weights per face corner (for the edge opposite it), from the
    // cotangent weights clamped into a range where Floater's theorem applies and the
    // system stays well conditioned.
    let mut weights: Vec<f64> = faces
        .par_iter()
        .flat_map_iter(|f| {
            let [a, b, c] = f.map(|i| DVec3::from_array(welded[i as usize]));
            [cot(a, b, c), cot(b, c, a), cot(c, a, b)].map(|t| 0.5 * t.clamp(1e-3, 1e3))
        })
        .collect();

    // The sparsity pattern, in the order `fill_values` produces values.
    let mut pairs: Vec<Pair<usize, usize>> = Vec::with_capacity(9 * nf);
    for (f, face) in faces.iter().enumerate() {
        if f == cut {
            continue;
        }
        for k in 0..3 {
            let (a, b) = (unknown[face[(k + 1) % 3] as usize], unknown[face[(k + 2) % 3] as usize]);
            if a != FIXED {
                pairs.push(Pair { row: a as usize, col: a as usize });
            }
            if b != FIXED {
                pairs.push(Pair { row: b as usize, col: b as usize });
            }
            if a != FIXED && b != FIXED {
                pairs.push(Pair { row: a.max(b) as usize, col: a.min(b) as usize });
            }
        }
    }
    let solver_error = |what: &str| ShrsError::Internal(format!("sparse solve of the spherical map failed: {what}"));
    let (symbolic, argsort) =
        SymbolicSparseColMat::try_new_from_indices(nu, nu, &pairs).map_err(|e| solver_error(&format!("{e:?}")))?;
    let symbolic_llt = SymbolicLlt::try_new(symbolic.as_ref(), Side::Lower).map_err(|e| solver_error(&format!("{e:?}")))?;

    let mut values = Vec::with_capacity(pairs.len());
    let mut rhs = Mat::<f64>::zeros(nu, 2);
    let mut plane = vec![[0.0f64; 2]; n];
    for (slot, &v) in boundary.iter().enumerate() {
        plane[v as usize] = corners[slot];
    }
    let keep = |f: usize| f != cut;
    let mut best: Option<(usize, f64, usize, Vec<[f64; 3]>)> = None;
    let mut conformal_distortion = AreaDistortion::default();
    let mut iterations = 0;
    let mut last_weights = weights.clone();
    let mut last_ratios: Vec<f64> = Vec::new();
    let mut exponent = options.stiffness_exponent;
    for step in 0..=options.max_iterations {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        values.clear();
        rhs.fill(0.0);
        for (f, face) in faces.iter().enumerate() {
            if f == cut {
                continue;
            }
            for k in 0..3 {
                let w = weights[3 * f + k];
                let (va, vb) = (face[(k + 1) % 3], face[(k + 2) % 3]);
                let (a, b) = (unknown[va as usize], unknown[vb as usize]);
                if a != FIXED {
                    values.push(w);
                    if b == FIXED {
                        rhs[(a as usize, 0)] += w * plane[vb as usize][0];
                        rhs[(a as usize, 1)] += w * plane[vb as usize][1];
                    }
                }
                if b != FIXED {
                    values.push(w);
                    if a == FIXED {
                        rhs[(b as usize, 0)] += w * plane[va as usize][0];
                        rhs[(b as usize, 1)] += w * plane[va as usize][1];
                    }
                }
                if a != FIXED && b != FIXED {
                    values.push(-w);
                }
            }
        }
        let matrix = SparseColMat::new_from_argsort(symbolic.clone(), &argsort, &values).map_err(|e| solver_error(&format!("{e:?}")))?;
        let llt = Llt::try_new_with_symbolic(symbolic_llt.clone(), matrix.as_ref(), Side::Lower)
            .map_err(|e| solver_error(&format!("{e:?}")))?;
        faer::linalg::solvers::Solve::solve_in_place(&llt, rhs.as_mut());
        let store = |plane: &mut Vec<[f64; 2]>, x: &Mat<f64>, add: bool| {
            for v in 0..n {
                let u = unknown[v];
                if u != FIXED {
                    let (x0, x1) = (x[(u as usize, 0)], x[(u as usize, 1)]);
                    plane[v] = if add { [plane[v][0] + x0, plane[v][1] + x1] } else { [x0, x1] };
                }
            }
        };
        store(&mut plane, &rhs, false);
        // Area correction drives the weights over many orders of magnitude; the forward
        // error of one solve then folds the smallest triangles. Iterative refinement with
        // residuals accumulated in double-double arithmetic recovers the lost digits.
        let mut residual = vec![[Compensated::default(); 2]; nu];
        for _ in 0..REFINEMENT_STEPS {
            residual.iter_mut().for_each(|r| *r = [Compensated::default(); 2]);
            for (f, face) in faces.iter().enumerate() {
                if f == cut {
                    continue;
                }
                for k in 0..3 {
                    let w = weights[3 * f + k];
                    let (va, vb) = (face[(k + 1) % 3] as usize, face[(k + 2) % 3] as usize);
                    for c in 0..2 {
                        // Nearby coordinates subtract exactly; the product's error is exact by FMA.
                        let d = plane[vb][c] - plane[va][c];
                        let product = w * d;
                        let error = w.mul_add(d, -product);
                        if unknown[va] != FIXED {
                            residual[unknown[va] as usize][c].add(product, error);
                        }
                        if unknown[vb] != FIXED {
                            residual[unknown[vb] as usize][c].add(-product, -error);
                        }
                    }
                }
            }
            for (u, r) in residual.iter().enumerate() {
                rhs[(u, 0)] = r[0].value();
                rhs[(u, 1)] = r[1].value();
            }
            faer::linalg::solvers::Solve::solve_in_place(&llt, rhs.as_mut());
            store(&mut plane, &rhs, true);
        }
        if let Some(v) = plane.iter().position(|q| !(q[0].is_finite() && q[1].is_finite())) {
            return Err(ShrsError::NonFiniteResult { what: "spherical map", index: v });
        }
        let mut sphere: Vec<[f64; 3]> = plane.par_iter().map(|q| from_plane(q[0], q[1])).collect();
        let flips = untangle(&mut sphere, faces, cut, &vertex_faces);
        let sphere_areas: Vec<f64> = face_areas(&sphere, faces).into_iter().map(|a| a.max(f64::MIN_POSITIVE)).collect();
        let ratios = area_ratios(&sphere_areas, &mesh_areas, keep);
        let stats = summarise(&ratios);
        if step == 0 {
            conformal_distortion = stats;
        }
        iterations = step;
        let better = match &best {
            None => true,
            Some((best_flips, best_log, _, _)) => (flips, stats.mean_abs_log) < (*best_flips, *best_log),
        };
        if better {
            best = Some((flips, stats.mean_abs_log, step, sphere));
        }
        // The mean |log| is not monotone along the reweighting, so any flip-free iterate
        // is followed; a folded one sends the step back with a shorter exponent.
        if flips == 0 || step == 0 {
            last_weights.clone_from(&weights);
            last_ratios = ratios;
            exponent = (exponent * 1.5).min(options.stiffness_exponent);
        } else {
            exponent *= 0.5;
            weights.clone_from(&last_weights);
            if exponent < options.stiffness_exponent / 64.0 {
                break;
            }
        }
        if step == options.max_iterations {
            break;
        }
        // Weak springs where the sphere gives too little area; the clamp keeps one step
        // from overshooting, and the renormalisation keeps the weights near 1.
        weights.par_chunks_mut(3).zip(last_ratios.par_iter()).for_each(|(w, r)| {
            let factor = r.powf(exponent).clamp(0.1, 10.0);
            w.iter_mut().for_each(|x| *x *= factor);
        });
        let mean_weight = weights.iter().sum::<f64>() / weights.len() as f64;
        // Beyond this spread the Laplacian is too ill-conditioned for double precision and
        // the rounding error itself folds triangles.
        weights.iter_mut().for_each(|w| *w = (*w / mean_weight).clamp(1.0 / WEIGHT_RANGE, WEIGHT_RANGE));
    }
    let (_, _, best_iteration, mut sphere) = best.ok_or_else(|| ShrsError::Internal("no map was computed".into()))?;
    // Stereographic images are unit vectors up to rounding; make them exact for θ, φ.
    sphere.iter_mut().for_each(|s| {
        let v = DVec3::from_array(*s).normalize();
        *s = v.to_array();
    });
    let flipped = flipped_faces(&sphere, faces);
    let distortion = area_distortion(welded, &sphere, faces);
    let points = vertex_map.iter().map(|&w| sphere[w as usize]).collect();
    Ok(SphericalMap {
        points,
        welded_points: sphere,
        vertex_map,
        faces: closed.faces.clone(),
        original_faces: closed.original_faces,
        holes: closed.holes,
        flipped,
        distortion,
        conformal_distortion,
        iterations,
        best_iteration,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::never;
    use crate::sphere::icosphere;

    #[test]
    fn an_ellipsoid_maps_without_flips_and_nearly_evenly() {
        let sphere = icosphere(3).unwrap();
        let points: Vec<[f64; 3]> = sphere.vertices.iter().map(|v| [3.0 * v[0], v[1], 0.5 * v[2]]).collect();
        let map = spherical_map(&points, &sphere.faces, &MapOptions::default(), &never).unwrap();
        assert_eq!(map.flipped, 0);
        assert!(map.points.iter().all(|p| (DVec3::from_array(*p).length() - 1.0).abs() < 1e-12));
        assert!(map.distortion.mean_abs_log < map.conformal_distortion.mean_abs_log);
        assert!(map.distortion.mean_abs_log < 0.2, "{:?}", map.distortion);
    }

    #[test]
    fn an_icosphere_map_is_flip_free_and_area_balanced() {
        let sphere = icosphere(3).unwrap();
        let map = spherical_map(&sphere.vertices, &sphere.faces, &MapOptions::default(), &never).unwrap();
        assert_eq!(map.flipped, 0);
        // The cut face is pinned to a planar triangle, which limits how even the map gets.
        assert!(map.distortion.mean_abs_log < 0.25 && map.distortion.p5 > 0.6 && map.distortion.p95 < 1.5, "{:?}", map.distortion);
        assert!(map.conformal_distortion.mean_abs_log > 4.0 * map.distortion.mean_abs_log);
    }

    #[test]
    fn an_interrupt_stops_the_map() {
        let sphere = icosphere(2).unwrap();
        let err = spherical_map(&sphere.vertices, &sphere.faces, &MapOptions::default(), &|| true).unwrap_err();
        assert_eq!(err, ShrsError::Interrupted);
    }
}
