//! Mesh checks, centres, spherical coordinates and the star-shapedness measure.

use glam::DVec3;
use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::parallel::{first_index, install, PER_TASK};

/// Check that there is at least one point and every coordinate is finite.
pub fn validate_points(points: &[[f64; 3]], what: &'static str) -> Result<()> {
    if points.is_empty() {
        return Err(ShrsError::EmptyInput { what });
    }
    if let Some(index) = first_index(points, |p| !p.iter().all(|c| c.is_finite())) {
        return Err(ShrsError::NonFiniteInput { what: "vertex coordinates", index });
    }
    Ok(())
}

/// Check that every face refers to an existing vertex. The error names the first bad
/// face, whatever the thread count.
pub fn check_faces<I: VertexIndex + Into<i64>>(faces: &[[I; 3]], n_vertices: usize) -> Result<()> {
    let bad = |vertex: I| vertex.at() >= n_vertices;
    if let Some(face) = first_index(faces, |f| f.iter().any(|&v| bad(v))) {
        let vertex = *faces[face].iter().find(|&&v| bad(v)).expect("the face has a bad index");
        return Err(ShrsError::FaceIndexOutOfRange { face, vertex: vertex.into(), n_vertices });
    }
    Ok(())
}

/// Convert faces given as signed indices, checked by [`check_faces`].
pub fn validate_faces(faces: &[[i64; 3]], n_vertices: usize) -> Result<Vec<[u32; 3]>> {
    check_faces(faces, n_vertices)?;
    Ok(install(|| faces.par_iter().with_min_len(PER_TASK).map(|f| f.map(|v| v as u32)).collect()))
}

/// A vertex index as faces store it: `u32` inside the crate, `i64` as numpy hands them
/// over, so a checked numpy face array can be read without converting it first.
pub trait VertexIndex: Copy + Send + Sync + PartialEq {
    /// The index, or `usize::MAX` for a negative one.
    fn at(self) -> usize;
}

impl VertexIndex for u32 {
    #[inline(always)]
    fn at(self) -> usize {
        self as usize
    }
}

impl VertexIndex for i64 {
    #[inline(always)]
    fn at(self) -> usize {
        usize::try_from(self).unwrap_or(usize::MAX)
    }
}

fn corners<I: VertexIndex>(points: &[[f64; 3]], face: &[I; 3]) -> [DVec3; 3] {
    face.map(|i| DVec3::from_array(points[i.at()]))
}

/// The mean of the vertices (the paper's centre).
///
/// Summed in fixed chunks, then the chunks' sums in order: the result does not depend
/// on the thread count.
pub fn vertex_centroid(points: &[[f64; 3]]) -> [f64; 3] {
    let partial: Vec<DVec3> =
        install(|| points.par_chunks(PER_TASK).map(|chunk| chunk.iter().fold(DVec3::ZERO, |acc, p| acc + DVec3::from_array(*p))).collect());
    let sum = partial.iter().fold(DVec3::ZERO, |acc, p| acc + *p);
    (sum / points.len().max(1) as f64).to_array()
}

/// The area-weighted centroid of the surface (of its triangles, not its vertices).
///
/// Falls back to the vertex centroid when the faces have no area.
pub fn area_centroid(points: &[[f64; 3]], faces: &[[u32; 3]]) -> [f64; 3] {
    let (weighted, total) = faces.iter().fold((DVec3::ZERO, 0.0), |(acc, total), f| {
        let [a, b, c] = corners(points, f);
        let area = 0.5 * (b - a).cross(c - a).length();
        (acc + area * (a + b + c) / 3.0, total + area)
    });
    if total > 0.0 {
        (weighted / total).to_array()
    } else {
        vertex_centroid(points)
    }
}

/// Barycentric vertex areas: a third of each incident triangle's area (the lumped mass
/// matrix). Unreferenced vertices get zero.
pub fn vertex_areas(points: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<f64> {
    let mut areas = vec![0.0; points.len()];
    for f in faces {
        let [a, b, c] = corners(points, f);
        let third = (b - a).cross(c - a).length() / 6.0;
        for &i in f {
            areas[i as usize] += third;
        }
    }
    areas
}

/// Spherical coordinates of points about a centre.
#[derive(Debug, Clone, Default)]
pub struct Spherical {
    /// Distance from the centre.
    pub r: Vec<f64>,
    /// Polar angle from +z, in `[0, π]`.
    pub theta: Vec<f64>,
    /// Azimuth from +x, in `(−π, π]`.
    pub phi: Vec<f64>,
}

/// `(r, θ, φ)` of every point about `centre`.
///
/// A point closer to the centre than `1e-12` of the point set's extent has no direction and
/// is rejected with [`ShrsError::VertexAtCentre`].
pub fn spherical_coordinates(points: &[[f64; 3]], centre: [f64; 3]) -> Result<Spherical> {
    validate_points(points, "point set")?;
    if !centre.iter().all(|c| c.is_finite()) {
        return Err(ShrsError::param("centre", format!("{centre:?} is not finite")));
    }
    let c = DVec3::from_array(centre);
    let (r, theta, phi, tolerance) = install(|| {
        let extent =
            points.par_iter().with_min_len(PER_TASK).map(|p| (DVec3::from_array(*p) - c).abs().max_element()).reduce(|| 0.0, f64::max);
        let tolerance = 1e-12 * extent.max(f64::MIN_POSITIVE);
        let n = points.len();
        let (mut r, mut theta, mut phi) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        points
            .par_chunks(PER_TASK)
            .zip(r.par_chunks_mut(PER_TASK))
            .zip(theta.par_chunks_mut(PER_TASK))
            .zip(phi.par_chunks_mut(PER_TASK))
            .for_each(|(((part, r), theta), phi)| {
                for (i, p) in part.iter().enumerate() {
                    let v = DVec3::from_array(*p) - c;
                    r[i] = v.length();
                    // Not `hypot`: its overflow-safe scaling is a library call as dear as
                    // `atan2`, and `length` above already overflows first.
                    theta[i] = atan2((v.x * v.x + v.y * v.y).sqrt(), v.z);
                    phi[i] = atan2(v.y, v.x);
                }
            });
        (r, theta, phi, tolerance)
    });
    // Finite coordinates near f64::MAX can still overflow their distance from the centre.
    if let Some(index) = first_index(&r, |ri| !ri.is_finite()) {
        return Err(ShrsError::NonFiniteInput { what: "vertex distances from the centre (coordinates too large)", index });
    }
    if let Some(index) = first_index(&r, |&ri| ri <= tolerance) {
        return Err(ShrsError::VertexAtCentre { index, radius: r[index] });
    }
    Ok(Spherical { r, theta, phi })
}

/// `atan(k/8)` for k = 0..=8, correctly rounded.
const ATAN_EIGHTHS: [f64; 9] = [
    0.0,
    0.12435499454676144,
    0.24497866312686414,
    0.35877067027057225,
    0.4636476090008061,
    0.5585993153435624,
    0.6435011087932844,
    0.7188299996216245,
    0.7853981633974483,
];

/// `atan2(y, x)` in `(−π, π]` with the signed-zero conventions of C's `atan2`, for finite
/// arguments, within 2 ulp of the correctly rounded value (tested against numpy).
///
/// glibc's `atan2` was most of the spherical-coordinates pass (two calls a vertex). Here:
/// `a = min/max ∈ [0, 1]`; `atan a = atan c + atan((a − c)/(1 + a c))` with `c` the nearest
/// eighth, so the second argument is at most 1/16 and seven terms of its Taylor series
/// reach below half an ulp; then the octant.
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = (ax.min(ay), ax.max(ay));
    let a = if hi > 0.0 { lo / hi } else { 0.0 };
    // Nearest eighth by truncation (a ≥ 0): `f64::round` is a library call on baseline x86-64.
    let k = (a * 8.0 + 0.5) as usize;
    let c = k as f64 * 0.125;
    // a − c is exact (Sterbenz). No `mul_add`: without the FMA target feature it is a
    // library call.
    let t = (a - c) / (1.0 + a * c);
    let t2 = t * t;
    let series = t2 * (-1.0 / 3.0 + t2 * (1.0 / 5.0 + t2 * (-1.0 / 7.0 + t2 * (1.0 / 9.0 + t2 * (-1.0 / 11.0 + t2 * (1.0 / 13.0))))));
    let mut r = ATAN_EIGHTHS[k.min(8)] + (t + t * series);
    if ay > ax {
        r = std::f64::consts::FRAC_PI_2 - r;
    }
    if x.is_sign_negative() {
        r = std::f64::consts::PI - r;
    }
    r.copysign(y)
}

pub use crate::sh::direction;

/// How far a mesh is from star-shaped about a centre, judged by its faces.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RadialFolds {
    /// Share of faces (by count) that turn their back on the centre: radial projection
    /// flips their orientation, so some ray from the centre crosses the surface more
    /// than once near them.
    pub face_fraction: f64,
    /// The same share weighted by face area.
    pub area_fraction: f64,
}

/// Share of faces whose orientation flips under radial projection from `centre`.
///
/// A face (a, b, c) flips when `det(a − o, b − o, c − o) < 0`, i.e. its outward normal
/// points towards the centre. For a consistently outward-wound star-shaped mesh this is 0.
/// Inward-wound meshes are recognised by their signed volume and measured with the faces
/// reversed.
pub fn radial_folds<I: VertexIndex>(points: &[[f64; 3]], faces: &[[I; 3]], centre: [f64; 3]) -> RadialFolds {
    let partials: Vec<FoldPartial> = install(|| faces.par_chunks(PER_TASK).map(|part| fold_partial(points, part, centre)).collect());
    RadialFolds::from_partials(&partials, faces.len())
}

/// One chunk's share of [`radial_folds`]: the signed volume and area, and (flipped count,
/// flipped area) for each winding. Summed chunk by chunk in order by
/// [`RadialFolds::from_partials`], so the result does not depend on the threads.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct FoldPartial {
    volume: f64,
    area: f64,
    outward: [f64; 2],
    inward: [f64; 2],
}

impl FoldPartial {
    /// Add one face with corners `a, b, c` and area `area`, seen from `o`.
    #[inline(always)]
    pub(crate) fn add(&mut self, a: DVec3, b: DVec3, c: DVec3, o: DVec3, area: f64) {
        let (a, b, c) = (a - o, b - o, c - o);
        let det = a.dot(b.cross(c));
        self.volume += det;
        self.area += area;
        if det < 0.0 {
            self.outward[0] += 1.0;
            self.outward[1] += area;
        }
        if det > 0.0 {
            self.inward[0] += 1.0;
            self.inward[1] += area;
        }
    }
}

/// [`FoldPartial`] of the faces `part`, which must index into `points`.
fn fold_partial<I: VertexIndex>(points: &[[f64; 3]], part: &[[I; 3]], centre: [f64; 3]) -> FoldPartial {
    let o = DVec3::from_array(centre);
    let mut partial = FoldPartial::default();
    for f in part {
        let [a, b, c] = corners(points, f);
        partial.add(a, b, c, o, 0.5 * (b - a).cross(c - a).length());
    }
    partial
}

impl RadialFolds {
    /// The shares from the chunks' partial sums, in chunk order. An inward-wound mesh
    /// (negative signed volume) is measured with its faces reversed.
    pub(crate) fn from_partials(partials: &[FoldPartial], faces: usize) -> RadialFolds {
        if faces == 0 {
            return RadialFolds::default();
        }
        let volume: f64 = partials.iter().map(|p| p.volume).sum();
        let pick = |p: &FoldPartial| if volume < 0.0 { p.inward } else { p.outward };
        let (area, flipped, flipped_area) =
            partials.iter().fold((0.0, 0.0, 0.0), |(a, n, fa), p| (a + p.area, n + pick(p)[0], fa + pick(p)[1]));
        RadialFolds { face_fraction: flipped / faces as f64, area_fraction: if area > 0.0 { flipped_area / area } else { 0.0 } }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn octahedron_is_star_shaped_and_its_centre_is_the_origin() {
        let p = [[1., 0., 0.], [-1., 0., 0.], [0., 1., 0.], [0., -1., 0.], [0., 0., 1.], [0., 0., -1.]];
        let f: Vec<[u32; 3]> = vec![[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]];
        assert_eq!(vertex_centroid(&p), [0.0, 0.0, 0.0]);
        let c = area_centroid(&p, &f);
        assert!(c.iter().all(|v| v.abs() < 1e-15));
        assert_eq!(radial_folds(&p, &f, [0.0; 3]).face_fraction, 0.0);
        let areas = vertex_areas(&p, &f);
        let total: f64 = areas.iter().sum();
        assert!((total - 4.0 * 3f64.sqrt()).abs() < 1e-12);
        let s = spherical_coordinates(&p, [0.0; 3]).unwrap();
        assert!((s.theta[4]).abs() < 1e-15 && (s.theta[5] - std::f64::consts::PI).abs() < 1e-15);
        assert!(matches!(spherical_coordinates(&p, [1.0, 0.0, 0.0]), Err(ShrsError::VertexAtCentre { index: 0, .. })));
    }

    #[test]
    fn atan2_is_within_two_ulp_of_libm_with_its_signed_zeros() {
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let ulps = |got: f64, want: f64| ((got - want) / (want.abs().max(f64::MIN_POSITIVE) * f64::EPSILON)).abs();
        let mut worst = 0.0f64;
        for _ in 0..2_000_000 {
            let bits = next();
            // Magnitudes over 60 binades, both signs, and exact ties between |x| and |y|.
            let scale = |b: u64| ((b % 60) as f64 - 30.0).exp2();
            let x = (((bits >> 11) & 0xFFFF) as f64 - 32768.0) * scale(bits >> 40);
            let y = if bits % 97 == 0 { x.abs() } else { (((bits >> 27) & 0xFFFF) as f64 - 32768.0) * scale(bits >> 50) };
            let (got, want) = (atan2(y, x), y.atan2(x));
            assert!(got.is_finite(), "atan2({y}, {x}) = {got}");
            worst = worst.max(ulps(got, want));
        }
        assert!(worst <= 2.0, "{worst} ulp");
        for (y, x) in [
            (0.0, 0.0),
            (-0.0, 0.0),
            (0.0, -0.0),
            (-0.0, -0.0),
            (0.0, -1.0),
            (-0.0, -1.0),
            (1.0, 0.0),
            (-1.0, -0.0),
            (5e-324, 1.0),
            (1.0, 5e-324),
            (1e300, -1e-300),
        ] {
            let (got, want) = (atan2(y, x), y.atan2(x));
            assert!(got.to_bits() == want.to_bits() || ulps(got, want) <= 2.0, "atan2({y}, {x}): {got} against {want}");
            assert_eq!(got.is_sign_negative(), want.is_sign_negative(), "atan2({y}, {x})");
        }
        for (k, &value) in ATAN_EIGHTHS.iter().enumerate() {
            assert!(ulps(value, (k as f64 / 8.0).atan()) <= 0.5);
        }
    }

    #[test]
    fn bad_faces_are_reported_with_their_index() {
        let err = validate_faces(&[[0, 1, 2], [0, 1, 7]], 3).unwrap_err();
        assert_eq!(err, ShrsError::FaceIndexOutOfRange { face: 1, vertex: 7, n_vertices: 3 });
        let err = validate_faces(&[[0, -1, 2]], 3).unwrap_err();
        assert!(matches!(err, ShrsError::FaceIndexOutOfRange { vertex: -1, .. }));
    }
}
