//! Which triangle of a spherical mesh contains each of many query directions.
//!
//! A bucket grid over the vertices finds the faces around the vertices near a query.
//! That is enough where faces are small, but a long sliver (a hole's fan, capped from one
//! of its own vertices, can span tens of degrees on the sphere) can contain a query with
//! none of its corners nearby. The search then walks from the nearest face across the
//! edges the query lies beyond (a stochastic visibility walk; Devillers, Pion & Teillaud
//! 2002, *Walking in a triangulation*), which reaches the containing face of any
//! triangulation without flipped faces.

use std::collections::HashMap;

use glam::DVec3;
use rayon::prelude::*;

/// A bucket grid over the vertices of a mesh whose vertices lie on the unit sphere.
pub struct Locator<'a> {
    points: &'a [[f64; 3]],
    faces: &'a [[u32; 3]],
    cells: usize,
    cell_start: Vec<u32>,
    cell_vertices: Vec<u32>,
    vertex_start: Vec<u32>,
    vertex_faces: Vec<u32>,
    /// `across[3f + e]`: the face on the other side of face `f`'s edge `e` (from corner `e`
    /// to corner `e + 1`), or `u32::MAX` on a boundary.
    across: Vec<u32>,
}

impl<'a> Locator<'a> {
    /// Index `points` (unit vectors) and the `faces` around each.
    pub fn new(points: &'a [[f64; 3]], faces: &'a [[u32; 3]]) -> Self {
        let cells = (((points.len() as f64).sqrt() / 2.0).ceil() as usize).clamp(4, 256);
        let cell_of = |p: &[f64; 3]| Self::cell(cells, DVec3::from_array(*p));
        let (cell_start, cell_vertices) = csr(cells * cells * cells, points.iter().enumerate().map(|(i, p)| (cell_of(p), i as u32)));
        let (vertex_start, vertex_faces) = vertex_faces(points.len(), faces);
        let mut edge_face = HashMap::with_capacity(3 * faces.len());
        for (f, t) in faces.iter().enumerate() {
            for e in 0..3 {
                edge_face.insert((t[e], t[(e + 1) % 3]), f as u32);
            }
        }
        let across = faces
            .iter()
            .flat_map(|t| (0..3).map(move |e| (t[(e + 1) % 3], t[e])))
            .map(|twin| edge_face.get(&twin).copied().unwrap_or(u32::MAX))
            .collect();
        Locator { points, faces, cells, cell_start, cell_vertices, vertex_start, vertex_faces, across }
    }

    /// Walk from face `start` towards `q`: at each face step across an edge that `q` lies
    /// beyond, trying the edges from a pseudo-random one so that no cycle repeats for
    /// ever. `None` if the walk leaves the mesh or takes more steps than there are faces
    /// (possible only on a map with flipped faces).
    fn walk(&self, start: u32, q: DVec3) -> Option<u32> {
        let mut face = start;
        let mut state = q.x.to_bits() ^ q.y.to_bits().rotate_left(21) ^ q.z.to_bits().rotate_left(42) | 1;
        for _ in 0..=self.faces.len() {
            let [a, b, c] = self.faces[face as usize].map(|i| DVec3::from_array(self.points[i as usize]));
            let beyond = [q.dot(a.cross(b)), q.dot(b.cross(c)), q.dot(c.cross(a))];
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let first = (state % 3) as usize;
            match (0..3).map(|i| (first + i) % 3).find(|&e| beyond[e] < 0.0) {
                None => return (q.dot(a + b + c) > 0.0).then_some(face),
                Some(e) => {
                    face = self.across[3 * face as usize + e];
                    if face == u32::MAX {
                        return None;
                    }
                }
            }
        }
        None
    }

    fn cell(cells: usize, p: DVec3) -> usize {
        let c = ((p + 1.0) * 0.5 * cells as f64).floor().clamp(DVec3::ZERO, DVec3::splat(cells as f64 - 1.0));
        (c.x as usize * cells + c.y as usize) * cells + c.z as usize
    }

    fn contains(&self, f: u32, q: DVec3) -> bool {
        let [a, b, c] = self.faces[f as usize].map(|i| DVec3::from_array(self.points[i as usize]));
        let tolerance = -1e-14;
        q.dot(a + b + c) > 0.0 && q.dot(b.cross(c)) >= tolerance && a.dot(q.cross(c)) >= tolerance && a.dot(b.cross(q)) >= tolerance
    }

    /// The face containing direction `q`, or failing that (only on a map with flipped
    /// triangles) a face at the nearest vertex found.
    pub fn locate(&self, q: [f64; 3]) -> u32 {
        let q = DVec3::from_array(q).normalize_or_zero();
        let n = self.cells as i64;
        let centre = Self::cell(self.cells, q);
        let (cx, cy, cz) =
            ((centre / (self.cells * self.cells)) as i64, ((centre / self.cells) % self.cells) as i64, (centre % self.cells) as i64);
        let mut nearest = (f64::INFINITY, 0u32);
        for radius in 1..=n {
            for x in (cx - radius).max(0)..=(cx + radius).min(n - 1) {
                for y in (cy - radius).max(0)..=(cy + radius).min(n - 1) {
                    for z in (cz - radius).max(0)..=(cz + radius).min(n - 1) {
                        let cell = ((x * n + y) * n + z) as usize;
                        for &v in &self.cell_vertices[self.cell_start[cell] as usize..self.cell_start[cell + 1] as usize] {
                            let d = (DVec3::from_array(self.points[v as usize]) - q).length_squared();
                            let around =
                                &self.vertex_faces[self.vertex_start[v as usize] as usize..self.vertex_start[v as usize + 1] as usize];
                            if d < nearest.0 && !around.is_empty() {
                                nearest = (d, around[0]);
                            }
                            if let Some(&f) = around.iter().find(|&&f| self.contains(f, q)) {
                                return f;
                            }
                        }
                    }
                }
            }
            if nearest.0.is_finite() && radius >= 2 {
                break;
            }
        }
        self.walk(nearest.1, q).unwrap_or(nearest.1)
    }

    /// [`Locator::locate`] for every query, in parallel.
    pub fn locate_all(&self, queries: &[[f64; 3]]) -> Vec<u32> {
        queries.par_iter().map(|q| self.locate(*q)).collect()
    }
}

/// Per vertex, the faces around it (CSR: `faces[start[v]..start[v + 1]]`).
pub(crate) fn vertex_faces(n_vertices: usize, faces: &[[u32; 3]]) -> (Vec<u32>, Vec<u32>) {
    csr(n_vertices, faces.iter().enumerate().flat_map(|(f, t)| t.iter().map(move |&v| (v as usize, f as u32))))
}

pub(crate) fn csr(rows: usize, entries: impl Iterator<Item = (usize, u32)> + Clone) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0u32; rows + 1];
    for (r, _) in entries.clone() {
        start[r + 1] += 1;
    }
    for r in 0..rows {
        start[r + 1] += start[r];
    }
    let mut fill = start.clone();
    let mut values = vec![0u32; start[rows] as usize];
    for (r, v) in entries {
        values[fill[r] as usize] = v;
        fill[r] += 1;
    }
    (start, values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sphere::icosphere;

    #[test]
    fn every_face_centre_is_found_in_its_own_face() {
        let mesh = icosphere(3).unwrap();
        let locator = Locator::new(&mesh.vertices, &mesh.faces);
        let centres: Vec<[f64; 3]> = mesh
            .faces
            .iter()
            .map(|f| f.iter().fold(DVec3::ZERO, |s, &i| s + DVec3::from_array(mesh.vertices[i as usize])).normalize().to_array())
            .collect();
        let found = locator.locate_all(&centres);
        assert!(found.iter().enumerate().all(|(f, &g)| f as u32 == g));
    }

    /// A ring of `ring` vertices at 30°N with the cap above it fanned from the ring's
    /// first vertex (as `topology::close` caps a hole) and the rest fanned to the south
    /// pole. The cap's faces are slivers from that vertex across the cap.
    fn fanned_cap(ring: usize) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let lat = 30f64.to_radians();
        let mut points: Vec<[f64; 3]> = (0..ring)
            .map(|i| {
                let phi = std::f64::consts::TAU * i as f64 / ring as f64;
                [lat.cos() * phi.cos(), lat.cos() * phi.sin(), lat.sin()]
            })
            .collect();
        points.push([0.0, 0.0, -1.0]);
        let (n, south) = (ring as u32, ring as u32);
        let mut faces: Vec<[u32; 3]> = (1..n - 1).map(|i| [0, i, i + 1]).collect();
        faces.extend((0..n).map(|i| [south, (i + 1) % n, i]));
        (points, faces)
    }

    #[test]
    fn queries_inside_long_slivers_far_from_their_corners_are_found() {
        let (points, faces) = fanned_cap(2000);
        let locator = Locator::new(&points, &faces);
        // Brute force over every face is the reference. Above 55°N a query is at least 25°
        // from every vertex, and the slivers that contain it reach the ring far from the
        // vertices nearest to it, where the bucket search alone does not look.
        let mut state = 0x2545f4914f6cdd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut checked = 0;
        for _ in 0..2000 {
            let (lat, phi) = ((55.0 + 35.0 * next()).to_radians(), std::f64::consts::TAU * next());
            let q = [lat.cos() * phi.cos(), lat.cos() * phi.sin(), lat.sin()];
            let inside: Vec<u32> = (0..faces.len() as u32).filter(|&f| locator.contains(f, DVec3::from_array(q))).collect();
            if inside.len() != 1 {
                continue; // on an edge: either face is right
            }
            assert_eq!(locator.locate(q), inside[0], "query {q:?}");
            checked += 1;
        }
        assert!(checked > 1900, "{checked}");
    }
}
