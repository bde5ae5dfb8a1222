//! Which new faces cross another face: the patch against itself and against the input.
//!
//! Candidate pairs come from a sweep over the faces' boxes along x; each pair is tested
//! edge against triangle with strict signs, so faces that share a corner or an edge only
//! count when one passes through the other's interior.

use glam::DVec3;

fn orient(a: DVec3, b: DVec3, c: DVec3, d: DVec3) -> f64 {
    (b - a).cross(c - a).dot(d - a)
}

fn segment_crosses(p: DVec3, q: DVec3, t: &[DVec3; 3]) -> bool {
    let (s1, s2) = (orient(t[0], t[1], t[2], p), orient(t[0], t[1], t[2], q));
    if !(s1 > 0.0 && s2 < 0.0 || s1 < 0.0 && s2 > 0.0) {
        return false;
    }
    let o = [orient(p, q, t[0], t[1]), orient(p, q, t[1], t[2]), orient(p, q, t[2], t[0])];
    o.iter().all(|&v| v > 0.0) || o.iter().all(|&v| v < 0.0)
}

/// Whether two triangles cross: an edge of one passes through the other's interior.
pub(crate) fn triangles_cross(a: &[DVec3; 3], b: &[DVec3; 3]) -> bool {
    (0..3).any(|k| segment_crosses(a[k], a[(k + 1) % 3], b) || segment_crosses(b[k], b[(k + 1) % 3], a))
}

/// For each of the faces from `first_new` on, whether it crosses any other face. Only
/// input faces whose boxes meet the new faces' box are looked at.
pub(crate) fn crossing_new_faces(points: &[[f64; 3]], faces: &[[u32; 3]], first_new: usize) -> Vec<bool> {
    let corners = |f: &[u32; 3]| f.map(|i| DVec3::from_array(points[i as usize]));
    let bounds = |t: &[DVec3; 3]| (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
    let mut crossing = vec![false; faces.len() - first_new];
    if crossing.is_empty() {
        return crossing;
    }
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for f in &faces[first_new..] {
        let (l, h) = bounds(&corners(f));
        lo = lo.min(l);
        hi = hi.max(h);
    }
    // (min x, face, its corners, its box)
    let mut boxes: Vec<(usize, [DVec3; 3], DVec3, DVec3)> = Vec::new();
    for (i, f) in faces.iter().enumerate() {
        let t = corners(f);
        let (l, h) = bounds(&t);
        if i >= first_new || (l.cmple(hi).all() && h.cmpge(lo).all()) {
            boxes.push((i, t, l, h));
        }
    }
    boxes.sort_by(|a, b| a.2.x.total_cmp(&b.2.x).then(a.0.cmp(&b.0)));
    for (s, (i, ti, li, hi_)) in boxes.iter().enumerate() {
        for (j, tj, lj, hj) in &boxes[s + 1..] {
            if lj.x > hi_.x {
                break;
            }
            if (*i < first_new && *j < first_new) || lj.cmpgt(*hi_).any() || hj.cmplt(*li).any() {
                continue;
            }
            if triangles_cross(ti, tj) {
                for k in [*i, *j] {
                    if k >= first_new {
                        crossing[k - first_new] = true;
                    }
                }
            }
        }
    }
    crossing
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossing_touching_and_apart_triangles() {
        let t = |p: [[f64; 3]; 3]| p.map(DVec3::from_array);
        let flat = t([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]]);
        // Pierces the flat one at (0.5, 0.5, 0).
        let through = t([[0.5, 0.5, -1.0], [0.5, 0.5, 1.0], [3.0, 3.0, 0.5]]);
        assert!(triangles_cross(&flat, &through) && triangles_cross(&through, &flat));
        // Shares an edge, folded up: touches only along it.
        let hinge = t([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 0.0, 1.0]]);
        assert!(!triangles_cross(&flat, &hinge));
        // Shares a corner and passes back through the flat one.
        let folded = t([[0.0, 0.0, 0.0], [1.0, 0.2, -0.5], [0.2, 1.0, 0.5]]);
        assert!(triangles_cross(&flat, &folded));
        let above = t([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 2.0, 1.0]]);
        assert!(!triangles_cross(&flat, &above));
        let points = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.5, 0.5, -1.0], [0.5, 0.5, 1.0], [3.0, 3.0, 0.5]];
        assert_eq!(crossing_new_faces(&points, &[[0, 1, 2], [3, 4, 5]], 1), vec![true]);
        assert_eq!(crossing_new_faces(&points, &[[3, 4, 5], [0, 1, 2]], 1), vec![true]);
    }
}
