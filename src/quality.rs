//! Mesh defects that do not stop a fit but change what it means.
//!
//! The radial fit samples the mesh at its vertices; faces matter only for area weights,
//! the area centre and the star-shape check. So a zero-area face changes nothing but those
//! (it has no area and no orientation), a vertex repeated at the same position is counted
//! once per copy by an unweighted fit, and a vertex on no face gets zero area weight.
//! [`mesh_defects`] counts all three so callers can warn about them.

use crate::geometry::{self, RadialFolds, VertexIndex};
use crate::parallel::{self, PER_TASK};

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
/// [`geometry::validate_faces`]); out-of-range indices are
/// skipped rather than trusted. With no faces, nothing counts as unreferenced.
pub fn mesh_defects<I: VertexIndex>(points: &[[f64; 3]], faces: &[[I; 3]]) -> MeshDefects {
    mesh_survey(points, faces, None).0
}

/// [`mesh_defects`], and with a `centre` also [`geometry::radial_folds`] about it, from
/// one pass over the faces: on a large mesh each pass is mostly reading every face's
/// corners from memory, in no useful order.
pub fn mesh_survey<I: VertexIndex>(points: &[[f64; 3]], faces: &[[I; 3]], centre: Option<[f64; 3]>) -> (MeshDefects, Option<RadialFolds>) {
    let n = points.len();
    let words = n.div_ceil(64);
    let o = DVec3::from_array(centre.unwrap_or_default());
    let (((degenerate_faces, unreferenced_vertices), folds), duplicate_vertices) = parallel::install(|| {
        rayon::join(
            || {
                // Each task marks the vertices its faces use in its own bitmap (n bits: in
                // cache on half a million vertices); the bitmaps are or-ed at the end. Marks
                // in one shared array moved its cache lines between the cores. The chunks'
                // fold sums are kept apart and added in chunk order, so they do not depend
                // on the threads.
                let (referenced, mut chunks) = faces
                    .par_chunks(PER_TASK)
                    .enumerate()
                    .fold(
                        || (vec![0u64; words], Vec::new()),
                        |(mut marks, mut chunks), (index, part)| {
                            let mut degenerate = 0usize;
                            let mut folds = geometry::FoldPartial::default();
                            for f in part {
                                let at = f.map(|i| i.at());
                                if at.iter().any(|&i| i >= n) {
                                    continue;
                                }
                                at.iter().for_each(|&i| marks[i / 64] |= 1 << (i % 64));
                                let [a, b, c] = at.map(|i| DVec3::from_array(points[i]));
                                let longest = (b - a).length_squared().max((c - b).length_squared()).max((a - c).length_squared());
                                // Twice the area against the squared longest edge: scale-free, and
                                // zero for repeated corners as well as collinear ones.
                                let doubled_area = (b - a).cross(c - a).length();
                                degenerate +=
                                    usize::from(at[0] == at[1] || at[1] == at[2] || at[0] == at[2] || doubled_area <= 1e-12 * longest);
                                if centre.is_some() {
                                    folds.add(a, b, c, o, 0.5 * doubled_area);
                                }
                            }
                            chunks.push((index, degenerate, folds));
                            (marks, chunks)
                        },
                    )
                    .reduce(
                        || (vec![0u64; words], Vec::new()),
                        |(mut marks, mut chunks), (other_marks, other_chunks)| {
                            marks.iter_mut().zip(&other_marks).for_each(|(a, b)| *a |= b);
                            chunks.extend(other_chunks);
                            (marks, chunks)
                        },
                    );
                chunks.sort_unstable_by_key(|chunk| chunk.0);
                let degenerate = chunks.iter().map(|chunk| chunk.1).sum();
                let referenced: usize = referenced.iter().map(|w| w.count_ones() as usize).sum();
                let partials: Vec<geometry::FoldPartial> = chunks.into_iter().map(|chunk| chunk.2).collect();
                let folds = centre.map(|_| RadialFolds::from_partials(&partials, faces.len()));
                ((degenerate, if faces.is_empty() { 0 } else { n - referenced }), folds)
            },
            || duplicate_count(points),
        )
    });
    (MeshDefects { degenerate_faces, duplicate_vertices, unreferenced_vertices }, folds)
}

/// Vertices whose exact position occurs earlier in `points` (−0.0 and 0.0 count as equal).
///
/// `n` minus the number of distinct positions. The positions' bit patterns are hashed,
/// partitioned by the hash's top bits into buckets small enough for a core's cache (a
/// stable counting sort, [`parallel::bucket_starts`]), and each bucket is counted by one
/// thread in its own open-addressing set. One set shared by all threads was the slowest
/// per-vertex pass of a large fit: its cache lines moved between the cores on nearly
/// every insert, so a second thread gained nothing.
fn duplicate_count(points: &[[f64; 3]]) -> usize {
    const PER_BUCKET: usize = 4096;
    let key = |p: &[f64; 3]| p.map(|c| (c + 0.0).to_bits());
    let hash = |bits: [u64; 3]| {
        // The 64-bit finaliser of MurmurHash3 over a multiply-xor chain: positions read
        // from single-precision files have 29 zero low bits, so every bit must mix.
        let mut h = bits[0].wrapping_mul(0x9E37_79B9_7F4A_7C15);
        h = (h ^ bits[1]).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        h = (h ^ bits[2]).wrapping_mul(0x1656_67B1_9E37_79F9);
        h ^= h >> 33;
        h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
        h ^= h >> 33;
        h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
        h ^ (h >> 33)
    };
    let n = points.len();
    let bucket_bits = (n.div_ceil(PER_BUCKET).max(1).next_power_of_two().trailing_zeros()).max(1);
    let bucket = |h: u64| (h >> (64 - bucket_bits)) as usize;
    let part_len = PER_TASK.max(n.div_ceil(4 * rayon::current_num_threads()));
    let mut starts = parallel::bucket_starts(points, part_len, 1 << bucket_bits, |p| bucket(hash(key(p))));
    let bounds: Vec<usize> = starts.first().cloned().unwrap_or_default().into_iter().chain([n]).collect();
    // (hash, index) per point in bucket order: the positions themselves are read again
    // only for equal hashes, i.e. for the duplicates.
    let mut sorted: Vec<(u64, u32)> = Vec::with_capacity(n);
    let out = parallel::SharedSlice(sorted.as_mut_ptr());
    points.par_chunks(part_len).zip(starts.par_iter_mut()).enumerate().for_each(|(part_index, (part, slots))| {
        let out = &out;
        for (offset, p) in part.iter().enumerate() {
            let h = hash(key(p));
            let slot = &mut slots[bucket(h)];
            // SAFETY: the slots are disjoint ranges of 0..n (bucket_starts), so every
            // index below n is written exactly once, by one thread.
            unsafe { out.write(*slot, (h, (part_index * part_len + offset) as u32)) };
            *slot += 1;
        }
    });
    // SAFETY: all n entries were written above.
    unsafe { sorted.set_len(n) };
    bounds
        .par_windows(2)
        .map_init(Vec::new, |table: &mut Vec<u32>, range| {
            let entries = &sorted[range[0]..range[1]];
            // Load factor 1/3 to 2/3; a slot holds 1 + an entry's index, 0 is empty.
            let capacity = (entries.len() + entries.len() / 2).next_power_of_two().max(16);
            let mask = capacity - 1;
            table.clear();
            table.resize(capacity, 0);
            let mut repeats = 0;
            for (i, &(h, index)) in entries.iter().enumerate() {
                let mut slot = h as usize & mask;
                loop {
                    match table[slot] {
                        0 => {
                            table[slot] = i as u32 + 1;
                            break;
                        }
                        held => {
                            let (held_hash, held_index) = entries[held as usize - 1];
                            if held_hash == h && key(&points[held_index as usize]) == key(&points[index as usize]) {
                                repeats += 1;
                                break;
                            }
                            slot = (slot + 1) & mask;
                        }
                    }
                }
            }
            repeats
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_each_defect() {
        let p = [[0., 0., 0.], [1., 0., 0.], [0., 1., 0.], [2., 0., 0.], [1., 0., 0.], [-0., 0., 0.], [5., 5., 5.]];
        // a good face, a repeated corner, a collinear one; vertex 6 is on no face
        let f: [[u32; 3]; 4] = [[0, 1, 2], [0, 0, 1], [0, 1, 3], [4, 5, 2]];
        let d = mesh_defects(&p, &f);
        // numpy's signed indices, negative ones skipped like out-of-range ones
        assert_eq!(mesh_defects(&p, &f.map(|f| f.map(i64::from))), d);
        assert_eq!(mesh_defects(&p, &[[0i64, -1, 2]]).degenerate_faces, 0);
        assert_eq!(d, MeshDefects { degenerate_faces: 2, duplicate_vertices: 2, unreferenced_vertices: 1 });
        assert_eq!(mesh_defects::<u32>(&p, &[]).unreferenced_vertices, 0);
        assert_eq!(mesh_defects(&p, &[[0u32, 1, 99]]).degenerate_faces, 0);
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

/// Directed edges that more than one face uses in the same direction.
///
/// Zero for a consistently oriented mesh; each face wound against its neighbours adds up
/// to three. The star-shape check reads "faces away from the centre" off the winding, so
/// where this is not zero only its ray test means anything. Faces with an out-of-range or
/// negative index are skipped, as [`mesh_defects`] skips them.
pub fn winding_conflicts<I: VertexIndex>(faces: &[[I; 3]], n_vertices: usize) -> usize {
    // One sortable key per directed edge. A parallel unstable sort gives the same order
    // (and so the same count) whatever the threads: equal keys are equal bits.
    let mut keys: Vec<u128> = parallel::install(|| {
        faces
            .par_iter()
            .with_min_len(PER_TASK)
            .flat_map_iter(|f| {
                let at = f.map(|i| i.at());
                let valid = at.iter().all(|&i| i < n_vertices);
                let edge = move |a: usize, b: usize| ((a as u128) << 64) | b as u128;
                valid.then(|| [edge(at[0], at[1]), edge(at[1], at[2]), edge(at[2], at[0])]).into_iter().flatten()
            })
            .collect()
    });
    parallel::install(|| keys.par_sort_unstable());
    keys.len() - keys.chunk_by(|a, b| a == b).count()
}

#[cfg(test)]
mod winding_tests {
    use super::winding_conflicts;

    #[test]
    fn a_consistent_tetrahedron_has_none_and_each_flipped_face_adds_its_shared_edges() {
        let tetra: [[u32; 3]; 4] = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        assert_eq!(winding_conflicts(&tetra, 4), 0);
        // Flipping one face makes each of its three edges run the same way as a neighbour's.
        let mut flipped = tetra;
        flipped[0] = [0, 1, 2];
        assert_eq!(winding_conflicts(&flipped, 4), 3);
        // A face listed twice repeats all three of its directed edges.
        let doubled: Vec<[u32; 3]> = tetra.iter().chain(&tetra[..1]).copied().collect();
        assert_eq!(winding_conflicts(&doubled, 4), 3);
        // Out-of-range faces are skipped.
        assert_eq!(winding_conflicts(&[[0u32, 1, 9], [0, 1, 9]], 4), 0);
    }
}
