//! A hole's patch in a flat chart: the boundary polygon, points on a triangular lattice
//! inside it, and their constrained Delaunay triangulation (the loop's edges kept).
//!
//! Ear clipping gives a first triangulation of the polygon, Lawson flips make it the
//! constrained Delaunay one, and each lattice point is inserted by splitting the triangle
//! holding it and flipping again. Loop edges have no triangle on their far side, so no flip
//! ever removes them. Holes are a few hundred loop vertices at most on the meshes shrs
//! fits, where these quadratic steps cost milliseconds; a dependency (spade) was not worth
//! its build time for that.

use std::collections::HashMap;

/// A triangulated chart: the loop's points first (in the caller's order), then the
/// inserted ones.
#[derive(Debug, Clone)]
pub(crate) struct Planar {
    pub points: Vec<[f64; 2]>,
    pub triangles: Vec<[u32; 3]>,
}

fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Twice the signed area of a polygon (positive counter-clockwise).
pub(crate) fn signed_area(polygon: &[[f64; 2]]) -> f64 {
    let n = polygon.len();
    (0..n).map(|i| orient([0.0, 0.0], polygon[i], polygon[(i + 1) % n])).sum()
}

fn segments_cross(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let (d1, d2) = (orient(a, b, c), orient(a, b, d));
    let (d3, d4) = (orient(c, d, a), orient(c, d, b));
    // Touching counts: a loop that touches itself in the chart is not a simple polygon.
    d1 * d2 <= 0.0 && d3 * d4 <= 0.0 && !(d1 == 0.0 && d2 == 0.0)
}

/// Whether the closed polygon is simple: no two non-adjacent edges meet, no repeated point.
pub(crate) fn is_simple(polygon: &[[f64; 2]]) -> bool {
    let n = polygon.len();
    if n < 3 || polygon.iter().any(|p| !p[0].is_finite() || !p[1].is_finite()) {
        return false;
    }
    if n == 3 {
        return orient(polygon[0], polygon[1], polygon[2]) != 0.0;
    }
    for i in 0..n {
        let (a, b) = (polygon[i], polygon[(i + 1) % n]);
        for j in i + 2..n {
            if i == 0 && j == n - 1 {
                continue;
            }
            if segments_cross(a, b, polygon[j], polygon[(j + 1) % n]) {
                return false;
            }
        }
    }
    true
}

/// Ear clipping of a simple counter-clockwise polygon; `None` if it stalls (a polygon that
/// is simple only up to rounding).
fn ear_clip(polygon: &[[f64; 2]]) -> Option<Vec<[u32; 3]>> {
    let n = polygon.len();
    let mut prev: Vec<usize> = (0..n).map(|i| (i + n - 1) % n).collect();
    let mut next: Vec<usize> = (0..n).map(|i| (i + 1) % n).collect();
    let mut alive = vec![true; n];
    let mut triangles = Vec::with_capacity(n - 2);
    let (mut left, mut v, mut since_ear) = (n, 0usize, 0usize);
    while left > 3 {
        let (p, q) = (prev[v], next[v]);
        let (a, b, c) = (polygon[p], polygon[v], polygon[q]);
        let convex = orient(a, b, c) > 0.0;
        let is_ear = convex
            && (0..n).all(|w| {
                !alive[w] || w == p || w == v || w == q || {
                    let x = polygon[w];
                    // On the boundary counts as inside, so a diagonal never runs through a vertex.
                    !(orient(a, b, x) >= 0.0 && orient(b, c, x) >= 0.0 && orient(c, a, x) >= 0.0)
                }
            });
        if is_ear {
            triangles.push([p as u32, v as u32, q as u32]);
            alive[v] = false;
            next[p] = q;
            prev[q] = p;
            left -= 1;
            since_ear = 0;
            v = p;
        } else {
            since_ear += 1;
            if since_ear > left {
                return None;
            }
            v = q;
        }
    }
    let p = prev[v];
    triangles.push([p as u32, v as u32, next[v] as u32]);
    Some(triangles)
}

/// Triangles with their directed-edge index, for flips.
struct Mesh2 {
    points: Vec<[f64; 2]>,
    triangles: Vec<[u32; 3]>,
    edge: HashMap<(u32, u32), usize>,
}

impl Mesh2 {
    fn set(&mut self, t: usize, tri: [u32; 3]) {
        self.triangles[t] = tri;
        for k in 0..3 {
            self.edge.insert((tri[k], tri[(k + 1) % 3]), t);
        }
    }

    /// Whether `d` lies strictly inside the circumcircle of counter-clockwise `(a, b, c)`.
    fn in_circle(&self, a: u32, b: u32, c: u32, d: u32) -> bool {
        let [a, b, c, d] = [a, b, c, d].map(|i| self.points[i as usize]);
        let (ax, ay) = (a[0] - d[0], a[1] - d[1]);
        let (bx, by) = (b[0] - d[0], b[1] - d[1]);
        let (cx, cy) = (c[0] - d[0], c[1] - d[1]);
        let det = (ax * ax + ay * ay) * (bx * cy - cx * by) - (bx * bx + by * by) * (ax * cy - cx * ay)
            + (cx * cx + cy * cy) * (ax * by - bx * ay);
        det > 1e-12 * (ax * ax + ay * ay + bx * bx + by * by + cx * cx + cy * cy).powi(2)
    }

    /// Lawson flips from the edges in `stack` until every edge reachable from them is
    /// locally Delaunay. An edge with no twin (the loop) is never flipped.
    fn legalise(&mut self, mut stack: Vec<(u32, u32)>) {
        let mut budget = 64 * (self.triangles.len() + stack.len()) + 1024;
        while let Some((a, b)) = stack.pop() {
            let (Some(&t1), Some(&t2)) = (self.edge.get(&(a, b)), self.edge.get(&(b, a))) else { continue };
            let c = third(self.triangles[t1], a, b);
            let d = third(self.triangles[t2], b, a);
            if !self.in_circle(a, b, c, d) {
                continue;
            }
            let p = |i: u32| self.points[i as usize];
            // Only a convex quadrilateral can be flipped.
            if orient(p(a), p(d), p(c)) <= 0.0 || orient(p(d), p(b), p(c)) <= 0.0 {
                continue;
            }
            budget = match budget.checked_sub(1) {
                Some(b) => b,
                // Rounding can cycle flips on cocircular points; the triangulation is valid
                // either way, only less regular.
                None => return,
            };
            self.edge.remove(&(a, b));
            self.edge.remove(&(b, a));
            self.set(t1, [a, d, c]);
            self.set(t2, [d, b, c]);
            stack.extend([(a, d), (d, b), (b, c), (c, a)]);
        }
    }

    /// Insert `p` into the triangle holding it; `false` if none does (outside the polygon).
    fn insert(&mut self, p: [f64; 2]) -> bool {
        // Lattice points arrive in rows, so the newest triangles are the likeliest hosts.
        let host = (0..self.triangles.len()).rev().find(|&t| {
            let [a, b, c] = self.triangles[t].map(|i| self.points[i as usize]);
            orient(a, b, p) > 0.0 && orient(b, c, p) > 0.0 && orient(c, a, p) > 0.0
        });
        let Some(t) = host else { return false };
        let v = self.points.len() as u32;
        self.points.push(p);
        let [a, b, c] = self.triangles[t];
        let (t2, t3) = (self.triangles.len(), self.triangles.len() + 1);
        self.triangles.extend([[0; 3]; 2]);
        self.set(t, [a, b, v]);
        self.set(t2, [b, c, v]);
        self.set(t3, [c, a, v]);
        self.legalise(vec![(a, b), (b, c), (c, a)]);
        true
    }
}

impl Mesh2 {
    /// Split the interior edge `(a, b)` at its midpoint.
    fn split(&mut self, a: u32, b: u32) {
        let (Some(&t1), Some(&t2)) = (self.edge.get(&(a, b)), self.edge.get(&(b, a))) else { return };
        let (c, d) = (third(self.triangles[t1], a, b), third(self.triangles[t2], b, a));
        let [pa, pb] = [a, b].map(|i| self.points[i as usize]);
        let m = self.points.len() as u32;
        self.points.push([0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1])]);
        self.edge.remove(&(a, b));
        self.edge.remove(&(b, a));
        let (t3, t4) = (self.triangles.len(), self.triangles.len() + 1);
        self.triangles.extend([[0; 3]; 2]);
        self.set(t1, [a, m, c]);
        self.set(t3, [m, b, c]);
        self.set(t2, [b, m, d]);
        self.set(t4, [m, a, d]);
    }
}

fn third(t: [u32; 3], a: u32, b: u32) -> u32 {
    *t.iter().find(|&&v| v != a && v != b).expect("a triangle has a third corner")
}

fn distance_to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

/// Triangulate the simple polygon `polygon` with lattice points of spacing `spacing`
/// inside it (none closer than about half a spacing to the loop). Triangles are oriented
/// so that the loop's edges run against the polygon's order, as a patch must to meet the
/// faces whose unpaired half-edges the loop follows. A diagonal between loop points `i`
/// and `j` for which `taken(i, j)` holds (the mesh has that edge already, so the patch
/// would make it non-manifold) is split at its midpoint. `None` if the polygon is not
/// simple.
pub(crate) fn triangulate(polygon: &[[f64; 2]], spacing: f64, taken: &dyn Fn(u32, u32) -> bool) -> Option<Planar> {
    if !is_simple(polygon) {
        return None;
    }
    let n = polygon.len();
    let counter_clockwise = signed_area(polygon) > 0.0;
    // Work on the counter-clockwise order: index i of the worked polygon is `order[i]`.
    let order: Vec<usize> = if counter_clockwise { (0..n).collect() } else { (0..n).rev().collect() };
    let worked: Vec<[f64; 2]> = order.iter().map(|&i| polygon[i]).collect();
    let clipped = ear_clip(&worked)?;
    let mut mesh = Mesh2 { points: polygon.to_vec(), triangles: vec![[0; 3]; clipped.len()], edge: HashMap::new() };
    for (t, tri) in clipped.iter().enumerate() {
        mesh.set(t, tri.map(|i| order[i as usize] as u32));
    }
    let all_edges: Vec<(u32, u32)> = mesh.triangles.iter().flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]).collect();
    mesh.legalise(all_edges);
    let n32 = n as u32;
    let mut diagonals: Vec<(u32, u32)> = mesh
        .triangles
        .iter()
        .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
        .filter(|&(a, b)| a < b && b < n32 && taken(a, b))
        .collect();
    diagonals.sort_unstable();
    // A split never comes back: flipping an edge through the midpoint would need the
    // degenerate quadrilateral the midpoint makes convex.
    for (a, b) in diagonals {
        mesh.split(a, b);
    }
    if spacing.is_finite() && spacing > 0.0 {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in polygon {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let row = spacing * 3f64.sqrt() / 2.0;
        let rows = ((hi[1] - lo[1]) / row).ceil() as usize;
        let columns = ((hi[0] - lo[0]) / spacing).ceil() as usize + 1;
        // The lattice is only seeded inside polygons whose area says it fits; a lattice far
        // finer than the loop (a caller's mistake) would be quadratic work.
        if (rows + 1).saturating_mul(columns) <= 4_000_000 {
            for r in 0..=rows {
                // Odd offsets keep lattice points off the ear-clipping diagonals' common lines.
                let y = lo[1] + (r as f64 + 0.5) * row - 0.5 * (rows as f64 * row - (hi[1] - lo[1]));
                let shift = if r % 2 == 0 { 0.0 } else { 0.5 * spacing };
                for c in 0..columns {
                    let x = lo[0] + shift + c as f64 * spacing + 0.013 * spacing;
                    let p = [x, y];
                    if (0..n).any(|i| distance_to_segment(p, polygon[i], polygon[(i + 1) % n]) < 0.55 * spacing) {
                        continue;
                    }
                    mesh.insert(p);
                }
            }
        }
    }
    // Positive triangles whose areas add up to the polygon's tile it without overlap; a
    // polygon that is simple only up to rounding can fail this, and then the chart is not used.
    let p = |i: u32| mesh.points[i as usize];
    let covered: f64 = mesh.triangles.iter().map(|t| orient(p(t[0]), p(t[1]), p(t[2]))).sum();
    let whole = signed_area(polygon).abs();
    if mesh.triangles.iter().any(|t| orient(p(t[0]), p(t[1]), p(t[2])) <= 0.0) || (covered - whole).abs() > 1e-9 * whole {
        return None;
    }
    let mut directed: Vec<(u32, u32)> = mesh.triangles.iter().flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]).collect();
    directed.sort_unstable();
    if directed.windows(2).any(|w| w[0] == w[1]) {
        return None;
    }
    let mut triangles = mesh.triangles;
    if counter_clockwise {
        // Counter-clockwise triangles run along the loop's own direction; the patch needs
        // its twin half-edges.
        for t in &mut triangles {
            t.swap(1, 2);
        }
    }
    Some(Planar { points: mesh.points, triangles })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn area(points: &[[f64; 2]], t: [u32; 3]) -> f64 {
        0.5 * orient(points[t[0] as usize], points[t[1] as usize], points[t[2] as usize])
    }

    #[test]
    fn a_non_convex_polygon_is_covered_exactly_with_consistent_orientation() {
        // An L shape, clockwise: area 3, so triangles come out counter-clockwise.
        let polygon = [[0.0, 0.0], [0.0, 2.0], [1.0, 2.0], [1.0, 1.0], [2.0, 1.0], [2.0, 0.0]];
        let planar = triangulate(&polygon, 0.25, &|_, _| false).unwrap();
        let total: f64 = planar.triangles.iter().map(|&t| area(&planar.points, t)).sum();
        assert!((total - 3.0).abs() < 1e-12, "{total}");
        assert!(planar.triangles.iter().all(|&t| area(&planar.points, t) > 0.0));
        // About 3 / (√3/4 · 0.25²) ≈ 28 lattice-cell pairs, less a boundary strip.
        assert!(planar.points.len() > 20 && planar.points.len() < 60, "{}", planar.points.len());
        // Each loop edge is used once, against the loop's direction.
        let mut directed: Vec<(u32, u32)> = planar.triangles.iter().flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]).collect();
        directed.sort_unstable();
        for i in 0..6u32 {
            let (a, b) = (i, (i + 1) % 6);
            assert!(directed.binary_search(&(b, a)).is_ok() && directed.binary_search(&(a, b)).is_err());
        }
    }

    #[test]
    fn the_result_is_delaunay_away_from_the_loop() {
        let polygon: Vec<[f64; 2]> = (0..24).map(|i| (i as f64 * std::f64::consts::TAU / 24.0).sin_cos()).map(|(s, c)| [c, s]).collect();
        let planar = triangulate(&polygon, 0.2, &|_, _| false).unwrap();
        let mesh = Mesh2 { points: planar.points.clone(), triangles: vec![], edge: HashMap::new() };
        for &[a, b, c] in &planar.triangles {
            // Counter-clockwise input: triangles were turned, so (a, c, b) is counter-clockwise.
            assert!(planar.points.iter().enumerate().all(|(d, _)| [a, b, c].contains(&(d as u32)) || !mesh.in_circle(a, c, b, d as u32)));
        }
    }

    #[test]
    fn a_diagonal_the_mesh_already_has_is_split() {
        // A thin quadrilateral with no room for lattice points: one diagonal, 0-2 or 1-3.
        let polygon = [[0.0, 0.0], [1.0, -0.1], [2.0, 0.0], [1.0, 0.1]];
        let plain = triangulate(&polygon, 10.0, &|_, _| false).unwrap();
        assert_eq!((plain.points.len(), plain.triangles.len()), (4, 2));
        let has = |p: &Planar, a: u32, b: u32| {
            p.triangles.iter().any(|t| (0..3).any(|k| (t[k], t[(k + 1) % 3]) == (a, b) || (t[k], t[(k + 1) % 3]) == (b, a)))
        };
        let diagonal = if has(&plain, 0, 2) { (0, 2) } else { (1, 3) };
        let split = triangulate(&polygon, 10.0, &|a, b| (a, b) == diagonal).unwrap();
        assert_eq!((split.points.len(), split.triangles.len()), (5, 4));
        assert!(!has(&split, diagonal.0, diagonal.1));
    }

    #[test]
    fn a_self_crossing_loop_is_refused() {
        assert!(triangulate(&[[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]], 0.1, &|_, _| false).is_none());
        assert!(is_simple(&[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]));
    }
}
