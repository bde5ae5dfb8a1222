//! Which triangle of a spherical mesh contains each of many query directions.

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
}

impl<'a> Locator<'a> {
    /// Index `points` (unit vectors) and the `faces` around each.
    pub fn new(points: &'a [[f64; 3]], faces: &'a [[u32; 3]]) -> Self {
        let cells = (((points.len() as f64).sqrt() / 2.0).ceil() as usize).clamp(4, 256);
        let cell_of = |p: &[f64; 3]| Self::cell(cells, DVec3::from_array(*p));
        let (cell_start, cell_vertices) = csr(cells * cells * cells, points.iter().enumerate().map(|(i, p)| (cell_of(p), i as u32)));
        let (vertex_start, vertex_faces) = vertex_faces(points.len(), faces);
        Locator { points, faces, cells, cell_start, cell_vertices, vertex_start, vertex_faces }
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
        nearest.1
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
}
