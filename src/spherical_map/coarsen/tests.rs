use super::*;
use crate::sphere::icosphere;
use crate::spherical_map::topology;

fn ellipsoid(level: u32) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let sphere = icosphere(level).unwrap();
    let points = sphere.vertices.iter().map(|v| [2.0 * v[0], v[1], 0.7 * v[2]]).collect();
    (points, sphere.faces)
}

#[test]
fn the_coarse_mesh_is_a_closed_genus_zero_manifold_of_the_target_size() {
    let (points, faces) = ellipsoid(4);
    let h = coarsen(&points, &faces, 300, &[]);
    assert_eq!(h.points.len(), 300);
    assert_eq!(h.removed(), points.len() - 300);
    // `close` refuses anything but one closed, consistently oriented genus-0 surface.
    let closed = topology::close(&h.faces, h.points.len()).unwrap();
    assert_eq!(closed.holes, 0);
    let edges = 3 * h.faces.len() / 2;
    assert_eq!(h.points.len() as i64 - edges as i64 + h.faces.len() as i64, 2);
    // Orientation kept: every coarse face still faces outwards on the convex ellipsoid.
    for f in &h.faces {
        let [a, b, c] = f.map(|v| DVec3::from_array(h.points[v as usize]));
        assert!((b - a).cross(c - a).dot(a + b + c) > 0.0);
    }
}

#[test]
fn the_edge_queue_pops_every_edge_once_shortest_bucket_first() {
    let mut queue = EdgeQueue::default();
    let lengths: Vec<f64> = (0..2000).map(|i| 1e-3 * (1.0 + ((i * 7919) % 1000) as f64) * if i % 3 == 0 { 1e-2 } else { 1.0 }).collect();
    for (i, &l) in lengths.iter().enumerate().take(1000) {
        queue.push(l, i as u32, 0);
    }
    let mut popped = Vec::new();
    // Pushes between pops may go below the cursor; the queue must move back for them.
    for (i, &l) in lengths.iter().enumerate().skip(1000) {
        popped.push(queue.pop().unwrap());
        queue.push(l, i as u32, 0);
    }
    while let Some(entry) = queue.pop() {
        popped.push(entry);
    }
    let mut seen: Vec<u32> = popped.iter().map(|e| e.1).collect();
    seen.sort_unstable();
    assert_eq!(seen, (0..2000).collect::<Vec<u32>>());
    for &(key, i, _) in &popped {
        assert_eq!(key, EdgeQueue::key(lengths[i as usize]));
    }
    // Once all pushes are done, what is left comes out in key order.
    let tail: Vec<u32> = popped[1000..].iter().map(|e| e.0).collect();
    assert!(tail.windows(2).all(|w| w[0] <= w[1]));
    // A bucket is under 1% wide: keys order lengths to that resolution.
    assert_eq!(EdgeQueue::key(1.0), EdgeQueue::key(1.0 + 1.0 / 256.0));
    assert!(EdgeQueue::key(1.0) < EdgeQueue::key(1.0 + 1.0 / 64.0));
}

#[test]
fn every_level_is_a_closed_genus_zero_mesh_of_its_size_and_prolongation_visits_them_coarse_to_fine() {
    let (points, faces) = ellipsoid(5);
    let levels = [900, 2700, 8100];
    let h = coarsen(&points, &faces, 300, &levels);
    assert_eq!(h.levels.len(), 3);
    for ((collapses, level_faces), size) in h.levels.iter().zip([8100, 2700, 900]) {
        assert_eq!(*collapses, points.len() - size);
        let mut used: Vec<u32> = level_faces.iter().flatten().copied().collect();
        used.sort_unstable();
        used.dedup();
        assert_eq!(used.len(), size);
        // Over fine indices, with the unused vertices left out of the check.
        let mut index = vec![u32::MAX; points.len()];
        used.iter().enumerate().for_each(|(i, &v)| index[v as usize] = i as u32);
        let renumbered: Vec<[u32; 3]> = level_faces.iter().map(|f| f.map(|v| index[v as usize])).collect();
        let closed = topology::close(&renumbered, size).unwrap();
        assert_eq!(closed.holes, 0);
    }
    let mut visited = Vec::new();
    let fine = h.prolong_on_sphere(&h.points, |partial, level_faces| {
        // Every vertex of the level is placed by the time it is visited.
        assert!(level_faces.iter().flatten().all(|&v| DVec3::from_array(partial[v as usize]).length() > 0.5));
        visited.push(level_faces.len());
    });
    assert_eq!(visited, vec![2 * 900 - 4, 2 * 2700 - 4, 2 * 8100 - 4]);
    assert_eq!(fine.len(), points.len());
}

#[test]
fn prolonging_the_identity_of_a_sphere_mesh_gives_its_vertices_back_unfolded() {
    let sphere = icosphere(4).unwrap();
    let h = coarsen(&sphere.vertices, &sphere.faces, 200, &[]);
    assert!(h.removed() > 2000);
    let fine = h.prolong_on_sphere(&h.points, |_, _| {});
    let edge = (DVec3::from_array(sphere.vertices[sphere.faces[0][0] as usize])
        - DVec3::from_array(sphere.vertices[sphere.faces[0][1] as usize]))
    .length();
    let worst =
        fine.iter().zip(&sphere.vertices).map(|(a, b)| (DVec3::from_array(*a) - DVec3::from_array(*b)).length()).fold(0.0, f64::max);
    let mean = fine.iter().zip(&sphere.vertices).map(|(a, b)| (DVec3::from_array(*a) - DVec3::from_array(*b)).length()).sum::<f64>()
        / fine.len() as f64;
    // Mean-value weights are exact on planar rings; on the sphere's curved rings the
    // normalised combination is off by a fraction of an edge, compounded over levels.
    assert!(worst < 0.25 * edge && mean < 0.05 * edge, "worst {worst}, mean {mean}, edge {edge}");
    assert_eq!(crate::spherical_map::flipped_faces(&fine, &sphere.faces), 0);
}

#[test]
fn prolongation_reproduces_a_linear_map_of_a_planar_patch_and_the_coarse_values() {
    // On a planar mesh mean-value coordinates have linear precision, so prolonging the
    // coarse vertices' images under an affine map gives every fine vertex's image.
    let (points, faces) = ellipsoid(3);
    let h = coarsen(&points, &faces, 100, &[]);
    let affine = |p: [f64; 3]| [1.5 * p[0] - 0.3 * p[1] + 2.0, 0.2 * p[0] + 0.9 * p[1] - 1.0, 0.0];
    let coarse: Vec<[f64; 3]> = h.points.iter().map(|&p| affine(p)).collect();
    let fine = h.prolong(&coarse);
    for (c, &f) in h.fine_index.iter().enumerate() {
        assert_eq!(fine[f as usize], coarse[c]);
    }
    // The ellipsoid is not planar: test linear precision on a flat disc instead.
    let grid = 12;
    let id = |i: usize, j: usize| (i * (grid + 1) + j) as u32;
    let mut flat: Vec<[f64; 3]> =
        (0..=grid).flat_map(|i| (0..=grid).map(move |j| [i as f64 + 0.3 * ((i * j) as f64).sin(), j as f64, 0.0])).collect();
    let mut tris = Vec::new();
    for i in 0..grid {
        for j in 0..grid {
            tris.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    // Close the square into a sphere with an apex below, so the collapses see a closed
    // manifold; only interior grid vertices away from the rim are checked.
    let apex = flat.len() as u32;
    flat.push([grid as f64 / 2.0, grid as f64 / 2.0, -30.0]);
    let rim: Vec<u32> = (0..grid)
        .map(|j| id(0, j))
        .chain((0..grid).map(|i| id(i, grid)))
        .chain((1..=grid).rev().map(|j| id(grid, j)))
        .chain((1..=grid).rev().map(|i| id(i, 0)))
        .collect();
    for k in 0..rim.len() {
        tris.push([rim[k], rim[(k + 1) % rim.len()], apex]);
    }
    topology::close(&tris, flat.len()).unwrap();
    let h = coarsen(&flat, &tris, 60, &[]);
    assert!(h.removed() > 60);
    // The apex's edges are the longest, so it stays; its NaN marks rings that touch it.
    assert!(h.fine_index.contains(&apex));
    let coarse: Vec<[f64; 3]> = h.points.iter().map(|&p| if p[2] == 0.0 { affine(p) } else { [f64::NAN; 3] }).collect();
    let fine = h.prolong(&coarse);
    let mut checked = 0;
    for i in 0..h.removed() {
        let v = h.removed[i] as usize;
        let entries = &h.ring[h.start[i]..h.start[i + 1]];
        // Only rings that lie in the plane (no apex, no NaN from it) are linear-precise.
        if entries.iter().any(|&(w, _)| flat[w as usize][2] != 0.0) || fine[v][0].is_nan() {
            continue;
        }
        let expected = affine(flat[v]);
        assert!((fine[v][0] - expected[0]).abs() < 1e-9 && (fine[v][1] - expected[1]).abs() < 1e-9, "{:?} vs {:?}", fine[v], expected);
        checked += 1;
    }
    assert!(checked > 20, "{checked}");
}
