//! Triangle meshes: the [`Mesh`] type and its file formats ([`io`]).
//!
//! ```
//! use shrs::mesh::{self, Mesh};
//!
//! // A tetrahedron, written as a binary PLY and read back bit for bit.
//! let tetra = Mesh::new(
//!     vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
//!     vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
//! )?;
//! let path = std::env::temp_dir().join(format!("shrs-doc-{}.ply", std::process::id()));
//! mesh::io::write(&tetra, &path)?;
//! assert_eq!(mesh::io::read(&path)?, tetra);
//! # std::fs::remove_file(&path).ok();
//! # Ok::<(), shrs::ShrsError>(())
//! ```

pub mod io;

use crate::error::Result;
use crate::geometry;

/// A triangle mesh: vertex positions and faces as index triples into them.
///
/// A mesh with no faces is a point set. [`Mesh::new`] checks what the fit relies on: at
/// least one vertex, finite coordinates, and face indices in range.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Faces, as indices into `vertices`; counter-clockwise seen from outside where the
    /// mesh has an outside.
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// A mesh from its parts, checked: at least one vertex, every coordinate finite,
    /// every face index below the vertex count.
    pub fn new(vertices: Vec<[f64; 3]>, faces: Vec<[u32; 3]>) -> Result<Mesh> {
        let mesh = Mesh { vertices, faces };
        mesh.validate()?;
        Ok(mesh)
    }

    /// The checks of [`Mesh::new`], for a mesh built field by field.
    pub fn validate(&self) -> Result<()> {
        geometry::validate_points(&self.vertices, "mesh")?;
        geometry::check_faces(&self.faces, self.vertices.len())
    }
}

/// Split polygons into triangles in the order trimesh does, so a file gives the same face
/// array through either reader: first every triangle, then the first half `(a, b, c)` of
/// every quad, then every quad's second half `(c, d, a)`, then each larger polygon as a fan
/// `(p0, pi, pi+1)`, all in file order.
///
/// `corners` holds the polygons' indices back to back, `sizes` how many each has (>= 3).
pub(crate) fn triangulate_grouped(corners: &[u32], sizes: &[u32]) -> Vec<[u32; 3]> {
    if sizes.iter().all(|&s| s == 3) {
        return corners.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    }
    let total: usize = sizes.iter().map(|&s| s as usize - 2).sum();
    let mut triangles = Vec::with_capacity(total);
    let polygons = || {
        sizes.iter().scan(0usize, |start, &size| {
            let polygon = &corners[*start..*start + size as usize];
            *start += size as usize;
            Some(polygon)
        })
    };
    triangles.extend(polygons().filter(|p| p.len() == 3).map(|p| [p[0], p[1], p[2]]));
    triangles.extend(polygons().filter(|p| p.len() == 4).map(|p| [p[0], p[1], p[2]]));
    triangles.extend(polygons().filter(|p| p.len() == 4).map(|p| [p[2], p[3], p[0]]));
    for p in polygons().filter(|p| p.len() > 4) {
        triangles.extend((1..p.len() - 1).map(|i| [p[0], p[i], p[i + 1]]));
    }
    triangles
}

/// Split one polygon into triangles where it stands, as trimesh's OBJ reader does for a
/// file whose faces are not all of one size: a quad as `(a, b, c), (c, d, a)`, a larger
/// polygon as the fan `(p0, pi, pi+1)`.
pub(crate) fn triangulate_inline(polygon: &[u32], out: &mut Vec<[u32; 3]>) {
    match polygon.len() {
        3 => out.push([polygon[0], polygon[1], polygon[2]]),
        4 => out.extend([[polygon[0], polygon[1], polygon[2]], [polygon[2], polygon[3], polygon[0]]]),
        n => out.extend((1..n - 1).map(|i| [polygon[0], polygon[i], polygon[i + 1]])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygons_split_in_trimesh_order() {
        // a triangle, a quad, a pentagon, a quad
        let corners = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15];
        let sizes = [3, 4, 5, 4];
        let expected = vec![[0, 1, 2], [3, 4, 5], [12, 13, 14], [5, 6, 3], [14, 15, 12], [7, 8, 9], [7, 9, 10], [7, 10, 11]];
        assert_eq!(triangulate_grouped(&corners, &sizes), expected);
        let mut inline = Vec::new();
        triangulate_inline(&[3, 4, 5, 6], &mut inline);
        triangulate_inline(&[7, 8, 9, 10, 11], &mut inline);
        assert_eq!(inline, vec![[3, 4, 5], [5, 6, 3], [7, 8, 9], [7, 9, 10], [7, 10, 11]]);
    }

    #[test]
    fn new_checks_what_a_fit_relies_on() {
        assert!(Mesh::new(vec![], vec![]).is_err());
        assert!(Mesh::new(vec![[0.0, f64::NAN, 0.0]], vec![]).is_err());
        let error = Mesh::new(vec![[0.0; 3]; 3], vec![[0, 1, 3]]).unwrap_err();
        assert!(error.to_string().contains("valid indices are 0..2"), "{error}");
        assert_eq!(Mesh::new(vec![[0.0; 3]; 3], vec![[0, 1, 2]]).unwrap().faces.len(), 1);
    }
}
