//! Mesh topology for the spherical map: welding duplicate positions, closing holes by
//! fans, and checking that the result is one closed, consistently oriented genus-0 surface.

use std::collections::HashMap;

use crate::error::{Result, ShrsError};

/// Merge vertices with bit-identical coordinates.
///
/// OBJ files split vertices along texture seams, so a watertight surface can arrive as
/// several patches that share positions but not indices. Returns the welded points and,
/// per input vertex, its welded index.
pub fn weld(points: &[[f64; 3]]) -> (Vec<[f64; 3]>, Vec<u32>) {
    let mut index: HashMap<[u64; 3], u32> = HashMap::with_capacity(points.len());
    let mut welded = Vec::with_capacity(points.len());
    let mut map = Vec::with_capacity(points.len());
    for p in points {
        // +0.0 and -0.0 are the same position.
        let key = p.map(|c| if c == 0.0 { 0u64 } else { c.to_bits() });
        let id = *index.entry(key).or_insert_with(|| {
            welded.push(*p);
            (welded.len() - 1) as u32
        });
        map.push(id);
    }
    (welded, map)
}

/// A closed triangle mesh made from an input mesh and the fans that cap its holes.
#[derive(Debug, Clone)]
pub struct Closed {
    /// The input faces (welded, degenerate ones dropped) followed by the filler faces.
    pub faces: Vec<[u32; 3]>,
    /// Faces from `original_faces` onwards are fillers.
    pub original_faces: usize,
    /// The number of boundary loops that were capped.
    pub holes: usize,
}

impl Closed {
    /// Whether face `f` was added to cap a hole.
    pub fn is_filler(&self, f: usize) -> bool {
        f >= self.original_faces
    }
}

/// Drop faces with a repeated vertex, cap every boundary loop with a fan from its first
/// vertex (no new vertices), and check the result is a closed, consistently oriented,
/// connected genus-0 surface over all `n_vertices` vertices.
pub fn close(faces: &[[u32; 3]], n_vertices: usize) -> Result<Closed> {
    crate::geometry::check_faces(faces, n_vertices)?;
    let mut out: Vec<[u32; 3]> = faces.iter().copied().filter(|f| f[0] != f[1] && f[1] != f[2] && f[2] != f[0]).collect();
    if out.is_empty() {
        return Err(ShrsError::EmptyInput { what: "mesh's face list (the spherical map needs triangles)" });
    }
    let original_faces = out.len();
    let half_edges = half_edge_counts(&out)?;
    let rings = loops_of(&half_edges)?;
    let holes = rings.len();
    for mut ring in rings {
        // A fan's diagonals must not duplicate an edge the mesh already has (that would
        // make it non-manifold), so pick an apex whose diagonals are all new.
        let k = ring.len();
        let has_edge = |a: u32, b: u32| half_edges.contains(a, b) || half_edges.contains(b, a);
        let apex = (0..k).find(|&a| (2..k.saturating_sub(1)).all(|i| !has_edge(ring[a], ring[(a + i) % k]))).unwrap_or(0);
        ring.rotate_left(apex);
        // The fan reuses the loop's reversed edges, so orientation stays consistent.
        for i in 1..k.saturating_sub(1) {
            out.push([ring[0], ring[i + 1], ring[i]]);
        }
    }
    let closed = Closed { faces: out, original_faces, holes };
    // Without fillers the half-edges are the ones just counted.
    let half_edges = if holes == 0 { half_edges } else { half_edge_counts(&closed.faces)? };
    // Without fillers the boundary was just found empty; with them it must be looked for again.
    check_sphere(&closed, &half_edges, n_vertices, holes > 0)?;
    Ok(closed)
}

/// The boundary loops of a mesh, each as the vertices along its unpaired half-edges
/// (so the faces beside a loop run the other way along it), in order of their smallest
/// start vertex. Faces with a repeated vertex are ignored; a vertex on two loops, or a
/// half-edge used twice, is a [`ShrsError::NonManifoldMesh`].
pub fn boundary_loops(faces: &[[u32; 3]]) -> Result<Vec<Vec<u32>>> {
    let proper: Vec<[u32; 3]> = faces.iter().copied().filter(|f| f[0] != f[1] && f[1] != f[2] && f[2] != f[0]).collect();
    loops_of(&half_edge_counts(&proper)?)
}

/// The loops of the unpaired half-edges: a boundary half-edge has no twin, and its loop
/// continues from its head.
fn loops_of(half_edges: &HalfEdges) -> Result<Vec<Vec<u32>>> {
    let mut next: HashMap<u32, u32> = HashMap::new();
    let boundary = if half_edges.is_closed() { None } else { Some(half_edges.unpaired()) };
    for (a, b) in boundary.into_iter().flatten() {
        if next.insert(a, b).is_some() {
            return Err(ShrsError::NonManifoldMesh {
                vertex_a: a as usize,
                vertex_b: b as usize,
                faces: 1,
                reason: "two boundary loops touch at this vertex",
            });
        }
    }
    let mut starts: Vec<u32> = next.keys().copied().collect();
    starts.sort_unstable();
    let mut visited = std::collections::HashSet::new();
    let mut rings = Vec::new();
    for start in starts {
        if visited.contains(&start) {
            continue;
        }
        let mut ring = vec![start];
        visited.insert(start);
        let mut v = next[&start];
        while v != start {
            if !visited.insert(v) {
                return Err(ShrsError::Internal(format!("boundary loop through vertex {v} does not close")));
            }
            ring.push(v);
            v = *next.get(&v).ok_or_else(|| ShrsError::Internal(format!("boundary vertex {v} has no successor")))?;
        }
        rings.push(ring);
    }
    Ok(rings)
}

/// The directed edges of a mesh, each at most once, bucketed by tail vertex (heads
/// sorted within a bucket), so iteration runs in `(tail, head)` order and a look-up scans
/// a vertex's few out-edges. On the armadillo's 260k half-edges that is several times
/// faster than sorting them and binary searches.
struct HalfEdges {
    start: Vec<u32>,
    heads: Vec<u32>,
}

impl HalfEdges {
    fn out_of(&self, a: u32) -> &[u32] {
        match (self.start.get(a as usize), self.start.get(a as usize + 1)) {
            (Some(&s), Some(&e)) => &self.heads[s as usize..e as usize],
            _ => &[],
        }
    }

    fn contains(&self, a: u32, b: u32) -> bool {
        self.out_of(a).contains(&b)
    }

    /// Directed edges with no twin: the boundary.
    fn unpaired(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        // One pass over `heads` with the tail tracked alongside: a flattened iterator of
        // per-vertex slices cost over half of `close` on a closed mesh.
        let mut tail = 0;
        self.heads.iter().enumerate().filter_map(move |(i, &b)| {
            while self.start[tail + 1] as usize <= i {
                tail += 1;
            }
            let a = tail as u32;
            (!self.contains(b, a)).then_some((a, b))
        })
    }

    /// Whether every directed edge has its twin. Edges are unique, so it is enough that
    /// every edge running up the vertex order has one: half the look-ups of the boundary.
    fn is_closed(&self) -> bool {
        let mut paired = 0;
        for a in 0..self.start.len().saturating_sub(1) as u32 {
            paired += self.out_of(a).iter().filter(|&&b| b > a && self.contains(b, a)).count();
        }
        2 * paired == self.len()
    }

    fn len(&self) -> usize {
        self.heads.len()
    }
}

fn half_edge_counts(faces: &[[u32; 3]]) -> Result<HalfEdges> {
    let n = faces.iter().flatten().max().map_or(0, |&m| m as usize + 1);
    let mut start = vec![0u32; n + 1];
    for f in faces {
        for &a in f {
            start[a as usize + 1] += 1;
        }
    }
    for v in 0..n {
        start[v + 1] += start[v];
    }
    let mut fill = start.clone();
    let mut heads = vec![0u32; start[n] as usize];
    for f in faces {
        for k in 0..3 {
            let a = f[k] as usize;
            heads[fill[a] as usize] = f[(k + 1) % 3];
            fill[a] += 1;
        }
    }
    let mut repeated = false;
    for v in 0..n {
        // Insertion sort: buckets hold a handful of heads, where the library sort's set-up
        // costs more than the sorting.
        let bucket = &mut heads[start[v] as usize..start[v + 1] as usize];
        for i in 1..bucket.len() {
            let (x, mut j) = (bucket[i], i);
            while j > 0 && bucket[j - 1] > x {
                bucket[j] = bucket[j - 1];
                j -= 1;
            }
            bucket[j] = x;
            repeated |= j > 0 && bucket[j - 1] == x;
        }
    }
    if repeated {
        return Err(first_repeated_half_edge(faces));
    }
    Ok(HalfEdges { start, heads })
}

/// The error for the first half-edge, in face order, that a second face repeats.
fn first_repeated_half_edge(faces: &[[u32; 3]]) -> ShrsError {
    let mut seen = std::collections::HashSet::with_capacity(3 * faces.len());
    for f in faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if !seen.insert((a, b)) {
                return ShrsError::NonManifoldMesh {
                    vertex_a: a as usize,
                    vertex_b: b as usize,
                    faces: 2,
                    reason: "two faces run along this edge in the same direction (non-manifold or inconsistently oriented)",
                };
            }
        }
    }
    ShrsError::Internal("a repeated half-edge was found and then not found".into())
}

fn check_sphere(closed: &Closed, half_edges: &HalfEdges, n_vertices: usize, may_be_open: bool) -> Result<()> {
    let open = if may_be_open { half_edges.unpaired().next() } else { None };
    if let Some((a, b)) = open {
        return Err(ShrsError::NonManifoldMesh {
            vertex_a: a as usize,
            vertex_b: b as usize,
            faces: 1,
            reason: "capping the holes left this edge open (a hole's fan overlaps the mesh)",
        });
    }
    // Every half-edge has its twin here, so the out-edges are the whole vertex graph and a
    // flood fill over them finds the components (union-find over the faces cost a quarter
    // of `close`); a vertex is used if it has an out-edge.
    let mut used = vec![false; n_vertices];
    let (mut vertices, mut components, mut stack) = (0usize, 0usize, Vec::new());
    for seed in 0..half_edges.start.len().saturating_sub(1) as u32 {
        if used[seed as usize] || half_edges.out_of(seed).is_empty() {
            continue;
        }
        components += 1;
        used[seed as usize] = true;
        stack.push(seed);
        while let Some(v) = stack.pop() {
            vertices += 1;
            for &w in half_edges.out_of(v) {
                if !used[w as usize] {
                    used[w as usize] = true;
                    stack.push(w);
                }
            }
        }
    }
    let edges = half_edges.len() / 2;
    let euler = vertices as i64 - edges as i64 + closed.faces.len() as i64;
    if components != 1 || euler != 2 {
        return Err(ShrsError::NotGenusZero { euler, components, holes: closed.holes });
    }
    if let Some(index) = used.iter().position(|&u| !u) {
        return Err(ShrsError::UnreferencedVertex { index });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const OCTAHEDRON: [[u32; 3]; 8] = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]];

    #[test]
    fn a_repeated_half_edge_is_named_as_the_first_repeat_in_face_order() {
        // Face 2 repeats face 0's edge 2 → 4 in the same direction; face 3 repeats 0 → 2 later.
        let faces = [[0, 2, 4], [2, 1, 4], [2, 4, 3], [0, 2, 5]];
        let err = close(&faces, 6).unwrap_err();
        assert!(matches!(err, ShrsError::NonManifoldMesh { vertex_a: 2, vertex_b: 4, faces: 2, .. }), "{err:?}");
    }

    #[test]
    fn the_unpaired_half_edges_are_the_boundary() {
        let half_edges = half_edge_counts(&OCTAHEDRON[..4]).unwrap();
        assert_eq!(half_edges.len(), 12);
        let mut boundary: Vec<(u32, u32)> = half_edges.unpaired().collect();
        boundary.sort_unstable();
        // The four faces around vertex 4; their outer edges run 0 → 2 → 1 → 3 → 0.
        assert_eq!(boundary, vec![(0, 2), (1, 3), (2, 1), (3, 0)]);
        assert!(half_edges.contains(2, 4) && half_edges.contains(4, 2) && !half_edges.contains(2, 0));
        assert!(!half_edges.is_closed() && half_edge_counts(&OCTAHEDRON).unwrap().is_closed());
    }

    #[test]
    fn a_closed_octahedron_needs_no_filling() {
        let closed = close(&OCTAHEDRON, 6).unwrap();
        assert_eq!((closed.faces.len(), closed.holes), (8, 0));
    }

    #[test]
    fn an_open_octahedron_is_capped_with_consistent_orientation() {
        // Removing the four faces around vertex 5 leaves a square hole 2-0-3-1 and vertex 5 unused.
        let faces = &OCTAHEDRON[..4];
        let err = close(faces, 6).unwrap_err();
        assert_eq!(err, ShrsError::UnreferencedVertex { index: 5 });
        let closed = close(faces, 5).unwrap();
        assert_eq!((closed.faces.len(), closed.original_faces, closed.holes), (6, 4, 1));
        assert!(closed.is_filler(4) && !closed.is_filler(3));
    }

    #[test]
    fn a_torus_is_rejected_with_its_euler_characteristic() {
        // 3 × 3 grid torus.
        let id = |i: u32, j: u32| (i % 3) * 3 + (j % 3);
        let mut faces = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        assert_eq!(close(&faces, 9).unwrap_err(), ShrsError::NotGenusZero { euler: 0, components: 1, holes: 0 });
    }

    #[test]
    fn welding_merges_seam_duplicates() {
        let (points, map) = weld(&[[0.0, 1.0, 2.0], [1.0, 1.0, 1.0], [-0.0, 1.0, 2.0]]);
        assert_eq!(points.len(), 2);
        assert_eq!(map, vec![0, 1, 0]);
    }
}
