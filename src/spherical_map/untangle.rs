//! Untangling: moving each vertex of a folded spherical map into the kernel of its link.

use super::*;

/// Unfold isolated flipped triangles by moving their corners to the mean of their 1-rings.
///
/// The planar map is flip-free, but stereographic projection bends straight edges into
/// circles, so a planar sliver can come out reversed as a chord triangle on the sphere.
/// A corner moves only if that reduces the flipped faces around it. Returns the faces
/// still flipped.
pub(super) fn untangle(sphere: &mut [[f64; 3]], faces: &[[u32; 3]], skip: usize, vertex_faces: &(Vec<u32>, Vec<u32>)) -> usize {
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
pub(super) fn kernel_point(sphere: &[[f64; 3]], faces: &[[u32; 3]], v: usize, ring: &[u32], skip: usize) -> Option<DVec3> {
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
pub(super) fn link_kernel(normal: DVec3, link: &[(DVec3, DVec3)]) -> Option<DVec3> {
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
