//! Hole filling that keeps the input: every input vertex and face is kept as it is, and
//! each boundary loop is closed by a patch whose shape comes from the SH fit of the holed
//! surface (see docs/inpainting.md).
//!
//! Per hole: the loop is laid flat in a chart (directions from the fit's centre, projected
//! onto the plane facing the hole; or, where that folds the loop, the loop's own plane),
//! filled with lattice points at the loop's edge length and triangulated with the loop as
//! its boundary (the `triangulate` module). Each new vertex is put on the SH surface along its
//! direction, then moved by a smooth correction that equals (input − SH) on the loop and
//! on the input's ring beyond it (the `fair` module), so the patch follows the fit inside and meets
//! the input without a crease. A patch whose faces cross another face is rebuilt without
//! the fit, as the biharmonic interpolant of the two rings (CGAL-style fairing), and the
//! result says so.

mod fair;
mod intersect;
mod loops;
pub mod select;
mod triangulate;

use glam::DVec3;

use crate::error::{Result, ShrsError};
use crate::fit::{FitOptions, Interrupt, Regulariser, Samples};
use crate::geometry;
use crate::spherical_map::topology;

/// How the holes' shape is fitted; `None` is chosen on synthetic holes ([`select`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[non_exhaustive]
pub struct InpaintOptions {
    /// Degree of the radial fit.
    pub lmax: Option<usize>,
    /// The scale-free penalty: the fit minimises `∫(r − f)² dΩ + ν_s ∫(Δf)² dΩ` over the
    /// sphere, so `ν_s` means the same on any vertex count and any size of mesh (about
    /// `ν_s = l_c⁻⁴` halves degree `l_c`). See [`raw_nu`].
    pub nu: Option<f64>,
}

impl InpaintOptions {
    /// Fixed settings: `lmax` and the scale-free `nu`; either `None` is chosen on synthetic
    /// holes (as [`InpaintOptions::default`] chooses both).
    pub fn new(lmax: Option<usize>, nu: Option<f64>) -> Self {
        InpaintOptions { lmax, nu }
    }
}

/// The settings used, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Degree of the fit (0 when no fit was used).
    pub lmax: usize,
    /// Scale-free ν (NaN when no fit was used).
    pub nu: f64,
    /// The paper's raw ν the fit used ([`raw_nu`]; NaN when no fit was used).
    pub raw_nu: f64,
    /// `"sh"` (the fit plus the rim correction), `"fair"` (the rims' biharmonic
    /// interpolant, no fit) or `"none"` (no holes).
    pub shape: &'static str,
    /// Why, in a sentence.
    pub reason: String,
    /// Every setting scored on the synthetic holes (empty when none were scored).
    pub scores: Vec<select::Candidate>,
}

/// The paper's raw ν for the scale-free `nu` on a fit with weights summing to
/// `weight_sum`: the data term `Σ wᵢ (rᵢ − f)²` is about `weight_sum / 4π` times
/// `∫(r − f)² dΩ`, and the Laplace–Beltrami penalty `xᵀRx` is `∫(Δf)² dΩ` exactly.
pub fn raw_nu(nu: f64, weight_sum: f64) -> f64 {
    nu * weight_sum / (4.0 * std::f64::consts::PI)
}

/// The scale-free ν of the paper's raw ν on a mesh of `n_vertices` vertices (weights of mean
/// 1): `4π ν / n`, the inverse of [`raw_nu`] (Python's `shrs.scale_free_nu`).
pub fn scale_free_nu(raw: f64, n_vertices: usize) -> f64 {
    4.0 * std::f64::consts::PI * raw / n_vertices.max(1) as f64
}

/// How one hole was filled.
#[derive(Debug, Clone, PartialEq)]
pub struct Hole {
    /// Vertices on its boundary loop.
    pub boundary: usize,
    /// New vertices inside it.
    pub vertices: usize,
    /// New faces.
    pub faces: usize,
    /// `"central"` (directions from the centre) or `"plane"` (the loop's own plane).
    pub chart: &'static str,
    /// `"sh"` (the fit plus the rim correction) or `"fair"` (the rings' biharmonic
    /// interpolant, where the SH patch crossed a face).
    pub fill: &'static str,
    /// New faces of this patch that still cross another face (0 unless both fills did).
    pub crossing_faces: usize,
    /// The settings chosen for this hole, and why (its `scores` are empty: they are the
    /// pooled [`Inpainted::settings`]'s).
    pub settings: Settings,
}

/// The input with its holes filled.
#[derive(Debug, Clone)]
pub struct Inpainted {
    /// The input's vertices, unchanged, then the new ones.
    pub points: Vec<[f64; 3]>,
    /// The input's faces, unchanged, then the new ones.
    pub faces: Vec<[u32; 3]>,
    /// How many of `points` are the input's.
    pub input_vertices: usize,
    /// How many of `faces` are the input's.
    pub input_faces: usize,
    /// One entry per hole, in the order of [`topology::boundary_loops`] (holes that touch at
    /// a vertex are told apart as in the `loops` module).
    pub holes: Vec<Hole>,
    /// The fit's centre (the area centroid).
    pub centre: [f64; 3],
    /// The settings chosen over every synthetic hole, with every score (each hole's own
    /// choice is in [`Hole::settings`]).
    pub settings: Settings,
    /// The fit's mean absolute radial residual on the input's vertices.
    pub msd: f64,
    /// Every edge has two faces.
    pub watertight: bool,
    /// The genus, where the output is one closed, consistently oriented surface.
    pub genus: Option<i64>,
}

/// A hole's flat chart.
struct Chart {
    origin: DVec3,
    normal: DVec3,
    e1: DVec3,
    e2: DVec3,
    /// Central projection from `origin` onto the plane at unit distance along `normal`;
    /// otherwise orthogonal projection onto the plane through `origin`.
    central: bool,
}

impl Chart {
    fn new(origin: DVec3, normal: DVec3, central: bool) -> Option<Chart> {
        let normal = normal.try_normalize()?;
        let e1 = normal.any_orthonormal_vector();
        Some(Chart { origin, normal, e1, e2: normal.cross(e1), central })
    }

    fn flatten(&self, p: DVec3) -> Option<[f64; 2]> {
        let u = p - self.origin;
        if !self.central {
            return Some([u.dot(self.e1), u.dot(self.e2)]);
        }
        let w = u.dot(self.normal);
        // Directions more than ~84° from the hole's axis project too far to be useful.
        (w > 0.1 * u.length()).then(|| [u.dot(self.e1) / w, u.dot(self.e2) / w])
    }

    fn lift(&self, q: [f64; 2]) -> DVec3 {
        let offset = if self.central { self.normal } else { DVec3::ZERO };
        self.origin + offset + q[0] * self.e1 + q[1] * self.e2
    }
}

/// One hole's patch before its new vertices are placed.
struct Patch {
    ring: Vec<u32>,
    chart: Chart,
    /// Chart points of the new vertices.
    inner: Vec<[f64; 2]>,
    /// Triangles over local indices: the loop `0..ring.len()`, then `inner`.
    triangles: Vec<[u32; 3]>,
}

/// The new vertices' lattice spacing, relative to the loop's mean edge in the chart. At
/// 1.0 the cotangent-faired patches lost to CGAL on normal deviation on three of the
/// bench's ten cases (by 0.1°, 0.9° and 0.1°); at 0.9 on one (egea 20°), and the fill error
/// moved by less than 15% (see docs/inpainting.md). This was chosen on the bench's cases.
const LATTICE_SPACING: f64 = 0.9;

fn patch(hole: usize, ring: &[u32], points: &[[f64; 3]], centre: DVec3, around: &[Vec<u32>]) -> Result<Patch> {
    let at: Vec<DVec3> = ring.iter().map(|&v| DVec3::from_array(points[v as usize])).collect();
    let axis = at.iter().map(|p| (*p - centre).normalize_or_zero()).sum::<DVec3>();
    let k = at.len();
    // Newell's normal: the loop's mean plane, defined for any non-degenerate loop.
    let newell = (0..k).map(|i| at[i].cross(at[(i + 1) % k])).sum::<DVec3>();
    let mean = at.iter().sum::<DVec3>() / k as f64;
    let charts = [Chart::new(centre, axis, true), Chart::new(mean, newell, false)];
    for chart in charts.into_iter().flatten() {
        let Some(polygon) = at.iter().map(|&p| chart.flatten(p)).collect::<Option<Vec<_>>>() else { continue };
        let spacing = (0..k).map(|i| (polygon[i][0] - polygon[(i + 1) % k][0]).hypot(polygon[i][1] - polygon[(i + 1) % k][1])).sum::<f64>()
            / k as f64
            * LATTICE_SPACING;
        let taken = |a: u32, b: u32| around[ring[a as usize] as usize].binary_search(&ring[b as usize]).is_ok();
        if let Some(planar) = triangulate::triangulate(&polygon, spacing, &taken) {
            let inner = planar.points[k..].to_vec();
            return Ok(Patch { ring: ring.to_vec(), chart, inner, triangles: planar.triangles });
        }
    }
    Err(ShrsError::HoleNotFillable {
        hole,
        boundary: k,
        reason: "its boundary loop crosses itself seen from the centre and in its own plane",
    })
}

/// The neighbours of every loop vertex in the input, each list sorted.
fn loop_neighbours(faces: &[[u32; 3]], on_loop: &[bool]) -> Vec<Vec<u32>> {
    let mut around = vec![Vec::new(); on_loop.len()];
    for f in faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            for (x, y) in [(a, b), (b, a)] {
                if on_loop[x as usize] {
                    around[x as usize].push(y);
                }
            }
        }
    }
    for list in &mut around {
        list.sort_unstable();
        list.dedup();
    }
    around
}

/// The input faces at every loop vertex (face indices; empty off the loop).
fn loop_fans(faces: &[[u32; 3]], on_loop: &[bool]) -> Vec<Vec<u32>> {
    let mut fans = vec![Vec::new(); on_loop.len()];
    for (i, f) in faces.iter().enumerate() {
        for &v in f {
            if on_loop[v as usize] {
                fans[v as usize].push(i as u32);
            }
        }
    }
    fans
}

/// Positions of a patch's new vertices: `shape` gives the surface the fill follows at
/// input vertices (by index) and at chart points; the correction makes up the difference
/// on the loop and its ring. The correction is solved twice: with the graph Laplacian, to
/// get a geometry for the patch that meets the rim, then with cotangent weights taken on
/// that geometry (the `fair` module says why).
fn place(
    patch: &Patch,
    points: &[[f64; 3]],
    faces: &[[u32; 3]],
    fans: &[Vec<u32>],
    shape_at_input: &dyn Fn(&[u32]) -> Result<Vec<DVec3>>,
    shape_at_chart: &dyn Fn(&Chart, &[[f64; 2]]) -> Result<Vec<DVec3>>,
) -> Result<Vec<[f64; 3]>> {
    let (k, m) = (patch.ring.len(), patch.inner.len());
    if m == 0 {
        return Ok(Vec::new());
    }
    // Local numbering: new vertices 0..m, the loop m..m+k, then the ring beyond.
    let mut local: std::collections::HashMap<u32, usize> = patch.ring.iter().enumerate().map(|(i, &v)| (v, m + i)).collect();
    let mut known: Vec<u32> = patch.ring.clone();
    let to_local = |t: u32| if (t as usize) < k { m + t as usize } else { t as usize - k };
    let mut triangles: Vec<[usize; 3]> = patch.triangles.iter().map(|t| t.map(to_local)).collect();
    let mut fan: Vec<u32> = patch.ring.iter().flat_map(|&v| fans[v as usize].iter().copied()).collect();
    fan.sort_unstable();
    fan.dedup();
    for &f in &fan {
        triangles.push(faces[f as usize].map(|w| {
            *local.entry(w).or_insert_with(|| {
                known.push(w);
                m + known.len() - 1
            })
        }));
    }
    let mut neighbours: Vec<Vec<usize>> = vec![Vec::new(); m + k];
    for t in &triangles {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            for (x, y) in [(a, b), (b, a)] {
                if x < m + k && !neighbours[x].contains(&y) {
                    neighbours[x].push(y);
                }
            }
        }
    }
    let shape_known = shape_at_input(&known)?;
    let values: Vec<f64> =
        known.iter().zip(&shape_known).flat_map(|(&v, s)| (DVec3::from_array(points[v as usize]) - *s).to_array()).collect();
    let shape_inner = shape_at_chart(&patch.chart, &patch.inner)?;
    let first = fair::biharmonic(m, &fair::uniform_rows(&neighbours), &values, 3)?;
    let geometry: Vec<DVec3> = (0..m)
        .map(|i| shape_inner[i] + DVec3::from_slice(&first[3 * i..3 * i + 3]))
        .chain(known.iter().map(|&v| DVec3::from_array(points[v as usize])))
        .collect();
    let correction = fair::biharmonic(m, &fair::cotangent_rows(m + k, &triangles, &geometry), &values, 3)?;
    Ok(shape_inner.iter().enumerate().map(|(i, s)| (*s + DVec3::from_slice(&correction[3 * i..3 * i + 3])).to_array()).collect())
}

/// Default settings where no synthetic hole fits beside the real ones.
const FALLBACK_LMAX: usize = 20;
const FALLBACK_NU: f64 = 1e-5;

/// A fit setting as a key (ν by its bits: the grid's values compare exactly).
fn setting_key(s: &Settings) -> (usize, u64) {
    (s.lmax, s.nu.to_bits())
}

fn describe_candidate(c: &select::Candidate, error: f64, fair: f64) -> String {
    if c.shape == "fair" {
        format!("fairing without the fit filled best ({error:.2e} of the diagonal); every fit was worse")
    } else {
        format!("lmax={} nu={:e} filled best ({error:.2e} of the diagonal, against {fair:.2e} for fairing without the fit)", c.lmax, c.nu)
    }
}

fn settings_of(c: &select::Candidate, n: usize, reason: String) -> Settings {
    let (lmax, nu, raw) = if c.shape == "fair" { (0, f64::NAN, f64::NAN) } else { (c.lmax, c.nu, raw_nu(c.nu, n as f64)) };
    Settings { lmax, nu, raw_nu: raw, shape: c.shape, reason, scores: Vec::new() }
}

/// Choose the settings (see [`select`]), or take the caller's: the pooled choice over every
/// synthetic hole (with every score), and each real hole's own, scored on the synthetic
/// holes cut beside it (the pooled choice for a hole that has none).
#[allow(clippy::too_many_arguments)]
fn choose(
    options: &InpaintOptions,
    points: &[[f64; 3]],
    faces: &[[u32; 3]],
    rings: &[Vec<u32>],
    on_loop: &[bool],
    samples: &Samples<'_>,
    centre: [f64; 3],
    interrupt: Interrupt<'_>,
) -> Result<(Settings, Vec<Settings>)> {
    let n = points.len();
    let same = |s: Settings| (s.clone(), vec![s; rings.len()]);
    if let (Some(lmax), Some(nu)) = (options.lmax, options.nu) {
        let reason = "lmax and nu were given".to_string();
        return Ok(same(Settings { lmax, nu, raw_nu: raw_nu(nu, n as f64), shape: "sh", reason, scores: Vec::new() }));
    }
    let mut used = vec![false; n];
    faces.iter().flatten().for_each(|&v| used[v as usize] = true);
    let c = DVec3::from_array(centre);
    let caps = select::synthetic_holes(points, c, rings, on_loop, &used);
    let lmaxes: Vec<usize> = options.lmax.map_or_else(|| select::LMAX_GRID.to_vec(), |l| vec![l]);
    let nus: Vec<f64> = options.nu.map_or_else(|| select::NU_GRID.to_vec(), |n| vec![n]);
    if caps.is_empty() {
        let (lmax, nu) = (options.lmax.unwrap_or(FALLBACK_LMAX), options.nu.unwrap_or(FALLBACK_NU));
        let reason = format!("no synthetic hole fits beside the real ones, so the defaults lmax={lmax}, nu={nu:e} are used");
        return Ok(same(Settings { lmax, nu, raw_nu: raw_nu(nu, n as f64), shape: "sh", reason, scores: Vec::new() }));
    }
    let (lo, hi) = points.iter().fold((DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)), |(l, h), p| {
        (l.min(DVec3::from_array(*p)), h.max(DVec3::from_array(*p)))
    });
    let diagonal = (hi - lo).length().max(f64::MIN_POSITIVE);
    let adjacency = select::Adjacency::new(faces, n);
    let scores = select::score(&caps, rings.len(), points, &adjacency, samples, &lmaxes, &nus, diagonal, c, interrupt)?;
    let best = scores.iter().min_by(|a, b| a.error.total_cmp(&b.error)).expect("the fairing fill is always scored");
    let pooled_reason =
        format!("on {} synthetic holes cut beside the real ones, {}", caps.len(), describe_candidate(best, best.error, scores[0].error));
    let mut pooled = settings_of(best, n, pooled_reason.clone());
    let per_hole = (0..rings.len())
        .map(|h| {
            let own = caps.iter().filter(|(o, _)| *o == h).count();
            let hole_best = scores.iter().filter(|c| !c.per_hole[h].is_nan()).min_by(|a, b| a.per_hole[h].total_cmp(&b.per_hole[h]));
            match hole_best {
                Some(c) => settings_of(
                    c,
                    n,
                    format!(
                        "on the {own} synthetic holes cut beside this hole, {}",
                        describe_candidate(c, c.per_hole[h], scores[0].per_hole[h])
                    ),
                ),
                None => settings_of(best, n, format!("no synthetic hole fits beside this hole; over the others' {pooled_reason}")),
            }
        })
        .collect::<Vec<_>>();
    pooled.scores = scores;
    Ok((pooled, per_hole))
}

/// Fill every hole of the mesh `(points, faces)`; see the module documentation.
pub fn inpaint(points: &[[f64; 3]], faces: &[[u32; 3]], options: &InpaintOptions, interrupt: Interrupt<'_>) -> Result<Inpainted> {
    geometry::validate_points(points, "vertices")?;
    geometry::check_faces(faces, points.len())?;
    if let Some(nu) = options.nu {
        if !nu.is_finite() || nu < 0.0 {
            return Err(ShrsError::param("nu", format!("{nu} is not allowed; the scale-free nu must be finite and >= 0")));
        }
    }
    if let Some(lmax) = options.lmax {
        FitOptions { lmax, nu: 0.0, regulariser: Regulariser::LaplaceBeltrami }.validate()?;
    }
    let rings = loops::hole_loops(faces).map_err(|e| match e {
        ShrsError::NonManifoldMesh { vertex_a, faces: 1, .. } => ShrsError::HolesTouch { vertex: vertex_a },
        other => other,
    })?;
    let centre = geometry::area_centroid(points, faces);
    let mut result = Inpainted {
        points: points.to_vec(),
        faces: faces.to_vec(),
        input_vertices: points.len(),
        input_faces: faces.len(),
        holes: Vec::new(),
        centre,
        settings: Settings {
            lmax: 0,
            nu: f64::NAN,
            raw_nu: f64::NAN,
            shape: "none",
            reason: "the mesh has no holes".into(),
            scores: Vec::new(),
        },
        msd: f64::NAN,
        watertight: true,
        genus: None,
    };
    if !rings.is_empty() {
        let c = DVec3::from_array(centre);
        let coords = geometry::spherical_coordinates(points, centre)?;
        let mut weights = geometry::vertex_areas(points, faces);
        let mean = weights.iter().sum::<f64>() / weights.len() as f64;
        if mean.is_nan() || mean <= 0.0 {
            return Err(ShrsError::EmptyInput { what: "mesh's area (every face is degenerate)" });
        }
        weights.iter_mut().for_each(|w| *w /= mean);
        let samples = Samples { theta: &coords.theta, phi: &coords.phi, values: &coords.r, ncomp: 1, weights: Some(&weights) };
        let mut on_loop = vec![false; points.len()];
        rings.iter().flatten().for_each(|&v| on_loop[v as usize] = true);
        let (pooled, per_hole) = choose(options, points, faces, &rings, &on_loop, &samples, centre, interrupt)?;
        // One fit per distinct setting the holes chose (usually one).
        let mut fits: Vec<((usize, u64), Vec<f64>)> = Vec::new();
        for s in per_hole.iter().filter(|s| s.shape == "sh") {
            if fits.iter().any(|(k, _)| *k == setting_key(s)) {
                continue;
            }
            let options = FitOptions { lmax: s.lmax, nu: s.raw_nu, regulariser: Regulariser::LaplaceBeltrami };
            let (fitted, _) = crate::routes::fit(&samples, &options, None, interrupt)?;
            // The residual reported is the pooled choice's fit, or the first one made.
            if result.msd.is_nan() || setting_key(s) == setting_key(&pooled) {
                result.msd = fitted.msd;
            }
            fits.push((setting_key(s), fitted.coefficients));
        }
        result.settings = pooled;
        let surface = |coefficients: &[f64], lmax: usize, directions: &[[f64; 3]]| -> Result<Vec<DVec3>> {
            Ok(crate::remesh::radial_surface(coefficients, lmax, centre, directions)?.into_iter().map(DVec3::from_array).collect())
        };
        // The fairing fill follows no surface: the correction is then the position.
        let zero_input = |vertices: &[u32]| Ok(vec![DVec3::ZERO; vertices.len()]);
        let zero_chart = |_: &Chart, q: &[[f64; 2]]| Ok(vec![DVec3::ZERO; q.len()]);
        let around = loop_neighbours(faces, &on_loop);
        let fans = loop_fans(faces, &on_loop);
        let patches = rings.iter().enumerate().map(|(h, ring)| patch(h, ring, points, c, &around)).collect::<Result<Vec<_>>>()?;
        let mut placed = Vec::with_capacity(patches.len());
        for (p, s) in patches.iter().zip(&per_hole) {
            if interrupt() {
                return Err(ShrsError::Interrupted);
            }
            placed.push(match fits.iter().find(|(k, _)| s.shape == "sh" && *k == setting_key(s)) {
                Some((_, coefficients)) => {
                    let at_input = |vertices: &[u32]| {
                        surface(
                            coefficients,
                            s.lmax,
                            &vertices.iter().map(|&v| (DVec3::from_array(points[v as usize]) - c).to_array()).collect::<Vec<_>>(),
                        )
                    };
                    let at_chart = |chart: &Chart, q: &[[f64; 2]]| {
                        surface(coefficients, s.lmax, &q.iter().map(|&q| (chart.lift(q) - c).to_array()).collect::<Vec<_>>())
                    };
                    (place(p, points, faces, &fans, &at_input, &at_chart)?, "sh")
                }
                None => (place(p, points, faces, &fans, &zero_input, &zero_chart)?, "fair"),
            });
        }
        let first = assemble(&mut result, &patches, &placed);
        let mut crossing = first.clone();
        let retry: Vec<usize> = (0..patches.len()).filter(|&h| first[h] > 0 && placed[h].1 == "sh").collect();
        if !retry.is_empty() {
            let fitted_placed = placed.clone();
            for &h in &retry {
                placed[h] = (place(&patches[h], points, faces, &fans, &zero_input, &zero_chart)?, "fair");
            }
            crossing = assemble(&mut result, &patches, &placed);
            // Keep whichever crossed less; the fit's patch on a tie.
            let mut reverted = false;
            for &h in &retry {
                if crossing[h] >= first[h] {
                    placed[h] = fitted_placed[h].clone();
                    reverted = true;
                }
            }
            if reverted {
                crossing = assemble(&mut result, &patches, &placed);
            }
        }
        result.holes = patches
            .iter()
            .zip(&placed)
            .zip(&crossing)
            .zip(per_hole)
            .map(|(((p, (inner, fill)), &crossing_faces), settings)| Hole {
                boundary: p.ring.len(),
                vertices: inner.len(),
                faces: p.triangles.len(),
                chart: if p.chart.central { "central" } else { "plane" },
                fill,
                crossing_faces,
                settings,
            })
            .collect();
    }
    // A repeated half-edge (a patch edge the input already had) is not watertight either.
    result.watertight = topology::boundary_loops(&result.faces).is_ok_and(|loops| loops.is_empty());
    result.genus = match topology::close(&result.faces, result.points.len()) {
        Ok(_) => Some(0),
        Err(ShrsError::NotGenusZero { euler, components: 1, .. }) if euler % 2 == 0 => Some((2 - euler) / 2),
        Err(_) => None,
    };
    Ok(result)
}

/// Rebuild the output from the input and the placed patches; return each patch's count
/// of new faces that cross another face.
fn assemble(result: &mut Inpainted, patches: &[Patch], placed: &[(Vec<[f64; 3]>, &'static str)]) -> Vec<usize> {
    result.points.truncate(result.input_vertices);
    result.faces.truncate(result.input_faces);
    let mut owner = Vec::new();
    for (h, (p, (inner, _))) in patches.iter().zip(placed).enumerate() {
        let first = result.points.len() as u32;
        let k = p.ring.len() as u32;
        result.points.extend_from_slice(inner);
        for t in &p.triangles {
            result.faces.push(t.map(|i| if i < k { p.ring[i as usize] } else { first + i - k }));
            owner.push(h);
        }
    }
    let crossing = intersect::crossing_new_faces(&result.points, &result.faces, result.input_faces);
    let mut counts = vec![0; patches.len()];
    for (h, c) in owner.iter().zip(crossing) {
        counts[*h] += usize::from(c);
    }
    counts
}
