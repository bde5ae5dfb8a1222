//! Sampling meshes on the unit sphere: the icosphere and the UV sphere.
//!
//! Both are closed, share their vertices, and wind every face counter-clockwise seen from
//! outside, so the outward normal is `(b − a) × (c − a)`.

use std::collections::HashMap;

use crate::error::{Result, ShrsError};
use crate::memory;

/// The spheres are plain meshes (the name predates [`crate::mesh::Mesh`]).
pub type TriMesh = crate::mesh::Mesh;

/// The largest icosphere level whose indices fit in `u32`.
pub const MAX_ICOSPHERE_SUBDIVISIONS: u32 = 14;

/// Vertex and face counts of an icosphere subdivided `s` times: `10·4^s + 2` and `20·4^s`.
pub fn icosphere_counts(subdivisions: u32) -> (u64, u64) {
    let four_s = 4u64.saturating_pow(subdivisions);
    (10u64.saturating_mul(four_s).saturating_add(2), 20u64.saturating_mul(four_s))
}

/// Bytes an icosphere of level `s` takes, with its build-time edge table.
pub fn icosphere_bytes(subdivisions: u32) -> u64 {
    let (v, f) = icosphere_counts(subdivisions);
    // vertices (24 B) + faces (12 B, twice while subdividing) + midpoint map (~48 B per edge)
    v.saturating_mul(24).saturating_add(f.saturating_mul(24)).saturating_add(f.saturating_mul(72))
}

/// A unit icosphere: a regular icosahedron with every face split into four `subdivisions`
/// times, new vertices pushed onto the sphere.
pub fn icosphere(subdivisions: u32) -> Result<TriMesh> {
    if subdivisions > MAX_ICOSPHERE_SUBDIVISIONS {
        return Err(ShrsError::param(
            "subdivisions",
            format!("{subdivisions} is too high; the largest supported level is {MAX_ICOSPHERE_SUBDIVISIONS}"),
        ));
    }
    memory::check("an icosphere of this level", icosphere_bytes(subdivisions))?;
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let raw = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut vertices: Vec<[f64; 3]> = raw.iter().map(|&v| normalised(v)).collect();
    let mut faces: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let (final_v, final_f) = icosphere_counts(subdivisions);
    vertices.reserve(final_v as usize - vertices.len());
    for _ in 0..subdivisions {
        let mut midpoints: HashMap<(u32, u32), u32> = HashMap::with_capacity(faces.len() * 3 / 2);
        let mut next = Vec::with_capacity(faces.len() * 4);
        let mut midpoint = |a: u32, b: u32, vertices: &mut Vec<[f64; 3]>| -> u32 {
            let key = if a < b { (a, b) } else { (b, a) };
            *midpoints.entry(key).or_insert_with(|| {
                let (p, q) = (vertices[a as usize], vertices[b as usize]);
                vertices.push(normalised([p[0] + q[0], p[1] + q[1], p[2] + q[2]]));
                (vertices.len() - 1) as u32
            })
        };
        for &[a, b, c] in &faces {
            let ab = midpoint(a, b, &mut vertices);
            let bc = midpoint(b, c, &mut vertices);
            let ca = midpoint(c, a, &mut vertices);
            next.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        faces = next;
    }
    debug_assert_eq!(vertices.len() as u64, final_v);
    debug_assert_eq!(faces.len() as u64, final_f);
    Ok(TriMesh { vertices, faces })
}

/// A unit UV sphere with `n_lat` rings of latitude between the poles and `n_lon` points
/// per ring: `n_lat·n_lon + 2` vertices and `2·n_lon·n_lat` faces.
///
/// Rings sit at `θ_i = π·i/(n_lat + 1)`, so no triangle is degenerate: the poles are single
/// vertices joined to the first and last ring by fans.
pub fn uv_sphere(n_lat: usize, n_lon: usize) -> Result<TriMesh> {
    if n_lat < 1 {
        return Err(ShrsError::param("n_lat", format!("{n_lat}: need at least 1 ring")));
    }
    if n_lon < 3 {
        return Err(ShrsError::param("n_lon", format!("{n_lon}: need at least 3 points per ring")));
    }
    let n_vertices = (n_lat as u128) * (n_lon as u128) + 2;
    if n_vertices > u32::MAX as u128 {
        return Err(ShrsError::param("n_lat × n_lon", format!("{n_vertices} vertices do not fit 32-bit indices")));
    }
    memory::check("a UV sphere of this size", u64::try_from(n_vertices * 24 + n_vertices * 24).unwrap_or(u64::MAX))?;
    let mut vertices = Vec::with_capacity(n_vertices as usize);
    vertices.push([0.0, 0.0, 1.0]);
    for i in 1..=n_lat {
        let theta = std::f64::consts::PI * i as f64 / (n_lat + 1) as f64;
        let (st, ct) = theta.sin_cos();
        for j in 0..n_lon {
            let phi = 2.0 * std::f64::consts::PI * j as f64 / n_lon as f64;
            let (sp, cp) = phi.sin_cos();
            vertices.push([st * cp, st * sp, ct]);
        }
    }
    vertices.push([0.0, 0.0, -1.0]);
    let south = (vertices.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + i * n_lon + (j % n_lon)) as u32;
    let mut faces = Vec::with_capacity(2 * n_lon * n_lat);
    for j in 0..n_lon {
        faces.push([0, ring(0, j), ring(0, j + 1)]);
    }
    for i in 0..n_lat - 1 {
        for j in 0..n_lon {
            let (a, b, c, d) = (ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1));
            faces.push([a, c, d]);
            faces.push([a, d, b]);
        }
    }
    for j in 0..n_lon {
        faces.push([south, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)]);
    }
    Ok(TriMesh { vertices, faces })
}

fn normalised(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn check_closed_outward(mesh: &TriMesh) {
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for f in &mesh.faces {
            let p: Vec<DVec3> = f.iter().map(|&i| DVec3::from_array(mesh.vertices[i as usize])).collect();
            let normal = (p[1] - p[0]).cross(p[2] - p[0]);
            assert!(normal.length() > 0.0, "degenerate face {f:?}");
            assert!(normal.dot(p[0] + p[1] + p[2]) > 0.0, "inward face {f:?}");
            for k in 0..3 {
                *edges.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(a, b), &count) in &edges {
            assert_eq!(count, 1);
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge {a}-{b} has no twin");
        }
        let euler = mesh.vertices.len() as i64 - edges.len() as i64 / 2 + mesh.faces.len() as i64;
        assert_eq!(euler, 2);
    }

    #[test]
    fn icosphere_counts_and_orientation() {
        for s in 0..5 {
            let mesh = icosphere(s).unwrap();
            let (v, f) = icosphere_counts(s);
            assert_eq!(mesh.vertices.len() as u64, v);
            assert_eq!(mesh.faces.len() as u64, f);
            check_closed_outward(&mesh);
        }
    }

    #[test]
    fn uv_sphere_counts_and_orientation() {
        for &(a, b) in &[(1, 3), (2, 5), (10, 20), (31, 64)] {
            let mesh = uv_sphere(a, b).unwrap();
            assert_eq!(mesh.vertices.len(), a * b + 2);
            assert_eq!(mesh.faces.len(), 2 * a * b);
            check_closed_outward(&mesh);
        }
        assert!(uv_sphere(0, 10).is_err());
        assert!(uv_sphere(3, 2).is_err());
    }
}
