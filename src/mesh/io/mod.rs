//! Mesh files: strict readers and writers for OBJ, OFF, PLY (ASCII, binary little- and
//! big-endian) and STL (ASCII and binary).
//!
//! Reading never returns part of a file: a count the header declares but the data does not
//! hold, data beyond the declared counts, an index out of range, a non-finite coordinate
//! or a malformed number is a [`ShrsError::MeshFile`] naming the file, the place and the
//! fix. Declared counts are checked against the file's size, and the memory a read needs
//! against [`crate::memory::budget`], before anything large is allocated.
//!
//! Polygons are split into triangles the way trimesh splits them ([`crate::mesh`]), so the
//! face arrays match trimesh's for the same file. What differs on purpose: an OBJ keeps
//! one vertex per `v` line in file order (trimesh splits vertices at texture and normal
//! seams and drops unreferenced ones), relative (negative) OBJ indices count back from
//! the vertices read so far, and PLY triangle strips are read.
//!
//! ```
//! use shrs::mesh::io::{self, Format};
//!
//! let off = b"OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";
//! let square = io::parse(off, Format::Off, "square.off")?;
//! assert_eq!(square.faces, vec![[0, 1, 2], [2, 3, 0]]);
//! let error = io::parse(b"OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n", Format::Off, "cut.off").unwrap_err();
//! assert!(error.to_string().starts_with("cut.off: the header declares 4 vertices and 2 faces"), "{error}");
//! # Ok::<(), shrs::ShrsError>(())
//! ```

mod obj;
mod off;
mod ply;
mod stl;
mod text;

use std::io::{Read, Write};
use std::path::Path;

use crate::error::{Result, ShrsError};
use crate::memory;
use crate::mesh::Mesh;

/// A mesh file format shrs reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Format {
    /// Wavefront OBJ (text).
    Obj,
    /// Object File Format (text).
    Off,
    /// Polygon File Format: ASCII in, binary little-endian out.
    Ply,
    /// Stereolithography: ASCII or binary in, binary out. One vertex per face corner.
    Stl,
}

impl Format {
    /// The format a file name's extension names (any case), if shrs reads it.
    pub fn from_path(path: impl AsRef<Path>) -> Option<Format> {
        let extension = path.as_ref().extension()?.to_str()?.to_ascii_lowercase();
        match extension.as_str() {
            "obj" => Some(Format::Obj),
            "off" => Some(Format::Off),
            "ply" => Some(Format::Ply),
            "stl" => Some(Format::Stl),
            _ => None,
        }
    }

    /// The upper-case name used in messages ("OBJ", ...).
    pub fn name(self) -> &'static str {
        match self {
            Format::Obj => "OBJ",
            Format::Off => "OFF",
            Format::Ply => "PLY",
            Format::Stl => "STL",
        }
    }
}

/// Why a parser gave up: a problem with the file (turned into [`ShrsError::MeshFile`]
/// with its name) or an error of its own kind, such as a refused memory budget.
pub(crate) enum Fault {
    Bad(String),
    Error(ShrsError),
}

impl From<ShrsError> for Fault {
    fn from(error: ShrsError) -> Self {
        Fault::Error(error)
    }
}

pub(crate) type Parsed<T> = std::result::Result<T, Fault>;

/// A [`Fault::Bad`] from a message.
pub(crate) fn bad<T>(message: impl Into<String>) -> Parsed<T> {
    Err(Fault::Bad(message.into()))
}

fn named(fault: Fault, name: &str) -> ShrsError {
    match fault {
        Fault::Bad(problem) => ShrsError::MeshFile { path: name.to_string(), problem },
        Fault::Error(error) => error,
    }
}

/// The bytes of memory a mesh of this size takes while it is read and handed on: the
/// vertices and faces, the polygon lists before they are split, and one converted copy
/// of each (as the Python bindings make).
pub(crate) fn mesh_bytes(vertices: u64, faces: u64) -> u64 {
    vertices.saturating_mul(48).saturating_add(faces.saturating_mul(52))
}

/// How much of a file is read before its header is checked and its memory budgeted.
const HEAD: usize = 1 << 20;

/// Read a mesh file; its extension picks the format.
pub fn read(path: impl AsRef<Path>) -> Result<Mesh> {
    let path = path.as_ref();
    if path.is_dir() {
        return Err(ShrsError::MeshFile {
            path: path.display().to_string(),
            problem: "is a directory, not a mesh file; give a mesh file path".into(),
        });
    }
    let format = Format::from_path(path).ok_or_else(|| ShrsError::MeshFile {
        path: path.display().to_string(),
        problem: "unknown mesh file type; use one of .obj, .off, .ply, .stl".into(),
    })?;
    read_as(path, format)
}

/// Read a mesh file in a given format.
///
/// The first MiB is read and its header checked before the rest: a file that is not of
/// this format, or whose declared counts cannot fit in it or in the memory budget, is
/// refused without reading it all.
pub fn read_as(path: impl AsRef<Path>, format: Format) -> Result<Mesh> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let os_error = |error: std::io::Error| {
        let problem = match error.kind() {
            std::io::ErrorKind::NotFound => "no such file".to_string(),
            std::io::ErrorKind::PermissionDenied => "cannot read it (Permission denied)".to_string(),
            _ if error.raw_os_error() == Some(40) => "is a symbolic link loop; point the link at a mesh file".to_string(),
            _ if path.is_dir() => "is a directory, not a mesh file; give a mesh file path".to_string(),
            _ => format!("cannot read it ({error})"),
        };
        ShrsError::MeshFile { path: name.clone(), problem }
    };
    if path.is_dir() {
        return Err(ShrsError::MeshFile { path: name, problem: "is a directory, not a mesh file; give a mesh file path".into() });
    }
    let mut file = std::fs::File::open(path).map_err(os_error)?;
    let size = file.metadata().map_err(os_error)?.len();
    let mut data = Vec::with_capacity(usize::try_from(size.min(HEAD as u64)).unwrap_or(HEAD));
    (&mut file).take(HEAD as u64).read_to_end(&mut data).map_err(os_error)?;
    let complete = (data.len() as u64) >= size;
    let needed = plan(&data, size, complete, format).map_err(|fault| named(fault, &name))?;
    memory::check(format!("reading {name}"), size.saturating_add(needed))?;
    if !complete {
        data.reserve_exact(usize::try_from(size).unwrap_or(usize::MAX).saturating_sub(data.len()));
        file.read_to_end(&mut data).map_err(os_error)?;
    }
    parse(&data, format, &name)
}

/// The memory, beyond the file's own bytes, that reading a file of `size` bytes starting
/// with `head` needs, after checking that the head is of `format` and that its declared
/// counts fit in the file.
fn plan(head: &[u8], size: u64, complete: bool, format: Format) -> Parsed<u64> {
    match format {
        Format::Obj => obj::plan(head, size),
        Format::Off => off::plan(head, size, complete),
        Format::Ply => ply::plan(head, size, complete),
        Format::Stl => stl::plan(head, size),
    }
}

/// Parse a mesh file's bytes; `name` names the file in errors.
///
/// A file with vertices and no faces is a point set (a mesh with no faces); a file with no
/// vertices is an error. The result is checked as [`Mesh::new`] checks.
pub fn parse(data: &[u8], format: Format, name: &str) -> Result<Mesh> {
    let mesh = match format {
        Format::Obj => obj::parse(data),
        Format::Off => off::parse(data),
        Format::Ply => ply::parse(data),
        Format::Stl => stl::parse(data),
    }
    .map_err(|fault| named(fault, name))?;
    if mesh.vertices.is_empty() {
        return Err(named(Fault::Bad("holds no vertices (empty, truncated or not a mesh)".into()), name));
    }
    if let Some(index) = crate::parallel::first_index(&mesh.vertices, |p| !p.iter().all(|c| c.is_finite())) {
        let problem = format!("vertex {index} has a non-finite coordinate {:?}; repair or remove it", mesh.vertices[index]);
        return Err(named(Fault::Bad(problem), name));
    }
    Ok(mesh)
}

/// Write a mesh; the extension of `path` picks the format ([`Format::from_path`]).
///
/// The file is written beside `path` under a hidden temporary name, flushed to disk and
/// renamed over `path`, so a reader sees the old file or the whole new one, never part.
pub fn write(mesh: &Mesh, path: impl AsRef<Path>) -> Result<()> {
    let path = path.as_ref();
    let format = Format::from_path(path).ok_or_else(|| ShrsError::MeshFile {
        path: path.display().to_string(),
        problem: "unknown mesh file type; use one of .obj, .off, .ply, .stl".into(),
    })?;
    write_as(mesh, path, format)
}

/// Write a mesh in a given format, atomically as [`write()`] does.
pub fn write_as(mesh: &Mesh, path: impl AsRef<Path>, format: Format) -> Result<()> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let fail = |error: std::io::Error| ShrsError::MeshFile { path: name.clone(), problem: format!("cannot write it ({error})") };
    mesh.validate()?;
    let bytes = to_bytes(mesh, format);
    let folder = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let temporary = folder.join(format!(".{file_name}.{}.tmp", std::process::id()));
    let written = (|| {
        let mut file = std::fs::File::create(&temporary)?;
        file.write_all(&bytes)?;
        file.sync_all()?;
        std::fs::rename(&temporary, path)
    })();
    if let Err(error) = written {
        std::fs::remove_file(&temporary).ok();
        return Err(fail(error));
    }
    Ok(())
}

/// A mesh encoded in `format`: OBJ and OFF as text with every coordinate printed so it
/// reads back to the same bits, PLY as binary little-endian doubles, STL as binary (float32,
/// the format's only precision).
pub fn to_bytes(mesh: &Mesh, format: Format) -> Vec<u8> {
    match format {
        Format::Obj => obj::write(mesh),
        Format::Off => off::write(mesh),
        Format::Ply => ply::write(mesh),
        Format::Stl => stl::write(mesh),
    }
}

#[cfg(test)]
mod tests;
