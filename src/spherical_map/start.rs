//! The first map of a closed mesh: from its coarsest level, then Möbius-normalised for area balance.

use super::*;

/// The coarse level's map, prolonged to the full mesh.
pub(super) struct CoarseStart {
    pub(super) sphere: Vec<[f64; 3]>,
    pub(super) conformal_distortion: AreaDistortion,
    /// Steps and passes run on the coarse level, and the step its map comes from.
    pub(super) iterations: usize,
    pub(super) passes: usize,
    pub(super) best_iteration: usize,
    pub(super) vertices: usize,
}

/// Map the mesh collapsed to [`COARSE_VERTICES`] by the reweighting passes, relax that
/// map, and prolong it level by level to every vertex, relaxing at each intermediate
/// level; then untangle it on the sphere and relax it at full size.
///
/// A fresh full-size pass cannot start from the prolonged map: the cotangent-weight map of
/// a sphere mesh with a small pinned cut drifts by a large Möbius dilation (the strength of
/// the cut's pole is where the discretisation is worst) and loses most of the area
/// balance, which is why each restarted pass first loses ground. The relaxation works on
/// the sphere instead and cannot fold a face. `None` (map at full size) if the collapses
/// cannot get near the coarse size or the untangling leaves a flipped face.
pub(super) fn coarse_start(
    welded: &[[f64; 3]],
    faces: &[[u32; 3]],
    options: &MapOptions,
    interrupt: Interrupt<'_>,
    vertex_faces: &(Vec<u32>, Vec<u32>),
) -> Result<Option<CoarseStart>> {
    let levels: Vec<usize> =
        std::iter::successors(Some(COARSE_VERTICES * LEVEL_RATIO), |&l| Some(l * LEVEL_RATIO)).take_while(|&l| l < welded.len()).collect();
    let hierarchy = coarsen::coarsen(welded, faces, COARSE_VERTICES, &levels);
    if hierarchy.points.len() * 2 > welded.len() {
        return Ok(None);
    }
    // Link-condition collapses keep a closed genus-0 manifold; `close` re-checks it, and a
    // failure only costs the speed-up.
    let Ok(closed) = topology::close(&hierarchy.faces, hierarchy.points.len()) else { return Ok(None) };
    let identity: Vec<u32> = (0..hierarchy.points.len() as u32).collect();
    // The full schedule: with 20 steps instead of 150 the armadillo's map took 0.25 s
    // instead of 0.33 s, but the bunny's (forced coarse to fine) came out with 15% of its
    // remesh's faces crumpled, against 0.07%.
    let coarse_options = MapOptions { mobius: false, coarse_to_fine_above: usize::MAX, ..*options };
    // `max_iterations = 0` asks for the near-conformal map: no area correction at all.
    let (coarse_sweeps, level_sweeps) = if options.max_iterations == 0 { (0, 0) } else { (COARSE_SWEEPS, LEVEL_SWEEPS) };
    // A mesh of fewer than `LEVEL_RATIO · COARSE_VERTICES` vertices has no intermediate
    // level, so only these sweeps even out its prolonged map (spot: mean |log| 0.28 without,
    // 0.137 with its 13); on the armadillo one sweep cost 25 ms and changed no remesh figure.
    let fine_sweeps = if level_sweeps == 0 { 0 } else { (FINE_SWEEP_VISITS / welded.len()).min(MAX_FINE_SWEEPS) };
    // The coarse map runs on one core (its solves are too small to split), so the other
    // prepares every level's relaxation meanwhile.
    let prepare = || {
        let mut meshes: Vec<(&[[f64; 3]], &[[u32; 3]])> = Vec::new();
        if coarse_sweeps > 0 {
            meshes.push((&hierarchy.points, &hierarchy.faces));
        }
        if level_sweeps > 0 {
            meshes.extend(hierarchy.level_faces().map(|level| (welded, level)));
        }
        if fine_sweeps > 0 {
            meshes.push((welded, faces));
        }
        meshes.into_par_iter().map(|(points, faces)| relax::Relaxation::new(points.len(), points, faces)).collect::<Vec<_>>()
    };
    // The coarse level's solves are not refined: on the armadillo, igea, the zipper bunny
    // and the bumpy cube the coarse maps came out the same without refinement (mean |log|
    // to four digits, same steps and best iterate), and refinement was about a fifth of
    // each step's time.
    let (map, relaxations) = rayon::join(|| map_closed(&hierarchy.points, closed, identity, &coarse_options, 0, interrupt), prepare);
    let map = map?;
    if map.flipped > 0 {
        return Ok(None);
    }
    // Every level with sweeps to run was prepared; the fallback is for the others, and
    // returns at once.
    let relax_level = |sphere: &mut [[f64; 3]], points: &[[f64; 3]], faces: &[[u32; 3]], sweeps: usize| match relaxations
        .iter()
        .find(|r| std::ptr::eq(r.faces, faces))
    {
        Some(prepared) => prepared.run(sphere, sweeps),
        None => relax::relax(sphere, points, faces, sweeps),
    };
    let mut coarse = map.welded_points;
    relax_level(&mut coarse, &hierarchy.points, &hierarchy.faces, coarse_sweeps);
    if interrupt() {
        return Err(ShrsError::Interrupted);
    }
    let mut sphere = hierarchy.prolong_on_sphere(&coarse, |fine, level_faces| relax_level(fine, welded, level_faces, level_sweeps));
    if sphere.iter().any(|p| !(DVec3::from_array(*p).length_squared() > 0.5)) {
        return Ok(None);
    }
    // Kernel placement leaves no flip unless a ring's kernel was empty; the untangling
    // handles those, and anything left sends the mesh to the full-size passes.
    let flips = untangle(&mut sphere, faces, usize::MAX, vertex_faces);
    if flips > 0 {
        return Ok(None);
    }
    relax_level(&mut sphere, welded, faces, fine_sweeps);
    Ok(Some(CoarseStart {
        sphere,
        conformal_distortion: map.conformal_distortion,
        iterations: map.iterations,
        passes: map.passes,
        best_iteration: map.best_iteration,
        vertices: hierarchy.points.len(),
    }))
}

/// The sphere automorphism `x ↦ ((1−|c|²)(x−c) − |x−c|² c) / (1 − 2c·x + |c|²)` that takes
/// the point `c` of the open ball to the centre, on unit vectors `x`.
pub(super) fn mobius(x: DVec3, c: DVec3) -> DVec3 {
    let c2 = c.length_squared();
    let d = x - c;
    (((1.0 - c2) * d - d.length_squared() * c) / (1.0 - 2.0 * c.dot(x) + c2)).normalize()
}

/// Move the centre of mass of the mapped vertices, each weighted by a third of its faces'
/// mesh area, to the origin by a Möbius transformation (fixed-point iteration on its
/// centre). Returns the moved points and how far the centre of mass was first from the
/// origin, or `None` if the iteration does not converge.
pub(super) fn mobius_normalise(sphere: &[[f64; 3]], faces: &[[u32; 3]], mesh_areas: &[f64]) -> Option<(Vec<[f64; 3]>, f64)> {
    let mut weight = vec![0.0; sphere.len()];
    for (face, &area) in faces.iter().zip(mesh_areas) {
        face.iter().for_each(|&v| weight[v as usize] += area / 3.0);
    }
    let total: f64 = weight.iter().sum();
    let centre = |points: &[DVec3]| points.iter().zip(&weight).fold(DVec3::ZERO, |acc, (p, &w)| acc + w * *p) / total;
    let mut points: Vec<DVec3> = sphere.iter().map(|&p| DVec3::from_array(p)).collect();
    let first = centre(&points).length();
    for _ in 0..MOBIUS_STEPS {
        let c = centre(&points);
        if c.length() < 1e-10 {
            return Some((points.iter().map(|p| p.to_array()).collect(), first));
        }
        // A half step keeps the fixed-point iteration from overshooting when c is large.
        let step = if c.length() > 0.5 { c * (0.5 / c.length()) } else { c };
        points.par_iter_mut().for_each(|p| *p = mobius(*p, step));
        if points.iter().any(|p| !p.is_finite()) {
            return None;
        }
    }
    (centre(&points).length() < 1e-6).then(|| (points.iter().map(|p| p.to_array()).collect(), first))
}

pub(super) const MOBIUS_STEPS: usize = 100;
