//! The discrete biharmonic interpolant over a patch: unknown values at the patch's interior
//! vertices, known ones on the hole's loop and the input's ring beyond it.
//!
//! With `C` a symmetric Laplacian of the patch and the faces around the loop (the cotangent
//! one, or the graph one, degree minus adjacency) and `A_k` each row vertex's area, the
//! interior values minimise `Σ_k (C x)_k² / A_k` over the interior and loop vertices `k`,
//! the discrete `∫(Δx)²`. Its normal equations `C_{K,I}ᵀ A⁻¹ C_{K,I} x_I = −C_{K,I}ᵀ A⁻¹ C_{K,B} x_B`
//! are CGAL's fairing system `(L²)_I x = 0` with `L = A⁻¹C`, multiplied through by `A_I`,
//! so they are symmetric positive definite (the interior block of `C` is, with the loop
//! fixed). Fixing two rings makes the result meet the known values with their slope, not
//! only their position.
//!
//! The graph Laplacian ignores the triangles' shape, so on an irregular patch (long thin
//! rim triangles, a lattice meeting a finer loop) its "smooth" solution is smooth in index
//! space only, and shows facets; cotangent weights are the surface's own Laplace–Beltrami
//! operator and reproduce a linear field on any flat triangulation.

use std::collections::BTreeMap;

use faer::sparse::{Pair, SparseColMat, SymbolicSparseColMat};
use faer::Mat;
use glam::DVec3;

use crate::error::{Result, ShrsError};
use crate::spherical_map::cholesky::Cholesky;

/// One row of `C`: its weight `1 / A_k` in the energy and its entries (local index, value).
#[derive(Debug, Clone)]
pub(crate) struct Row {
    pub(crate) weight: f64,
    pub(crate) entries: Vec<(usize, f64)>,
}

/// The graph Laplacian's rows, unweighted: `neighbours[k]` lists row `k`'s neighbours.
pub(crate) fn uniform_rows(neighbours: &[Vec<usize>]) -> Vec<Row> {
    neighbours
        .iter()
        .enumerate()
        .map(|(k, around)| {
            let mut entries = Vec::with_capacity(around.len() + 1);
            entries.push((k, around.len() as f64));
            entries.extend(around.iter().map(|&j| (j, -1.0)));
            Row { weight: 1.0, entries }
        })
        .collect()
}

/// Bounds on an edge's cotangent weight `(cot α + cot β) / 2`: an obtuse pair of opposite
/// angles makes it negative, which breaks the maximum principle and lets the fill overshoot
/// its rim, and a sliver makes it huge, which pins two vertices together. The bounds leave
/// every triangle with angles between about 3° and 175° as it is (an equilateral grid's
/// weight is 1/√3).
const MIN_WEIGHT: f64 = 1e-2;
const MAX_WEIGHT: f64 = 1e1;

/// The cotangent Laplacian's rows `0..rows` over `triangles` (local indices into
/// `positions`; every triangle that has a row vertex must be listed), each weighted by
/// `1 / A_k`, with `A_k` a third of the area of the triangles at `k` (floored at a
/// thousandth of the mean, so a degenerate fan cannot dominate).
pub(crate) fn cotangent_rows(rows: usize, triangles: &[[usize; 3]], positions: &[DVec3]) -> Vec<Row> {
    let mut edges: BTreeMap<(usize, usize), f64> = BTreeMap::new();
    let mut area = vec![0.0; rows];
    for t in triangles {
        let p = t.map(|i| positions[i]);
        let doubled = (p[1] - p[0]).cross(p[2] - p[0]).length();
        for c in 0..3 {
            let (a, b) = (t[(c + 1) % 3], t[(c + 2) % 3]);
            let (u, v) = (p[(c + 1) % 3] - p[c], p[(c + 2) % 3] - p[c]);
            // cot of the angle at corner c, which faces edge (a, b).
            let cot = u.dot(v) / doubled.max(f64::MIN_POSITIVE);
            if a < rows || b < rows {
                *edges.entry((a.min(b), a.max(b))).or_insert(0.0) += 0.5 * cot;
            }
            if t[c] < rows {
                area[t[c]] += doubled / 6.0;
            }
        }
    }
    let mean = area.iter().sum::<f64>() / rows.max(1) as f64;
    let mut out: Vec<Row> = area
        .iter()
        .enumerate()
        .map(|(k, &a)| Row { weight: 1.0 / a.max(1e-3 * mean).max(f64::MIN_POSITIVE), entries: vec![(k, 0.0)] })
        .collect();
    for (&(a, b), &w) in &edges {
        let w = if w.is_finite() { w.clamp(MIN_WEIGHT, MAX_WEIGHT) } else { MAX_WEIGHT };
        for (x, y) in [(a, b), (b, a)] {
            if x < rows {
                out[x].entries[0].1 += w;
                out[x].entries.push((y, -w));
            }
        }
    }
    out
}

/// Solve for `unknowns` values of `columns` components, minimising `Σ_k weight_k (row_k · x)²`
/// over `rows` (the unknowns `0..unknowns` and the loop after them); indices `>= unknowns`
/// are known, with values `known[(j - unknowns) * columns + c]`.
pub(crate) fn biharmonic(unknowns: usize, rows: &[Row], known: &[f64], columns: usize) -> Result<Vec<f64>> {
    if unknowns == 0 {
        return Ok(Vec::new());
    }
    // Triplets (col, row) of the lower triangle, summed after a stable sort, so duplicates
    // add in the order they were made (a map per entry cost most of a cap's time).
    let mut triplets: Vec<((usize, usize), f64)> = Vec::new();
    let mut rhs = Mat::<f64>::zeros(unknowns, columns);
    let mut fixed = vec![0.0; columns];
    for Row { weight, entries: row } in rows {
        // This row's known part, per component.
        fixed.iter_mut().for_each(|f| *f = 0.0);
        for &(j, w) in row {
            if j >= unknowns {
                let values = &known[(j - unknowns) * columns..(j - unknowns + 1) * columns];
                for (f, v) in fixed.iter_mut().zip(values) {
                    *f += w * v;
                }
            }
        }
        for &(i, wi) in row.iter().filter(|(i, _)| *i < unknowns) {
            for c in 0..columns {
                rhs[(i, c)] -= weight * wi * fixed[c];
            }
            for &(j, wj) in row.iter().filter(|(j, _)| *j < unknowns && *j >= i) {
                triplets.push(((i, j), weight * wi * wj));
            }
        }
    }
    triplets.sort_by_key(|t| t.0);
    let mut pairs: Vec<Pair<usize, usize>> = Vec::with_capacity(triplets.len());
    let mut values: Vec<f64> = Vec::with_capacity(triplets.len());
    for ((col, row), v) in triplets {
        match pairs.last() {
            Some(last) if last.row == row && last.col == col => *values.last_mut().expect("a value per pair") += v,
            _ => {
                pairs.push(Pair { row, col });
                values.push(v);
            }
        }
    }
    let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(unknowns, unknowns, &pairs)
        .map_err(|e| ShrsError::Internal(format!("the patch's fairing matrix: {e:?}")))?;
    let sparse = SparseColMat::new_from_argsort(symbolic.clone(), &argsort, &values)
        .map_err(|e| ShrsError::Internal(format!("the patch's fairing matrix: {e:?}")))?;
    let mut factor = Cholesky::new(symbolic.as_ref(), columns)?;
    factor.factor(sparse.as_ref())?;
    factor.solve(rhs.as_mut());
    let mut out = vec![0.0; unknowns * columns];
    for i in 0..unknowns {
        for c in 0..columns {
            out[i * columns + c] = rhs[(i, c)];
        }
    }
    if let Some(index) = out.iter().position(|v| !v.is_finite()) {
        return Err(ShrsError::NonFiniteResult { what: "patch vertex", index: index / columns });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a path graph the biharmonic interpolant of a line is that line: its second
    /// difference is zero. The path 8-6-0-1-2-3-4-5-7-9 has interior 0..6, the
    /// loop 6 and 7 (rows used) and the ring 8 and 9, all known on the line 2t + 1.
    #[test]
    fn a_line_is_reproduced_on_a_path() {
        let t = |v: usize| [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 1.0, 8.0, 0.0, 9.0][v];
        let path = [8usize, 6, 0, 1, 2, 3, 4, 5, 7, 9];
        let mut neighbours = vec![Vec::new(); 8];
        for w in path.windows(2) {
            for (a, b) in [(w[0], w[1]), (w[1], w[0])] {
                if a < 8 {
                    neighbours[a].push(b);
                }
            }
        }
        let rows = uniform_rows(&neighbours);
        let known: Vec<f64> = (6..10).map(|v| 2.0 * t(v) + 1.0).collect();
        let x = biharmonic(6, &rows, &known, 1).unwrap();
        for (v, value) in x.iter().enumerate() {
            assert!((value - (2.0 * t(v) + 1.0)).abs() < 1e-10, "{v}: {value}");
        }
        // Its fourth difference is zero too, so a cubic is also reproduced exactly.
        let cubic = |t: f64| t * t * t - 4.0 * t;
        let y = biharmonic(6, &rows, &(6..10).map(|v| cubic(t(v))).collect::<Vec<_>>(), 1).unwrap();
        for (v, value) in y.iter().enumerate() {
            assert!((value - cubic(t(v))).abs() < 1e-9, "{v}: {value}");
        }
    }

    /// A hexagonal patch of the unit triangular lattice, axial coordinates `(q, r)` at
    /// `q·(1, 0) + r·(1/2, √3/2)`, out to hexagonal distance 4: local order by distance (≤ 2
    /// unknown, 3 the loop, 4 the ring), each point moved by `jitter` times a fixed
    /// pseudo-random offset, and every lattice triangle on those points.
    fn lattice(jitter: f64) -> (usize, usize, Vec<DVec3>, Vec<[usize; 3]>) {
        let distance = |q: i32, r: i32| (q.abs() + r.abs() + (q + r).abs()) / 2;
        let mut cells: Vec<(i32, i32)> =
            (-4..=4).flat_map(|q| (-4..=4).map(move |r| (q, r))).filter(|&(q, r)| distance(q, r) <= 4).collect();
        cells.sort_by_key(|&(q, r)| (distance(q, r), q, r));
        let index = |q: i32, r: i32| cells.iter().position(|&c| c == (q, r));
        let positions = cells
            .iter()
            .enumerate()
            .map(|(i, &(q, r))| {
                let i = i as f64;
                DVec3::new(
                    q as f64 + 0.5 * r as f64 + jitter * (7.1 * i).sin(),
                    0.75f64.sqrt() * r as f64 + jitter * (3.3 * i + 1.0).cos(),
                    0.0,
                )
            })
            .collect();
        let mut triangles = Vec::new();
        // A cell's second triangle leaves out its base corner, which may lie beyond the patch.
        for (q, r) in (-5..=4).flat_map(|q| (-5..=4).map(move |r| (q, r))) {
            for t in [[(q, r), (q + 1, r), (q, r + 1)], [(q + 1, r), (q + 1, r + 1), (q, r + 1)]] {
                if let [Some(a), Some(b), Some(c)] = t.map(|(q, r)| index(q, r)) {
                    triangles.push([a, b, c]);
                }
            }
        }
        let unknowns = cells.iter().filter(|&&(q, r)| distance(q, r) <= 2).count();
        let rows = cells.iter().filter(|&&(q, r)| distance(q, r) <= 3).count();
        (unknowns, rows, positions, triangles)
    }

    /// On the equilateral lattice every angle is 60°, so every edge weighs
    /// `(cot 60° + cot 60°) / 2 = 1/√3`, the diagonal is `6/√3`, and a vertex's area is a
    /// third of six triangles of `√3/4`: `√3/2`.
    #[test]
    fn cotangent_weights_of_the_equilateral_lattice() {
        let (_, rows, positions, triangles) = lattice(0.0);
        assert_eq!(rows, 37);
        for row in cotangent_rows(rows, &triangles, &positions) {
            assert!((row.weight - 2.0 / 3f64.sqrt()).abs() < 1e-12, "{}", row.weight);
            assert_eq!(row.entries.len(), 7);
            assert!((row.entries[0].1 - 6.0 / 3f64.sqrt()).abs() < 1e-12);
            for &(_, w) in &row.entries[1..] {
                assert!((w + 1.0 / 3f64.sqrt()).abs() < 1e-12, "{w}");
            }
        }
    }

    /// The cotangent Laplacian of a flat triangulation annihilates the coordinates at every
    /// interior vertex, whatever the triangles' shapes (`Σ_j w_ij (p_j − p_i) = 0`, the
    /// discrete form of `Δx = 0`), so the biharmonic fill of an affine field is that field
    /// exactly. The graph Laplacian's fill is not, on a jittered lattice.
    #[test]
    fn cotangent_fairing_reproduces_an_affine_field_on_an_irregular_flat_patch() {
        let (unknowns, rows, positions, triangles) = lattice(0.17);
        let cot = cotangent_rows(rows, &triangles, &positions);
        for row in &cot {
            let moment = row.entries.iter().map(|&(j, w)| w * positions[j]).sum::<DVec3>();
            assert!(moment.length() < 1e-12, "{moment}");
        }
        let field = |p: DVec3| 3.0 * p.x - 2.0 * p.y + 0.5;
        let known: Vec<f64> = positions[unknowns..].iter().map(|&p| field(p)).collect();
        let x = biharmonic(unknowns, &cot, &known, 1).unwrap();
        for (v, value) in x.iter().enumerate() {
            assert!((value - field(positions[v])).abs() < 1e-10, "{v}: {value} vs {}", field(positions[v]));
        }
        let mut neighbours = vec![Vec::new(); rows];
        for t in &triangles {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                for (x, y) in [(a, b), (b, a)] {
                    if x < rows && !neighbours[x].contains(&y) {
                        neighbours[x].push(y);
                    }
                }
            }
        }
        let graph = biharmonic(unknowns, &uniform_rows(&neighbours), &known, 1).unwrap();
        let worst = graph.iter().enumerate().map(|(v, value)| (value - field(positions[v])).abs()).fold(0.0, f64::max);
        assert!(worst > 1e-3, "{worst}");
    }

    /// An obtuse pair of opposite angles gives a negative weight, and a sliver a huge one;
    /// both are clamped. The flat quad (0,0), (1,0), (1,1), (0,1) split along 0–2 has right
    /// angles opposite the diagonal (weight 0, clamped up) and 45° elsewhere (cot 1).
    #[test]
    fn cotangent_weights_are_clamped() {
        let positions = [DVec3::ZERO, DVec3::X, DVec3::new(1.0, 1.0, 0.0), DVec3::Y];
        let rows = cotangent_rows(4, &[[0, 1, 2], [0, 2, 3]], &positions);
        let weight = |a: usize, b: usize| -rows[a].entries.iter().find(|e| e.0 == b).unwrap().1;
        assert!((weight(0, 2) - MIN_WEIGHT).abs() < 1e-15);
        assert!((weight(0, 1) - 0.5).abs() < 1e-12);
        let sliver = [DVec3::ZERO, DVec3::X, DVec3::new(0.5, 1e-9, 0.0)];
        let rows = cotangent_rows(3, &[[0, 1, 2]], &sliver);
        let weight = -rows[0].entries.iter().find(|e| e.0 == 1).unwrap().1;
        assert_eq!(weight, MIN_WEIGHT, "the 180° angle's cot is -1e9");
        let weight = -rows[0].entries.iter().find(|e| e.0 == 2).unwrap().1;
        assert_eq!(weight, MAX_WEIGHT);
    }
}
