//! Mesh defects that do not stop a fit but change what it means.
//!
//! The radial fit samples the mesh at its vertices; faces matter only for area weights,
//! the area centre and the star-shape check. So a zero-area face changes nothing but those
//! (it has no area and no orientation), a vertex repeated at the same position is counted
//! once per copy by an unweighted fit, and a vertex on no face gets zero area weight.
//! [`mesh_defects`] counts all three so callers can warn about them.

use std::sync::atomic::{AtomicU32, Ordering};

use glam::DVec3;
use rayon::prelude::*;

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
    let ((degenerate_faces, unreferenced_vertices), duplicate_vertices) = crate::parallel::install(|| rayon::join(
        || {
            let mut marks = vec![0u32; n];
            let referenced = atomic_view(&mut marks);
            let degenerate: usize = faces
                .par_chunks(crate::parallel::PER_TASK)
                .map(|part| {
                    part.iter()
                        .filter(|f| {
                            if f.iter().any(|&i| i as usize >= n) {
                                return false;
                            }
                            f.iter().for_each(|&i| referenced[i as usize].store(1, Ordering::Relaxed));
                            let [a, b, c] = f.map(|i| DVec3::from_array(points[i as usize]));
                            let longest =
                                (b - a).length_squared().max((c - b).length_squared()).max((a - c).length_squared());
                            // Twice the area against the squared longest edge: scale-free, and
                            // zero for repeated corners as well as collinear ones.
                            let doubled_area = (b - a).cross(c - a).length();
                            f[0] == f[1] || f[1] == f[2] || f[0] == f[2] || doubled_area <= 1e-12 * longest
                        })
                        .count()
                })
                .sum();
            let unreferenced =
                if faces.is_empty() { 0 } else { marks_unset(referenced) };
            (degenerate, unreferenced)
        },
        || duplicate_count(points),
    ));
    MeshDefects { degenerate_faces, duplicate_vertices, unreferenced_vertices }
}

/// `data` as atomics, for threads that mark or claim entries in parallel. A zeroed
/// `vec![0u32; n]` comes from the allocator's zeroed pages, where building a vector of
/// atomics one by one was a serial pass as long as the parallel work itself.
fn atomic_view(data: &mut [u32]) -> &[AtomicU32] {
    // SAFETY: AtomicU32 has the size and alignment of u32, and the exclusive borrow
    // guarantees no other access for the view's lifetime.
    unsafe { &*(data as *mut [u32] as *const [AtomicU32]) }
}

fn marks_unset(marks: &[AtomicU32]) -> usize {
    marks.par_chunks(crate::parallel::PER_TASK).map(|part| part.iter().filter(|m| m.load(Ordering::Relaxed) == 0).count()).sum()
}

/// Vertices whose exact position occurs earlier in `points` (−0.0 and 0.0 count as equal).
///
/// `n` minus the number of distinct positions, from a lock-free open-addressing set of the
/// positions' bit patterns filled by all threads: `O(n)`, where a sort of the points was
/// the largest per-vertex cost of a fit on half a million vertices. Two equal positions
/// racing for one slot are still counted once: the loser finds the winner's key there.
fn duplicate_count(points: &[[f64; 3]]) -> usize {
    let key = |p: &[f64; 3]| p.map(|c| (c + 0.0).to_bits());
    // Load factor 1/3 to 2/3: short probes, and a table half the size of one at 1/4 to
    // 1/2, which matters once it no longer fits in cache (half a million points).
    let capacity = (points.len() + points.len() / 2).next_power_of_two().max(16);
    let mask = capacity - 1;
    // Slot holds 1 + the index of a point with that position; 0 is empty.
    let mut zeroed = vec![0u32; capacity];
    let slots = atomic_view(&mut zeroed);
    points
        .par_iter()
        .enumerate()
        .with_min_len(crate::parallel::PER_TASK)
        .filter(|&(i, p)| {
            let bits = key(p);
            let mixed = bits[0].wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ bits[1].rotate_left(21).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
                ^ bits[2].rotate_left(42).wrapping_mul(0x1656_67B1_9E37_79F9);
            let mut slot = ((mixed ^ (mixed >> 29)) as usize) & mask;
            loop {
                let held = match slots[slot].compare_exchange(0, i as u32 + 1, Ordering::AcqRel, Ordering::Acquire) {
                    Ok(_) => return false,
                    Err(held) => held,
                };
                if key(&points[held as usize - 1]) == bits {
                    return true;
                }
                slot = (slot + 1) & mask;
            }
        })
        .count()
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

    #[test]
    fn duplicates_match_a_count_of_distinct_positions() {
        // Coordinates from a 7-value alphabet, signed zeros included: many collisions,
        // long probe chains, threads racing for the same slots, and the count checked
        // against an ordered set.
        let alphabet = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-300, 3.0];
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            alphabet[(state >> 33) as usize % alphabet.len()]
        };
        let points: Vec<[f64; 3]> = (0..40_000).map(|_| [next(), next(), next()]).collect();
        let distinct: std::collections::BTreeSet<[u64; 3]> = points.iter().map(|p| p.map(|c| (c + 0.0).to_bits())).collect();
        assert_eq!(duplicate_count(&points), points.len() - distinct.len());
        assert!(distinct.len() < 6 * 6 * 6 + 1);
    }
}
