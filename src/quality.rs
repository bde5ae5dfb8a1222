//! Mesh defects that do not stop a fit but change what it means.
//!
//! The radial fit samples the mesh at its vertices; faces matter only for area weights,
//! the area centre and the star-shape check. So a zero-area face changes nothing but those
//! (it has no area and no orientation), a vertex repeated at the same position is counted
//! once per copy by an unweighted fit, and a vertex on no face gets zero area weight.
//! [`mesh_defects`] counts all three so callers can warn about them.

use glam::DVec3;

/// Counts of the defects [`mesh_defects`] looks for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MeshDefects {
    /// Faces with a repeated corner or (numerically) collinear corners: zero area.
    pub degenerate_faces: usize,
    /// Vertices at exactly the position of an earlier vertex.
    pub duplicate_vertices: usize,
    /// Vertices that no face uses.
    pub unreferenced_vertices: usize,
}

/// Count degenerate faces, duplicate vertices and unreferenced vertices.
///
/// `faces` must index into `points` (as returned by
/// [`geometry::validate_faces`](crate::geometry::validate_faces)); out-of-range indices are
/// skipped rather than trusted. With no faces, nothing counts as unreferenced.
pub fn mesh_defects(points: &[[f64; 3]], faces: &[[u32; 3]]) -> MeshDefects {
    let n = points.len();
    let mut referenced = vec![false; n];
    let mut degenerate_faces = 0;
    for f in faces {
        if f.iter().any(|&i| i as usize >= n) {
            continue;
        }
        f.iter().for_each(|&i| referenced[i as usize] = true);
        let [a, b, c] = f.map(|i| DVec3::from_array(points[i as usize]));
        let longest = (b - a).length_squared().max((c - b).length_squared()).max((a - c).length_squared());
        // Twice the area against the squared longest edge: scale-free, and zero for
        // repeated corners as well as collinear ones.
        let doubled_area = (b - a).cross(c - a).length();
        if f[0] == f[1] || f[1] == f[2] || f[0] == f[2] || doubled_area <= 1e-12 * longest {
            degenerate_faces += 1;
        }
    }
    let unreferenced_vertices = if faces.is_empty() { 0 } else { referenced.iter().filter(|&&r| !r).count() };
    MeshDefects { degenerate_faces, duplicate_vertices: duplicate_count(points), unreferenced_vertices }
}

/// Vertices whose exact position occurs earlier in `points` (−0.0 and 0.0 count as equal).
fn duplicate_count(points: &[[f64; 3]]) -> usize {
    let key = |p: &[f64; 3]| p.map(|c| c + 0.0);
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_unstable_by(|&i, &j| {
        let (a, b) = (key(&points[i]), key(&points[j]));
        a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])).then(a[2].total_cmp(&b[2]))
    });
    order.windows(2).filter(|w| key(&points[w[0]]) == key(&points[w[1]])).count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_each_defect() {
        let p = [[0., 0., 0.], [1., 0., 0.], [0., 1., 0.], [2., 0., 0.], [1., 0., 0.], [-0., 0., 0.], [5., 5., 5.]];
        // a good face, a repeated corner, a collinear one; vertex 6 is on no face
        let f = [[0, 1, 2], [0, 0, 1], [0, 1, 3], [4, 5, 2]];
        let d = mesh_defects(&p, &f);
        assert_eq!(d, MeshDefects { degenerate_faces: 2, duplicate_vertices: 2, unreferenced_vertices: 1 });
        assert_eq!(mesh_defects(&p, &[]).unreferenced_vertices, 0);
        assert_eq!(mesh_defects(&p, &[[0, 1, 99]]).degenerate_faces, 0);
    }
}
