use super::*;
use crate::parallel::never;
use crate::sphere::icosphere;

/// Against the definition: linear interpolation between neighbours in the sorted list
/// (numpy's default), including ties, both ends and a single value.
#[test]
fn percentiles_by_selection_match_the_sorted_definition() {
    let mut state = 12345u64;
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for len in [1usize, 2, 3, 20, 101, 1000] {
        let values: Vec<f64> = (0..len).map(|i| if i % 7 == 3 { 0.5 } else { next() }).collect();
        let mut sorted = values.clone();
        sorted.sort_unstable_by(f64::total_cmp);
        for q in [0.0, 0.05, 0.5, 0.95, 1.0] {
            let position = q * (len - 1) as f64;
            let (lo, hi) = (position.floor() as usize, position.ceil() as usize);
            let want = sorted[lo] + (sorted[hi] - sorted[lo]) * (position - lo as f64);
            assert_eq!(percentile(&mut values.clone(), q), want, "len {len} q {q}");
        }
    }
    assert!(percentile(&mut [], 0.5).is_nan());
}

#[test]
fn an_ellipsoid_maps_without_flips_and_nearly_evenly() {
    let sphere = icosphere(3).unwrap();
    let points: Vec<[f64; 3]> = sphere.vertices.iter().map(|v| [3.0 * v[0], v[1], 0.5 * v[2]]).collect();
    let map = spherical_map(&points, &sphere.faces, &MapOptions::default(), &never).unwrap();
    assert_eq!(map.flipped, 0);
    assert!(map.points.iter().all(|p| (DVec3::from_array(*p).length() - 1.0).abs() < 1e-12));
    assert!(map.distortion.mean_abs_log < map.conformal_distortion.mean_abs_log);
    assert!(map.distortion.mean_abs_log < 0.2, "{:?}", map.distortion);
}

#[test]
fn a_large_ellipsoid_is_mapped_coarse_to_fine_without_flips() {
    let sphere = icosphere(5).unwrap();
    let points: Vec<[f64; 3]> = sphere.vertices.iter().map(|v| [3.0 * v[0], v[1], 0.5 * v[2]]).collect();
    let options = MapOptions { coarse_to_fine_above: 0, ..MapOptions::default() };
    let map = spherical_map(&points, &sphere.faces, &options, &never).unwrap();
    assert_eq!(map.coarse_vertices, COARSE_VERTICES);
    assert_eq!(map.flipped, 0);
    assert_eq!(flipped_faces(&map.welded_points, &map.faces), 0);
    assert!(map.points.iter().all(|p| (DVec3::from_array(*p).length() - 1.0).abs() < 1e-12));
    assert!(map.distortion.mean_abs_log < 0.2, "{:?}", map.distortion);
    // With the threshold above its size the same mesh is mapped at full size.
    let options = MapOptions { coarse_to_fine_above: points.len(), ..MapOptions::default() };
    let full = spherical_map(&points, &sphere.faces, &options, &never).unwrap();
    assert_eq!(full.coarse_vertices, 0);
}

/// The coarse level solves without refinement (see `coarse_start`); on a coarse
/// ellipsoid the refined and unrefined schedules pick the same iterate of the same map.
#[test]
fn the_coarse_level_map_is_the_same_without_refinement() {
    let sphere = icosphere(5).unwrap();
    let points: Vec<[f64; 3]> = sphere.vertices.iter().map(|v| [3.0 * v[0], v[1], 0.5 * v[2]]).collect();
    // The coarse level's size, and a larger one; 40 steps keep the test short and span
    // a restart on the larger.
    for (size, steps) in [(COARSE_VERTICES, 40), (5000, 40)] {
        let hierarchy = coarsen::coarsen(&points, &sphere.faces, size, &[]);
        let options = MapOptions { mobius: false, coarse_to_fine_above: usize::MAX, max_iterations: steps, ..MapOptions::default() };
        let map = |rounds: usize| {
            let closed = topology::close(&hierarchy.faces, hierarchy.points.len()).unwrap();
            let identity = (0..hierarchy.points.len() as u32).collect();
            map_closed(&hierarchy.points, closed, identity, &options, rounds, &never).unwrap()
        };
        let (plain, refined) = (map(0), map(REFINEMENT_ROUNDS));
        assert_eq!((plain.iterations, plain.best_iteration, plain.passes), (refined.iterations, refined.best_iteration, refined.passes));
        assert_eq!(plain.flipped, 0);
        assert!(
            (plain.distortion.mean_abs_log - refined.distortion.mean_abs_log).abs() < 1e-6,
            "{:?} {:?}",
            plain.distortion,
            refined.distortion
        );
        let gap = plain
            .welded_points
            .iter()
            .zip(&refined.welded_points)
            .map(|(a, b)| (DVec3::from_array(*a) - DVec3::from_array(*b)).length())
            .fold(0.0, f64::max);
        // Rounding differences only: the unrefined solves agree to about 1e-8.
        assert!(gap < 1e-6, "{size}: {gap}");
        assert!(size == COARSE_VERTICES || plain.passes > 1, "{}", plain.passes);
    }
}

#[test]
fn an_icosphere_map_is_flip_free_and_area_balanced() {
    let sphere = icosphere(3).unwrap();
    let map = spherical_map(&sphere.vertices, &sphere.faces, &MapOptions::default(), &never).unwrap();
    assert_eq!(map.flipped, 0);
    // The cut face is pinned to a planar triangle, which limits how even the map gets.
    assert!(map.distortion.mean_abs_log < 0.25 && map.distortion.p5 > 0.6 && map.distortion.p95 < 1.5, "{:?}", map.distortion);
    assert!(map.conformal_distortion.mean_abs_log > 4.0 * map.distortion.mean_abs_log);
}

#[test]
fn the_mobius_map_takes_its_centre_to_the_origin_and_keeps_the_sphere() {
    let c = DVec3::new(0.3, -0.2, 0.4);
    let x = DVec3::new(0.6, 0.0, 0.8);
    assert!((mobius(x, c).length() - 1.0).abs() < 1e-14);
    // Of the ball, the centre goes to -c; the axis through c is fixed.
    let axis = c.normalize();
    assert!((mobius(axis, c) - axis).length() < 1e-14);
    assert!((mobius(-axis, c) + axis).length() < 1e-14);
}

#[test]
fn mobius_normalisation_centres_a_lopsided_map() {
    let sphere = icosphere(3).unwrap();
    let faces = &sphere.faces;
    let shifted: Vec<[f64; 3]> =
        sphere.vertices.iter().map(|&p| mobius(DVec3::from_array(p), DVec3::new(0.0, 0.0, 0.4)).to_array()).collect();
    let areas = face_areas(&sphere.vertices, faces);
    let (moved, shift) = mobius_normalise(&shifted, faces, &areas).unwrap();
    assert!(shift > 0.3, "{shift}");
    let mut weight = vec![0.0; moved.len()];
    faces.iter().zip(&areas).for_each(|(f, a)| f.iter().for_each(|&v| weight[v as usize] += a / 3.0));
    let centre = moved.iter().zip(&weight).fold(DVec3::ZERO, |acc, (p, w)| acc + *w * DVec3::from_array(*p));
    assert!(centre.length() < 1e-9 * weight.iter().sum::<f64>());
    assert_eq!(flipped_faces(&moved, faces), 0);
}

#[test]
fn springs_residual_is_the_laplacian_residual_scattered_over_faces() {
    let sphere = icosphere(2).unwrap();
    let faces = &sphere.faces;
    let (n, cut) = (sphere.vertices.len(), 5);
    let mut unknown = vec![0u32; n];
    let mut count = 0;
    for (v, slot) in unknown.iter_mut().enumerate() {
        *slot = if faces[cut].contains(&(v as u32)) {
            u32::MAX
        } else {
            count += 1;
            count - 1
        };
    }
    let springs = Springs::new(faces, cut, &unknown, count as usize);
    let weights: Vec<f64> = (0..3 * faces.len()).map(|i| 10f64.powf(((i * 37) % 11) as f64 - 5.0)).collect();
    let plane: Vec<[f64; 2]> = (0..n).map(|v| [(v as f64 * 0.7).sin(), (v as f64 * 1.3).cos()]).collect();
    let mut expected = vec![[0.0f64; 2]; count as usize];
    for (f, face) in faces.iter().enumerate().filter(|&(f, _)| f != cut) {
        for k in 0..3 {
            let (a, b) = (face[(k + 1) % 3] as usize, face[(k + 2) % 3] as usize);
            for c in 0..2 {
                let flow = weights[3 * f + k] * (plane[b][c] - plane[a][c]);
                if unknown[a] != u32::MAX {
                    expected[unknown[a] as usize][c] += flow;
                }
                if unknown[b] != u32::MAX {
                    expected[unknown[b] as usize][c] -= flow;
                }
            }
        }
    }
    let got = springs.residual(&weights, &plane);
    for (g, e) in got.iter().zip(&expected) {
        for c in 0..2 {
            assert!((g[c].value() - e[c]).abs() <= 1e-9 * (1.0 + e[c].abs()), "{} vs {}", g[c].value(), e[c]);
        }
    }
}

#[test]
fn a_face_past_the_last_vertex_is_an_error_not_a_panic() {
    let sphere = icosphere(1).unwrap();
    let mut faces = sphere.faces.clone();
    faces[7][1] = sphere.vertices.len() as u32 + 5;
    let err = spherical_map(&sphere.vertices, &faces, &MapOptions::default(), &never).unwrap_err();
    assert_eq!(
        err,
        ShrsError::FaceIndexOutOfRange { face: 7, vertex: sphere.vertices.len() as i64 + 5, n_vertices: sphere.vertices.len() }
    );
    assert!(matches!(topology::close(&faces, sphere.vertices.len()), Err(ShrsError::FaceIndexOutOfRange { face: 7, .. })));
}

#[test]
fn an_interrupt_stops_the_map() {
    let sphere = icosphere(2).unwrap();
    let err = spherical_map(&sphere.vertices, &sphere.faces, &MapOptions::default(), &|| true).unwrap_err();
    assert_eq!(err, ShrsError::Interrupted);
}
