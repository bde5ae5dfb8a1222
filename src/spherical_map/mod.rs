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
mod relax;
pub mod topology;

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
    let flipped =
        |s: &[[f64; 3]]| (0..faces.len()).filter(|&f| f != skip && !(det(s, f, usize::MAX, DVec3::ZERO) > 0.0)).collect::<Vec<_>>();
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
                let candidate = kernel_point(sphere, faces, v, ring, skip).unwrap_or_else(|| mean.normalize_or_zero());
                if candidate == DVec3::ZERO {
                    continue;
                }
                let count = |at: DVec3| ring.iter().filter(|&&g| g as usize != skip && !(det(sphere, g as usize, v, at) > 0.0)).count();
                if count(candidate) < count(DVec3::from_array(sphere[v])) {
                    sphere[v] = candidate.to_array();
                }
            }
            if det(sphere, f, usize::MAX, DVec3::ZERO) > 0.0 {
                continue;
            }
            // No corner has a valid position because their links are tangled themselves:
            // move the corners' neighbours into their own kernels (which cannot fold any
            // face) to give the corners room on the next round.
            let corners = faces[f];
            for &v in &corners {
                let v = v as usize;
                for &g in &around[start[v] as usize..start[v + 1] as usize] {
                    for &w in &faces[g as usize] {
                        if corners.contains(&w) {
                            continue;
                        }
                        let w = w as usize;
                        let ring = &around[start[w] as usize..start[w + 1] as usize];
                        if let Some(point) = kernel_point(sphere, faces, w, ring, skip) {
                            sphere[w] = point.to_array();
                        }
                    }
                }
            }
        }
        bad = flipped(sphere);
    }
    bad.len()
}

/// A position for vertex `v` where every face around it (`ring`, but `skip`) is positively
/// oriented: the centroid of the kernel of its link polygon, if that is not empty.
///
/// In the gnomonic projection onto the tangent plane at `v`, great circles are lines and
/// `sign det(p, b, c)` is the planar orientation of the projected triangle, so the kernel
/// is the intersection of one half-plane per link edge: a convex polygon, clipped here
/// edge by edge from a box around the link.
fn kernel_point(sphere: &[[f64; 3]], faces: &[[u32; 3]], v: usize, ring: &[u32], skip: usize) -> Option<DVec3> {
    let mut edges = Vec::with_capacity(ring.len());
    for &g in ring {
        let g = g as usize;
        if g == skip {
            continue;
        }
        let face = faces[g];
        let k = face.iter().position(|&w| w as usize == v)?;
        edges.push((DVec3::from_array(sphere[face[(k + 1) % 3] as usize]), DVec3::from_array(sphere[face[(k + 2) % 3] as usize])));
    }
    link_kernel(DVec3::from_array(sphere[v]), &edges)
}

/// The centroid of the kernel of a link polygon on the sphere, given as its directed edges
/// `(b, c)` (each face `(v, b, c)` around the vertex), seen from the unit vector `normal`
/// near it; `None` if the kernel is empty or the link leaves the hemisphere around `normal`.
fn link_kernel(normal: DVec3, link: &[(DVec3, DVec3)]) -> Option<DVec3> {
    let (e1, e2) = normal.any_orthonormal_pair();
    let project = |x: DVec3| {
        let height = x.dot(normal);
        // Only a link inside the open hemisphere around `v` projects faithfully.
        (height > 1e-3).then(|| [x.dot(e1) / height, x.dot(e2) / height])
    };
    let mut edges = Vec::with_capacity(link.len());
    let mut extent: f64 = 0.0;
    for &(b, c) in link {
        let (b, c) = (project(b)?, project(c)?);
        extent = extent.max(b[0].abs()).max(b[1].abs()).max(c[0].abs()).max(c[1].abs());
        edges.push((b, c));
    }
    if edges.is_empty() || !(extent > 0.0) {
        return None;
    }
    let mut polygon = vec![[-extent, -extent], [extent, -extent], [extent, extent], [-extent, extent]];
    for (b, c) in edges {
        // Keep the side where orient(b, c, p) > 0, i.e. left of b → c.
        let side = |p: [f64; 2]| (c[0] - b[0]) * (p[1] - b[1]) - (c[1] - b[1]) * (p[0] - b[0]);
        let mut clipped = Vec::with_capacity(polygon.len() + 1);
        for i in 0..polygon.len() {
            let (p, q) = (polygon[i], polygon[(i + 1) % polygon.len()]);
            let (sp, sq) = (side(p), side(q));
            if sp > 0.0 {
                clipped.push(p);
            }
            if (sp > 0.0) != (sq > 0.0) {
                let t = sp / (sp - sq);
                clipped.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
        polygon = clipped;
        if polygon.len() < 3 {
            return None;
        }
    }
    let (mut area, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for i in 0..polygon.len() {
        let (p, q) = (polygon[i], polygon[(i + 1) % polygon.len()]);
        let cross = p[0] * q[1] - q[0] * p[1];
        area += cross;
        cx += (p[0] + q[0]) * cross;
        cy += (p[1] + q[1]) * cross;
    }
    if !(area > 0.0) {
        return None;
    }
    let point = (normal + e1 * (cx / (3.0 * area)) + e2 * (cy / (3.0 * area))).normalize_or_zero();
    (point != DVec3::ZERO).then_some(point)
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

/// The coarse level's map, prolonged to the full mesh.
struct CoarseStart {
    sphere: Vec<[f64; 3]>,
    conformal_distortion: AreaDistortion,
    /// Steps and passes run on the coarse level, and the step its map comes from.
    iterations: usize,
    passes: usize,
    best_iteration: usize,
    vertices: usize,
}

/// Map the mesh collapsed to [`COARSE_VERTICES`] by the reweighting passes, relax that
/// map, and prolong it level by level to every vertex, relaxing at each intermediate
/// level; then untangle it on the sphere and relax it at full size.
///
/// A fresh full-size pass cannot start from the prolonged map: the cotangent-weight map of
/// a sphere mesh with a small pinned cut drifts by a large Möbius dilation (the strength of
/// the cut's pole is where the discretisation is worst) and loses most of the area
/// balance, which is why each restarted pass first loses ground. The relaxation works on
/// the sphere instead and cannot fold a face. `None` (map at full size) if the collapses
/// cannot get near the coarse size or the untangling leaves a flipped face.
fn coarse_start(
    welded: &[[f64; 3]],
    faces: &[[u32; 3]],
    options: &MapOptions,
    interrupt: Interrupt<'_>,
    vertex_faces: &(Vec<u32>, Vec<u32>),
) -> Result<Option<CoarseStart>> {
    let levels: Vec<usize> =
        std::iter::successors(Some(COARSE_VERTICES * LEVEL_RATIO), |&l| Some(l * LEVEL_RATIO)).take_while(|&l| l < welded.len()).collect();
    let hierarchy = coarsen::coarsen(welded, faces, COARSE_VERTICES, &levels);
    if hierarchy.points.len() * 2 > welded.len() {
        return Ok(None);
    }
    // Link-condition collapses keep a closed genus-0 manifold; `close` re-checks it, and a
    // failure only costs the speed-up.
    let Ok(closed) = topology::close(&hierarchy.faces, hierarchy.points.len()) else { return Ok(None) };
    let identity: Vec<u32> = (0..hierarchy.points.len() as u32).collect();
    // The full schedule: with 20 steps instead of 150 the armadillo's map took 0.25 s
    // instead of 0.33 s, but the bunny's (forced coarse to fine) came out with 15% of its
    // remesh's faces crumpled, against 0.07%.
    let coarse_options = MapOptions { mobius: false, coarse_to_fine_above: usize::MAX, ..*options };
    // `max_iterations = 0` asks for the near-conformal map: no area correction at all.
    let (coarse_sweeps, level_sweeps) = if options.max_iterations == 0 { (0, 0) } else { (COARSE_SWEEPS, LEVEL_SWEEPS) };
    // A mesh of fewer than `LEVEL_RATIO · COARSE_VERTICES` vertices has no intermediate
    // level, so only these sweeps even out its prolonged map (spot: mean |log| 0.28 without,
    // 0.137 with its 13); on the armadillo one sweep cost 25 ms and changed no remesh figure.
    let fine_sweeps = if level_sweeps == 0 { 0 } else { (FINE_SWEEP_VISITS / welded.len()).min(MAX_FINE_SWEEPS) };
    // The coarse map runs on one core (its solves are too small to split), so the other
    // prepares every level's relaxation meanwhile.
    let prepare = || {
        let mut meshes: Vec<(&[[f64; 3]], &[[u32; 3]])> = Vec::new();
        if coarse_sweeps > 0 {
            meshes.push((&hierarchy.points, &hierarchy.faces));
        }
        if level_sweeps > 0 {
            meshes.extend(hierarchy.level_faces().map(|level| (welded, level)));
        }
        if fine_sweeps > 0 {
            meshes.push((welded, faces));
        }
        meshes.into_par_iter().map(|(points, faces)| relax::Relaxation::new(points.len(), points, faces)).collect::<Vec<_>>()
    };
    // The coarse level's solves are not refined: on the armadillo, igea, the zipper bunny
    // and the bumpy cube the coarse maps came out the same without refinement (mean |log|
    // to four digits, same steps and best iterate), and refinement was about a fifth of
    // each step's time.
    let (map, relaxations) = rayon::join(|| map_closed(&hierarchy.points, closed, identity, &coarse_options, 0, interrupt), prepare);
    let map = map?;
    if map.flipped > 0 {
        return Ok(None);
    }
    // Every level with sweeps to run was prepared; the fallback is for the others, and
    // returns at once.
    let relax_level = |sphere: &mut [[f64; 3]], points: &[[f64; 3]], faces: &[[u32; 3]], sweeps: usize| match relaxations
        .iter()
        .find(|r| std::ptr::eq(r.faces, faces))
    {
        Some(prepared) => prepared.run(sphere, sweeps),
        None => relax::relax(sphere, points, faces, sweeps),
    };
    let mut coarse = map.welded_points;
    relax_level(&mut coarse, &hierarchy.points, &hierarchy.faces, coarse_sweeps);
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let mut sphere = hierarchy.prolong_on_sphere(&coarse, |fine, level_faces| relax_level(fine, welded, level_faces, level_sweeps));
    if sphere.iter().any(|p| !(DVec3::from_array(*p).length_squared() > 0.5)) {
        return Ok(None);
    }
    // Kernel placement leaves no flip unless a ring's kernel was empty; the untangling
    // handles those, and anything left sends the mesh to the full-size passes.
    let flips = untangle(&mut sphere, faces, usize::MAX, vertex_faces);
    if flips > 0 {
        return Ok(None);
    }
    relax_level(&mut sphere, welded, faces, fine_sweeps);
    Ok(Some(CoarseStart {
        sphere,
        conformal_distortion: map.conformal_distortion,
        iterations: map.iterations,
        passes: map.passes,
        best_iteration: map.best_iteration,
        vertices: hierarchy.points.len(),
    }))
}

/// The sphere automorphism `x ↦ ((1−|c|²)(x−c) − |x−c|² c) / (1 − 2c·x + |c|²)` that takes
/// the point `c` of the open ball to the centre, on unit vectors `x`.
fn mobius(x: DVec3, c: DVec3) -> DVec3 {
    let c2 = c.length_squared();
    let d = x - c;
    (((1.0 - c2) * d - d.length_squared() * c) / (1.0 - 2.0 * c.dot(x) + c2)).normalize()
}

/// Move the centre of mass of the mapped vertices, each weighted by a third of its faces'
/// mesh area, to the origin by a Möbius transformation (fixed-point iteration on its
/// centre). Returns the moved points and how far the centre of mass was first from the
/// origin, or `None` if the iteration does not converge.
fn mobius_normalise(sphere: &[[f64; 3]], faces: &[[u32; 3]], mesh_areas: &[f64]) -> Option<(Vec<[f64; 3]>, f64)> {
    let mut weight = vec![0.0; sphere.len()];
    for (face, &area) in faces.iter().zip(mesh_areas) {
        face.iter().for_each(|&v| weight[v as usize] += area / 3.0);
    }
    let total: f64 = weight.iter().sum();
    let centre = |points: &[DVec3]| points.iter().zip(&weight).fold(DVec3::ZERO, |acc, (p, &w)| acc + w * *p) / total;
    let mut points: Vec<DVec3> = sphere.iter().map(|&p| DVec3::from_array(p)).collect();
    let first = centre(&points).length();
    for _ in 0..MOBIUS_STEPS {
        let c = centre(&points);
        if c.length() < 1e-10 {
            return Some((points.iter().map(|p| p.to_array()).collect(), first));
        }
        // A half step keeps the fixed-point iteration from overshooting when c is large.
        let step = if c.length() > 0.5 { c * (0.5 / c.length()) } else { c };
        points.par_iter_mut().for_each(|p| *p = mobius(*p, step));
        if points.iter().any(|p| !p.is_finite()) {
            return None;
        }
    }
    (centre(&points).length() < 1e-6).then(|| (points.iter().map(|p| p.to_array()).collect(), first))
}

const MOBIUS_STEPS: usize = 100;

/// A pass stops the sequence unless it lowers the mean |log ratio| by this fraction.
const PASS_GAIN: f64 = 0.03;

/// The best iterate so far: fewest flips, then lowest mean |log ratio|.
struct Best {
    flips: usize,
    mean_abs_log: f64,
    step: usize,
    sphere: Vec<[f64; 3]>,
}

struct Pass {
    best: Option<Best>,
    start: AreaDistortion,
    steps: usize,
}

/// Per unknown vertex, the springs at it: (other vertex, weight slot `3·face + corner`),
/// in face order, so residuals can be gathered per vertex in parallel and still be summed
/// in the same order as a scatter over faces.
struct Springs {
    start: Vec<usize>,
    entries: Vec<(u32, u32)>,
    vertex: Vec<u32>,
}

impl Springs {
    fn new(faces: &[[u32; 3]], cut: usize, unknown: &[u32], nu: usize) -> Springs {
        let edges = || {
            faces
                .iter()
                .enumerate()
                .filter(move |&(f, _)| f != cut)
                .flat_map(|(f, face)| (0..3).map(move |k| (face[(k + 1) % 3] as usize, face[(k + 2) % 3] as usize, (3 * f + k) as u32)))
        };
        let mut start = vec![0usize; nu + 1];
        let mut vertex = vec![0u32; nu];
        for (v, &u) in unknown.iter().enumerate() {
            if u != u32::MAX {
                vertex[u as usize] = v as u32;
            }
        }
        for (a, b, _) in edges() {
            for v in [a, b] {
                if unknown[v] != u32::MAX {
                    start[unknown[v] as usize + 1] += 1;
                }
            }
        }
        for u in 0..nu {
            start[u + 1] += start[u];
        }
        let mut fill = start.clone();
        let mut entries = vec![(0u32, 0u32); start[nu]];
        for (a, b, slot) in edges() {
            for (v, other) in [(a, b), (b, a)] {
                if unknown[v] != u32::MAX {
                    let u = unknown[v] as usize;
                    entries[fill[u]] = (other as u32, slot);
                    fill[u] += 1;
                }
            }
        }
        Springs { start, entries, vertex }
    }

    /// `Σ w (x_other − x_v)` per unknown, summed in double-double: nearby coordinates
    /// subtract exactly and the product's rounding error is exact by FMA.
    fn residual(&self, weights: &[f64], plane: &[[f64; 2]]) -> Vec<[Compensated; 2]> {
        // Without the `fma` target feature `mul_add` is a library call per spring, which
        // made this about as costly as the factorisation; the hardware instruction gives
        // the same, exactly rounded, result.
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has FMA, checked just above.
            return (0..self.vertex.len()).into_par_iter().map(|u| unsafe { self.residual_at_fma(u, weights, plane) }).collect();
        }
        (0..self.vertex.len()).into_par_iter().map(|u| self.residual_at(u, weights, plane)).collect()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "fma")]
    unsafe fn residual_at_fma(&self, u: usize, weights: &[f64], plane: &[[f64; 2]]) -> [Compensated; 2] {
        self.residual_at(u, weights, plane)
    }

    #[inline(always)]
    fn residual_at(&self, u: usize, weights: &[f64], plane: &[[f64; 2]]) -> [Compensated; 2] {
        let v = self.vertex[u] as usize;
        let mut sum = [Compensated::default(); 2];
        for &(other, slot) in &self.entries[self.start[u]..self.start[u + 1]] {
            let w = weights[slot as usize];
            for c in 0..2 {
                let d = plane[other as usize][c] - plane[v][c];
                let product = w * d;
                sum[c].add(product, w.mul_add(d, -product));
            }
        }
        sum
    }
}

/// The cut triangle with its own shape in the plane, centred, with RMS corner radius `radius`.
fn own_shape_corners(geometry: &[[f64; 3]], boundary: [u32; 3], radius: f64) -> Result<[[f64; 2]; 3]> {
    let p = |i: u32| DVec3::from_array(geometry[i as usize]);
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
    let scale = radius / rms;
    corners.iter_mut().for_each(|c| {
        c[0] *= scale;
        c[1] *= scale;
    });
    Ok(corners)
}

/// On a later pass the geometry is a sphere map: turn it so the cut face's centroid is the
/// north pole and project the corners stereographically, so the pass's first solve
/// reproduces that map instead of starting over. `None` if they come out degenerate.
fn projected_corners(sphere: &[[f64; 3]], boundary: [u32; 3]) -> Option<[[f64; 2]; 3]> {
    let p = boundary.map(|i| DVec3::from_array(sphere[i as usize]));
    let pole = (p[0] + p[1] + p[2]).normalize_or_zero();
    if pole == DVec3::ZERO {
        return None;
    }
    let (e1, e2) = pole.any_orthonormal_pair();
    let corners = p.map(|q| {
        let denominator = 1.0 - q.dot(pole);
        [q.dot(e1) / denominator, q.dot(e2) / denominator]
    });
    let [a, b, c] = corners;
    let signed = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    (signed > 0.0 && corners.iter().flatten().all(|x| x.is_finite())).then_some(corners)
}

/// One planar convex-combination map with area reweighting, over `geometry`'s cotangent
/// weights, the face `cut` removed and its corners pinned at `corners`.
#[allow(clippy::too_many_arguments)]
fn planar_pass(
    geometry: &[[f64; 3]],
    faces: &[[u32; 3]],
    cut: usize,
    corners: [[f64; 2]; 3],
    mesh_areas: &[f64],
    options: &MapOptions,
    refinement_rounds: usize,
    interrupt: Interrupt<'_>,
    vertex_faces: &(Vec<u32>, Vec<u32>),
    first_step: usize,
) -> Result<Pass> {
    let n = geometry.len();
    let nf = faces.len();
    let boundary = faces[cut];
    let welded = geometry;
    // Unknowns: every vertex but the three on the cut.
    const FIXED: u32 = u32::MAX;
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
    let springs = Springs::new(faces, cut, &unknown, nu);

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

    // The sparsity pattern, in the order each step adds its values.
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
    let (symbolic, _) = SymbolicSparseColMat::try_new_from_indices(nu, nu, &pairs).map_err(|e| solver_error(&format!("{e:?}")))?;
    let mut factor = cholesky::Cholesky::new(symbolic.as_ref(), 2)?;
    // Where each entry of `pairs` lands among the matrix's stored values, so a step adds
    // its weights in place instead of having them sorted into the pattern.
    let (col_ptr, row_idx) = (symbolic.col_ptr(), symbolic.row_idx());
    let slots = pairs
        .iter()
        .map(|pair| {
            let rows = &row_idx[col_ptr[pair.col]..col_ptr[pair.col + 1]];
            rows.binary_search(&pair.row).map(|at| col_ptr[pair.col] + at).map_err(|_| solver_error("an entry outside its own pattern"))
        })
        .collect::<Result<Vec<usize>>>()?;
    let mut values = vec![0.0; row_idx.len()];
    let mut rhs = Mat::<f64>::zeros(nu, 2);
    let mut plane = vec![[0.0f64; 2]; n];
    for (slot, &v) in boundary.iter().enumerate() {
        plane[v as usize] = corners[slot];
    }
    let keep = |f: usize| f != cut;
    let mut best: Option<Best> = None;
    let mut conformal_distortion = AreaDistortion::default();
    let mut iterations = 0;
    let mut last_weights = weights.clone();
    let mut last_ratios: Vec<f64> = Vec::new();
    let mut exponent = options.stiffness_exponent;
    let mut rejected = 0;
    let mut since_best = 0;
    let budget = options.max_iterations.saturating_sub(first_step);
    for step in 0..=budget {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        values.fill(0.0);
        rhs.fill(0.0);
        let mut slot = slots.iter();
        let mut add = |w: f64| {
            if let Some(&at) = slot.next() {
                values[at] += w;
            }
        };
        for (f, face) in faces.iter().enumerate() {
            if f == cut {
                continue;
            }
            for k in 0..3 {
                let w = weights[3 * f + k];
                let (va, vb) = (face[(k + 1) % 3], face[(k + 2) % 3]);
                let (a, b) = (unknown[va as usize], unknown[vb as usize]);
                if a != FIXED {
                    add(w);
                    if b == FIXED {
                        rhs[(a as usize, 0)] += w * plane[vb as usize][0];
                        rhs[(a as usize, 1)] += w * plane[vb as usize][1];
                    }
                }
                if b != FIXED {
                    add(w);
                    if a == FIXED {
                        rhs[(b as usize, 0)] += w * plane[va as usize][0];
                        rhs[(b as usize, 1)] += w * plane[va as usize][1];
                    }
                }
                if a != FIXED && b != FIXED {
                    add(-w);
                }
            }
        }
        let matrix = SparseColMatRef::new(symbolic.as_ref(), &values);
        factor.factor(matrix)?;
        factor.solve(rhs.as_mut());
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
        for _ in 0..refinement_rounds {
            let residual = springs.residual(&weights, &plane);
            for (u, r) in residual.iter().enumerate() {
                rhs[(u, 0)] = r[0].value();
                rhs[(u, 1)] = r[1].value();
            }
            factor.solve(rhs.as_mut());
            store(&mut plane, &rhs, true);
        }
        if let Some(v) = plane.iter().position(|q| !(q[0].is_finite() && q[1].is_finite())) {
            return Err(ShrsError::NonFiniteResult { what: "spherical map", index: v });
        }
        let mut sphere: Vec<[f64; 3]> = plane.par_iter().with_min_len(SERIAL_BELOW).map(|q| from_plane(q[0], q[1])).collect();
        let flips = untangle(&mut sphere, faces, cut, vertex_faces);
        let sphere_areas: Vec<f64> = face_areas(&sphere, faces).into_iter().map(|a| a.max(f64::MIN_POSITIVE)).collect();
        let ratios = area_ratios(&sphere_areas, mesh_areas, keep);
        // Only the mean steers the steps; the percentiles are reported for the start alone.
        let stats = if step == 0 {
            summarise(&ratios)
        } else {
            AreaDistortion { mean_abs_log: mean_abs_log(&ratios), ..AreaDistortion::default() }
        };
        if step == 0 {
            conformal_distortion = stats;
        }
        iterations = step;
        let better = match &best {
            None => true,
            Some(b) => (flips, stats.mean_abs_log) < (b.flips, b.mean_abs_log),
        };
        if better {
            best = Some(Best { flips, mean_abs_log: stats.mean_abs_log, step: first_step + step, sphere });
            since_best = 0;
        } else {
            since_best += 1;
        }
        // The reweighting does not settle: past its best the weights keep spreading and the
        // distortion climbs again. A fresh pass from the best map does better than going on.
        if since_best > PATIENCE {
            break;
        }
        // The mean |log| is not monotone along the reweighting, so any flip-free iterate
        // is followed; a folded one sends the step back with a shorter exponent.
        if flips == 0 || step == 0 {
            last_weights.clone_from(&weights);
            last_ratios = ratios;
            exponent = (exponent * 1.5).min(options.stiffness_exponent);
            rejected = 0;
        } else {
            exponent *= 0.5;
            weights.clone_from(&last_weights);
            rejected += 1;
            // A stalled pass is better ended: the next one restarts from its best map.
            if rejected >= STALL || exponent < options.stiffness_exponent / 64.0 {
                break;
            }
        }
        if step == budget {
            break;
        }
        // Weak springs where the sphere gives too little area; the clamp keeps one step
        // from overshooting, and the renormalisation keeps the weights near 1.
        weights.par_chunks_mut(3).zip(last_ratios.par_iter()).with_min_len(SERIAL_BELOW).for_each(|(w, r)| {
            let factor = r.powf(exponent).clamp(0.1, 10.0);
            w.iter_mut().for_each(|x| *x *= factor);
        });
        let mean_weight = weights.iter().sum::<f64>() / weights.len() as f64;
        // Beyond this spread the Laplacian is too ill-conditioned for double precision and
        // the rounding error itself folds triangles.
        weights.iter_mut().for_each(|w| *w = (*w / mean_weight).clamp(1.0 / WEIGHT_RANGE, WEIGHT_RANGE));
    }
    Ok(Pass { best, start: conformal_distortion, steps: iterations })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parallel::never;
    use crate::sphere::icosphere;

    /// Against the definition: linear interpolation between neighbours in the sorted list
    /// (numpy's default), including ties, both ends and a single value.
    #[test]
    fn percentiles_by_selection_match_the_sorted_definition() {
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for len in [1usize, 2, 3, 20, 101, 1000] {
            let values: Vec<f64> = (0..len).map(|i| if i % 7 == 3 { 0.5 } else { next() }).collect();
            let mut sorted = values.clone();
            sorted.sort_unstable_by(f64::total_cmp);
            for q in [0.0, 0.05, 0.5, 0.95, 1.0] {
                let position = q * (len - 1) as f64;
                let (lo, hi) = (position.floor() as usize, position.ceil() as usize);
                let want = sorted[lo] + (sorted[hi] - sorted[lo]) * (position - lo as f64);
                assert_eq!(percentile(&mut values.clone(), q), want, "len {len} q {q}");
            }
        }
        assert!(percentile(&mut [], 0.5).is_nan());
    }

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
    fn a_large_ellipsoid_is_mapped_coarse_to_fine_without_flips() {
        let sphere = icosphere(5).unwrap();
        let points: Vec<[f64; 3]> = sphere.vertices.iter().map(|v| [3.0 * v[0], v[1], 0.5 * v[2]]).collect();
        let options = MapOptions { coarse_to_fine_above: 0, ..MapOptions::default() };
        let map = spherical_map(&points, &sphere.faces, &options, &never).unwrap();
        assert_eq!(map.coarse_vertices, COARSE_VERTICES);
        assert_eq!(map.flipped, 0);
        assert_eq!(flipped_faces(&map.welded_points, &map.faces), 0);
        assert!(map.points.iter().all(|p| (DVec3::from_array(*p).length() - 1.0).abs() < 1e-12));
        assert!(map.distortion.mean_abs_log < 0.2, "{:?}", map.distortion);
        // With the threshold above its size the same mesh is mapped at full size.
        let options = MapOptions { coarse_to_fine_above: points.len(), ..MapOptions::default() };
        let full = spherical_map(&points, &sphere.faces, &options, &never).unwrap();
        assert_eq!(full.coarse_vertices, 0);
    }

    /// The coarse level solves without refinement (see `coarse_start`); on a coarse
    /// ellipsoid the refined and unrefined schedules pick the same iterate of the same map.
    #[test]
    fn the_coarse_level_map_is_the_same_without_refinement() {
        let sphere = icosphere(5).unwrap();
        let points: Vec<[f64; 3]> = sphere.vertices.iter().map(|v| [3.0 * v[0], v[1], 0.5 * v[2]]).collect();
        // The coarse level's size, and a larger one; 40 steps keep the test short and span
        // a restart on the larger.
        for (size, steps) in [(COARSE_VERTICES, 40), (5000, 40)] {
            let hierarchy = coarsen::coarsen(&points, &sphere.faces, size, &[]);
            let options = MapOptions { mobius: false, coarse_to_fine_above: usize::MAX, max_iterations: steps, ..MapOptions::default() };
            let map = |rounds: usize| {
                let closed = topology::close(&hierarchy.faces, hierarchy.points.len()).unwrap();
                let identity = (0..hierarchy.points.len() as u32).collect();
                map_closed(&hierarchy.points, closed, identity, &options, rounds, &never).unwrap()
            };
            let (plain, refined) = (map(0), map(REFINEMENT_ROUNDS));
            assert_eq!(
                (plain.iterations, plain.best_iteration, plain.passes),
                (refined.iterations, refined.best_iteration, refined.passes)
            );
            assert_eq!(plain.flipped, 0);
            assert!(
                (plain.distortion.mean_abs_log - refined.distortion.mean_abs_log).abs() < 1e-6,
                "{:?} {:?}",
                plain.distortion,
                refined.distortion
            );
            let gap = plain
                .welded_points
                .iter()
                .zip(&refined.welded_points)
                .map(|(a, b)| (DVec3::from_array(*a) - DVec3::from_array(*b)).length())
                .fold(0.0, f64::max);
            // Rounding differences only: the unrefined solves agree to about 1e-8.
            assert!(gap < 1e-6, "{size}: {gap}");
            assert!(size == COARSE_VERTICES || plain.passes > 1, "{}", plain.passes);
        }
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
    fn the_mobius_map_takes_its_centre_to_the_origin_and_keeps_the_sphere() {
        let c = DVec3::new(0.3, -0.2, 0.4);
        let x = DVec3::new(0.6, 0.0, 0.8);
        assert!((mobius(x, c).length() - 1.0).abs() < 1e-14);
        // Of the ball, the centre goes to -c; the axis through c is fixed.
        let axis = c.normalize();
        assert!((mobius(axis, c) - axis).length() < 1e-14);
        assert!((mobius(-axis, c) + axis).length() < 1e-14);
    }

    #[test]
    fn mobius_normalisation_centres_a_lopsided_map() {
        let sphere = icosphere(3).unwrap();
        let faces = &sphere.faces;
        let shifted: Vec<[f64; 3]> =
            sphere.vertices.iter().map(|&p| mobius(DVec3::from_array(p), DVec3::new(0.0, 0.0, 0.4)).to_array()).collect();
        let areas = face_areas(&sphere.vertices, faces);
        let (moved, shift) = mobius_normalise(&shifted, faces, &areas).unwrap();
        assert!(shift > 0.3, "{shift}");
        let mut weight = vec![0.0; moved.len()];
        faces.iter().zip(&areas).for_each(|(f, a)| f.iter().for_each(|&v| weight[v as usize] += a / 3.0));
        let centre = moved.iter().zip(&weight).fold(DVec3::ZERO, |acc, (p, w)| acc + *w * DVec3::from_array(*p));
        assert!(centre.length() < 1e-9 * weight.iter().sum::<f64>());
        assert_eq!(flipped_faces(&moved, faces), 0);
    }

    #[test]
    fn springs_residual_is_the_laplacian_residual_scattered_over_faces() {
        let sphere = icosphere(2).unwrap();
        let faces = &sphere.faces;
        let (n, cut) = (sphere.vertices.len(), 5);
        let mut unknown = vec![0u32; n];
        let mut count = 0;
        for (v, slot) in unknown.iter_mut().enumerate() {
            *slot = if faces[cut].contains(&(v as u32)) {
                u32::MAX
            } else {
                count += 1;
                count - 1
            };
        }
        let springs = Springs::new(faces, cut, &unknown, count as usize);
        let weights: Vec<f64> = (0..3 * faces.len()).map(|i| 10f64.powf(((i * 37) % 11) as f64 - 5.0)).collect();
        let plane: Vec<[f64; 2]> = (0..n).map(|v| [(v as f64 * 0.7).sin(), (v as f64 * 1.3).cos()]).collect();
        let mut expected = vec![[0.0f64; 2]; count as usize];
        for (f, face) in faces.iter().enumerate().filter(|&(f, _)| f != cut) {
            for k in 0..3 {
                let (a, b) = (face[(k + 1) % 3] as usize, face[(k + 2) % 3] as usize);
                for c in 0..2 {
                    let flow = weights[3 * f + k] * (plane[b][c] - plane[a][c]);
                    if unknown[a] != u32::MAX {
                        expected[unknown[a] as usize][c] += flow;
                    }
                    if unknown[b] != u32::MAX {
                        expected[unknown[b] as usize][c] -= flow;
                    }
                }
            }
        }
        let got = springs.residual(&weights, &plane);
        for (g, e) in got.iter().zip(&expected) {
            for c in 0..2 {
                assert!((g[c].value() - e[c]).abs() <= 1e-9 * (1.0 + e[c].abs()), "{} vs {}", g[c].value(), e[c]);
            }
        }
    }

    #[test]
    fn a_face_past_the_last_vertex_is_an_error_not_a_panic() {
        let sphere = icosphere(1).unwrap();
        let mut faces = sphere.faces.clone();
        faces[7][1] = sphere.vertices.len() as u32 + 5;
        let err = spherical_map(&sphere.vertices, &faces, &MapOptions::default(), &never).unwrap_err();
        assert_eq!(
            err,
            ShrsError::FaceIndexOutOfRange { face: 7, vertex: sphere.vertices.len() as i64 + 5, n_vertices: sphere.vertices.len() }
        );
        assert!(matches!(topology::close(&faces, sphere.vertices.len()), Err(ShrsError::FaceIndexOutOfRange { face: 7, .. })));
    }

    #[test]
    fn an_interrupt_stops_the_map() {
        let sphere = icosphere(2).unwrap();
        let err = spherical_map(&sphere.vertices, &sphere.faces, &MapOptions::default(), &|| true).unwrap_err();
        assert_eq!(err, ShrsError::Interrupted);
    }
}
