//! A grid of fits over degrees and ν from one assembly (`shrs.sweep`).

use crate::error::{ErrorKind, Result, ShrsError};
use crate::fit::{finish, FitOptions, Interrupt, Regulariser, Samples};

/// msd and xsd over a grid of degrees × ν from one assembly at the highest degree.
///
/// Returns row-major `lmaxes.len() × nus.len()` arrays of msd and xsd. A cell whose system
/// cannot be solved (too few points for an unregularised fit, or a singular matrix) is NaN
/// in both, so one hopeless corner does not cost the rest of the grid; every other error
/// ends the sweep.
pub fn sweep(
    samples: &Samples<'_>,
    lmaxes: &[usize],
    nus: &[f64],
    regulariser: Regulariser,
    interrupt: Interrupt<'_>,
) -> Result<(Vec<f64>, Vec<f64>)> {
    let top = *lmaxes.iter().max().ok_or_else(|| ShrsError::param("lmax", "the sweep needs at least one lmax"))?;
    if nus.is_empty() {
        return Err(ShrsError::param("nu", "the sweep needs at least one nu"));
    }
    let (system, _) = super::assemble_normal_equations(samples, top, interrupt)?;
    let mut msd = Vec::with_capacity(lmaxes.len() * nus.len());
    let mut xsd = Vec::with_capacity(lmaxes.len() * nus.len());
    for &lmax in lmaxes {
        for &nu in nus {
            if interrupt() {
                return Err(ShrsError::Interrupted);
            }
            let options = FitOptions { lmax, nu, regulariser };
            let solved =
                system.solve_interruptible(&options, interrupt).and_then(|solution| finish(samples, &options, solution, interrupt));
            match solved {
                Ok(fit) => {
                    msd.push(fit.msd);
                    xsd.push(fit.xsd);
                }
                Err(e) if e.kind() == ErrorKind::Solve => {
                    msd.push(f64::NAN);
                    xsd.push(f64::NAN);
                }
                Err(e) => return Err(e),
            }
        }
    }
    Ok((msd, xsd))
}
