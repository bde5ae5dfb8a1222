//! Fit and remesh a point cloud from Rust, with no Python.
//!
//! ```text
//! cargo run --release --example fit_points -- points.xyz out.off [lmax] [nu]
//! ```
//! `points.xyz` holds one `x y z` point per line (extra columns and `#` comments are
//! ignored). Without arguments the example generates a bumpy ellipsoid and writes
//! `fit_points.off`.

use std::io::Write;

use shrs::fit::{FitOptions, Regulariser, Samples};
use shrs::{geometry, remesh, sphere};

fn read_points(path: &str) -> Result<Vec<[f64; 3]>, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(path)?;
    let mut points = Vec::new();
    for (number, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let values: Vec<f64> = line.split_whitespace().take(3).map(str::parse).collect::<Result<_, _>>()?;
        if values.len() < 3 {
            return Err(format!("{path}:{}: expected x y z", number + 1).into());
        }
        points.push([values[0], values[1], values[2]]);
    }
    Ok(points)
}

fn generated_points() -> Vec<[f64; 3]> {
    let ico = sphere::icosphere(4).expect("level 4 fits in memory");
    ico.vertices
        .iter()
        .map(|&[x, y, z]| {
            let r = 1.0 + 0.1 * (3.0 * x).sin() * y + 0.05 * z * z;
            [1.4 * r * x, r * y, 0.8 * r * z]
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let points = match args.first() {
        Some(path) => read_points(path)?,
        None => generated_points(),
    };
    let output = args.get(1).cloned().unwrap_or_else(|| "fit_points.off".into());
    let lmax: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(16);
    let nu: f64 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1e-5);

    let centre = geometry::vertex_centroid(&points);
    let coords = geometry::spherical_coordinates(&points, centre)?;
    let samples = Samples::radial(&coords.theta, &coords.phi, &coords.r);
    let options = FitOptions::new(lmax, nu, Regulariser::LaplaceBeltrami);
    let (fit, _route) = shrs::routes::fit(&samples, &options, None, &shrs::fit::never)?;
    println!("n {}  k {}  msd {:.6e}  xsd {:.6e}", points.len(), fit.coefficients.len(), fit.msd, fit.xsd);

    let surface = remesh::remesh(&fit.coefficients, lmax, centre, &sphere::icosphere(4)?)?;
    let mut file = std::io::BufWriter::new(std::fs::File::create(&output)?);
    writeln!(file, "OFF\n{} {} 0", surface.vertices.len(), surface.faces.len())?;
    for [x, y, z] in &surface.vertices {
        writeln!(file, "{x} {y} {z}")?;
    }
    for [a, b, c] in &surface.faces {
        writeln!(file, "3 {a} {b} {c}")?;
    }
    println!("wrote {output}: {} vertices, {} faces", surface.vertices.len(), surface.faces.len());
    Ok(())
}
