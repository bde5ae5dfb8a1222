//! Close a mesh's holes from Rust, with no Python: read, inpaint (patch mode: the input kept
//! bit for bit, each hole closed by an SH-shaped patch), write.
//!
//! ```text
//! cargo run --release --example inpaint -- IN OUT [lmax] [nu]
//! ```
//! `IN` is an OBJ, OFF, PLY or STL file; `OUT` is written in the format of its extension
//! (PLY: binary doubles). `lmax` and `nu` (the paper's raw ν) are optional, as for
//! `shrs.inpaint(IN, lmax, nu)`; without them both are chosen on synthetic holes cut beside
//! the real ones. The output is the surface `shrs.inpaint` gives with the same arguments.

use shrs::inpaint::{self, InpaintOptions};
use shrs::mesh::{io, Mesh};

fn run(args: &[String]) -> Result<(), Box<dyn std::error::Error>> {
    let [input, output, rest @ ..] = args else {
        return Err("usage: inpaint IN OUT [lmax] [nu]".into());
    };
    let lmax: Option<usize> = rest.first().map(|v| v.parse()).transpose().map_err(|e| format!("lmax {:?}: {e}", rest[0]))?;
    let raw_nu: Option<f64> = rest.get(1).map(|v| v.parse()).transpose().map_err(|e| format!("nu {:?}: {e}", rest[1]))?;
    let mesh = io::read(input)?;
    // ν = 0 would let the fit balloon where no data holds it; like shrs.inpaint, choose instead.
    let nu = raw_nu.map(|nu| inpaint::scale_free_nu(nu, mesh.vertices.len())).filter(|&nu| nu > 0.0);
    let result = inpaint::inpaint(&mesh.vertices, &mesh.faces, &InpaintOptions::new(lmax, nu), &shrs::fit::never)?;
    let filled = Mesh::new(result.points, result.faces)?;
    io::write(&filled, output)?;
    let s = &result.settings;
    println!(
        "{} holes closed with {} new vertices; shape {} (lmax {}, scale-free nu {:e}): {}; watertight {}, genus {:?}",
        result.holes.len(),
        filled.vertices.len() - result.input_vertices,
        s.shape,
        s.lmax,
        s.nu,
        s.reason,
        result.watertight,
        result.genus
    );
    Ok(())
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let Err(error) = run(&args) {
        eprintln!("inpaint: {error}");
        std::process::exit(1);
    }
}
