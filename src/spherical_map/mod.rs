//! A bijective, area-balanced map of a closed genus-0 mesh onto the unit sphere.
//!
//! The radial fit needs a star-shaped surface; this map does not. It is built in five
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
//!    convex-combination map, so the planar map stays bijective; chord triangles that the
//!    projection folds are untangled on the sphere by moving a corner into the kernel of
//!    its link polygon. The best flip-free iterate wins;
//! 4. restart: opening a limb squeezed by 10⁻⁸ needs weights spanning more orders of
//!    magnitude than double precision can solve with, and past its best the reweighting
//!    drifts. So a pass ends when it stalls, and the next pass starts again from weights
//!    near 1: the cotangent weights of the best sphere map so far, cut at a new face whose
//!    corners are that map's stereographic image;
//! 5. a Möbius normalisation puts the area-weighted centre of mass of the vertices at the
//!    origin.
//!
//! Each step is one sparse Cholesky solve (faer) with two right-hand sides; the symbolic
//! factorisation is computed once per pass.
//!
//! Meshes above [`MapOptions::coarse_to_fine_above`] vertices run steps 1–4 on the mesh
//! collapsed to [`COARSE_VERTICES`] (`coarsen`), and the map is prolonged back through
//! levels three times larger each, relaxed at every level by flip-free local moves on the
//! sphere (`relax`).

// `!(x > 0.0)` is deliberate throughout: NaN must count as degenerate.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub(crate) mod cholesky;
mod coarsen;
pub mod locate;
mod planar;
mod relax;
mod start;
#[cfg(test)]
mod tests;
pub mod topology;
mod untangle;

use planar::*;
use start::*;
use untangle::*;

use faer::sparse::{Pair, SparseColMatRef, SymbolicSparseColMat};
use faer::Mat;
use glam::DVec3;
use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::geometry;
use crate::parallel;
use crate::parallel::Interrupt;

/// Settings of [`spherical_map`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapOptions {
    /// Area-correction steps after the first (near-conformal) map, over all passes; 0
    /// gives that map.
    pub max_iterations: usize,
    /// Exponent γ of the weight update `w ← w · ratioᵞ`; larger is faster but can oscillate.
    pub stiffness_exponent: f64,
    /// The cut face's triangle in the plane has RMS corner radius `boundary_scale · √F`,
    /// which makes the cap it becomes on the sphere about as small as one face.
    pub boundary_scale: f64,
    /// Planar passes at most; each later one starts from the previous pass's sphere.
    pub passes: usize,
    /// Finish with a Möbius normalisation: the area-weighted centre of mass of the mapped
    /// vertices is moved to the origin (kept only if it folds no triangle).
    pub mobius: bool,
    /// Meshes with more (welded) vertices than this are mapped coarse to fine: the passes
    /// run on the mesh collapsed to [`COARSE_VERTICES`], and that map is prolonged to the
    /// full mesh and relaxed level by level (`docs/nonstar.md`, step 7). `usize::MAX` maps
    /// every mesh at full size.
    pub coarse_to_fine_above: usize,
}

impl Default for MapOptions {
    fn default() -> Self {
        MapOptions {
            max_iterations: 150,
            stiffness_exponent: 0.3,
            boundary_scale: 0.25,
            passes: 10,
            mobius: true,
            coarse_to_fine_above: COARSE_TO_FINE_ABOVE,
        }
    }
}

/// Default of [`MapOptions::coarse_to_fine_above`].
pub const COARSE_TO_FINE_ABOVE: usize = 2 * COARSE_VERTICES;
/// Vertices of the coarse level of a coarse-to-fine map.
pub const COARSE_VERTICES: usize = 1_000;
/// Each intermediate level of the coarse-to-fine map has this many times the vertices of
/// the one below it.
const LEVEL_RATIO: usize = 3;
/// Relaxation sweeps of the coarse level's map, and at each intermediate level.
const COARSE_SWEEPS: usize = 30;
const LEVEL_SWEEPS: usize = 5;
/// Sweeps at full size: as many as this many vertex visits allow, at most `MAX_FINE_SWEEPS`.
const FINE_SWEEP_VISITS: usize = 40_000;
const MAX_FINE_SWEEPS: usize = 30;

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
/// Iterative-refinement rounds per solve of a full-size pass.
const REFINEMENT_ROUNDS: usize = 2;
/// Consecutive rejected (folded) steps after which a pass ends.
const STALL: usize = 3;
/// Steps without a new best after which a pass ends.
const PATIENCE: usize = 10;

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
    /// The step returned (0 is the near-conformal map), counted over all passes.
    pub best_iteration: usize,
    /// Planar passes run.
    pub passes: usize,
    /// Distance of the area-weighted centre of mass from the origin before the Möbius
    /// normalisation (0 when it was not applied).
    pub mobius_shift: f64,
    /// Vertices of the coarse level the map was prolonged from (0: mapped at full size).
    pub coarse_vertices: usize,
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

/// Per-element passes over fewer items than this stay on one thread: in the coarse map's
/// steps (2,000 faces) waking the other thread for each pass cost more than it saved.
const SERIAL_BELOW: usize = 8192;

/// Triangle areas.
fn face_areas(points: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<f64> {
    faces
        .par_iter()
        .with_min_len(SERIAL_BELOW)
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

/// The `q`-quantile of `values` with linear interpolation, as read from the sorted values;
/// by selection, since a full sort of a large mesh's ratios cost more than the rest of the
/// distortion figures.
fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let position = q * (values.len() - 1) as f64;
    let (lo, hi) = (position.floor() as usize, position.ceil() as usize);
    let (_, &mut low, above) = values.select_nth_unstable_by(lo, f64::total_cmp);
    let high = if hi == lo { low } else { above.iter().copied().min_by(f64::total_cmp).unwrap_or(low) };
    low + (high - low) * (position - lo as f64)
}

/// Per-face ratio of sphere-area share to mesh-area share, over the faces `keep` selects.
fn area_ratios(sphere_areas: &[f64], mesh_areas: &[f64], keep: impl Fn(usize) -> bool + Sync) -> Vec<f64> {
    let (s, m) = (0..sphere_areas.len()).filter(|&f| keep(f)).fold((0.0, 0.0), |(s, m), f| (s + sphere_areas[f], m + mesh_areas[f]));
    (0..sphere_areas.len())
        .into_par_iter()
        .with_min_len(SERIAL_BELOW)
        .map(|f| if keep(f) { (sphere_areas[f] / s) / (mesh_areas[f] / m) } else { 1.0 })
        .collect()
}

fn mean_abs_log(ratios: &[f64]) -> f64 {
    ratios.iter().map(|r| r.ln().abs()).sum::<f64>() / ratios.len().max(1) as f64
}

fn summarise(ratios: &[f64]) -> AreaDistortion {
    let mut scratch: Vec<f64> = ratios.to_vec();
    AreaDistortion { p5: percentile(&mut scratch, 0.05), p95: percentile(&mut scratch, 0.95), mean_abs_log: mean_abs_log(ratios) }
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
    geometry::check_faces(faces, points.len())?;
    let (welded, vertex_map) = topology::weld(points);
    let welded_faces: Vec<[u32; 3]> = faces.iter().map(|f| f.map(|v| vertex_map[v as usize])).collect();
    let closed = topology::close(&welded_faces, welded.len())?;
    parallel::install(|| map_closed(&welded, closed, vertex_map, options, REFINEMENT_ROUNDS, interrupt))
}

/// `refinement_rounds`: iterative-refinement rounds per solve (see [`planar_pass`]).
fn map_closed(
    welded: &[[f64; 3]],
    closed: topology::Closed,
    vertex_map: Vec<u32>,
    options: &MapOptions,
    refinement_rounds: usize,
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
    let vertex_faces = locate::vertex_faces(n, faces);

    // Each pass re-solves from the previous pass's sphere as its geometry, so its weights
    // start near 1 again: one pass alone would need weights spanning more orders of
    // magnitude than double precision can solve with (see `WEIGHT_RANGE`).
    let mut best: Option<Best> = None;
    let mut conformal_distortion = AreaDistortion::default();
    let mut iterations = 0;
    let mut passes = 0;
    let mut misses = 0;
    let mut coarse_vertices = 0;
    // Large meshes: the reweighting runs on a coarse level and its map is prolonged; the
    // full-size passes below run only if the prolonged map cannot be untangled.
    if n > options.coarse_to_fine_above {
        if let Some(coarse) = coarse_start(welded, faces, options, interrupt, &vertex_faces)? {
            conformal_distortion = coarse.conformal_distortion;
            iterations = coarse.iterations + 1;
            passes = coarse.passes;
            coarse_vertices = coarse.vertices;
            best = Some(Best { flips: 0, mean_abs_log: 0.0, step: coarse.best_iteration, sphere: coarse.sphere });
        }
    }
    for pass in 0..options.passes.max(1) {
        if coarse_vertices > 0 {
            break;
        }
        let geometry: &[[f64; 3]] = match &best {
            Some(b) if pass > 0 => &b.sphere,
            _ => welded,
        };
        let areas: Vec<f64> = if pass == 0 {
            mesh_areas.clone()
        } else {
            face_areas(geometry, faces).into_iter().map(|a| a.max(f64::MIN_POSITIVE)).collect()
        };
        let cut = cut_face(geometry, faces, closed.original_faces, &areas);
        let corners = if pass == 0 { None } else { projected_corners(geometry, faces[cut]) };
        let corners = match corners {
            Some(c) => c,
            None => own_shape_corners(geometry, faces[cut], options.boundary_scale * (nf as f64).sqrt())?,
        };
        let result =
            planar_pass(geometry, faces, cut, corners, &mesh_areas, options, refinement_rounds, interrupt, &vertex_faces, iterations)?;
        if pass == 0 {
            conformal_distortion = result.start;
        }
        iterations += result.steps + 1;
        passes = pass + 1;
        let spent = iterations > options.max_iterations;
        let previous = best.as_ref().map(|b| (b.flips, b.mean_abs_log));
        let Some(candidate) = result.best else { break };
        let improved = match previous {
            None => true,
            Some((flips, log)) => (candidate.flips, candidate.mean_abs_log) < (flips, log),
        };
        let worthwhile = match previous {
            None => true,
            Some((flips, log)) => candidate.flips < flips || candidate.mean_abs_log < (1.0 - PASS_GAIN) * log,
        };
        if improved {
            best = Some(candidate);
        } else {
            // The next pass would start from the same map and repeat this one.
            break;
        }
        misses = if worthwhile { 0 } else { misses + 1 };
        // A pass that gains little can still set up a better start for the next one, so
        // the sequence ends after two such passes in a row.
        if misses >= 2 || spent {
            break;
        }
    }
    let Best { step: best_iteration, mut sphere, .. } = best.ok_or_else(|| ShrsError::Internal("no map was computed".into()))?;
    // Stereographic images are unit vectors up to rounding; make them exact for θ, φ.
    sphere.iter_mut().for_each(|s| {
        let v = DVec3::from_array(*s).normalize();
        *s = v.to_array();
    });
    let mut mobius_shift = 0.0;
    if options.mobius {
        if let Some((moved, shift)) = mobius_normalise(&sphere, faces, &mesh_areas) {
            if flipped_faces(&moved, faces) <= flipped_faces(&sphere, faces) {
                sphere = moved;
                mobius_shift = shift;
            }
        }
    }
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
        iterations: iterations.saturating_sub(1),
        best_iteration,
        passes,
        mobius_shift,
        coarse_vertices,
    })
}
