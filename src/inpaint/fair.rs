//! The discrete biharmonic interpolant over a patch: unknown values at the patch's interior
//! vertices, known ones on the hole's loop and the input's ring beyond it.
//!
//! With `L` the graph Laplacian (degree minus adjacency) of the patch and the faces around
//! the loop, the interior values minimise `Σ_k ((L x)_k)²` over the interior and loop
//! vertices `k`: the normal equations `L_{K,I}ᵀ L_{K,I} x_I = −L_{K,I}ᵀ L_{K,B} x_B` are
//! symmetric positive definite (the interior block of `L` is, with the loop fixed), and
//! fixing two rings makes the result meet the known values with their slope, not only
//! their position.

use std::collections::BTreeMap;

use faer::sparse::{Pair, SparseColMat, SymbolicSparseColMat};
use faer::Mat;

use crate::error::{Result, ShrsError};
use crate::spherical_map::cholesky::Cholesky;

/// Solve for `unknowns` values of `columns` components. `neighbours[k]` lists the
/// neighbours of local vertex `k` for every vertex whose Laplacian row is used (the
/// unknowns `0..unknowns` and the loop after them); indices `>= unknowns` are known, with
/// values `known[(j - unknowns) * columns + c]`.
pub(crate) fn biharmonic(unknowns: usize, neighbours: &[Vec<usize>], known: &[f64], columns: usize) -> Result<Vec<f64>> {
    if unknowns == 0 {
        return Ok(Vec::new());
    }
    let mut matrix: BTreeMap<(usize, usize), f64> = BTreeMap::new();
    let mut rhs = Mat::<f64>::zeros(unknowns, columns);
    let mut row: Vec<(usize, f64)> = Vec::new();
    for (k, around) in neighbours.iter().enumerate() {
        row.clear();
        row.push((k, around.len() as f64));
        row.extend(around.iter().map(|&j| (j, -1.0)));
        // This row's known part, per component.
        let mut fixed = vec![0.0; columns];
        for &(j, w) in &row {
            if j >= unknowns {
                for (c, f) in fixed.iter_mut().enumerate() {
                    *f += w * known[(j - unknowns) * columns + c];
                }
            }
        }
        for &(i, wi) in row.iter().filter(|(i, _)| *i < unknowns) {
            for c in 0..columns {
                rhs[(i, c)] -= wi * fixed[c];
            }
            for &(j, wj) in row.iter().filter(|(j, _)| *j < unknowns && *j >= i) {
                *matrix.entry((j, i)).or_insert(0.0) += wi * wj;
            }
        }
    }
    let pairs: Vec<Pair<usize, usize>> = matrix.keys().map(|&(row, col)| Pair { row, col }).collect();
    let values: Vec<f64> = matrix.values().copied().collect();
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
        let known: Vec<f64> = (6..10).map(|v| 2.0 * t(v) + 1.0).collect();
        let x = biharmonic(6, &neighbours, &known, 1).unwrap();
        for (v, value) in x.iter().enumerate() {
            assert!((value - (2.0 * t(v) + 1.0)).abs() < 1e-10, "{v}: {value}");
        }
        // Its fourth difference is zero too, so a cubic is also reproduced exactly.
        let cubic = |t: f64| t * t * t - 4.0 * t;
        let y = biharmonic(6, &neighbours, &(6..10).map(|v| cubic(t(v))).collect::<Vec<_>>(), 1).unwrap();
        for (v, value) in y.iter().enumerate() {
            assert!((value - cubic(t(v))).abs() < 1e-9, "{v}: {value}");
        }
    }
}
