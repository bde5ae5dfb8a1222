//! Wavefront OBJ: `v` lines are vertices, `f` lines polygons; everything else (`vt`, `vn`,
//! `o`, `g`, `s`, `usemtl`, `mtllib`, lines, curves) carries nothing a fit uses and is
//! skipped. OBJ has no declared counts, so the file is the mesh it holds.

use super::text::{check_text, integer, show, strip_bom, words, Lines};
use super::{bad, Parsed};
use crate::mesh::{triangulate_grouped, triangulate_inline, Mesh};

/// An OBJ's head holds no header; refuse binary data early. Its mesh takes about twice the
/// file's bytes (a vertex line of ~30 bytes becomes 24, a face line of ~20 bytes 12).
pub(super) fn plan(head: &[u8], size: u64) -> Parsed<u64> {
    check_text(head, "OBJ")?;
    Ok(size.saturating_mul(2))
}

pub(super) fn parse(data: &[u8]) -> Parsed<Mesh> {
    let data = strip_bom(data);
    check_text(data, "OBJ")?;
    let mut vertices: Vec<[f64; 3]> = Vec::new();
    let mut corners: Vec<u32> = Vec::new();
    let mut sizes: Vec<u32> = Vec::new();
    let mut lines = Lines::new(data, 0);
    while let Some((start, line)) = lines.next_line() {
        let mut parts = words(line);
        let Some(keyword) = parts.next() else { continue };
        match keyword {
            b"v" => {
                let mut xyz = [0.0; 3];
                for (axis, value) in xyz.iter_mut().enumerate() {
                    let Some(word) = parts.next() else {
                        return bad(format!(
                            "vertex {} (line {}) has {axis} coordinate(s), not 3; repair the file",
                            vertices.len() + 1,
                            super::text::line_of(data, start)
                        ));
                    };
                    *value = match super::text::float(word) {
                        Some(v) => v,
                        None => {
                            return bad(format!(
                                "vertex {} (line {}) has the coordinate {:?}, not a number; repair the file",
                                vertices.len() + 1,
                                super::text::line_of(data, start),
                                show(word)
                            ))
                        }
                    };
                }
                vertices.push(xyz);
            }
            b"f" => {
                let before = corners.len();
                for corner in parts {
                    corners.push(resolve(corner, vertices.len(), || super::text::line_of(data, start))?);
                }
                let size = corners.len() - before;
                if size < 3 {
                    return bad(format!(
                        "face {} (line {}) has {size} corner(s); a face needs at least 3; repair the file",
                        sizes.len() + 1,
                        super::text::line_of(data, start)
                    ));
                }
                sizes.push(u32::try_from(size).unwrap_or(u32::MAX));
            }
            _ => {}
        }
    }
    check_range(&corners, &sizes, vertices.len())?;
    // trimesh reads a file of quads alone as one array and splits it grouped; any other
    // mix it splits face by face. Follow it, so the face arrays agree.
    let faces = if sizes.iter().all(|&s| s == 4) {
        triangulate_grouped(&corners, &sizes)
    } else {
        let mut faces = Vec::with_capacity(corners.len().saturating_sub(2 * sizes.len()));
        let mut at = 0;
        for &size in &sizes {
            triangulate_inline(&corners[at..at + size as usize], &mut faces);
            at += size as usize;
        }
        faces
    };
    Ok(Mesh { vertices, faces })
}

/// One corner `v`, `v/vt`, `v//vn` or `v/vt/vn` as a 0-based vertex index. Positive indices
/// count from 1 (checked against the vertex count at the end, as they may point forward);
/// negative ones count back from the last vertex read so far.
#[inline]
fn resolve(corner: &[u8], read_so_far: usize, line: impl Fn() -> usize) -> Parsed<u32> {
    let mut fields = corner.split(|&b| b == b'/');
    let first = fields.next().unwrap_or_default();
    let Some(index) = integer(first) else {
        return bad(format!("face corner {:?} on line {} is not a vertex index; repair the file", show(corner), line()));
    };
    for (k, field) in fields.enumerate() {
        if k >= 2 || (!field.is_empty() && integer(field).is_none()) {
            return bad(format!(
                "face corner {:?} on line {} is not of the form v, v/vt, v//vn or v/vt/vn; repair the file",
                show(corner),
                line()
            ));
        }
    }
    match index {
        0 => bad(format!(
            "face corner {:?} on line {} uses index 0, but OBJ indices start at 1 (a 0-based file?); add 1 to every face index, or export the file again",
            show(corner),
            line()
        )),
        i if i > 0 => Ok(u32::try_from(i - 1).unwrap_or(u32::MAX)),
        i => {
            let resolved = read_so_far as i64 + i;
            if resolved < 0 {
                return bad(format!(
                    "face corner {:?} on line {} counts back {} vertices, but only {read_so_far} precede it; repair the file",
                    show(corner),
                    line(),
                    -i
                ));
            }
            Ok(resolved as u32)
        }
    }
}

fn check_range(corners: &[u32], sizes: &[u32], n_vertices: usize) -> Parsed<()> {
    let Some(at) = corners.iter().position(|&c| c as usize >= n_vertices) else { return Ok(()) };
    let mut face = 0;
    let mut end = 0usize;
    for (k, &size) in sizes.iter().enumerate() {
        end += size as usize;
        if at < end {
            face = k;
            break;
        }
    }
    let index = u64::from(corners[at]) + 1;
    let index = if corners[at] == u32::MAX { "beyond 4294967295".to_string() } else { index.to_string() };
    bad(format!(
        "face {} (counting `f` lines from 1) refers to vertex {index}, but the file has only {n_vertices} vertices (valid indices are 1..{n_vertices}); repair or export it again",
        face + 1
    ))
}

pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    use std::io::Write;
    let mut out = Vec::with_capacity(mesh.vertices.len() * 60 + mesh.faces.len() * 24);
    for [x, y, z] in &mesh.vertices {
        writeln!(out, "v {x:?} {y:?} {z:?}").expect("writing to memory");
    }
    for [a, b, c] in &mesh.faces {
        writeln!(out, "f {} {} {}", a + 1, b + 1, c + 1).expect("writing to memory");
    }
    out
}
