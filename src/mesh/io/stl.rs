//! Stereolithography, binary and ASCII. STL stores each triangle's three corners, not shared
//! vertices, so a mesh read from it has three vertices per face in file order (as trimesh
//! gives with `process=False`); merge them to weld the surface.

use super::text::{check_text, show, strip_bom, Words};
use super::{bad, mesh_bytes, Parsed};
use crate::mesh::Mesh;

/// Binary when the size matches the triangle count in bytes 80..84 exactly (many binary
/// files also start with "solid", so the word alone decides nothing).
fn binary_count(data_size: u64, head: &[u8]) -> Option<u64> {
    let count = u32::from_le_bytes(head.get(80..84)?.try_into().ok()?) as u64;
    (data_size == 84 + 50 * count).then_some(count)
}

fn is_ascii(head: &[u8]) -> bool {
    let head = strip_bom(head);
    let start = head.iter().position(|b| !b.is_ascii_whitespace()).unwrap_or(head.len());
    head[start..].len() >= 5 && head[start..start + 5].eq_ignore_ascii_case(b"solid")
}

fn neither(head: &[u8], size: u64) -> String {
    match head.get(80..84) {
        Some(bytes) => {
            let count = u32::from_le_bytes(bytes.try_into().expect("4 bytes"));
            format!(
                "is neither an ASCII STL file (it does not start with \"solid\") nor a binary one (its header declares {count} triangles, which take {} bytes, but the file has {size}); it is truncated or not an STL file",
                84 + 50 * count as u64
            )
        }
        None => format!(
            "is too short ({size} bytes) for a binary STL file and does not start with \"solid\"; it is truncated or not an STL file"
        ),
    }
}

pub(super) fn plan(head: &[u8], size: u64) -> Parsed<u64> {
    if let Some(count) = binary_count(size, head) {
        return Ok(mesh_bytes(3 * count, count));
    }
    if is_ascii(head) {
        check_text(head, "ASCII STL")?;
        // A facet takes at least ~100 bytes of text for its 3 vertices (72 B) and face.
        return Ok(size);
    }
    bad(neither(head, size))
}

pub(super) fn parse(data: &[u8]) -> Parsed<Mesh> {
    if let Some(count) = binary_count(data.len() as u64, data) {
        let count = count as usize;
        let mut vertices = Vec::with_capacity(3 * count);
        for record in data[84..].chunks_exact(50) {
            for corner in 0..3 {
                let at = 12 + 12 * corner;
                let c = |k: usize| f32::from_le_bytes(record[at + 4 * k..at + 4 * k + 4].try_into().expect("4 bytes")) as f64;
                vertices.push([c(0), c(1), c(2)]);
            }
        }
        return Ok(Mesh { vertices, faces: corner_faces(count) });
    }
    if !is_ascii(data) {
        return bad(neither(data, data.len() as u64));
    }
    let data = strip_bom(data);
    check_text(data, "ASCII STL")?;
    ascii(data)
}

fn corner_faces(count: usize) -> Vec<[u32; 3]> {
    (0..count as u32).map(|f| [3 * f, 3 * f + 1, 3 * f + 2]).collect()
}

fn ascii(data: &[u8]) -> Parsed<Mesh> {
    let mut words = Words::new(data, 0, false);
    let mut vertices: Vec<[f64; 3]> = Vec::new();
    let skip_line = |words: &mut Words| {
        while words.at < words.data.len() && words.data[words.at] != b'\n' {
            words.at += 1;
        }
    };
    let expect = |words: &mut Words, keyword: &[u8], facets: usize| -> Parsed<()> {
        match words.next_word() {
            Some(w) if w.eq_ignore_ascii_case(keyword) => Ok(()),
            Some(w) => {
                bad(format!("facet {facets} (line {}) has {:?} where {:?} belongs; repair the file", words.line(), show(w), show(keyword)))
            }
            None => bad(format!("ends inside facet {facets} (after {facets} complete facets); it is truncated: export it again")),
        }
    };
    let mut solids = 0;
    loop {
        let facets = vertices.len() / 3;
        let Some(word) = words.next_word() else { break };
        let lower = word.to_ascii_lowercase();
        match lower.as_slice() {
            b"solid" | b"endsolid" => {
                solids += usize::from(lower == b"solid");
                skip_line(&mut words);
            }
            b"facet" => {
                expect(&mut words, b"normal", facets)?;
                for _ in 0..3 {
                    words.float(|| format!("the normal of facet {facets}"))?;
                }
                expect(&mut words, b"outer", facets)?;
                expect(&mut words, b"loop", facets)?;
                for _ in 0..3 {
                    expect(&mut words, b"vertex", facets)?;
                    let mut xyz = [0.0; 3];
                    for c in &mut xyz {
                        let Some(value) = words.float(|| format!("a vertex coordinate of facet {facets}"))? else {
                            return bad(format!(
                                "ends inside facet {facets} (after {facets} complete facets); it is truncated: export it again"
                            ));
                        };
                        *c = value;
                    }
                    vertices.push(xyz);
                }
                expect(&mut words, b"endloop", facets)?;
                expect(&mut words, b"endfacet", facets)?;
            }
            _ => {
                return bad(format!(
                    "has {:?} on line {} where a facet belongs; it is corrupt or not an ASCII STL file",
                    show(word),
                    words.line()
                ))
            }
        }
    }
    if solids == 0 {
        return bad("holds no solid; it is not an ASCII STL file");
    }
    let faces = corner_faces(vertices.len() / 3);
    Ok(Mesh { vertices, faces })
}

pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    let mut out = Vec::with_capacity(84 + 50 * mesh.faces.len());
    let mut header = [b' '; 80];
    header[..21].copy_from_slice(b"binary STL from shrs ");
    out.extend_from_slice(&header);
    out.extend_from_slice(&(mesh.faces.len() as u32).to_le_bytes());
    for face in &mesh.faces {
        let [a, b, c] = face.map(|i| glam::DVec3::from_array(mesh.vertices[i as usize]));
        let normal = (b - a).cross(c - a).normalize_or_zero();
        for v in [normal, a, b, c] {
            for x in v.to_array() {
                out.extend_from_slice(&(x as f32).to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    out
}
