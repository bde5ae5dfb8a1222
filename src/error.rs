//! The crate's single error type.
//!
//! Every fallible public function returns [`Result<T>`]. Each variant carries the data a
//! user needs to fix the problem (the bad index, the counts, the bytes asked for), and its
//! message names the fix. [`ShrsError::kind`] groups variants into the classes that the
//! Python package maps onto its exception hierarchy and the CLI onto exit codes.

use std::fmt;

/// Result alias used throughout the crate.
pub type Result<T> = std::result::Result<T, ShrsError>;

/// The class of an error, used to pick a Python exception and a CLI exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// The mesh or point set itself is unusable (empty, non-finite, bad faces, ...).
    Mesh,
    /// A parameter is out of range or of the wrong kind.
    Parameter,
    /// The linear system could not be solved, or gave non-finite numbers.
    Solve,
    /// The work would need more memory than is available or allowed.
    Memory,
    /// A mesh file cannot be read: missing, unreadable, truncated, malformed or of an
    /// unknown type. (A [`ErrorKind::Mesh`] error in Python terms too: `MeshFileError` is
    /// a `MeshError`.)
    MeshFile,
    /// The user interrupted the computation.
    Interrupted,
    /// A bug in shrs.
    Internal,
}

/// Everything that can go wrong in shrs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ShrsError {
    /// A parameter is out of its valid range.
    #[error("invalid {name}: {reason}")]
    InvalidParameter {
        /// The parameter's name as the user spells it.
        name: &'static str,
        /// What is wrong and what would be accepted.
        reason: String,
    },
    /// The input has no points at all.
    #[error("the {what} is empty: it has no vertices; pass a mesh with at least one vertex")]
    EmptyInput {
        /// What was empty ("mesh", "point set", ...).
        what: &'static str,
    },
    /// Two arrays that must have the same length do not.
    #[error("{what} has length {got}, but it must have one entry per point ({expected})")]
    LengthMismatch {
        /// Which array.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The number of points.
        expected: usize,
    },
    /// A coordinate, weight or other input value is NaN or infinite.
    #[error("{what} has a non-finite value (NaN or inf) at index {index}; remove or repair it before fitting")]
    NonFiniteInput {
        /// Which input array.
        what: &'static str,
        /// The first offending index.
        index: usize,
    },
    /// A weight is negative.
    #[error("weight {index} is negative ({value}); weights must be >= 0")]
    NegativeWeight {
        /// The first offending index.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A face refers to a vertex that does not exist.
    #[error("face {face} refers to vertex {vertex}, but the mesh has only {n_vertices} vertices ({})", valid_indices(*.n_vertices))]
    FaceIndexOutOfRange {
        /// The face's index.
        face: usize,
        /// The bad vertex index as given.
        vertex: i64,
        /// The number of vertices.
        n_vertices: usize,
    },
    /// A vertex sits at the centre, so it has no direction.
    #[error("vertex {index} lies at the centre (distance {radius:e}), so its direction is undefined; choose another centre or remove the vertex")]
    VertexAtCentre {
        /// The vertex's index.
        index: usize,
        /// Its distance from the centre.
        radius: f64,
    },
    /// Not enough points carry weight to determine the coefficients without regularisation.
    #[error("{n} points cannot determine {k} coefficients (lmax {lmax}) without regularisation; raise nu above 0 or lower lmax to at most {max_lmax}")]
    Underdetermined {
        /// Points with positive weight.
        n: usize,
        /// Coefficients asked for.
        k: usize,
        /// The degree asked for.
        lmax: usize,
        /// The largest degree these points can determine.
        max_lmax: usize,
    },
    /// The Cholesky factorisation met a pivot that is not positive.
    #[error("the normal matrix is not positive definite: Cholesky failed at pivot {pivot} of {k} (degree l = {degree}); the points do not determine the coefficients: raise nu or lower lmax")]
    NotPositiveDefinite {
        /// The failing pivot (coefficient index j).
        pivot: usize,
        /// The degree l of that coefficient.
        degree: usize,
        /// The number of coefficients.
        k: usize,
    },
    /// A computed result contains NaN or inf.
    #[error("the {what} has a non-finite value at index {index}: the system is too ill-conditioned; raise nu or lower lmax")]
    NonFiniteResult {
        /// Which result.
        what: &'static str,
        /// The first offending index.
        index: usize,
    },
    /// The conjugate-gradient solver could not certify a 1e-9 accurate answer.
    #[error("the \"pcg\" solver could not certify a 1e-9 answer after {iterations} iterations (relative residual {relative_residual:.2e}): {reason}; use solver=\"auto\" (which then solves directly), a direct solver, or raise nu")]
    NotConverged {
        /// Iterations run.
        iterations: usize,
        /// The last preconditioned relative residual.
        relative_residual: f64,
        /// Why it stopped.
        reason: String,
    },
    /// An edge is shared by the wrong number of faces, or two faces disagree on its direction.
    #[error("edge ({vertex_a}, {vertex_b}) of the welded mesh is not a manifold edge ({faces} faces): {reason}; the spherical map needs one consistently oriented manifold surface: repair the mesh, or use method=\"radial\"")]
    NonManifoldMesh {
        /// First vertex of the edge (welded index).
        vertex_a: usize,
        /// Second vertex of the edge (welded index).
        vertex_b: usize,
        /// Faces found along it in one direction.
        faces: usize,
        /// What is wrong there.
        reason: &'static str,
    },
    /// The surface (after capping its holes) is not a single sphere-like surface.
    #[error("after capping {holes} hole(s) the mesh has Euler characteristic {euler} and {components} connected component(s){}, but the spherical map needs one closed genus-0 surface (Euler characteristic 2, one component); split the mesh into components or use method=\"radial\"", genus_note(*.euler, *.components))]
    NotGenusZero {
        /// V − E + F of the capped mesh (2 − 2·genus for one component).
        euler: i64,
        /// Connected components.
        components: usize,
        /// Boundary loops that were capped.
        holes: usize,
    },
    /// A hole's boundary loop crosses itself in every flat chart inpainting tries.
    #[error("hole {hole} (a boundary loop of {boundary} vertices) cannot be filled: {reason}; repair the mesh around it (e.g. pymeshfix) or fill it with keep_input=False")]
    HoleNotFillable {
        /// The hole's index, in the order of [`crate::spherical_map::topology::boundary_loops`].
        hole: usize,
        /// Vertices on its loop.
        boundary: usize,
        /// Why.
        reason: &'static str,
    },
    /// Holes' boundary loops share a vertex in a way a patch cannot follow: three or more
    /// fans of faces meet there, or one hole's loop passes it twice.
    #[error("holes touch at vertex {vertex} (three or more fans of faces meet there, or one hole's boundary passes it twice), so no hole there has a simple boundary to patch; if the mesh repeats vertices along seams (a UV-mapped OBJ), merge them first (shrs.load(path, merge_vertices=True), --merge-vertices); otherwise remove the faces between the holes so they form one, or split the vertex (e.g. pymeshfix), or fill with keep_input=False")]
    HolesTouch {
        /// The shared vertex.
        vertex: usize,
    },
    /// A vertex is in no face, so the spherical map cannot place it.
    #[error("vertex {index} belongs to no face, so the spherical map cannot place it; remove unreferenced vertices (e.g. trimesh's remove_unreferenced_vertices)")]
    UnreferencedVertex {
        /// The first such vertex (welded index).
        index: usize,
    },
    /// A mesh file cannot be read as the mesh it claims to hold; `problem` says what is
    /// wrong with it and how to fix it.
    #[error("{path}: {problem}")]
    MeshFile {
        /// The file, as the caller named it.
        path: String,
        /// What is wrong, and the fix.
        problem: String,
    },
    /// The work would need more memory than allowed.
    #[error("{what} needs about {} but only {} is available ({limit_source}); lower the size, or set SHRS_MAX_MEMORY if the limit is wrong", ByteSize(*.requested), ByteSize(*.available))]
    MemoryLimit {
        /// What needed the memory.
        what: std::borrow::Cow<'static, str>,
        /// Bytes needed.
        requested: u64,
        /// Bytes available or allowed.
        available: u64,
        /// Where the limit came from.
        limit_source: &'static str,
    },
    /// An iterative or long computation was interrupted on request.
    #[error("interrupted")]
    Interrupted,
    /// A bug: an invariant inside shrs did not hold.
    #[error("internal error in shrs: {0}; please report it with the input that caused it")]
    Internal(String),
}

/// For one closed component, what its Euler characteristic says in words.
fn genus_note(euler: i64, components: usize) -> String {
    if components == 1 && euler < 2 && euler % 2 == 0 {
        let genus = (2 - euler) / 2;
        format!(" (genus {genus}: {genus} handle(s), as a torus has one)")
    } else {
        String::new()
    }
}

impl ShrsError {
    /// The class of this error.
    pub fn kind(&self) -> ErrorKind {
        use ShrsError::*;
        match self {
            InvalidParameter { .. } => ErrorKind::Parameter,
            EmptyInput { .. }
            | LengthMismatch { .. }
            | NonFiniteInput { .. }
            | NegativeWeight { .. }
            | FaceIndexOutOfRange { .. }
            | VertexAtCentre { .. }
            | NonManifoldMesh { .. }
            | NotGenusZero { .. }
            | HoleNotFillable { .. }
            | HolesTouch { .. }
            | UnreferencedVertex { .. } => ErrorKind::Mesh,
            Underdetermined { .. } | NotPositiveDefinite { .. } | NonFiniteResult { .. } | NotConverged { .. } => ErrorKind::Solve,
            MeshFile { .. } => ErrorKind::MeshFile,
            MemoryLimit { .. } => ErrorKind::Memory,
            Interrupted => ErrorKind::Interrupted,
            Internal(_) => ErrorKind::Internal,
        }
    }

    pub(crate) fn param(name: &'static str, reason: impl Into<String>) -> Self {
        ShrsError::InvalidParameter { name, reason: reason.into() }
    }
}

/// The valid vertex indices of a mesh with `n_vertices` vertices, inclusive, for messages.
pub(crate) fn valid_indices(n_vertices: usize) -> String {
    match n_vertices {
        0 => "so no index is valid".into(),
        n => format!("valid indices are 0..{}", n - 1),
    }
}

/// A byte count printed with a binary unit.
#[derive(Debug, Clone, Copy)]
pub struct ByteSize(pub u64);

impl fmt::Display for ByteSize {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const UNITS: [&str; 6] = ["B", "KiB", "MiB", "GiB", "TiB", "PiB"];
        let mut value = self.0 as f64;
        let mut unit = 0;
        while value >= 1024.0 && unit + 1 < UNITS.len() {
            value /= 1024.0;
            unit += 1;
        }
        if unit == 0 {
            write!(f, "{} B", self.0)
        } else {
            write!(f, "{value:.1} {}", UNITS[unit])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_face_index_names_the_last_valid_index() {
        let error = ShrsError::FaceIndexOutOfRange { face: 5, vertex: 9999, n_vertices: 162 };
        assert_eq!(error.to_string(), "face 5 refers to vertex 9999, but the mesh has only 162 vertices (valid indices are 0..161)");
        let error = ShrsError::FaceIndexOutOfRange { face: 0, vertex: 0, n_vertices: 0 };
        assert!(error.to_string().ends_with("only 0 vertices (so no index is valid)"), "{error}");
    }
}
