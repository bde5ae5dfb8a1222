//! # shrs: spherical-harmonic surfaces from triangle meshes
//!
//! Fit a real spherical-harmonic (SH) series to the radial function of a genus-0 mesh
//! about a centre, measure the fit, rebuild the mesh from it, remesh it onto a regular
//! sphere sampling and close holes, following Cheng et al., "Spherical Harmonics for
//! Surface Parametrisation and Remeshing".
//!
//! The crate is a plain Rust library; the Python bindings live behind the `python`
//! feature in one module.
//!
//! ```
//! use shrs::{fit, geometry, sphere};
//!
//! // Sample an ellipsoid, fit it at degree 6, and remesh it onto an icosphere.
//! let ico = sphere::icosphere(3)?;
//! let points: Vec<[f64; 3]> = ico.vertices.iter().map(|v| [1.5 * v[0], v[1], 0.8 * v[2]]).collect();
//! let coords = geometry::spherical_coordinates(&points, geometry::vertex_centroid(&points))?;
//! let samples = fit::Samples::radial(&coords.theta, &coords.phi, &coords.r);
//! let options = fit::FitOptions::new(6, 1e-6, fit::Regulariser::LaplaceBeltrami);
//! let (result, _route) = shrs::routes::fit(&samples, &options, None, &fit::never)?;
//! assert!(result.msd < 0.05);
//! let remeshed = shrs::remesh::remesh(&result.coefficients, 6, [0.0; 3], &sphere::icosphere(4)?)?;
//! assert_eq!(remeshed.vertices.len(), 2562);
//! # Ok::<(), shrs::ShrsError>(())
//! ```
#![warn(missing_docs)]

pub mod coverage;
pub(crate) mod dense;
#[cfg(test)]
mod determinism;
pub mod distance;
#[doc = include_str!("../docs/design.md")]
pub mod design {}
pub mod error;
pub mod fast_sh;
pub mod fit;
pub mod geometry;
pub mod inpaint;
pub mod memory;
pub mod mesh;
pub mod nu_select;
pub mod parallel;
pub mod quality;
pub mod remesh;
pub mod routes;
pub mod sh;
pub mod sphere;
pub mod spherical_map;
#[cfg(test)]
pub(crate) mod test_support;

#[cfg(feature = "python")]
mod python;

// The curated API: what a pipeline needs, at the root. The modules hold the rest.
pub use error::{ErrorKind, Result, ShrsError};
pub use fit::{Fit, FitOptions, Regulariser, Samples};
pub use inpaint::{inpaint, InpaintOptions, Inpainted};
pub use mesh::io::{read as read_mesh, write as write_mesh, Format};
pub use mesh::Mesh;
pub use parallel::{never, set_num_threads, Interrupt};
pub use remesh::remesh;
pub use routes::{fit, Route};
pub use sphere::{icosphere, uv_sphere};
