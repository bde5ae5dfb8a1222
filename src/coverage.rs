//! Which input triangle a ray from the centre meets: the rule behind "was this remeshed
//! vertex filled in?".
//!
//! A remeshed vertex along direction `u` is *covered* when the ray from the centre along `u`
//! passes through an input triangle, and *filled* (it lies over a hole, so only the fit put
//! it there) otherwise. For a covered ray we also return the barycentric coordinates of the
//! hit, so per-vertex input data (residuals) can be carried over to the remesh.
//!
//! Candidates come from the `neighbours` input vertices nearest to `u` in direction: the
//! faces around them are tested exactly, which settles almost every ray of a closed mesh
//! at the cost of a few triangle tests. A ray none of them meets (over a hole, or where a
//! non-star mesh folds the hit face away from the nearest directions) is then cast through
//! a bounding-volume hierarchy over every face, which finds the nearest face it meets, or
//! none: the answer for those rays is exact. The hierarchy is built only when some ray
//! needs it.

use glam::DVec3;
use rayon::prelude::*;

use crate::distance::Bvh;
use crate::error::{Result, ShrsError};
use crate::parallel;

/// The bounding-volume boxes grow by this fraction of the mesh's size, so faces that
/// [`ray_triangle`]'s edge tolerance accepts are never pruned.
const BOX_MARGIN: f64 = 1e-9;

/// The input triangle each ray meets.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    /// Index of the first input face the ray meets, or -1 when it meets none.
    pub face: Vec<i64>,
    /// Barycentric coordinates of the hit in that face (zeros when none).
    pub barycentric: Vec<[f64; 3]>,
}

/// Input directions bucketed into a uniform grid over `[-1, 1]³`, for nearest-direction queries.
struct DirectionGrid {
    cells_per_axis: usize,
    cell_start: Vec<u32>,
    members: Vec<u32>,
}

impl DirectionGrid {
    fn new(directions: &[DVec3]) -> Self {
        // About four directions per occupied cell: the sphere meets ~4.7·g² of the g³ cells.
        let g = ((directions.len() as f64 / 19.0).sqrt().ceil() as usize).clamp(1, 128);
        let cell_of = |d: &DVec3| Self::cell_index(g, *d);
        let mut counts = vec![0u32; g * g * g + 1];
        for d in directions {
            counts[cell_of(d) + 1] += 1;
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let mut fill = counts.clone();
        let mut members = vec![0u32; directions.len()];
        for (i, d) in directions.iter().enumerate() {
            let c = cell_of(d);
            members[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        DirectionGrid { cells_per_axis: g, cell_start: counts, members }
    }

    fn coordinate(g: usize, x: f64) -> usize {
        (((x + 1.0) * 0.5 * g as f64) as isize).clamp(0, g as isize - 1) as usize
    }

    fn cell_index(g: usize, d: DVec3) -> usize {
        let (i, j, k) = (Self::coordinate(g, d.x), Self::coordinate(g, d.y), Self::coordinate(g, d.z));
        (i * g + j) * g + k
    }

    /// The `k` directions nearest to `query` (by chord), written to `best` sorted by distance.
    fn nearest(&self, directions: &[DVec3], query: DVec3, k: usize, best: &mut Vec<(f64, u32)>) {
        best.clear();
        let g = self.cells_per_axis as isize;
        let h = 2.0 / g as f64;
        let centre = [query.x, query.y, query.z].map(|x| Self::coordinate(self.cells_per_axis, x) as isize);
        for ring in 0..=g {
            // Every cell outside this ring is at least (ring · h) away from the query.
            if best.len() == k && best[k - 1].0 <= (ring as f64 * h).powi(2) {
                break;
            }
            for di in -ring..=ring {
                for dj in -ring..=ring {
                    for dk in -ring..=ring {
                        if di.abs().max(dj.abs()).max(dk.abs()) != ring {
                            continue;
                        }
                        let (i, j, l) = (centre[0] + di, centre[1] + dj, centre[2] + dk);
                        if i < 0 || j < 0 || l < 0 || i >= g || j >= g || l >= g {
                            continue;
                        }
                        let cell = ((i * g + j) * g + l) as usize;
                        let (start, end) = (self.cell_start[cell] as usize, self.cell_start[cell + 1] as usize);
                        for &member in &self.members[start..end] {
                            let distance = directions[member as usize].distance_squared(query);
                            if best.len() < k || distance < best[best.len() - 1].0 {
                                let at = best.partition_point(|&(d, _)| d <= distance);
                                best.insert(at, (distance, member));
                                best.truncate(k);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// For each direction, the first input face that the ray from `centre` meets.
///
/// `points` and `faces` are the input mesh (faces already validated); `directions` need
/// not be unit length. `neighbours` (at least 1) sets how many nearest input vertices'
/// faces are tested.
pub fn ray_coverage(
    points: &[[f64; 3]],
    faces: &[[u32; 3]],
    centre: [f64; 3],
    directions: &[[f64; 3]],
    neighbours: usize,
) -> Result<Coverage> {
    if neighbours == 0 {
        return Err(ShrsError::param("neighbours", "must be at least 1"));
    }
    if let Some(index) = directions.iter().position(|v| !v.iter().all(|c| c.is_finite()) || *v == [0.0; 3]) {
        return Err(ShrsError::NonFiniteInput { what: "directions (finite and non-zero)", index });
    }
    let c = DVec3::from_array(centre);
    let relative: Vec<DVec3> = points.iter().map(|p| DVec3::from_array(*p) - c).collect();
    if let Some(index) = relative.iter().position(|p| !(p.length() > 0.0)) {
        return Err(ShrsError::VertexAtCentre { index, radius: relative[index].length() });
    }
    let unit: Vec<DVec3> = relative.iter().map(|p| p.normalize()).collect();
    // vertex -> incident faces, as compressed rows
    let mut start = vec![0u32; points.len() + 1];
    for f in faces {
        for &v in f {
            start[v as usize + 1] += 1;
        }
    }
    for i in 1..start.len() {
        start[i] += start[i - 1];
    }
    let mut fill = start.clone();
    let mut incident = vec![0u32; faces.len() * 3];
    for (index, f) in faces.iter().enumerate() {
        for &v in f {
            incident[fill[v as usize] as usize] = index as u32;
            fill[v as usize] += 1;
        }
    }
    let grid = DirectionGrid::new(&unit);
    let k = neighbours.min(points.len());
    let hits: Vec<(i64, [f64; 3])> = parallel::install(|| {
        directions
            .par_iter()
            .map_init(
                || (Vec::with_capacity(k + 1), Vec::new()),
                |(best, tested), d| {
                    let q = DVec3::from_array(*d).normalize();
                    let mut hit: (i64, [f64; 3]) = (-1, [0.0; 3]);
                    let mut nearest_t = f64::INFINITY;
                    grid.nearest(&unit, q, k, best);
                    tested.clear();
                    for &(_, vertex) in best.iter() {
                        let v = vertex as usize;
                        tested.extend_from_slice(&incident[start[v] as usize..start[v + 1] as usize]);
                    }
                    tested.sort_unstable();
                    tested.dedup();
                    for &face in tested.iter() {
                        if let Some((t, weights)) = ray_triangle(&relative, &faces[face as usize], q) {
                            if t < nearest_t {
                                nearest_t = t;
                                hit = (face as i64, weights);
                            }
                        }
                    }
                    hit
                },
            )
            .collect()
    });
    let (mut face, mut barycentric): (Vec<i64>, Vec<[f64; 3]>) = hits.into_iter().unzip();
    // Rays still uncovered are mostly true holes, but folded (non-star) meshes can hide a
    // hit face from the neighbour search: cast them through the hierarchy.
    let uncovered: Vec<usize> = (0..face.len()).filter(|&i| face[i] < 0).collect();
    if !uncovered.is_empty() && !faces.is_empty() {
        let as_arrays: Vec<[f64; 3]> = relative.iter().map(|p| p.to_array()).collect();
        let bvh = Bvh::new(&as_arrays, faces)?;
        let margin = BOX_MARGIN * bvh.scale();
        let found: Vec<(i64, [f64; 3])> = parallel::install(|| {
            uncovered
                .par_iter()
                .map(|&i| {
                    let q = DVec3::from_array(directions[i]).normalize();
                    // The nearest hit, ties to the lowest face index: the same face a test of
                    // every face in index order keeps, whatever order the hierarchy visits.
                    let mut best: (f64, i64, [f64; 3]) = (f64::INFINITY, -1, [0.0; 3]);
                    bvh.faces_along_ray(DVec3::ZERO, q, margin, |index| {
                        if let Some((t, weights)) = ray_triangle(&relative, &faces[index], q) {
                            if t < best.0 || (t == best.0 && (index as i64) < best.1) {
                                best = (t, index as i64, weights);
                            }
                        }
                    });
                    (best.1, best.2)
                })
                .collect()
        });
        for (&i, (f, w)) in uncovered.iter().zip(found) {
            face[i] = f;
            barycentric[i] = w;
        }
    }
    Ok(Coverage { face, barycentric })
}

/// Distance along the unit ray `q` (from the centre) to triangle `f`, and the hit's
/// barycentric coordinates, if the ray meets it (edges included, either orientation).
fn ray_triangle(relative: &[DVec3], f: &[u32; 3], q: DVec3) -> Option<(f64, [f64; 3])> {
    let [a, b, c] = f.map(|i| relative[i as usize]);
    // Triple products: q lies in the cone over the triangle iff all three share a sign.
    let wa = q.dot(b.cross(c));
    let wb = q.dot(c.cross(a));
    let wc = q.dot(a.cross(b));
    let sum = wa + wb + wc;
    let scale = (a.length() * b.length() * c.length()).max(f64::MIN_POSITIVE);
    if sum.abs() <= 1e-14 * scale {
        return None; // the ray grazes the triangle's plane
    }
    let tolerance = -1e-12 * sum.abs();
    let (wa, wb, wc) = (wa / sum.signum(), wb / sum.signum(), wc / sum.signum());
    if wa < tolerance || wb < tolerance || wc < tolerance {
        return None;
    }
    let total = wa + wb + wc;
    let weights = [wa / total, wb / total, wc / total];
    let point = a * weights[0] + b * weights[1] + c * weights[2];
    let t = point.dot(q);
    if t <= 0.0 {
        return None; // the triangle is behind the centre
    }
    Some((t, weights))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sphere;

    #[test]
    fn closed_sphere_covers_every_ray_and_barycentrics_reproduce_the_direction() {
        let ico = sphere::icosphere(3).unwrap();
        let queries = sphere::icosphere(4).unwrap().vertices;
        let cover = ray_coverage(&ico.vertices, &ico.faces, [0.0; 3], &queries, 8).unwrap();
        for (q, (&face, w)) in queries.iter().zip(cover.face.iter().zip(&cover.barycentric)) {
            assert!(face >= 0);
            let f = ico.faces[face as usize];
            let p: DVec3 = (0..3).map(|i| DVec3::from_array(ico.vertices[f[i] as usize]) * w[i]).sum();
            assert!(p.normalize().distance(DVec3::from_array(*q).normalize()) < 1e-12);
            assert!(w.iter().all(|&x| x >= -1e-12) && (w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn rays_through_a_removed_cap_are_not_covered() {
        let ico = sphere::icosphere(4).unwrap();
        let axis = DVec3::new(1.0, 1.0, 1.0).normalize();
        let cap = 30f64.to_radians().cos();
        // drop every face with a corner inside the 30 degree cap
        let faces: Vec<[u32; 3]> =
            ico.faces.iter().copied().filter(|f| f.iter().all(|&v| DVec3::from_array(ico.vertices[v as usize]).dot(axis) < cap)).collect();
        let queries = sphere::icosphere(5).unwrap().vertices;
        let cover = ray_coverage(&ico.vertices, &faces, [0.0; 3], &queries, 8).unwrap();
        let edge = 0.07; // a bit more than one level-4 edge, in radians
        for (q, &face) in queries.iter().zip(&cover.face) {
            let angle = DVec3::from_array(*q).normalize().dot(axis).clamp(-1.0, 1.0).acos();
            if angle < 30f64.to_radians() - edge {
                assert_eq!(face, -1, "a ray {angle} rad from the hole's axis was covered");
            } else if angle > 30f64.to_radians() + edge {
                assert!(face >= 0, "a ray {angle} rad from the hole's axis was missed");
            }
        }
    }

    #[test]
    fn rays_the_neighbours_miss_get_the_nearest_face_of_all() {
        // A bumpy icosphere with a cap removed and one neighbour per ray: most rays near the
        // cap's rim and over it go to the hierarchy. Every answer must meet the ray where the
        // nearest face of an exhaustive test does, or be none where no face is met.
        let mut ico = sphere::icosphere(3).unwrap();
        for (i, v) in ico.vertices.iter_mut().enumerate() {
            let bump = 1.0 + 0.2 * ((i * 7919 % 101) as f64 / 101.0);
            *v = v.map(|c| c * bump);
        }
        let faces: Vec<[u32; 3]> = ico.faces.iter().copied().filter(|f| f.iter().all(|&i| ico.vertices[i as usize][2] < 0.8)).collect();
        let queries = sphere::icosphere(4).unwrap().vertices;
        let cover = ray_coverage(&ico.vertices, &faces, [0.0; 3], &queries, 1).unwrap();
        let relative: Vec<DVec3> = ico.vertices.iter().map(|p| DVec3::from_array(*p)).collect();
        let mut holes = 0;
        for (q, (&face, w)) in queries.iter().zip(cover.face.iter().zip(&cover.barycentric)) {
            let q = DVec3::from_array(*q).normalize();
            let mut best: (f64, i64, [f64; 3]) = (f64::INFINITY, -1, [0.0; 3]);
            for (index, f) in faces.iter().enumerate() {
                if let Some((t, weights)) = ray_triangle(&relative, f, q) {
                    if t < best.0 {
                        best = (t, index as i64, weights);
                    }
                }
            }
            assert_eq!(face < 0, best.1 < 0, "covered by one and not the other");
            if face >= 0 {
                // At an edge or corner two faces meet the ray at the same point.
                let point = |f: i64, w: &[f64; 3]| -> DVec3 { (0..3).map(|i| relative[faces[f as usize][i] as usize] * w[i]).sum() };
                assert!(point(face, w).distance(point(best.1, &best.2)) < 1e-12, "{face} and {} differ", best.1);
            }
            holes += usize::from(face < 0);
        }
        assert!(holes > 50, "the cap should leave rays uncovered, got {holes}");
    }

    #[test]
    fn bad_input_is_refused() {
        let ico = sphere::icosphere(1).unwrap();
        assert!(matches!(ray_coverage(&ico.vertices, &ico.faces, [0.0; 3], &[[0.0; 3]], 8), Err(ShrsError::NonFiniteInput { .. })));
        assert!(ray_coverage(&ico.vertices, &ico.faces, [0.0; 3], &[[1.0, 0.0, 0.0]], 0).is_err());
        assert!(matches!(
            ray_coverage(&ico.vertices, &ico.faces, ico.vertices[3], &[[1.0, 0.0, 0.0]], 8),
            Err(ShrsError::VertexAtCentre { index: 3, .. })
        ));
    }
}
