//! Polygon File Format, ASCII and binary (little- and big-endian).
//!
//! The `vertex` element's `x`, `y`, `z` are the positions; the `face` element's list
//! (`vertex_indices` or `vertex_index`) holds polygons; a `tristrips` element holds
//! triangle strips, `-1` restarting a strip. Other elements and properties (normals,
//! colours, edges, materials) are read past and dropped. Every declared element must be
//! there in full, and nothing may follow them.

use super::text::{check_text, count, float, integer, line_of, show, strip_bom, words, Words};
use super::{bad, mesh_bytes, Parsed};
use crate::mesh::{triangulate_grouped, Mesh};

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &[u8]) -> Option<Scalar> {
        Some(match name {
            b"char" | b"int8" => Scalar::I8,
            b"uchar" | b"uint8" => Scalar::U8,
            b"short" | b"int16" => Scalar::I16,
            b"ushort" | b"uint16" => Scalar::U16,
            b"int" | b"int32" => Scalar::I32,
            b"uint" | b"uint32" => Scalar::U32,
            b"float" | b"float32" => Scalar::F32,
            b"double" | b"float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Scalar(Scalar),
    List(Scalar, Scalar),
}

#[derive(Debug)]
struct Property {
    name: Vec<u8>,
    kind: Kind,
}

#[derive(Debug)]
struct Element {
    name: Vec<u8>,
    count: u64,
    properties: Vec<Property>,
}

impl Element {
    /// The bytes one instance takes at least (binary), or words (ASCII) with `words`.
    fn least(&self, binary: bool) -> u64 {
        let polygon = self.name == b"face";
        self.properties
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) => {
                    if binary {
                        s.size() as u64
                    } else {
                        2
                    }
                }
                Kind::List(c, i) => {
                    let items = if polygon { 3 } else { 0 };
                    if binary {
                        (c.size() + items * i.size()) as u64
                    } else {
                        2 * (1 + items as u64)
                    }
                }
            })
            .sum()
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Little,
    Big,
}

#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    body: usize,
}

impl Header {
    fn count(&self, name: &[u8]) -> u64 {
        self.elements.iter().filter(|e| e.name == name).map(|e| e.count).sum()
    }

    fn declared(&self) -> String {
        format!("the header declares {} vertices and {} faces", self.count(b"vertex"), self.count(b"face"))
    }
}

/// Parse the header; `Ok(None)` when `data` is the head of a larger file and ends first.
fn header(data: &[u8], complete: bool) -> Parsed<Option<Header>> {
    if !data.starts_with(b"ply") || !matches!(data.get(3), Some(b'\n' | b'\r')) {
        return bad(format!(
            "does not start with the line \"ply\" (it starts with {:?}), so it is not a PLY file; check its type",
            show(&data[..data.len().min(16)])
        ));
    }
    let mut at = 0;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some(end) = data[at..].iter().position(|&b| b == b'\n').map(|p| at + p) else {
            if !complete {
                return if data.len() >= super::HEAD {
                    bad("its header does not end within its first MiB (no end_header line); it is corrupt or not a PLY file")
                } else {
                    Ok(None)
                };
            }
            return bad("its header has no end_header line; it is truncated or not a PLY file");
        };
        let line = &data[at..end];
        let number = line_of(data, at);
        at = end + 1;
        let parts: Vec<&[u8]> = words(line).collect();
        match parts.first().copied() {
            None => continue,
            Some(b"ply") if number == 1 => continue,
            Some(b"comment" | b"obj_info") => continue,
            Some(b"format") => {
                encoding = Some(match parts.get(1).copied() {
                    Some(b"ascii") => Encoding::Ascii,
                    Some(b"binary_little_endian") => Encoding::Little,
                    Some(b"binary_big_endian") => Encoding::Big,
                    _ => {
                        return bad(format!(
                            "its format line (line {number}) is {:?}; it must be ascii, binary_little_endian or binary_big_endian",
                            show(line)
                        ))
                    }
                });
            }
            Some(b"element") => {
                let (Some(name), Some(n)) = (parts.get(1), parts.get(2).and_then(|w| count(w))) else {
                    return bad(format!(
                        "its element line (line {number}) is {:?}; it must be \"element NAME COUNT\" with a non-negative integer count; repair the header",
                        show(line)
                    ));
                };
                elements.push(Element { name: name.to_vec(), count: n, properties: Vec::new() });
            }
            Some(b"property") => {
                let Some(element) = elements.last_mut() else {
                    return bad(format!("its header has a property before any element (line {number}); repair the header"));
                };
                let kind = match (parts.get(1).copied(), parts.len()) {
                    (Some(b"list"), 5) => Scalar::from_name(parts[2]).zip(Scalar::from_name(parts[3])).map(|(c, i)| Kind::List(c, i)),
                    (Some(t), 3) => Scalar::from_name(t).map(Kind::Scalar),
                    _ => None,
                };
                let Some(kind) = kind else {
                    return bad(format!(
                        "its property line (line {number}) is {:?}, which is not a PLY property; repair the header",
                        show(line)
                    ));
                };
                if let Kind::List(c, _) = kind {
                    if c.is_float() {
                        return bad(format!("its list property on line {number} has a floating-point count type; repair the header"));
                    }
                }
                element.properties.push(Property { name: parts[parts.len() - 1].to_vec(), kind });
            }
            Some(b"end_header") => break,
            Some(other) => return bad(format!("its header has the unknown line {:?} (line {number}); repair the header", show(other))),
        }
    }
    let Some(encoding) = encoding else { return bad("its header has no format line; repair the header") };
    Ok(Some(Header { encoding, elements, body: at }))
}

/// Check the header in the head, and that the declared elements can fit in `size` bytes.
pub(super) fn plan(head: &[u8], size: u64, complete: bool) -> Parsed<u64> {
    let head = strip_bom(head);
    let Some(h) = header(head, complete)? else { return Ok(size.saturating_mul(2)) };
    if let Err(fault) = check_fits(&h, size.saturating_sub(h.body as u64)) {
        // A file read whole is parsed without trusting its counts, and the parser says
        // exactly what it holds; a larger one is refused before it is read.
        return if complete { Ok(0) } else { Err(fault) };
    }
    let strips = if h.count(b"tristrips") > 0 { size } else { 0 };
    Ok(mesh_bytes(h.count(b"vertex"), h.count(b"face").saturating_add(strips)))
}

fn check_fits(h: &Header, body: u64) -> Parsed<()> {
    let binary = h.encoding != Encoding::Ascii;
    let least = h.elements.iter().fold(0u64, |sum, e| sum.saturating_add(e.count.saturating_mul(e.least(binary))));
    if least > body + u64::from(!binary) {
        return bad(format!(
            "{}, which take at least {least} bytes, but only {body} bytes follow the header; the counts are wrong or the file is truncated: export it again",
            h.declared()
        ));
    }
    Ok(())
}

/// Which of an element's properties shrs uses.
enum Role {
    Skip,
    Coordinate(usize),
    Polygon,
    Strip,
}

fn roles(element: &Element) -> Parsed<Vec<Role>> {
    let name = element.name.as_slice();
    let mut roles: Vec<Role> = element.properties.iter().map(|_| Role::Skip).collect();
    if element.count == 0 {
        return Ok(roles);
    }
    match name {
        b"vertex" => {
            for (axis, coordinate) in [b"x", b"y", b"z"].iter().enumerate() {
                let Some(k) = element.properties.iter().position(|p| p.name == *coordinate) else {
                    return bad(format!("its vertex element has no {} property; a vertex needs x, y and z", show(*coordinate)));
                };
                if !matches!(element.properties[k].kind, Kind::Scalar(_)) {
                    return bad(format!("its vertex property {} is a list, not a number; repair the header", show(*coordinate)));
                }
                roles[k] = Role::Coordinate(axis);
            }
        }
        b"face" | b"tristrips" => {
            let list = element
                .properties
                .iter()
                .position(|p| p.name == b"vertex_indices")
                .or_else(|| element.properties.iter().position(|p| p.name == b"vertex_index"));
            let Some(k) = list.filter(|&k| matches!(element.properties[k].kind, Kind::List(..))) else {
                return bad(format!("its {} element has no vertex_indices list; repair the header", show(name)));
            };
            roles[k] = if name == b"face" { Role::Polygon } else { Role::Strip };
        }
        _ => {}
    }
    Ok(roles)
}

/// What the body holds so far, for messages about a file that ends early.
#[derive(Default)]
struct Read {
    vertices: Vec<[f64; 3]>,
    corners: Vec<u32>,
    sizes: Vec<u32>,
    strips: Vec<[u32; 3]>,
}

impl Read {
    fn held(&self, h: &Header) -> String {
        format!(
            "{}, but the file holds {} vertices and {} faces; it is truncated or corrupt: export it again",
            h.declared(),
            self.vertices.len(),
            self.sizes.len()
        )
    }

    /// Add one polygon, checking its size and indices.
    fn polygon(&mut self, indices: &[i64], n_vertices: u64) -> Parsed<()> {
        let face = self.sizes.len();
        if indices.len() < 3 {
            return bad(format!("face {face} has {} corner(s); a face needs at least 3; repair the file", indices.len()));
        }
        for &i in indices {
            self.corners.push(index(i, n_vertices, || format!("face {face}"))?);
        }
        self.sizes.push(indices.len() as u32);
        Ok(())
    }

    /// Add one triangle strip: `-1` restarts it, every other triangle is flipped so all
    /// keep the strip's winding, and degenerate triangles (two equal corners, which
    /// strips use to join runs) are dropped.
    fn strip(&mut self, indices: &[i64], n_vertices: u64, number: usize) -> Parsed<()> {
        for run in indices.split(|&i| i == -1) {
            let run: Vec<u32> = run.iter().map(|&i| index(i, n_vertices, || format!("triangle strip {number}"))).collect::<Parsed<_>>()?;
            for (k, w) in run.windows(3).enumerate() {
                let t = if k % 2 == 0 { [w[0], w[1], w[2]] } else { [w[1], w[0], w[2]] };
                if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                    self.strips.push(t);
                }
            }
        }
        Ok(())
    }
}

#[inline]
fn index(i: i64, n_vertices: u64, what: impl Fn() -> String) -> Parsed<u32> {
    if i < 0 || i as u64 >= n_vertices {
        return bad(format!(
            "{} refers to vertex {i}, but the file has only {n_vertices} vertices ({}); repair or export it again",
            what(),
            crate::error::valid_indices(n_vertices as usize)
        ));
    }
    Ok(i as u32)
}

pub(super) fn parse(data: &[u8]) -> Parsed<Mesh> {
    let data = strip_bom(data);
    let h = header(data, true)?.expect("a complete file has a header or an error");
    let n_vertices = h.count(b"vertex");
    let mut read = Read::default();
    // Reserve what the header declares only when the file can hold it: counts that
    // cannot be right are not allocated, and parsing then says what the file holds.
    if check_fits(&h, (data.len() - h.body) as u64).is_ok() {
        read.vertices.reserve_exact(n_vertices as usize);
        read.sizes.reserve_exact(h.count(b"face") as usize);
        read.corners.reserve(3 * h.count(b"face") as usize);
    }
    if h.encoding == Encoding::Ascii {
        check_text(&data[h.body..], "ASCII PLY")?;
        ascii(data, &h, &mut read, n_vertices)?;
    } else {
        binary(data, &h, &mut read, n_vertices)?;
    }
    let mut faces = triangulate_grouped(&read.corners, &read.sizes);
    faces.append(&mut read.strips);
    Ok(Mesh { vertices: read.vertices, faces })
}

fn ascii(data: &[u8], h: &Header, read: &mut Read, n_vertices: u64) -> Parsed<()> {
    let mut words = Words::new(data, h.body, false);
    let mut list: Vec<i64> = Vec::new();
    let mut strips = 0;
    for element in &h.elements {
        let roles = roles(element)?;
        for _ in 0..element.count {
            let mut xyz = [0.0; 3];
            for (property, role) in element.properties.iter().zip(&roles) {
                let what = || format!("a {} value of element {}", show(&property.name), show(&element.name));
                match property.kind {
                    Kind::Scalar(s) => {
                        let Some(word) = words.next_word() else { return bad(read.held(h)) };
                        let value = if s.is_float() { float(word) } else { integer(word).map(|i| i as f64) };
                        let Some(value) = value else {
                            return bad(format!("{} on line {} is {:?}, not a number; repair the file", what(), words.line(), show(word)));
                        };
                        if let Role::Coordinate(axis) = role {
                            xyz[*axis] = if s == Scalar::F32 { value as f32 as f64 } else { value };
                        }
                    }
                    Kind::List(..) => {
                        let Some(n) = words.integer(what)? else { return bad(read.held(h)) };
                        if n < 0 {
                            return bad(format!("{} on line {} has the negative length {n}; repair the file", what(), words.line()));
                        }
                        list.clear();
                        for _ in 0..n {
                            let Some(i) = words.integer(what)? else { return bad(read.held(h)) };
                            if !matches!(role, Role::Skip) {
                                list.push(i);
                            }
                        }
                        match role {
                            Role::Polygon => read.polygon(&list, n_vertices)?,
                            Role::Strip => {
                                read.strip(&list, n_vertices, strips)?;
                                strips += 1;
                            }
                            _ => {}
                        }
                    }
                }
            }
            if element.name == b"vertex" {
                read.vertices.push(xyz);
            }
        }
    }
    let rest = words.at;
    if words.next_word().is_some() {
        return bad(format!(
            "{}, but more data follows them (from line {}); the header's counts are wrong: export it again",
            h.declared(),
            line_of(data, rest + 1)
        ));
    }
    Ok(())
}

/// A little- or big-endian cursor over the body.
struct Cursor<'a> {
    data: &'a [u8],
    at: usize,
    big: bool,
}

impl Cursor<'_> {
    #[inline]
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let bytes: [u8; N] = self.data.get(self.at..self.at + N)?.try_into().ok()?;
        self.at += N;
        Some(if self.big {
            let mut b = bytes;
            b.reverse();
            b
        } else {
            bytes
        })
    }

    /// The next value of type `s` as f64 (exact for every PLY type but 64-bit ints, which
    /// PLY does not have).
    #[inline]
    fn value(&mut self, s: Scalar) -> Option<f64> {
        Some(match s {
            Scalar::I8 => i8::from_le_bytes(self.take()?) as f64,
            Scalar::U8 => u8::from_le_bytes(self.take()?) as f64,
            Scalar::I16 => i16::from_le_bytes(self.take()?) as f64,
            Scalar::U16 => u16::from_le_bytes(self.take()?) as f64,
            Scalar::I32 => i32::from_le_bytes(self.take()?) as f64,
            Scalar::U32 => u32::from_le_bytes(self.take()?) as f64,
            Scalar::F32 => f32::from_le_bytes(self.take()?) as f64,
            Scalar::F64 => f64::from_le_bytes(self.take()?),
        })
    }

    #[inline]
    fn integer(&mut self, s: Scalar) -> Option<i64> {
        Some(match s {
            Scalar::I8 => i8::from_le_bytes(self.take()?) as i64,
            Scalar::U8 => u8::from_le_bytes(self.take()?) as i64,
            Scalar::I16 => i16::from_le_bytes(self.take()?) as i64,
            Scalar::U16 => u16::from_le_bytes(self.take()?) as i64,
            Scalar::I32 => i32::from_le_bytes(self.take()?) as i64,
            Scalar::U32 => u32::from_le_bytes(self.take()?) as i64,
            Scalar::F32 | Scalar::F64 => return None,
        })
    }
}

fn binary(data: &[u8], h: &Header, read: &mut Read, n_vertices: u64) -> Parsed<()> {
    let mut cursor = Cursor { data, at: h.body, big: h.encoding == Encoding::Big };
    let mut list: Vec<i64> = Vec::new();
    let mut strips = 0;
    for element in &h.elements {
        let roles = roles(element)?;
        for _ in 0..element.count {
            let mut xyz = [0.0; 3];
            for (property, role) in element.properties.iter().zip(&roles) {
                match property.kind {
                    Kind::Scalar(s) => {
                        let Some(value) = cursor.value(s) else { return bad(read.held(h)) };
                        if let Role::Coordinate(axis) = role {
                            xyz[*axis] = value;
                        }
                    }
                    Kind::List(c, item) => {
                        let Some(n) = cursor.integer(c) else { return bad(read.held(h)) };
                        if n < 0 {
                            return bad(format!(
                                "a {} list of element {} has the negative length {n}; the file is corrupt",
                                show(&property.name),
                                show(&element.name)
                            ));
                        }
                        if matches!(role, Role::Skip) {
                            let skip = (n as usize).saturating_mul(item.size());
                            if cursor.at.saturating_add(skip) > data.len() {
                                return bad(read.held(h));
                            }
                            cursor.at += skip;
                            continue;
                        }
                        list.clear();
                        for _ in 0..n {
                            let value = if item.is_float() {
                                cursor.value(item).map(|v| if v.fract() == 0.0 { v as i64 } else { i64::MIN })
                            } else {
                                cursor.integer(item)
                            };
                            let Some(i) = value else { return bad(read.held(h)) };
                            list.push(i);
                        }
                        match role {
                            Role::Polygon => read.polygon(&list, n_vertices)?,
                            Role::Strip => {
                                read.strip(&list, n_vertices, strips)?;
                                strips += 1;
                            }
                            _ => {}
                        }
                    }
                }
            }
            if element.name == b"vertex" {
                read.vertices.push(xyz);
            }
        }
    }
    let rest = &data[cursor.at..];
    if !rest.iter().all(|b| b.is_ascii_whitespace()) {
        return bad(format!(
            "{}, but {} more bytes follow them; the header's counts are wrong or the file has trailing data: export it again",
            h.declared(),
            rest.len()
        ));
    }
    Ok(())
}

pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by shrs\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.faces.len()
    );
    let mut out = Vec::with_capacity(header.len() + mesh.vertices.len() * 24 + mesh.faces.len() * 13);
    out.extend_from_slice(header.as_bytes());
    for v in &mesh.vertices {
        for c in v {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for f in &mesh.faces {
        out.push(3);
        for &i in f {
            out.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    out
}
