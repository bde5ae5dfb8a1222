//! The planar passes: the map's faces relaxed as springs in the plane of a cut face, and the corners they are pinned to.

use super::*;

/// The inverse stereographic projection of plane point `(x, y)` onto the unit sphere.
#[inline]
pub(super) fn from_plane(x: f64, y: f64) -> [f64; 3] {
    let r2 = x * x + y * y;
    [2.0 * x / (1.0 + r2), 2.0 * y / (1.0 + r2), (r2 - 1.0) / (1.0 + r2)]
}

/// Cotangent of the angle at `p` in triangle `(p, q, r)`.
pub(super) fn cot(p: DVec3, q: DVec3, r: DVec3) -> f64 {
    let (u, v) = (q - p, r - p);
    u.dot(v) / u.cross(v).length().max(f64::MIN_POSITIVE)
}

/// A pass stops the sequence unless it lowers the mean |log ratio| by this fraction.
pub(super) const PASS_GAIN: f64 = 0.03;

/// The best iterate so far: fewest flips, then lowest mean |log ratio|.
pub(super) struct Best {
    pub(super) flips: usize,
    pub(super) mean_abs_log: f64,
    pub(super) step: usize,
    pub(super) sphere: Vec<[f64; 3]>,
}

pub(super) struct Pass {
    pub(super) best: Option<Best>,
    pub(super) start: AreaDistortion,
    pub(super) steps: usize,
}

/// Per unknown vertex, the springs at it: (other vertex, weight slot `3·face + corner`),
/// in face order, so residuals can be gathered per vertex in parallel and still be summed
/// in the same order as a scatter over faces.
pub(super) struct Springs {
    pub(super) start: Vec<usize>,
    pub(super) entries: Vec<(u32, u32)>,
    pub(super) vertex: Vec<u32>,
}

impl Springs {
    pub(super) fn new(faces: &[[u32; 3]], cut: usize, unknown: &[u32], nu: usize) -> Springs {
        let edges = || {
            faces
                .iter()
                .enumerate()
                .filter(move |&(f, _)| f != cut)
                .flat_map(|(f, face)| (0..3).map(move |k| (face[(k + 1) % 3] as usize, face[(k + 2) % 3] as usize, (3 * f + k) as u32)))
        };
        let mut start = vec![0usize; nu + 1];
        let mut vertex = vec![0u32; nu];
        for (v, &u) in unknown.iter().enumerate() {
            if u != u32::MAX {
                vertex[u as usize] = v as u32;
            }
        }
        for (a, b, _) in edges() {
            for v in [a, b] {
                if unknown[v] != u32::MAX {
                    start[unknown[v] as usize + 1] += 1;
                }
            }
        }
        for u in 0..nu {
            start[u + 1] += start[u];
        }
        let mut fill = start.clone();
        let mut entries = vec![(0u32, 0u32); start[nu]];
        for (a, b, slot) in edges() {
            for (v, other) in [(a, b), (b, a)] {
                if unknown[v] != u32::MAX {
                    let u = unknown[v] as usize;
                    entries[fill[u]] = (other as u32, slot);
                    fill[u] += 1;
                }
            }
        }
        Springs { start, entries, vertex }
    }

    /// `Σ w (x_other − x_v)` per unknown, summed in double-double: nearby coordinates
    /// subtract exactly and the product's rounding error is exact by FMA.
    pub(super) fn residual(&self, weights: &[f64], plane: &[[f64; 2]]) -> Vec<[Compensated; 2]> {
        // Without the `fma` target feature `mul_add` is a library call per spring, which
        // made this about as costly as the factorisation; the hardware instruction gives
        // the same, exactly rounded, result.
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has FMA, checked just above.
            return (0..self.vertex.len()).into_par_iter().map(|u| unsafe { self.residual_at_fma(u, weights, plane) }).collect();
        }
        (0..self.vertex.len()).into_par_iter().map(|u| self.residual_at(u, weights, plane)).collect()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "fma")]
    unsafe fn residual_at_fma(&self, u: usize, weights: &[f64], plane: &[[f64; 2]]) -> [Compensated; 2] {
        self.residual_at(u, weights, plane)
    }

    #[inline(always)]
    pub(super) fn residual_at(&self, u: usize, weights: &[f64], plane: &[[f64; 2]]) -> [Compensated; 2] {
        let v = self.vertex[u] as usize;
        let mut sum = [Compensated::default(); 2];
        for &(other, slot) in &self.entries[self.start[u]..self.start[u + 1]] {
            let w = weights[slot as usize];
            for c in 0..2 {
                let d = plane[other as usize][c] - plane[v][c];
                let product = w * d;
                sum[c].add(product, w.mul_add(d, -product));
            }
        }
        sum
    }
}

/// The cut triangle with its own shape in the plane, centred, with RMS corner radius `radius`.
pub(super) fn own_shape_corners(geometry: &[[f64; 3]], boundary: [u32; 3], radius: f64) -> Result<[[f64; 2]; 3]> {
    let p = |i: u32| DVec3::from_array(geometry[i as usize]);
    let (pa, pb, pc) = (p(boundary[0]), p(boundary[1]), p(boundary[2]));
    let (lab, lac) = ((pb - pa).length(), (pc - pa).length());
    let cos = ((pb - pa).dot(pc - pa) / (lab * lac)).clamp(-1.0, 1.0);
    let mut corners = [[0.0, 0.0], [lab, 0.0], [lac * cos, lac * (1.0 - cos * cos).sqrt()]];
    let mean = [(corners[0][0] + corners[1][0] + corners[2][0]) / 3.0, (corners[0][1] + corners[1][1] + corners[2][1]) / 3.0];
    corners.iter_mut().for_each(|c| {
        c[0] -= mean[0];
        c[1] -= mean[1];
    });
    let rms = (corners.iter().map(|c| c[0] * c[0] + c[1] * c[1]).sum::<f64>() / 3.0).sqrt();
    if !(rms > 0.0) {
        return Err(ShrsError::Internal("the cut face is degenerate".into()));
    }
    let scale = radius / rms;
    corners.iter_mut().for_each(|c| {
        c[0] *= scale;
        c[1] *= scale;
    });
    Ok(corners)
}

/// On a later pass the geometry is a sphere map: turn it so the cut face's centroid is the
/// north pole and project the corners stereographically, so the pass's first solve
/// reproduces that map instead of starting over. `None` if they come out degenerate.
pub(super) fn projected_corners(sphere: &[[f64; 3]], boundary: [u32; 3]) -> Option<[[f64; 2]; 3]> {
    let p = boundary.map(|i| DVec3::from_array(sphere[i as usize]));
    let pole = (p[0] + p[1] + p[2]).normalize_or_zero();
    if pole == DVec3::ZERO {
        return None;
    }
    let (e1, e2) = pole.any_orthonormal_pair();
    let corners = p.map(|q| {
        let denominator = 1.0 - q.dot(pole);
        [q.dot(e1) / denominator, q.dot(e2) / denominator]
    });
    let [a, b, c] = corners;
    let signed = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    (signed > 0.0 && corners.iter().flatten().all(|x| x.is_finite())).then_some(corners)
}

/// One planar convex-combination map with area reweighting, over `geometry`'s cotangent
/// weights, the face `cut` removed and its corners pinned at `corners`.
#[allow(clippy::too_many_arguments)]
pub(super) fn planar_pass(
    geometry: &[[f64; 3]],
    faces: &[[u32; 3]],
    cut: usize,
    corners: [[f64; 2]; 3],
    mesh_areas: &[f64],
    options: &MapOptions,
    refinement_rounds: usize,
    interrupt: Interrupt<'_>,
    vertex_faces: &(Vec<u32>, Vec<u32>),
    first_step: usize,
) -> Result<Pass> {
    let n = geometry.len();
    let nf = faces.len();
    let boundary = faces[cut];
    let welded = geometry;
    // Unknowns: every vertex but the three on the cut.
    const FIXED: u32 = u32::MAX;
    const WEIGHT_RANGE: f64 = 1e12;
    let mut unknown = vec![0u32; n];
    let mut count = 0u32;
    for (v, slot) in unknown.iter_mut().enumerate() {
        if boundary.contains(&(v as u32)) {
            *slot = FIXED;
        } else {
            *slot = count;
            count += 1;
        }
    }
    let nu = count as usize;
    let springs = Springs::new(faces, cut, &unknown, nu);

    // Positive spring weights per face corner (for the edge opposite it), from the
    // cotangent weights clamped into a range where Floater's theorem applies and the
    // system stays well conditioned.
    let mut weights: Vec<f64> = faces
        .par_iter()
        .flat_map_iter(|f| {
            let [a, b, c] = f.map(|i| DVec3::from_array(welded[i as usize]));
            [cot(a, b, c), cot(b, c, a), cot(c, a, b)].map(|t| 0.5 * t.clamp(1e-3, 1e3))
        })
        .collect();

    // The sparsity pattern, in the order each step adds its values.
    let mut pairs: Vec<Pair<usize, usize>> = Vec::with_capacity(9 * nf);
    for (f, face) in faces.iter().enumerate() {
        if f == cut {
            continue;
        }
        for k in 0..3 {
            let (a, b) = (unknown[face[(k + 1) % 3] as usize], unknown[face[(k + 2) % 3] as usize]);
            if a != FIXED {
                pairs.push(Pair { row: a as usize, col: a as usize });
            }
            if b != FIXED {
                pairs.push(Pair { row: b as usize, col: b as usize });
            }
            if a != FIXED && b != FIXED {
                pairs.push(Pair { row: a.max(b) as usize, col: a.min(b) as usize });
            }
        }
    }
    let solver_error = |what: &str| ShrsError::Internal(format!("sparse solve of the spherical map failed: {what}"));
    let (symbolic, _) = SymbolicSparseColMat::try_new_from_indices(nu, nu, &pairs).map_err(|e| solver_error(&format!("{e:?}")))?;
    let mut factor = cholesky::Cholesky::new(symbolic.as_ref(), 2)?;
    // Where each entry of `pairs` lands among the matrix's stored values, so a step adds
    // its weights in place instead of having them sorted into the pattern.
    let (col_ptr, row_idx) = (symbolic.col_ptr(), symbolic.row_idx());
    let slots = pairs
        .iter()
        .map(|pair| {
            let rows = &row_idx[col_ptr[pair.col]..col_ptr[pair.col + 1]];
            rows.binary_search(&pair.row).map(|at| col_ptr[pair.col] + at).map_err(|_| solver_error("an entry outside its own pattern"))
        })
        .collect::<Result<Vec<usize>>>()?;
    let mut values = vec![0.0; row_idx.len()];
    let mut rhs = Mat::<f64>::zeros(nu, 2);
    let mut plane = vec![[0.0f64; 2]; n];
    for (slot, &v) in boundary.iter().enumerate() {
        plane[v as usize] = corners[slot];
    }
    let keep = |f: usize| f != cut;
    let mut best: Option<Best> = None;
    let mut conformal_distortion = AreaDistortion::default();
    let mut iterations = 0;
    let mut last_weights = weights.clone();
    let mut last_ratios: Vec<f64> = Vec::new();
    let mut exponent = options.stiffness_exponent;
    let mut rejected = 0;
    let mut since_best = 0;
    let budget = options.max_iterations.saturating_sub(first_step);
    for step in 0..=budget {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        values.fill(0.0);
        rhs.fill(0.0);
        let mut slot = slots.iter();
        let mut add = |w: f64| {
            if let Some(&at) = slot.next() {
                values[at] += w;
            }
        };
        for (f, face) in faces.iter().enumerate() {
            if f == cut {
                continue;
            }
            for k in 0..3 {
                let w = weights[3 * f + k];
                let (va, vb) = (face[(k + 1) % 3], face[(k + 2) % 3]);
                let (a, b) = (unknown[va as usize], unknown[vb as usize]);
                if a != FIXED {
                    add(w);
                    if b == FIXED {
                        rhs[(a as usize, 0)] += w * plane[vb as usize][0];
                        rhs[(a as usize, 1)] += w * plane[vb as usize][1];
                    }
                }
                if b != FIXED {
                    add(w);
                    if a == FIXED {
                        rhs[(b as usize, 0)] += w * plane[va as usize][0];
                        rhs[(b as usize, 1)] += w * plane[va as usize][1];
                    }
                }
                if a != FIXED && b != FIXED {
                    add(-w);
                }
            }
        }
        let matrix = SparseColMatRef::new(symbolic.as_ref(), &values);
        factor.factor(matrix)?;
        factor.solve(rhs.as_mut());
        let store = |plane: &mut Vec<[f64; 2]>, x: &Mat<f64>, add: bool| {
            for v in 0..n {
                let u = unknown[v];
                if u != FIXED {
                    let (x0, x1) = (x[(u as usize, 0)], x[(u as usize, 1)]);
                    plane[v] = if add { [plane[v][0] + x0, plane[v][1] + x1] } else { [x0, x1] };
                }
            }
        };
        store(&mut plane, &rhs, false);
        // Area correction drives the weights over many orders of magnitude; the forward
        // error of one solve then folds the smallest triangles. Iterative refinement with
        // residuals accumulated in double-double arithmetic recovers the lost digits.
        for _ in 0..refinement_rounds {
            let residual = springs.residual(&weights, &plane);
            for (u, r) in residual.iter().enumerate() {
                rhs[(u, 0)] = r[0].value();
                rhs[(u, 1)] = r[1].value();
            }
            factor.solve(rhs.as_mut());
            store(&mut plane, &rhs, true);
        }
        if let Some(v) = plane.iter().position(|q| !(q[0].is_finite() && q[1].is_finite())) {
            return Err(ShrsError::NonFiniteResult { what: "spherical map", index: v });
        }
        let mut sphere: Vec<[f64; 3]> = plane.par_iter().with_min_len(SERIAL_BELOW).map(|q| from_plane(q[0], q[1])).collect();
        let flips = untangle(&mut sphere, faces, cut, vertex_faces);
        let sphere_areas: Vec<f64> = face_areas(&sphere, faces).into_iter().map(|a| a.max(f64::MIN_POSITIVE)).collect();
        let ratios = area_ratios(&sphere_areas, mesh_areas, keep);
        // Only the mean steers the steps; the percentiles are reported for the start alone.
        let stats = if step == 0 {
            summarise(&ratios)
        } else {
            AreaDistortion { mean_abs_log: mean_abs_log(&ratios), ..AreaDistortion::default() }
        };
        if step == 0 {
            conformal_distortion = stats;
        }
        iterations = step;
        let better = match &best {
            None => true,
            Some(b) => (flips, stats.mean_abs_log) < (b.flips, b.mean_abs_log),
        };
        if better {
            best = Some(Best { flips, mean_abs_log: stats.mean_abs_log, step: first_step + step, sphere });
            since_best = 0;
        } else {
            since_best += 1;
        }
        // The reweighting does not settle: past its best the weights keep spreading and the
        // distortion climbs again. A fresh pass from the best map does better than going on.
        if since_best > PATIENCE {
            break;
        }
        // The mean |log| is not monotone along the reweighting, so any flip-free iterate
        // is followed; a folded one sends the step back with a shorter exponent.
        if flips == 0 || step == 0 {
            last_weights.clone_from(&weights);
            last_ratios = ratios;
            exponent = (exponent * 1.5).min(options.stiffness_exponent);
            rejected = 0;
        } else {
            exponent *= 0.5;
            weights.clone_from(&last_weights);
            rejected += 1;
            // A stalled pass is better ended: the next one restarts from its best map.
            if rejected >= STALL || exponent < options.stiffness_exponent / 64.0 {
                break;
            }
        }
        if step == budget {
            break;
        }
        // Weak springs where the sphere gives too little area; the clamp keeps one step
        // from overshooting, and the renormalisation keeps the weights near 1.
        weights.par_chunks_mut(3).zip(last_ratios.par_iter()).with_min_len(SERIAL_BELOW).for_each(|(w, r)| {
            let factor = r.powf(exponent).clamp(0.1, 10.0);
            w.iter_mut().for_each(|x| *x *= factor);
        });
        let mean_weight = weights.iter().sum::<f64>() / weights.len() as f64;
        // Beyond this spread the Laplacian is too ill-conditioned for double precision and
        // the rounding error itself folds triangles.
        weights.iter_mut().for_each(|w| *w = (*w / mean_weight).clamp(1.0 / WEIGHT_RANGE, WEIGHT_RANGE));
    }
    Ok(Pass { best, start: conformal_distortion, steps: iterations })
}
