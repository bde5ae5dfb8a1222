//! Every format read back after writing, and every bad case the readers must refuse.

use super::*;

fn tetra() -> Mesh {
    Mesh::new(
        vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.1, 0.2, 1.0 / 3.0]],
        vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
    .unwrap()
}

fn error(data: &[u8], format: Format) -> String {
    match parse(data, format, "f") {
        Ok(mesh) => panic!("{format:?} accepted {:?} as {mesh:?}", String::from_utf8_lossy(data)),
        Err(error) => {
            assert_eq!(error.kind(), crate::ErrorKind::MeshFile, "{error}");
            error.to_string()
        }
    }
}

fn ok(data: &[u8], format: Format) -> Mesh {
    parse(data, format, "f").unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn every_format_reads_back_what_it_wrote() {
    let mesh = tetra();
    for format in [Format::Obj, Format::Off, Format::Ply] {
        assert_eq!(ok(&to_bytes(&mesh, format), format), mesh, "{format:?}");
    }
    let stl = ok(&to_bytes(&mesh, Format::Stl), Format::Stl);
    assert_eq!(stl.faces, vec![[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]]);
    for (f, face) in mesh.faces.iter().enumerate() {
        for k in 0..3 {
            let want = mesh.vertices[face[k] as usize].map(|c| c as f32 as f64);
            assert_eq!(stl.vertices[3 * f + k], want);
        }
    }
}

#[test]
fn obj_relative_indices_count_back_from_the_vertices_read_so_far() {
    // Issue 17 item 8: two triangles, each written right after its vertices.
    let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 0 0 1\nv 1 0 1\nv 0 1 1\nf -3 -2 -1\nf 1 -2 3\n";
    let mesh = ok(obj, Format::Obj);
    assert_eq!(mesh.vertices.len(), 6);
    assert_eq!(mesh.faces, vec![[0, 1, 2], [3, 4, 5], [0, 4, 2]]);
    let message = error(b"v 0 0 0\nv 1 0 0\nf -1 -2 -3\n", Format::Obj);
    assert!(message.contains("counts back 3 vertices, but only 2 precede it"), "{message}");
}

#[test]
fn obj_index_zero_is_refused_as_a_zero_based_file() {
    // Issue 17 item 9.
    let message = error(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", Format::Obj);
    assert!(message.starts_with("f: face corner \"0\" on line 4 uses index 0, but OBJ indices start at 1"), "{message}");
    assert!(message.contains("add 1 to every face index"), "{message}");
}

#[test]
fn obj_corner_forms_comments_groups_and_continuations() {
    let obj = b"# a comment\nmtllib x.mtl\no thing\ng part\nusemtl red\ns off\nv 0 0 0 1.0\nv 1 0 0 # trailing\nv 0 1 \\\n  0\nv 1 1 0\nvt 0 0\nvt 1 0\nvn 0 0 1\n\
f 1/1/1 2/2/1 3//1\nf 2/1 4/2 3/1\nl 1 2\n";
    let mesh = ok(obj, Format::Obj);
    assert_eq!(mesh.vertices, vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]);
    assert_eq!(mesh.faces, vec![[0, 1, 2], [1, 3, 2]]);
    // A BOM (issue 17 item 12) and CRLF line ends change nothing.
    assert_eq!(ok(b"\xEF\xBB\xBFv 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 3\r\n", Format::Obj).faces, vec![[0, 1, 2]]);
    for (bad_obj, needle) in [
        (&b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n"[..], "refers to vertex 4, but the file has only 3 vertices (valid indices are 1..3)"),
        (b"v 0 0\n", "vertex 1 (line 1) has 2 coordinate(s), not 3"),
        (b"v 0 zero 0\n", "has the coordinate \"zero\", not a number"),
        (b"v 0 0 0\nv 1 0 0\nf 1 2\n", "face 1 (line 3) has 2 corner(s)"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/a 2 3\n", "not of the form v, v/vt, v//vn or v/vt/vn"),
        (b"v 0 0 nan\n", "vertex 0 has a non-finite coordinate"),
        (b"v 0 0 1e999\n", "vertex 0 has a non-finite coordinate"),
        (b"# only a comment\n", "holds no vertices"),
        (b"v 0 0 0\n\0\0\0", "holds binary data (a NUL byte at offset 8)"),
    ] {
        let message = error(bad_obj, Format::Obj);
        assert!(message.contains(needle), "{message} lacks {needle}");
    }
}

#[test]
fn polygons_are_split_as_trimesh_splits_them() {
    // OFF and PLY: grouped (triangles, quads' first halves, quads' second halves, fans).
    let off = b"OFF\n6 3 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 1.5 0\n2 2 2\n4 0 1 2 3\n3 0 1 5\n5 0 1 2 4 3\n";
    assert_eq!(ok(off, Format::Off).faces, vec![[0, 1, 5], [0, 1, 2], [2, 3, 0], [0, 1, 2], [0, 2, 4], [0, 4, 3]]);
    let ply = b"ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\nproperty float z\nelement face 3\nproperty list uchar int vertex_indices\nend_header\n\
0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 1.5 0\n2 2 2\n4 0 1 2 3\n3 0 1 5\n5 0 1 2 4 3\n";
    assert_eq!(ok(ply, Format::Ply).faces, ok(off, Format::Off).faces);
    // OBJ: a file of quads alone grouped; a mixed one face by face.
    let quads = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 2 2\nv 3 3 3\nf 1 2 3 4\nf 3 4 5 6\n";
    assert_eq!(ok(quads, Format::Obj).faces, vec![[0, 1, 2], [2, 3, 4], [2, 3, 0], [4, 5, 2]]);
    let mixed = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 2 2\nf 1 2 3 4\nf 1 2 5\nf 1 2 3 5 4\n";
    assert_eq!(ok(mixed, Format::Obj).faces, vec![[0, 1, 2], [2, 3, 0], [0, 1, 4], [0, 1, 2], [0, 2, 4], [0, 4, 3]]);
}

fn strip_ply(encoding: &str, body: &[u8]) -> Vec<u8> {
    let mut data = format!(
        "ply\nformat {encoding} 1.0\nelement vertex 6\nproperty float x\nproperty float y\nproperty float z\nelement tristrips 1\nproperty list int int vertex_indices\nend_header\n"
    )
    .into_bytes();
    data.extend_from_slice(body);
    data
}

#[test]
fn ply_triangle_strips_are_read_with_restarts_degenerates_and_alternating_winding() {
    // Issue 17 item 10. Strip 0 1 2 3 gives (0 1 2), (2 1 3); -1 restarts; the repeated 5
    // makes degenerate triangles, which are dropped.
    let indices: [i32; 10] = [0, 1, 2, 3, -1, 2, 3, 4, 5, 5];
    let mut ascii = b"0 0 0\n1 0 0\n0 1 0\n1 1 0\n0 2 0\n1 2 0\n10".to_vec();
    for i in indices {
        ascii.extend_from_slice(format!(" {i}").as_bytes());
    }
    ascii.push(b'\n');
    let expected = vec![[0, 1, 2], [2, 1, 3], [2, 3, 4], [4, 3, 5]];
    assert_eq!(ok(&strip_ply("ascii", &ascii), Format::Ply).faces, expected);
    for (encoding, big) in [("binary_little_endian", false), ("binary_big_endian", true)] {
        let mut body = Vec::new();
        let coordinates = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 2.0, 0.0, 1.0, 2.0, 0.0];
        for c in coordinates {
            body.extend_from_slice(&if big { c.to_be_bytes() } else { c.to_le_bytes() });
        }
        for i in std::iter::once(10).chain(indices) {
            body.extend_from_slice(&if big { i.to_be_bytes() } else { i.to_le_bytes() });
        }
        let mesh = ok(&strip_ply(encoding, &body), Format::Ply);
        assert_eq!(mesh.faces, expected, "{encoding}");
        assert_eq!(mesh.vertices[5], [1.0, 2.0, 0.0], "{encoding}");
    }
}

#[test]
fn declared_counts_must_match_what_the_file_holds() {
    // Issue 17 item 11: more faces than declared, and fewer.
    let off = b"OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n";
    let message = error(off, Format::Off);
    assert!(message.contains("declares 4 vertices and 1 faces, but the file holds 4 vertices and 2 faces"), "{message}");
    let short = b"OFF\n4 3 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n";
    let message = error(short, Format::Off);
    assert!(message.contains("declares 4 vertices and 3 faces, but the file holds 4 vertices and 2 faces"), "{message}");
    let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n";
    let message = error(format!("{head}3 0 1 2\n3 2 1 0\n").as_bytes(), Format::Ply);
    assert!(message.contains("declares 3 vertices and 1 faces, but more data follows them (from line 14)"), "{message}");
    let message = error(head.as_bytes(), Format::Ply);
    assert!(message.contains("but the file holds 3 vertices and 0 faces"), "{message}");
    let binary = to_bytes(&tetra(), Format::Ply);
    let mut longer = binary.clone();
    longer.extend_from_slice(&[3, 0, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0]);
    assert!(error(&longer, Format::Ply).contains("but 13 more bytes follow them"));
    assert!(error(&binary[..binary.len() - 5], Format::Ply).contains("but the file holds 4 vertices and 3 faces"));
    // An OFF header past 64 KiB of comments is read like any other.
    let mut long_header = b"OFF\n".to_vec();
    long_header.extend(std::iter::repeat_n(b"# a long comment line of some sort\n".as_slice(), 3000).flatten());
    long_header.extend_from_slice(b"4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n");
    assert!(long_header.len() > 1 << 16);
    assert!(error(&long_header, Format::Off).contains("but the file holds 4 vertices and 1 faces"));
}

#[test]
fn bad_headers_say_which_line_is_wrong() {
    // Issue 17 item 12.
    for (off, needle) in [
        (&b"OFF\n-3 2 0\n"[..], "its counts line (line 2) is \"-3 2 0\""),
        (b"OFF\nabc def\n", "its counts line (line 2) is \"abc def\""),
        (b"OFF\n", "ends before its counts line"),
        (b"OFF BINARY\n4 4 0\n", "is a binary OFF file"),
        (b"ply\nformat ascii 1.0\n", "does not start with the OFF keyword"),
        (
            b"\xEF\xBB\xBFOFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
            "face 0 (line 6) refers to vertex 7, but the file has only 3 vertices (valid indices are 0..2)",
        ),
    ] {
        let message = error(off, Format::Off);
        assert!(message.contains(needle), "{message} lacks {needle}");
    }
    for (ply, needle) in [
        (&b"ply\nformat ascii 1.0\nelement vertex -5\nend_header\n"[..], "its element line (line 3) is \"element vertex -5\""),
        (b"ply\nformat ascii 1.0\nelement vertex lots\nend_header\n", "must be \"element NAME COUNT\""),
        (b"ply\nformat ascii 2.0 weird\nelement vertex 1\n", "no end_header line"),
        (b"ply\nformat text 1.0\nend_header\n", "its format line (line 2) is \"format text 1.0\""),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n", "its vertex element has no y property"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n", "is not a PLY property"),
        (b"\0\0\0\0\0\0\0\0", "does not start with the line \"ply\""),
    ] {
        let message = error(ply, Format::Ply);
        assert!(message.contains(needle), "{message} lacks {needle}");
    }
    // A BOM before "ply" is skipped.
    let mut with_bom = b"\xEF\xBB\xBF".to_vec();
    with_bom.extend_from_slice(&to_bytes(&tetra(), Format::Ply));
    assert_eq!(ok(&with_bom, Format::Ply), tetra());
}

#[test]
fn counts_that_cannot_fit_in_the_file_are_refused_before_allocating() {
    // Issue 17 item 13: a header asking for 10^15 vertices is never allocated (that would
    // abort the process). A file too large to read whole is refused from its size; one read
    // whole is parsed without reserving the counts, and says what it holds.
    let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0";
    let message = error(ply, Format::Ply);
    assert!(message.contains("declares 1000000000000000 vertices and 0 faces, but the file holds 0 vertices and 0 faces"), "{message}");
    let refused = super::plan(ply, 1 << 30, false, Format::Ply);
    assert!(matches!(refused, Err(Fault::Bad(m)) if m.contains("which take at least 12000000000000000 bytes")));
    let off = b"OFF\n1000000000000 0 0\n0 0 0\n";
    assert!(error(off, Format::Off).contains("declares 1000000000000 vertices and 0 faces, but the file holds 1 vertices"));
    let refused = super::plan(off, 1 << 30, false, Format::Off);
    assert!(matches!(refused, Err(Fault::Bad(m)) if m.contains("which take at least 6000000000000 bytes, but only 10737418")));
    // plan() budgets the declared mesh before the body is read.
    let bytes = super::plan(&to_bytes(&tetra(), Format::Ply), 10_000, true, Format::Ply).ok().unwrap();
    assert_eq!(bytes, mesh_bytes(4, 4));
    let stl = super::plan(&[0u8; 84], 2_000_000_000, false, Format::Stl);
    assert!(matches!(stl, Err(Fault::Bad(m)) if m.contains("is neither an ASCII STL file")));
}

#[test]
fn stl_ascii_and_binary() {
    let ascii = b"solid cube side\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n   vertex 0 1 0.1\n  endloop\n endfacet\nendsolid cube side\n";
    let mesh = ok(ascii, Format::Stl);
    assert_eq!(mesh.vertices, vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.1]]);
    assert_eq!(mesh.faces, vec![[0, 1, 2]]);
    let cut = &ascii[..60];
    assert!(error(cut, Format::Stl).contains("ends inside facet 0"));
    let binary = to_bytes(&tetra(), Format::Stl);
    assert_eq!(binary.len(), 84 + 4 * 50);
    assert!(error(&binary[..binary.len() - 1], Format::Stl).contains("which take 284 bytes, but the file has 283"));
    assert!(error(b"hello", Format::Stl).contains("is too short"));
}

#[test]
fn read_names_the_file_and_refuses_folders_and_missing_files() {
    let folder = std::env::temp_dir().join(format!("shrs-io-test-{}", std::process::id()));
    std::fs::create_dir_all(&folder).unwrap();
    let path = folder.join("tetra.off");
    write(&tetra(), &path).unwrap();
    assert_eq!(read(&path).unwrap(), tetra());
    let missing = read(folder.join("missing.obj")).unwrap_err().to_string();
    assert!(missing.ends_with("missing.obj: no such file"), "{missing}");
    let dir = read(&folder).unwrap_err().to_string();
    assert!(dir.contains("is a directory"), "{dir}");
    assert!(read(folder.join("x.xyz")).unwrap_err().to_string().contains("unknown mesh file type"));
    #[cfg(unix)]
    {
        let link = folder.join("loop.ply");
        std::os::unix::fs::symlink(&link, &link).unwrap();
        let message = read(&link).unwrap_err().to_string();
        assert!(message.contains("symbolic link loop"), "{message}");
    }
    std::fs::remove_dir_all(&folder).unwrap();
}
