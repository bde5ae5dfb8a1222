//! Local, flip-free area relaxation of a sphere map.
//!
//! Each vertex in turn moves to where its fan's spherical triangles best match their
//! share of the mesh's area, with its neighbours held still. In the gnomonic projection
//! onto the tangent plane at the vertex, great circles are lines and every fan triangle's
//! orientation is the orientation of its projection, whose area `a` is affine in the
//! vertex's position. So the fan's energy `Σ a/τ + τ/a + w·MIPS` (τ each triangle's target
//! area; MIPS its conformal distortion against the mesh triangle, a quadratic over `a`) is
//! a convex function of the position on the open kernel of the link polygon, infinite on
//! its edges: a damped Newton step that keeps every area positive cannot fold a triangle,
//! and it lowers the distortion wherever the neighbours allow. Vertices are visited colour
//! class by colour class, so no two neighbours move at once and each class is updated in
//! parallel.

use glam::{DVec2, DVec3};
use rayon::prelude::*;

/// Newton steps per vertex per sweep: the neighbours move again on the next sweep, and two
/// steps per visit gave about the same map for 1.5× the time (armadillo, measured).
const NEWTON_STEPS: usize = 1;
/// Weight of the conformal (MIPS) term against the area term. Area alone leaves slivers:
/// on the armadillo at weight 0 the remesh had 0.44% crumpled faces, against 0.11% at 0.3;
/// at 1 and 3 the area distortion grew (mean |log| 0.48 and 0.62 against 0.36).
const CONFORMAL_WEIGHT: f64 = 0.3;
/// Successive over-relaxation of each Newton step (kept inside the kernel and accepted
/// only if the energy falls). Gauss–Seidel sweeps spread a correction only one ring per
/// sweep; over-relaxation carries it further: at the 1,000-vertex level of the armadillo
/// 60 sweeps reached mean |log| 0.43 at 1 and 0.32 at 1.8.
const OVER_RELAXATION: f64 = 1.8;

/// Neighbours must lie this far inside the open hemisphere around the vertex (cosine of
/// the angle), where the gnomonic projection is faithful.
const MIN_HEIGHT: f64 = 0.2;
/// Largest |cot| of a mesh angle the conformal term uses (angles of about 0.06°).
const MAX_COT: f64 = 1e3;
/// Colour classes smaller than this are updated on one thread: splitting them costs more
/// than it saves.
const PARALLEL_ABOVE: usize = 256;
/// Relative energy gain below which a vertex counts as settled.
const CONVERGED: f64 = 1e-9;
/// Smallest target area, as a fraction of the mean face's.
const MIN_TARGET: f64 = 1e-3;

/// Colour classes of the vertex graph (greedy, in vertex order): no two neighbours share a class.
fn colour_classes(n: usize, faces: &[[u32; 3]], vertex_faces: &(Vec<u32>, Vec<u32>)) -> Vec<Vec<u32>> {
    let (start, around) = vertex_faces;
    let mut colour = vec![u32::MAX; n];
    let mut taken: Vec<bool> = Vec::new();
    let mut classes: Vec<Vec<u32>> = Vec::new();
    for v in 0..n {
        if start[v] == start[v + 1] {
            continue;
        }
        taken.iter_mut().for_each(|t| *t = false);
        for &g in &around[start[v] as usize..start[v + 1] as usize] {
            for w in faces[g as usize] {
                let c = colour[w as usize];
                if c != u32::MAX {
                    taken[c as usize] = true;
                }
            }
        }
        let c = taken.iter().position(|t| !t).unwrap_or(taken.len());
        if c == taken.len() {
            taken.push(false);
            classes.push(Vec::new());
        }
        colour[v] = c as u32;
        classes[c].push(v as u32);
    }
    classes
}

/// `sweeps` rounds of relaxation of the flip-free map `sphere` (unit vectors, indexed like
/// `points`) of the mesh `points`, `faces`, which may use only some of the points. No face
/// folds.
pub(super) fn relax(sphere: &mut [[f64; 3]], points: &[[f64; 3]], faces: &[[u32; 3]], sweeps: usize) {
    if sweeps == 0 || faces.is_empty() {
        return;
    }
    Relaxation::new(sphere.len(), points, faces).run(sphere, sweeps);
}

/// A level's relaxation, prepared from the mesh alone, so it can be built while something
/// else (the coarse map) still computes the positions it will move.
pub(super) struct Relaxation<'a> {
    /// The faces it was built for.
    pub faces: &'a [[u32; 3]],
    level: Level,
    /// Visits `class_ends[c - 1]..class_ends[c]` of `level.order` are colour class `c`.
    class_ends: Vec<usize>,
}

impl<'a> Relaxation<'a> {
    /// For a map of `n` points, of which the mesh `points`, `faces` may use only some.
    pub(super) fn new(n: usize, points: &[[f64; 3]], faces: &'a [[u32; 3]]) -> Relaxation<'a> {
        let vertex_faces = super::locate::vertex_faces(n, faces);
        let classes = colour_classes(n, faces, &vertex_faces);
        let level = Level::new(points, faces, &vertex_faces, &classes);
        let class_ends = classes.iter().scan(0, |end, class| {
            *end += class.len();
            Some(*end)
        });
        Relaxation { faces, class_ends: class_ends.collect(), level }
    }

    /// `sweeps` rounds over the map `sphere`, which must be flip-free on these faces.
    pub(super) fn run(&self, sphere: &mut [[f64; 3]], sweeps: usize) {
        let level = &self.level;
        // The level's positions in visiting order, so a class reads its own in one run.
        let mut local: Vec<[f64; 3]> = level.order.iter().map(|&v| sphere[v as usize]).collect();
        for _ in 0..sweeps {
            let mut first = 0;
            for &end in &self.class_ends {
                let visits = first..end;
                first = end;
                if visits.len() < PARALLEL_ABOVE {
                    // Members of a class are not neighbours, so updating in place gives the
                    // same positions as the parallel path.
                    let mut fan = Vec::with_capacity(16);
                    for at in visits {
                        if let Some(p) = level.improve(&local, &mut fan, at) {
                            local[at] = p;
                        }
                    }
                    continue;
                }
                let moved: Vec<(usize, [f64; 3])> = visits
                    .into_par_iter()
                    .map_init(|| Vec::with_capacity(16), |fan, at| level.improve(&local, fan, at).map(|p| (at, p)))
                    .flatten()
                    .collect();
                for (at, p) in moved {
                    local[at] = p;
                }
            }
        }
        for (&v, p) in level.order.iter().zip(local) {
            sphere[v as usize] = p;
        }
    }
}

/// What a sweep needs of one level of the mesh, in the order the sweep visits its vertices
/// (colour class by colour class): the vertex, and its corners of the level's faces.
/// Laid out so, a sweep reads the table front to back instead of a scattered seventh of it
/// per class; on the armadillo's 27,000-vertex level, one thread, its five sweeps went from
/// 93 to 86 ms.
struct Level {
    order: Vec<u32>,
    start: Vec<u32>,
    corners: Vec<Corner>,
}

/// A face seen from one of its corners `v`: the other two corners counter-clockwise, and
/// what the energy needs of the mesh triangle. Gathered once per level so a visit reads
/// its fan in one run instead of through the faces, areas and cotangents by face index.
#[derive(Clone, Copy)]
struct Corner {
    b: u32,
    c: u32,
    /// `v`'s place in the face, so the orientation check can run in the face's own order.
    place: u8,
    /// The target spherical area before the gnomonic magnification.
    target: f64,
    /// The mesh triangle's cotangents at `v`, `b` and `c`; zero where the conformal term
    /// would not be convex (the angles at `b` and `c` sum to π or more).
    cot: [f64; 3],
}

impl Level {
    fn new(points: &[[f64; 3]], faces: &[[u32; 3]], vertex_faces: &(Vec<u32>, Vec<u32>), classes: &[Vec<u32>]) -> Level {
        let mesh_areas = super::face_areas(points, faces);
        let mesh_total: f64 = mesh_areas.iter().sum();
        let scale = 4.0 * std::f64::consts::PI / mesh_total;
        // A sliver of the mesh would pull its triangle down to where rounding folds it.
        let floor = MIN_TARGET * mesh_total / faces.len() as f64;
        let cotangents = mesh_cotangents(points, faces);
        let (start, around) = vertex_faces;
        let order: Vec<u32> = classes.concat();
        let mut position = vec![u32::MAX; start.len() - 1];
        for (at, &v) in order.iter().enumerate() {
            position[v as usize] = at as u32;
        }
        let position = &position;
        let mut fan_start = Vec::with_capacity(order.len() + 1);
        fan_start.push(0u32);
        for &v in &order {
            fan_start.push(fan_start.last().copied().unwrap_or(0) + start[v as usize + 1] - start[v as usize]);
        }
        let (mesh_areas, cotangents) = (&mesh_areas, &cotangents);
        let corners = order
            .par_iter()
            .flat_map_iter(|&v| {
                around[start[v as usize] as usize..start[v as usize + 1] as usize].iter().map(move |&g| {
                    let face = faces[g as usize];
                    let k = face.iter().position(|&w| w == v).expect("a vertex's faces contain it");
                    let c = cotangents[g as usize];
                    let cot = [c[k], c[(k + 1) % 3], c[(k + 2) % 3]];
                    Corner {
                        b: position[face[(k + 1) % 3] as usize],
                        c: position[face[(k + 2) % 3] as usize],
                        place: k as u8,
                        target: scale * mesh_areas[g as usize].max(floor),
                        cot: if cot[1] + cot[2] > 0.0 { cot } else { [0.0; 3] },
                    }
                })
            })
            .collect();
        Level { order, start: fan_start, corners }
    }

    /// The new position of the vertex visited `at`-th, or `None` if it stays; `fan` is
    /// scratch space.
    fn improve(&self, sphere: &[[f64; 3]], fan: &mut Vec<Term>, at: usize) -> Option<[f64; 3]> {
        let corners = &self.corners[self.start[at] as usize..self.start[at + 1] as usize];
        let x = DVec3::from_array(sphere[at]);
        let (e1, e2) = x.any_orthonormal_pair();
        // Counter-clockwise seen from outside must stay positive in the plane.
        let e2 = if e1.cross(e2).dot(x) > 0.0 { e2 } else { -e2 };
        fan.clear();
        for corner in corners {
            let (pb, pc) = (DVec3::from_array(sphere[corner.b as usize]), DVec3::from_array(sphere[corner.c as usize]));
            let (hb, hc) = (pb.dot(x), pc.dot(x));
            if !(hb > MIN_HEIGHT && hc > MIN_HEIGHT) {
                return None;
            }
            let qb = DVec2::new(pb.dot(e1), pb.dot(e2)) / hb;
            let qc = DVec2::new(pc.dot(e1), pc.dot(e2)) / hc;
            let a0 = 0.5 * qb.perp_dot(qc);
            if !(a0 > 0.0) {
                return None;
            }
            let d = qc - qb;
            // The gnomonic projection magnifies area by sec³ of the angle from the tangent
            // point; taken at the triangle's centroid. (A per-face ratio to the chord area
            // would not do: a sliver along a great circle has chord area but none on the sphere.)
            let centroid = (qb + qc) / 3.0;
            let lift = 1.0 + centroid.length_squared();
            let magnification = lift * lift.sqrt();
            fan.push(Term { a0, slope: 0.5 * DVec2::new(-d.y, d.x), target: corner.target * magnification, qb, qc, cot: corner.cot });
        }
        let fan = &fan[..];
        // The projection's orientation is exact only in exact arithmetic: check the moved
        // triangles as `flipped_faces` does, in each face's own corner order.
        let unfolded = |p: DVec3| {
            corners.iter().all(|corner| {
                let (b, c) = (DVec3::from_array(sphere[corner.b as usize]), DVec3::from_array(sphere[corner.c as usize]));
                let det = match corner.place {
                    0 => p.dot(b.cross(c)),
                    1 => c.dot(p.cross(b)),
                    _ => b.dot(c.cross(p)),
                };
                det > 0.0
            })
        };
        let energy = |y: DVec2| -> f64 { fan.iter().map(|t| t.energy(y, CONFORMAL_WEIGHT)).sum() };
        let mut y = DVec2::ZERO;
        let mut current = energy(y);
        for _ in 0..NEWTON_STEPS {
            let (mut grad, mut h) = (DVec2::ZERO, [0.0f64; 3]);
            for term in fan {
                let (g, hh) = term.derivatives(y, CONFORMAL_WEIGHT);
                grad += g;
                h.iter_mut().zip(hh).for_each(|(a, b)| *a += b);
            }
            let det = h[0] * h[2] - h[1] * h[1];
            if !(det > 0.0 && h[0] > 0.0) {
                break;
            }
            let step = -DVec2::new(h[2] * grad.x - h[1] * grad.y, h[0] * grad.y - h[1] * grad.x) / det * OVER_RELAXATION;
            // The Newton decrement: what a full step would gain, to second order. Below
            // rounding of the energy there is nothing to gain.
            if -grad.dot(step) < CONVERGED * current {
                break;
            }
            // The largest step that keeps every area positive, with a margin.
            let mut reach: f64 = 1.0;
            for term in fan {
                let slope = term.slope.dot(step);
                if slope < 0.0 {
                    reach = reach.min(0.9 * term.area(y) / -slope);
                }
            }
            let mut t = reach;
            let mut accepted = false;
            for _ in 0..8 {
                let candidate = energy(y + t * step);
                if candidate < current {
                    y += t * step;
                    current = candidate;
                    accepted = true;
                    break;
                }
                t *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        if y == DVec2::ZERO {
            return None;
        }
        let p = (x + y.x * e1 + y.y * e2).normalize();
        unfolded(p).then(|| p.to_array())
    }
}

/// One fan triangle `(v, b, c)` in the tangent plane at `v`, as a function of the moved
/// position `y` of `v`: its area `a0 + slope·y`, its target area, the fixed corners, and
/// the mesh triangle's cotangents at `v`, `b` and `c` (for the conformal term).
#[derive(Clone, Copy)]
struct Term {
    a0: f64,
    slope: DVec2,
    target: f64,
    qb: DVec2,
    qc: DVec2,
    cot: [f64; 3],
}

impl Term {
    fn area(&self, y: DVec2) -> f64 {
        self.a0 + self.slope.dot(y)
    }

    /// `Σ cot·|opposite edge|²`, four times the triangle's area times its MIPS conformal
    /// distortion `(σ₁² + σ₂²) / (2σ₁σ₂)` relative to the mesh triangle.
    fn dirichlet(&self, y: DVec2) -> f64 {
        self.cot[1] * (y - self.qc).length_squared()
            + self.cot[2] * (y - self.qb).length_squared()
            + self.cot[0] * (self.qb - self.qc).length_squared()
    }

    fn energy(&self, y: DVec2, lambda: f64) -> f64 {
        let a = self.area(y);
        if a > 0.0 {
            a / self.target + self.target / a + lambda * self.dirichlet(y) / (4.0 * a)
        } else {
            f64::INFINITY
        }
    }

    /// Gradient and Hessian `[xx, xy, yy]` of [`Term::energy`].
    fn derivatives(&self, y: DVec2, lambda: f64) -> (DVec2, [f64; 3]) {
        let (a, g, t) = (self.area(y), self.slope, self.target);
        let mut grad = (1.0 / t - t / (a * a)) * g;
        let c = 2.0 * t / (a * a * a);
        let mut h = [c * g.x * g.x, c * g.x * g.y, c * g.y * g.y];
        if lambda > 0.0 {
            let n = self.dirichlet(y);
            let dn = 2.0 * self.cot[1] * (y - self.qc) + 2.0 * self.cot[2] * (y - self.qb);
            let k = lambda / 4.0;
            grad += k * (dn / a - n * g / (a * a));
            let diagonal = 2.0 * (self.cot[1] + self.cot[2]) / a;
            let cross = |u: DVec2, w: DVec2| [2.0 * u.x * w.x, u.x * w.y + u.y * w.x, 2.0 * u.y * w.y];
            let mixed = cross(dn, g);
            let outer = 2.0 * n / (a * a * a);
            h[0] += k * (diagonal - mixed[0] / (a * a) + outer * g.x * g.x);
            h[1] += k * (-mixed[1] / (a * a) + outer * g.x * g.y);
            h[2] += k * (diagonal - mixed[2] / (a * a) + outer * g.y * g.y);
        }
        (grad, h)
    }
}

/// Per face, the cotangents of its mesh angles at its three corners, clamped so slivers
/// stay finite.
fn mesh_cotangents(points: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
    faces
        .par_iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| DVec3::from_array(points[i as usize]));
            [super::cot(a, b, c), super::cot(b, c, a), super::cot(c, a, b)].map(|t| t.clamp(-MAX_COT, MAX_COT))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sphere::icosphere;
    use crate::spherical_map::{area_distortion, flipped_faces, mobius};

    #[test]
    fn the_term_derivatives_match_finite_differences() {
        let term = Term {
            a0: 0.7,
            slope: DVec2::new(-0.3, 0.45),
            target: 0.5,
            qb: DVec2::new(1.0, 0.2),
            qc: DVec2::new(-0.4, 1.1),
            cot: [0.6, 0.9, -0.2],
        };
        let y = DVec2::new(0.1, -0.05);
        let h = 1e-5;
        let (grad, hessian) = term.derivatives(y, CONFORMAL_WEIGHT);
        let e = |y: DVec2| term.energy(y, CONFORMAL_WEIGHT);
        let g = |y: DVec2| term.derivatives(y, CONFORMAL_WEIGHT).0;
        let (dx, dy) = (DVec2::new(h, 0.0), DVec2::new(0.0, h));
        let numeric = DVec2::new((e(y + dx) - e(y - dx)) / (2.0 * h), (e(y + dy) - e(y - dy)) / (2.0 * h));
        assert!((grad - numeric).length() < 1e-7 * grad.length(), "{grad} {numeric}");
        let (gx, gy) = ((g(y + dx) - g(y - dx)) / (2.0 * h), (g(y + dy) - g(y - dy)) / (2.0 * h));
        for (got, want) in [(hessian[0], gx.x), (hessian[1], gx.y), (hessian[1], gy.x), (hessian[2], gy.y)] {
            assert!((got - want).abs() < 1e-6 * (1.0 + want.abs()), "{got} {want}");
        }
        // The area term alone, and its minimum where the area meets the target.
        let (area_only, _) = term.derivatives(y, 0.0);
        let at_target = DVec2::new((term.target - term.a0) / term.slope.x, 0.0);
        assert!(term.derivatives(at_target, 0.0).0.length() < 1e-12, "{area_only}");
    }

    #[test]
    fn colour_classes_cover_every_vertex_once_and_never_hold_two_neighbours() {
        let mesh = icosphere(3).unwrap();
        let n = mesh.vertices.len();
        let vertex_faces = crate::spherical_map::locate::vertex_faces(n, &mesh.faces);
        let classes = colour_classes(n, &mesh.faces, &vertex_faces);
        let mut class_of = vec![usize::MAX; n];
        for (c, class) in classes.iter().enumerate() {
            for &v in class {
                assert_eq!(class_of[v as usize], usize::MAX);
                class_of[v as usize] = c;
            }
        }
        assert!(class_of.iter().all(|&c| c != usize::MAX));
        for f in &mesh.faces {
            assert!(
                class_of[f[0] as usize] != class_of[f[1] as usize]
                    && class_of[f[1] as usize] != class_of[f[2] as usize]
                    && class_of[f[2] as usize] != class_of[f[0] as usize]
            );
        }
        assert!(classes.len() <= 7, "{}", classes.len());
    }

    /// An icosphere pushed towards one pole by a Möbius map is a flip-free but lopsided map
    /// of the icosphere itself, whose area-preserving map is known to be near the identity.
    #[test]
    fn relaxation_evens_out_a_lopsided_map_without_folding_a_face() {
        let mesh = icosphere(4).unwrap();
        let c = DVec3::new(0.1, 0.0, 0.6);
        let mut sphere: Vec<[f64; 3]> = mesh.vertices.iter().map(|&p| mobius(DVec3::from_array(p), c).to_array()).collect();
        let before = area_distortion(&mesh.vertices, &sphere, &mesh.faces);
        assert!(before.mean_abs_log > 0.8, "{before:?}");
        assert_eq!(flipped_faces(&sphere, &mesh.faces), 0);
        for _ in 0..6 {
            relax(&mut sphere, &mesh.vertices, &mesh.faces, 10);
            assert_eq!(flipped_faces(&sphere, &mesh.faces), 0);
            assert!(sphere.iter().all(|p| (DVec3::from_array(*p).length() - 1.0).abs() < 1e-12));
        }
        // A distortion at the scale of the whole sphere spreads out only a ring or so per
        // sweep, which is why the map relaxes level by level: measured 1.60 → 0.34 here,
        // p5 0.066 → 0.58 and p95 5.2 → 1.17.
        let after = area_distortion(&mesh.vertices, &sphere, &mesh.faces);
        assert!(after.mean_abs_log < 0.3 * before.mean_abs_log, "{before:?} → {after:?}");
        assert!(after.p5 > 0.5 && after.p95 < 1.3, "{after:?}");
    }

    #[test]
    fn relaxation_leaves_vertices_outside_the_faces_where_they_are() {
        let mesh = icosphere(2).unwrap();
        let c = DVec3::new(0.0, 0.3, 0.3);
        let mut sphere: Vec<[f64; 3]> = mesh.vertices.iter().map(|&p| mobius(DVec3::from_array(p), c).to_array()).collect();
        let original = sphere.clone();
        // Only the faces around vertex 0 take part.
        let fan: Vec<[u32; 3]> = mesh.faces.iter().copied().filter(|f| f.contains(&0)).collect();
        relax(&mut sphere, &mesh.vertices, &fan, 3);
        let moved: Vec<usize> = (0..sphere.len()).filter(|&v| sphere[v] != original[v]).collect();
        let in_fan: std::collections::HashSet<usize> = fan.iter().flatten().map(|&v| v as usize).collect();
        assert!(!moved.is_empty() && moved.iter().all(|v| in_fan.contains(v)), "{moved:?}");
    }
}
