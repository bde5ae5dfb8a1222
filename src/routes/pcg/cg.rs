//! The conjugate-gradient iteration itself, its Lanczos condition estimate and its stopping rules.

use super::*;

/// The extreme eigenvalues' ratio of the symmetric tridiagonal Lanczos matrix of a CG run,
/// from its step lengths `alpha` and residual ratios `beta`.
pub(super) fn lanczos_condition(alpha: &[f64], beta: &[f64]) -> f64 {
    match lanczos_extremes(alpha, beta) {
        None => 1.0,
        Some((smallest, largest)) if smallest > 0.0 => largest / smallest,
        Some(_) => f64::INFINITY,
    }
}

/// The smallest and largest eigenvalues (Ritz values) of the Lanczos matrix of a CG run;
/// `None` before its first step.
pub(super) fn lanczos_extremes(alpha: &[f64], beta: &[f64]) -> Option<(f64, f64)> {
    let n = alpha.len();
    if n == 0 {
        return None;
    }
    let mut diagonal = vec![0.0; n];
    let mut off = vec![0.0; n.saturating_sub(1)];
    for j in 0..n {
        diagonal[j] = 1.0 / alpha[j] + if j > 0 { beta[j - 1] / alpha[j - 1] } else { 0.0 };
        if j + 1 < n {
            off[j] = beta[j].sqrt() / alpha[j];
        }
    }
    // Sturm counts: the number of eigenvalues below `x`.
    let below = |x: f64| {
        let mut count = 0;
        let mut q = 1.0;
        for j in 0..n {
            let e2 = if j > 0 { off[j - 1] * off[j - 1] } else { 0.0 };
            q = diagonal[j] - x - if j > 0 { e2 / q } else { 0.0 };
            if q == 0.0 {
                q = f64::MIN_POSITIVE;
            }
            if q < 0.0 {
                count += 1;
            }
        }
        count
    };
    let radius = (0..n)
        .map(|j| diagonal[j].abs() + if j > 0 { off[j - 1].abs() } else { 0.0 } + if j + 1 < n { off[j].abs() } else { 0.0 })
        .fold(0.0f64, f64::max);
    let bisect = |index: usize| {
        let (mut lo, mut hi) = (0.0, radius);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if below(mid) > index {
                hi = mid;
            } else {
                lo = mid;
            }
            if hi - lo <= 1e-15 * hi {
                break;
            }
        }
        0.5 * (lo + hi)
    };
    Some((bisect(0), bisect(n - 1)))
}

/// Why a column cannot be certified within the cap, judged by how fast its residual fell
/// over the latter half of its iterations: `None` while it may still make it.
/// `checks` are its `(iteration, relative residual)` at earlier periodic checks.
///
/// Not the average rate since the start: CG falls fastest at first, and an
/// ill-conditioned system then crawls (the unregularised mannequin at lmax 60 sat near
/// 1e-4 for hundreds of iterations before reaching its cap). Nor the last few
/// iterations: the residual is not monotone, and well-posed systems that take a few
/// hundred iterations have stretches where it rises. The projection must also overshoot
/// twice the cap before it counts, because CG often speeds up as it resolves the
/// extreme eigenvalues.
pub(super) fn hopeless(
    checks: &[(usize, f64)],
    iterations: usize,
    relative: f64,
    condition: f64,
    cap: usize,
    target: f64,
) -> Option<String> {
    let &(then, before) = checks.iter().rev().find(|&&(at, _)| 2 * at <= iterations)?;
    if iterations < 40 || iterations <= then || !(before > 0.0) {
        return None;
    }
    let goal = target / condition.max(1.0);
    if relative <= goal {
        return None;
    }
    let rate = (relative / before).powf(1.0 / (iterations - then) as f64);
    let needed = if rate < 1.0 { (goal / relative).ln() / rate.ln() } else { f64::INFINITY };
    (iterations as f64 + needed > 2.0 * cap as f64).then(|| {
        format!(
            "at its rate since iteration {then} (residual ×{rate:.4} per iteration, now {relative:.1e}) CG would need \
             about {} more iterations to certify 1e-9, past the cap {cap}",
            if needed.is_finite() { format!("{needed:.0}") } else { "unboundedly many".into() }
        )
    })
}

/// What a CG run ended with.
pub(super) struct Outcome {
    pub(super) x: Vec<f64>,
    pub(super) iterations: usize,
    /// Worst column's recomputed preconditioned relative residual.
    pub(super) relative_residual: f64,
    pub(super) condition: f64,
    /// The extreme Ritz values of `M⁻¹G` seen by any column (its spectrum is the same for
    /// all): estimates of its smallest and largest eigenvalues, from inside the spectrum.
    pub(super) ritz: (f64, f64),
    /// The worst column's product of the two: what convergence certifies. The product of
    /// the two maxima above can exceed it when different columns hold them.
    pub(super) error_bound: f64,
    /// `None` when certified; else why not.
    pub(super) failure: Option<String>,
    /// The probe judged Jacobi too slow: `x` is where CG got to.
    pub(super) handover: bool,
}

/// Preconditioned CG for each column of `rhs` (row-major `k × ncomp`), sharing the
/// operator products across columns.
///
/// `start` is the first iterate (zero if `None`); residuals stay relative to the
/// zero start's, so a warm start is certified to the same target. With `probe`, CG stops
/// after that many iterations with `handover` set if it projects more than
/// [`JACOBI_ENOUGH`] in all.
#[allow(clippy::too_many_arguments)]
pub(super) fn conjugate_gradients(
    op: &GramOperator,
    options: &FitOptions,
    inverse: &Inverse,
    rhs: &[f64],
    ncomp: usize,
    settings: &Settings,
    start: Option<&[f64]>,
    probe: Option<usize>,
    target: f64,
    interrupt: Interrupt<'_>,
) -> Result<Outcome> {
    let k = sh::num_coefficients(op.lmax);
    let penalty: Vec<f64> = (0..k).map(|j| penalty(options, j)).collect();
    let system = |v: &[f64]| {
        let mut y = op.apply(v, ncomp);
        for (i, out) in y.iter_mut().enumerate() {
            *out += penalty[i / ncomp] * v[i];
        }
        y
    };
    let column_dot = |a: &[f64], b: &[f64]| {
        let mut out = vec![0.0; ncomp];
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            out[i % ncomp] += x * y;
        }
        out
    };
    let reference = column_dot(rhs, &inverse.apply(rhs, ncomp));
    let (mut x, mut r) = match start {
        Some(x) => {
            let ax = system(x);
            (x.to_vec(), rhs.iter().zip(&ax).map(|(b, a)| b - a).collect::<Vec<_>>())
        }
        None => (vec![0.0; k * ncomp], rhs.to_vec()),
    };
    let mut z = inverse.apply(&r, ncomp);
    let mut rz = column_dot(&r, &z);
    let mut p = z.clone();
    let mut active: Vec<bool> = reference.iter().map(|&v| v > 0.0).collect();
    let mut history: Vec<(Vec<f64>, Vec<f64>)> = vec![(Vec::new(), Vec::new()); ncomp];
    let mut condition = vec![1.0f64; ncomp];
    let mut ritz = (f64::INFINITY, 0.0f64);
    let mut relative = vec![0.0f64; ncomp];
    let mut iterations = 0;
    let relative_of = |rz: f64, c: usize| (rz.max(0.0) / reference[c]).sqrt();
    // (iteration, relative residual) of each column at the periodic checks since its
    // last restart, to see how fast it is falling.
    let mut checks: Vec<Vec<(usize, f64)>> = vec![Vec::new(); ncomp];
    let mut failure = None;
    while active.iter().any(|&a| a) {
        if interrupt() {
            return Err(ShrsError::Interrupted);
        }
        if iterations >= settings.max_iterations {
            failure = Some(format!("the iteration cap {} was reached", settings.max_iterations));
            break;
        }
        iterations += 1;
        let q = system(&p);
        let pq = column_dot(&p, &q);
        let mut alpha = vec![0.0; ncomp];
        if (0..ncomp).any(|c| active[c] && !(pq[c] > 0.0)) {
            failure = Some("the system lost positive definiteness in rounding (pᵀAp ≤ 0)".into());
            break;
        }
        for c in 0..ncomp {
            if active[c] {
                alpha[c] = rz[c] / pq[c];
            }
        }
        for i in 0..k * ncomp {
            let a = alpha[i % ncomp];
            x[i] += a * p[i];
            r[i] -= a * q[i];
        }
        z = inverse.apply(&r, ncomp);
        let rz_new = column_dot(&r, &z);
        let mut beta = vec![0.0; ncomp];
        let mut check = false;
        for c in 0..ncomp {
            if !active[c] {
                continue;
            }
            beta[c] = rz_new[c] / rz[c];
            history[c].0.push(alpha[c]);
            history[c].1.push(beta[c]);
            relative[c] = relative_of(rz_new[c], c);
            check |= relative[c] <= target || iterations % 20 == 0;
        }
        if check {
            for c in 0..ncomp {
                if active[c] {
                    condition[c] = condition[c].max(lanczos_condition(&history[c].0, &history[c].1));
                    if let Some((smallest, largest)) = lanczos_extremes(&history[c].0, &history[c].1) {
                        ritz = (ritz.0.min(smallest), ritz.1.max(largest));
                    }
                }
            }
            if let Some(c) = (0..ncomp).find(|&c| active[c] && condition[c] > MAX_CERTIFIABLE_CONDITION) {
                failure = Some(format!(
                    "the preconditioned system's condition estimate {:.2e} is too large to certify 1e-9 in double precision",
                    condition[c]
                ));
                break;
            }
            if iterations % 20 == 0 {
                if let Some(reason) = (0..ncomp)
                    .filter(|&c| active[c])
                    .find_map(|c| hopeless(&checks[c], iterations, relative[c], condition[c], settings.max_iterations, target))
                {
                    failure = Some(reason);
                    break;
                }
                for c in 0..ncomp {
                    checks[c].push((iterations, relative[c]));
                }
            }
        }
        if probe == Some(iterations) {
            let projected = (0..ncomp)
                .filter(|&c| active[c])
                .map(|c| {
                    let goal = target / condition[c].max(lanczos_condition(&history[c].0, &history[c].1));
                    if relative[c] <= goal {
                        0.0
                    } else if relative[c] >= 1.0 {
                        f64::INFINITY
                    } else {
                        iterations as f64 * goal.ln() / relative[c].ln()
                    }
                })
                .fold(0.0, f64::max);
            if projected > JACOBI_ENOUGH {
                return Ok(Outcome {
                    x,
                    iterations,
                    relative_residual: relative.iter().cloned().fold(0.0, f64::max),
                    condition: condition.iter().cloned().fold(1.0, f64::max),
                    ritz,
                    error_bound: worst_bound(&relative, &condition),
                    failure: None,
                    handover: true,
                });
            }
        }
        let claimed: Vec<usize> = (0..ncomp).filter(|&c| active[c] && relative[c] * condition[c] <= target).collect();
        if !claimed.is_empty() {
            // Recompute the residual from scratch: the recursive one can drift below it.
            let true_r: Vec<f64> = {
                let ax = system(&x);
                rhs.iter().zip(&ax).map(|(b, a)| b - a).collect()
            };
            let true_z = inverse.apply(&true_r, ncomp);
            let true_rz = column_dot(&true_r, &true_z);
            for c in 0..ncomp {
                if !active[c] {
                    continue;
                }
                relative[c] = relative_of(true_rz[c], c);
                if relative[c] * condition[c] <= target {
                    active[c] = false;
                } else if claimed.contains(&c) {
                    // Restart this column from the true residual.
                    for i in (c..k * ncomp).step_by(ncomp) {
                        r[i] = true_r[i];
                        z[i] = true_z[i];
                        p[i] = true_z[i];
                    }
                    rz[c] = true_rz[c];
                    history[c] = (Vec::new(), Vec::new());
                    checks[c].clear();
                    continue;
                }
            }
            for c in 0..ncomp {
                if active[c] && !claimed.contains(&c) {
                    // Keep its recursive residual; only the claimed columns were restarted.
                    for i in (c..k * ncomp).step_by(ncomp) {
                        p[i] = z[i] + beta[c] * p[i];
                    }
                    rz[c] = rz_new[c];
                }
            }
            continue;
        }
        for i in 0..k * ncomp {
            let c = i % ncomp;
            if active[c] {
                p[i] = z[i] + beta[c] * p[i];
            }
        }
        for c in 0..ncomp {
            if active[c] {
                rz[c] = rz_new[c];
            }
        }
    }
    Ok(Outcome {
        x,
        iterations,
        relative_residual: relative.iter().cloned().fold(0.0, f64::max),
        condition: condition.iter().cloned().fold(1.0, f64::max),
        ritz,
        error_bound: worst_bound(&relative, &condition),
        failure,
        handover: false,
    })
}

/// The largest `relative · condition` over the columns.
pub(super) fn worst_bound(relative: &[f64], condition: &[f64]) -> f64 {
    relative.iter().zip(condition).map(|(r, c)| r * c).fold(0.0, f64::max)
}
