//! Object File Format: a keyword (`OFF`, `COFF`, `NOFF`, ...), a counts line `V F E`, then
//! one vertex per line (extra columns such as colours are skipped) and one polygon per
//! line as `n i1 ... in` (0-based indices, an optional colour after them).

use super::text::{check_text, count, float, integer, line_of, show, strip_bom, words, Lines};
use super::{bad, mesh_bytes, Parsed};
use crate::mesh::{triangulate_grouped, Mesh};

/// Where the counts line ends, and the vertex and face counts it declares.
struct Header {
    body: usize,
    vertices: u64,
    faces: u64,
}

/// Parse the keyword and counts. `Ok(None)` when `data` ends first but is only the head of
/// a larger file.
fn header(data: &[u8], complete: bool) -> Parsed<Option<Header>> {
    let mut lines = Lines::new(data, 0);
    let mut keyword_seen = false;
    while let Some((start, line)) = lines.next_line() {
        let mut parts: Vec<&[u8]> = words(line).collect();
        if parts.is_empty() {
            continue;
        }
        if !keyword_seen {
            let keyword = parts[0].to_ascii_uppercase();
            if !keyword.ends_with(b"OFF") {
                return bad(format!(
                    "does not start with the OFF keyword (it starts with {:?}), so it is not an OFF file; check its type",
                    show(parts[0])
                ));
            }
            // "nOFF" and "4OFF" give the dimension (or a fourth coordinate); "NOFF" has normals.
            if parts[0].iter().any(|b| b.is_ascii_digit() || *b == b'n') {
                return bad(format!("is a {} file (a dimension other than 3); shrs reads 3-D OFF files only", show(parts[0])));
            }
            if parts.get(1).is_some_and(|w| w.eq_ignore_ascii_case(b"BINARY")) {
                return bad("is a binary OFF file; shrs reads text OFF files: export it again as text OFF, or as PLY");
            }
            keyword_seen = true;
            parts.remove(0);
            if parts.is_empty() {
                continue;
            }
        }
        let line_number = line_of(data, start);
        let counts: Option<Vec<u64>> = parts.iter().take(3).map(|w| count(w)).collect();
        return match counts {
            Some(c) if c.len() >= 2 => Ok(Some(Header { body: lines_end(data, start), vertices: c[0], faces: c[1] })),
            _ => bad(format!(
                "its counts line (line {line_number}) is {:?}; it must hold the vertex, face and edge counts as non-negative integers, e.g. \"8 12 0\"; repair the header",
                show(line)
            )),
        };
    }
    if !complete {
        return Ok(None);
    }
    if keyword_seen {
        bad("ends before its counts line; it is truncated or not an OFF file")
    } else {
        bad("is empty, so it holds no mesh (no OFF keyword)")
    }
}

/// The offset just past the line starting at `start`.
fn lines_end(data: &[u8], start: usize) -> usize {
    data[start..].iter().position(|&b| b == b'\n').map_or(data.len(), |p| start + p + 1)
}

/// Check the keyword and counts in the head, and that the counts can fit in `size` bytes:
/// every vertex line takes at least 6 bytes ("0 0 0\n"), every face at least 8.
pub(super) fn plan(head: &[u8], size: u64, complete: bool) -> Parsed<u64> {
    let head = strip_bom(head);
    check_text(head, "OFF")?;
    let Some(h) = header(head, complete)? else { return Ok(size.saturating_mul(2)) };
    let least = h.vertices.saturating_mul(6).saturating_add(h.faces.saturating_mul(8));
    let body = size.saturating_sub(h.body as u64) + 1;
    if least > body {
        if complete {
            // The parser counts what the file holds, without allocating the counts.
            return Ok(0);
        }
        return bad(format!(
            "the header declares {} vertices and {} faces, which take at least {least} bytes, but only {body} bytes follow the header; the counts are wrong or the file is truncated: export it again",
            h.vertices, h.faces
        ));
    }
    Ok(mesh_bytes(h.vertices, h.faces))
}

fn counts_mismatch(h: &Header, vertices: usize, faces: usize) -> String {
    format!(
        "the header declares {} vertices and {} faces, but the file holds {vertices} vertices and {faces} faces; it is truncated or corrupt: export it again",
        h.vertices, h.faces
    )
}

pub(super) fn parse(data: &[u8]) -> Parsed<Mesh> {
    let data = strip_bom(data);
    check_text(data, "OFF")?;
    let h = header(data, true)?.expect("a complete file has a header or an error");
    let least = h.vertices.saturating_mul(6).saturating_add(h.faces.saturating_mul(8));
    let body = (data.len() - h.body) as u64 + 1;
    if least > body {
        // Not allocating what the counts ask: they cannot be right.
        let mut held = (0, 0);
        let mut lines = Lines::new(data, h.body);
        while let Some((_, line)) = lines.next_line() {
            if words(line).next().is_some() {
                if (held.0 as u64) < h.vertices {
                    held.0 += 1
                } else {
                    held.1 += 1
                }
            }
        }
        return bad(counts_mismatch(&h, held.0, held.1));
    }
    let (nv, nf) = (h.vertices as usize, h.faces as usize);
    let mut vertices = Vec::with_capacity(nv);
    let mut lines = Lines::new(data, h.body);
    while vertices.len() < nv {
        let Some((start, line)) = lines.next_line() else { return bad(counts_mismatch(&h, vertices.len(), 0)) };
        let mut parts = words(line);
        let mut xyz = [0.0; 3];
        let mut got = 0;
        for (axis, word) in parts.by_ref().take(3).enumerate() {
            xyz[axis] = float(word).ok_or(()).or_else(|_| {
                bad(format!(
                    "vertex {} (line {}) has the coordinate {:?}, not a number; repair the file",
                    vertices.len(),
                    line_of(data, start),
                    show(word)
                ))
            })?;
            got = axis + 1;
        }
        match got {
            0 => continue,
            3 => vertices.push(xyz),
            _ => {
                return bad(format!(
                    "vertex {} (line {}) has {got} coordinate(s), not 3; repair the file",
                    vertices.len(),
                    line_of(data, start)
                ))
            }
        }
    }
    let mut corners: Vec<u32> = Vec::with_capacity(nf * 3);
    let mut sizes: Vec<u32> = Vec::with_capacity(nf);
    while sizes.len() < nf {
        let Some((start, line)) = lines.next_line() else { return bad(counts_mismatch(&h, nv, sizes.len())) };
        let mut parts = words(line);
        let Some(first) = parts.next() else { continue };
        let face = sizes.len();
        let where_ = || format!("face {face} (line {})", line_of(data, start));
        let size = match integer(first) {
            Some(n) if n >= 3 => n as usize,
            Some(n) => return bad(format!("{} has {n} corner(s); a face needs at least 3; repair the file", where_())),
            None => return bad(format!("{} starts with {:?}, not a corner count; repair the file", where_(), show(first))),
        };
        for _ in 0..size {
            let Some(word) = parts.next() else {
                return bad(format!("{} declares {size} corners but lists fewer; repair the file", where_()));
            };
            match integer(word) {
                Some(i) if i >= 0 && (i as u64) < nv as u64 => corners.push(i as u32),
                Some(i) => {
                    return bad(format!(
                        "{} refers to vertex {i}, but the file has only {nv} vertices ({}); repair or export it again",
                        where_(),
                        crate::error::valid_indices(nv)
                    ))
                }
                None => return bad(format!("{} has the index {:?}, not an integer; repair the file", where_(), show(word))),
            }
        }
        sizes.push(size as u32);
    }
    let faces = triangulate_grouped(&corners, &sizes);
    let mut extra = 0;
    let mut first_extra = 0;
    while let Some((start, line)) = lines.next_line() {
        if words(line).next().is_some() {
            if extra == 0 {
                first_extra = line_of(data, start);
            }
            extra += 1;
        }
    }
    if extra > 0 {
        return bad(format!(
            "the header declares {} vertices and {} faces, but the file holds {nv} vertices and {} faces ({extra} line(s) from line {first_extra} on follow the declared faces); the header's counts are wrong: export it again",
            h.vertices,
            h.faces,
            nf + extra
        ));
    }
    Ok(Mesh { vertices, faces })
}

pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    use std::io::Write;
    let mut out = Vec::with_capacity(mesh.vertices.len() * 60 + mesh.faces.len() * 24);
    writeln!(out, "OFF\n{} {} 0", mesh.vertices.len(), mesh.faces.len()).expect("writing to memory");
    for [x, y, z] in &mesh.vertices {
        writeln!(out, "{x:?} {y:?} {z:?}").expect("writing to memory");
    }
    for [a, b, c] in &mesh.faces {
        writeln!(out, "3 {a} {b} {c}").expect("writing to memory");
    }
    out
}
