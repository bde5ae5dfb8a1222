//! The holes' boundary loops, where two holes may touch at a vertex.
//!
//! [`topology::boundary_loops`] refuses a vertex on two loops, since the spherical map's
//! closure cannot tell which loop continues where. A patch can: around such a vertex the
//! faces form two fans ("wedges") with a hole between them on each side, and each hole's
//! boundary crosses from one wedge to the other at the vertex. So the walk pairs each
//! boundary half-edge coming in with the one going out of the *other* wedge. Three or more
//! wedges (an order topology alone cannot give), or a loop that still passes a vertex twice
//! (one hole pinched into a figure eight), stay refused with [`ShrsError::HolesTouch`].

use std::collections::{HashMap, HashSet};

use crate::error::{Result, ShrsError};
use crate::spherical_map::topology;

/// Each hole's loop, as the tails of its boundary half-edges (faces' half-edges with no twin),
/// in order of their smallest tail.
pub(crate) fn hole_loops(faces: &[[u32; 3]]) -> Result<Vec<Vec<u32>>> {
    match topology::boundary_loops(faces) {
        Err(ShrsError::NonManifoldMesh { faces: 1, .. }) => touching_loops(faces),
        other => other,
    }
}

/// Wedge of each face around `v`: faces that share an edge at `v` are in one wedge.
fn wedges(v: u32, around: &[usize], faces: &[[u32; 3]]) -> HashMap<usize, usize> {
    let mut parent: Vec<usize> = (0..around.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut by_neighbour: HashMap<u32, usize> = HashMap::new();
    for (i, &f) in around.iter().enumerate() {
        for &w in faces[f].iter().filter(|&&w| w != v) {
            if let Some(&j) = by_neighbour.get(&w) {
                let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                parent[a] = b;
            } else {
                by_neighbour.insert(w, i);
            }
        }
    }
    (0..around.len()).map(|i| (around[i], root(&mut parent, i))).collect()
}

fn touching_loops(faces: &[[u32; 3]]) -> Result<Vec<Vec<u32>>> {
    let proper: Vec<usize> =
        (0..faces.len()).filter(|&i| faces[i][0] != faces[i][1] && faces[i][1] != faces[i][2] && faces[i][2] != faces[i][0]).collect();
    let directed: HashSet<(u32, u32)> = proper.iter().flat_map(|&i| (0..3).map(move |k| (faces[i][k], faces[i][(k + 1) % 3]))).collect();
    // Boundary half-edges with their face, and those leaving each vertex.
    let mut boundary: Vec<(u32, u32, usize)> = Vec::new();
    let mut leaving: HashMap<u32, Vec<usize>> = HashMap::new();
    for &i in &proper {
        for k in 0..3 {
            let (a, b) = (faces[i][k], faces[i][(k + 1) % 3]);
            if !directed.contains(&(b, a)) {
                leaving.entry(a).or_default().push(boundary.len());
                boundary.push((a, b, i));
            }
        }
    }
    let mut faces_at: HashMap<u32, Vec<usize>> = HashMap::new();
    for (&v, out) in &leaving {
        if out.len() > 1 {
            faces_at.insert(v, Vec::new());
        }
    }
    for &i in &proper {
        for v in faces[i] {
            if let Some(list) = faces_at.get_mut(&v) {
                list.push(i);
            }
        }
    }
    let wedge_of: HashMap<u32, HashMap<usize, usize>> = faces_at.iter().map(|(&v, around)| (v, wedges(v, around, faces))).collect();
    let next = |h: usize| -> Result<usize> {
        let (_, b, face) = boundary[h];
        let out = leaving.get(&b).ok_or_else(|| ShrsError::Internal(format!("boundary vertex {b} has no successor")))?;
        if out.len() == 1 {
            return Ok(out[0]);
        }
        let wedge = &wedge_of[&b];
        let distinct: HashSet<usize> = wedge.values().copied().collect();
        if out.len() > 2 || distinct.len() != 2 {
            return Err(ShrsError::HolesTouch { vertex: b as usize });
        }
        out.iter().copied().find(|&g| wedge[&boundary[g].2] != wedge[&face]).ok_or(ShrsError::HolesTouch { vertex: b as usize })
    };
    let mut order: Vec<usize> = (0..boundary.len()).collect();
    order.sort_unstable_by_key(|&h| (boundary[h].0, boundary[h].1));
    let mut seen = vec![false; boundary.len()];
    let mut loops = Vec::new();
    for start in order {
        if seen[start] {
            continue;
        }
        let mut ring = Vec::new();
        let mut h = start;
        while !seen[h] {
            seen[h] = true;
            ring.push(boundary[h].0);
            h = next(h)?;
        }
        if h != start {
            return Err(ShrsError::Internal("a boundary walk joined another loop part-way".into()));
        }
        let mut sorted = ring.clone();
        sorted.sort_unstable();
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            return Err(ShrsError::HolesTouch { vertex: w[0] as usize });
        }
        loops.push(ring);
    }
    Ok(loops)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A square grid of 4 x 4 cells (each two triangles) with the two cells that touch the
    /// middle vertex diagonally on one side removed, and the two on the other: the middle
    /// vertex is on two holes, each of which must come out as its own four-vertex loop.
    #[test]
    fn two_holes_touching_at_a_vertex_are_two_loops() {
        let id = |x: u32, y: u32| y * 5 + x;
        let mut faces = Vec::new();
        for y in 0..4 {
            for x in 0..4 {
                if (x, y) == (1, 1) || (x, y) == (2, 2) {
                    continue;
                }
                faces.push([id(x, y), id(x + 1, y), id(x + 1, y + 1)]);
                faces.push([id(x, y), id(x + 1, y + 1), id(x, y + 1)]);
            }
        }
        assert!(topology::boundary_loops(&faces).is_err());
        let loops = hole_loops(&faces).unwrap();
        // The outer boundary and the two holes.
        assert_eq!(loops.len(), 3);
        let mut sizes: Vec<usize> = loops.iter().map(Vec::len).collect();
        sizes.sort_unstable();
        assert_eq!(sizes, vec![4, 4, 16]);
        for ring in loops.iter().filter(|r| r.len() == 4) {
            assert!(ring.contains(&id(2, 2)));
        }
    }
}
