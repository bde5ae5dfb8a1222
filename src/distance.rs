//! Closest points on a triangle mesh and ray crossing counts, through a bounding-volume
//! hierarchy (BVH) over the triangles; queries run in parallel.

use glam::DVec3;
use rayon::prelude::*;

use crate::error::{Result, ShrsError};
use crate::geometry;
use crate::parallel;

const LEAF_SIZE: usize = 4;

#[derive(Debug, Clone, Copy)]
struct Node {
    lo: DVec3,
    hi: DVec3,
    /// Leaf: first triangle in `order`; inner: index of the left child (right = left + 1).
    first: u32,
    /// Triangles in a leaf; 0 for an inner node.
    count: u32,
}

/// A BVH over a triangle mesh's faces.
#[derive(Debug, Clone)]
pub struct Bvh {
    triangles: Vec<[DVec3; 3]>,
    /// Face indices in leaf order.
    order: Vec<u32>,
    nodes: Vec<Node>,
    /// The bounding-box diagonal, the length scale for tolerances.
    scale: f64,
}

/// The closest surface point to a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    /// Euclidean distance to the surface.
    pub distance: f64,
    /// Index of the face the closest point lies on.
    pub face: usize,
    /// The closest point.
    pub point: [f64; 3],
}

fn bounds(t: &[DVec3; 3]) -> (DVec3, DVec3) {
    (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]))
}

impl Bvh {
    /// Build the hierarchy of `faces` over `points` (faces with out-of-range indices are an
    /// error; degenerate faces are kept and handled).
    pub fn new(points: &[[f64; 3]], faces: &[[u32; 3]]) -> Result<Self> {
        geometry::validate_points(points, "mesh")?;
        if faces.is_empty() {
            return Err(ShrsError::param("faces", "the mesh has no faces, so it has no surface to measure against"));
        }
        if let Some((face, f)) = faces.iter().enumerate().find(|(_, f)| f.iter().any(|&v| v as usize >= points.len())) {
            let vertex = f.iter().find(|&&v| v as usize >= points.len()).copied().unwrap_or(0) as i64;
            return Err(ShrsError::FaceIndexOutOfRange { face, vertex, n_vertices: points.len() });
        }
        let triangles: Vec<[DVec3; 3]> = faces.iter().map(|f| f.map(|i| DVec3::from_array(points[i as usize]))).collect();
        let centroids: Vec<DVec3> = triangles.iter().map(|t| (t[0] + t[1] + t[2]) / 3.0).collect();
        let mut order: Vec<u32> = (0..faces.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * faces.len() / LEAF_SIZE + 2);
        nodes.push(Node { lo: DVec3::ZERO, hi: DVec3::ZERO, first: 0, count: 0 });
        // Iterative build: (node, start, end) ranges of `order`.
        let mut stack = vec![(0usize, 0usize, faces.len())];
        while let Some((node, start, end)) = stack.pop() {
            let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
            let (mut clo, mut chi) = (lo, hi);
            for &f in &order[start..end] {
                let (a, b) = bounds(&triangles[f as usize]);
                lo = lo.min(a);
                hi = hi.max(b);
                clo = clo.min(centroids[f as usize]);
                chi = chi.max(centroids[f as usize]);
            }
            let extent = chi - clo;
            if end - start <= LEAF_SIZE || extent.max_element() <= 0.0 {
                nodes[node] = Node { lo, hi, first: start as u32, count: (end - start) as u32 };
                continue;
            }
            let axis = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let mid = (start + end) / 2;
            order[start..end]
                .select_nth_unstable_by(mid - start, |a, b| centroids[*a as usize][axis].total_cmp(&centroids[*b as usize][axis]));
            let left = nodes.len();
            nodes.push(Node { lo: DVec3::ZERO, hi: DVec3::ZERO, first: 0, count: 0 });
            nodes.push(Node { lo: DVec3::ZERO, hi: DVec3::ZERO, first: 0, count: 0 });
            nodes[node] = Node { lo, hi, first: left as u32, count: 0 };
            stack.push((left, start, mid));
            stack.push((left + 1, mid, end));
        }
        let scale = (nodes[0].hi - nodes[0].lo).length();
        Ok(Bvh { triangles, order, nodes, scale })
    }

    /// The number of faces.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether there are no faces (never true for a built hierarchy).
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// The closest point of the surface to `p`.
    pub fn closest(&self, p: DVec3) -> Closest {
        let mut best = (f64::INFINITY, 0usize, DVec3::ZERO);
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(index) = stack.pop() {
            let node = self.nodes[index as usize];
            if box_distance_squared(p, node.lo, node.hi) >= best.0 {
                continue;
            }
            if node.count > 0 {
                for &f in &self.order[node.first as usize..(node.first + node.count) as usize] {
                    let q = closest_on_triangle(p, &self.triangles[f as usize]);
                    let d = (q - p).length_squared();
                    if d < best.0 {
                        best = (d, f as usize, q);
                    }
                }
            } else {
                // Visit the nearer child first so the other is more often pruned.
                let (a, b) = (node.first, node.first + 1);
                let da = box_distance_squared(p, self.nodes[a as usize].lo, self.nodes[a as usize].hi);
                let db = box_distance_squared(p, self.nodes[b as usize].lo, self.nodes[b as usize].hi);
                if da <= db {
                    stack.push(b);
                    stack.push(a);
                } else {
                    stack.push(a);
                    stack.push(b);
                }
            }
        }
        Closest { distance: best.0.sqrt(), face: best.1, point: best.2.to_array() }
    }

    /// Call `visit` with every face whose bounding box, grown by `margin` on each side,
    /// the ray `origin + t·direction`, `t ≥ 0`, passes through; in no particular order.
    ///
    /// The margin lets a caller whose hit test accepts rays a little outside a triangle
    /// (closed edges with a tolerance) see every face that test could accept.
    pub(crate) fn faces_along_ray(&self, origin: DVec3, direction: DVec3, margin: f64, mut visit: impl FnMut(usize)) {
        let inverse = direction.recip();
        let grow = DVec3::splat(margin);
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(index) = stack.pop() {
            let node = self.nodes[index as usize];
            if !ray_hits_box(origin, inverse, node.lo - grow, node.hi + grow) {
                continue;
            }
            if node.count > 0 {
                for &f in &self.order[node.first as usize..(node.first + node.count) as usize] {
                    visit(f as usize);
                }
            } else {
                stack.push(node.first);
                stack.push(node.first + 1);
            }
        }
    }

    /// The bounding-box diagonal of the faces.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// How many times the ray `origin + t·direction`, `t > 0`, crosses the surface.
    ///
    /// A ray through a shared edge or vertex meets every face there; hits closer than
    /// `1e-9` of the bounding-box diagonal along the ray count once.
    pub fn ray_crossings(&self, origin: DVec3, direction: DVec3) -> usize {
        let d = direction.normalize();
        let inverse = d.recip();
        let mut hits: Vec<f64> = Vec::new();
        let mut stack: Vec<u32> = vec![0];
        while let Some(index) = stack.pop() {
            let node = self.nodes[index as usize];
            if !ray_hits_box(origin, inverse, node.lo, node.hi) {
                continue;
            }
            if node.count > 0 {
                for &f in &self.order[node.first as usize..(node.first + node.count) as usize] {
                    if let Some(t) = ray_triangle(origin, d, &self.triangles[f as usize]) {
                        hits.push(t);
                    }
                }
            } else {
                stack.push(node.first);
                stack.push(node.first + 1);
            }
        }
        hits.sort_by(f64::total_cmp);
        let tolerance = 1e-9 * self.scale;
        let mut count = 0;
        let mut last = f64::NEG_INFINITY;
        for t in hits {
            if t - last > tolerance {
                count += 1;
            }
            last = t;
        }
        count
    }
}

fn box_distance_squared(p: DVec3, lo: DVec3, hi: DVec3) -> f64 {
    let d = (lo - p).max(DVec3::ZERO).max(p - hi);
    d.length_squared()
}

fn ray_hits_box(origin: DVec3, inverse: DVec3, lo: DVec3, hi: DVec3) -> bool {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for axis in 0..3 {
        if !inverse[axis].is_finite() {
            // Parallel to this slab: in it for every t, or never (0·∞ would give NaN).
            if origin[axis] < lo[axis] || origin[axis] > hi[axis] {
                return false;
            }
            continue;
        }
        let (a, b) = ((lo[axis] - origin[axis]) * inverse[axis], (hi[axis] - origin[axis]) * inverse[axis]);
        let (near, far) = if a <= b { (a, b) } else { (b, a) };
        if near > t0 {
            t0 = near;
        }
        if far < t1 {
            t1 = far;
        }
    }
    t0 <= t1 * (1.0 + 1e-12)
}

/// Möller–Trumbore, with closed edges so a ray through an edge is never missed.
fn ray_triangle(origin: DVec3, d: DVec3, t: &[DVec3; 3]) -> Option<f64> {
    let e1 = t[1] - t[0];
    let e2 = t[2] - t[0];
    let pv = d.cross(e2);
    let det = e1.dot(pv);
    let scale = e1.length() * e2.length();
    if det.abs() <= 1e-14 * scale {
        return None;
    }
    let inv = 1.0 / det;
    let tv = origin - t[0];
    let u = tv.dot(pv) * inv;
    const SLACK: f64 = 1e-10;
    if !(-SLACK..=1.0 + SLACK).contains(&u) {
        return None;
    }
    let qv = tv.cross(e1);
    let v = d.dot(qv) * inv;
    if v < -SLACK || u + v > 1.0 + SLACK {
        return None;
    }
    let distance = e2.dot(qv) * inv;
    (distance > 0.0).then_some(distance)
}

/// The closest point to `p` on triangle `t` (Ericson, "Real-Time Collision Detection", 5.1.5).
pub fn closest_on_triangle(p: DVec3, t: &[DVec3; 3]) -> DVec3 {
    let [a, b, c] = *t;
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = va + vb + vc;
    if denom.abs() <= f64::MIN_POSITIVE {
        // Degenerate (zero-area) triangle: the best of its three edges.
        let candidates = [segment(p, a, b), segment(p, b, c), segment(p, c, a)];
        return candidates.into_iter().min_by(|x, y| (*x - p).length_squared().total_cmp(&(*y - p).length_squared())).unwrap_or(a);
    }
    let v = vb / denom;
    let w = vc / denom;
    a + ab * v + ac * w
}

fn segment(p: DVec3, a: DVec3, b: DVec3) -> DVec3 {
    let ab = b - a;
    let len = ab.length_squared();
    if len <= 0.0 {
        return a;
    }
    a + ab * ((p - a).dot(ab) / len).clamp(0.0, 1.0)
}

/// The closest surface point to every query, in parallel.
pub fn closest_points(bvh: &Bvh, queries: &[[f64; 3]]) -> Result<Vec<Closest>> {
    if let Some(index) = queries.iter().position(|q| !q.iter().all(|c| c.is_finite())) {
        return Err(ShrsError::NonFiniteInput { what: "query points", index });
    }
    Ok(parallel::install(|| queries.par_iter().map(|q| bvh.closest(DVec3::from_array(*q))).collect()))
}

/// Surface crossings of the ray from `origin` along each direction, in parallel.
pub fn ray_crossing_counts(bvh: &Bvh, origin: [f64; 3], directions: &[[f64; 3]]) -> Result<Vec<u32>> {
    if !origin.iter().all(|c| c.is_finite()) {
        return Err(ShrsError::param("origin", format!("{origin:?} is not finite")));
    }
    if let Some(index) = directions.iter().position(|v| !v.iter().all(|c| c.is_finite()) || *v == [0.0; 3]) {
        return Err(ShrsError::NonFiniteInput { what: "directions (finite and non-zero)", index });
    }
    let o = DVec3::from_array(origin);
    Ok(parallel::install(|| directions.par_iter().map(|d| bvh.ray_crossings(o, DVec3::from_array(*d)) as u32).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sphere;

    #[test]
    fn closest_points_match_brute_force() {
        let mesh = sphere::icosphere(3).unwrap();
        let points: Vec<[f64; 3]> = mesh.vertices.iter().map(|v| [1.3 * v[0], v[1], 0.7 * v[2]]).collect();
        let bvh = Bvh::new(&points, &mesh.faces).unwrap();
        let mut state = 7u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 4.0 - 2.0
        };
        for _ in 0..500 {
            let p = DVec3::new(next(), next(), next());
            let got = bvh.closest(p);
            let brute = bvh.triangles.iter().map(|t| (closest_on_triangle(p, t) - p).length()).fold(f64::INFINITY, f64::min);
            assert!((got.distance - brute).abs() < 1e-12, "{} vs {brute}", got.distance);
        }
    }

    #[test]
    fn rays_cross_a_sphere_once_from_inside_and_twice_or_never_from_outside() {
        let mesh = sphere::icosphere(3).unwrap();
        let bvh = Bvh::new(&mesh.vertices, &mesh.faces).unwrap();
        // Directions straight at vertices and along edges meet several faces at one point.
        let counts = ray_crossing_counts(&bvh, [0.0; 3], &mesh.vertices).unwrap();
        let bad: Vec<(usize, u32)> = counts.iter().cloned().enumerate().filter(|c| c.1 != 1).collect();
        assert!(bad.is_empty(), "{:?}", &bad[..bad.len().min(10)]);
        let outside = DVec3::new(0.0, 0.0, -3.0);
        assert_eq!(bvh.ray_crossings(outside, DVec3::new(0.01, 0.02, 1.0)), 2);
        assert_eq!(bvh.ray_crossings(outside, DVec3::new(0.0, 0.0, -1.0)), 0);
    }
}
