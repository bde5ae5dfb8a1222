//! A coarse level for the coarse-to-fine map: half-edge collapses of the closed mesh down
//! to a target vertex count, and the prolongation of a sphere map of the coarse mesh back
//! to every fine vertex.
//!
//! A half-edge collapse removes one endpoint and keeps the other where it is, so the coarse
//! vertices are a subset of the fine ones at their own positions and no geometry is
//! invented. The link condition (the endpoints share exactly the two opposite vertices)
//! keeps the mesh a closed manifold of the same genus (Dey et al. 1999, "Topology
//! preserving edge contraction"). Undoing the collapses in reverse order puts each removed
//! vertex back at the mean-value combination (Floater 2003) of the ring it had when it was
//! removed, whose vertices are by then all placed.

#[cfg(test)]
mod tests;

use glam::DVec3;

/// The coarse mesh and what is needed to prolong a map of it.
pub(super) struct Hierarchy {
    /// Positions of the coarse vertices (fine positions, a subset).
    pub points: Vec<[f64; 3]>,
    /// Coarse faces, over coarse indices, oriented as the fine faces.
    pub faces: Vec<[u32; 3]>,
    /// Per coarse vertex, its fine index.
    fine_index: Vec<u32>,
    /// Removed fine vertices in collapse order, each with its ring `ring[start[i]..start[i + 1]]`.
    removed: Vec<u32>,
    start: Vec<usize>,
    ring: Vec<(u32, f64)>,
    fine_vertices: usize,
    /// Intermediate levels, finest first: the collapses done when each was reached, and
    /// its faces over fine indices.
    levels: Vec<(usize, Vec<[u32; 3]>)>,
}

/// Smallest |cos| between a face's normal before and after a collapse that is allowed;
/// a collapse that turns a face further would make the coarse surface fold over itself.
const MIN_NORMAL_COS: f64 = 0.2;
/// Smallest allowed `4√3·area / Σ edge²` (1 for an equilateral triangle) of a new face, so
/// the coarse level's cotangent weights stay tame.
const MIN_QUALITY: f64 = 0.05;

struct Mesh<'a> {
    points: &'a [[f64; 3]],
    faces: Vec<[u32; 3]>,
    alive: Vec<bool>,
    around: Fans,
    /// Per vertex, the last `stamp` that marked it: set membership without allocation.
    mark: Vec<u32>,
    stamp: u32,
    /// Scratch for `ordered_ring`, reused so a collapse allocates nothing.
    fan: Vec<(u32, u32)>,
    cycle: Vec<u32>,
    /// Scratch for `collapse`.
    taken: Vec<u32>,
}

impl Mesh<'_> {
    fn p(&self, v: u32) -> DVec3 {
        DVec3::from_array(self.points[v as usize])
    }

    /// Call `visit` once for each neighbour of `v`.
    fn for_each_neighbour(&mut self, v: u32, mut visit: impl FnMut(u32)) {
        self.stamp += 1;
        for &f in self.around.of(v) {
            for w in self.faces[f as usize] {
                if w != v && self.mark[w as usize] != self.stamp {
                    self.mark[w as usize] = self.stamp;
                    visit(w);
                }
            }
        }
    }

    /// Put the ring of `v` in cyclic order (counter-clockwise seen from outside) into
    /// `cycle`; false if it is not one cycle.
    fn ordered_ring(&mut self, v: u32) -> bool {
        let around = self.around.of(v);
        self.cycle.clear();
        let Some(&f0) = around.first() else { return false };
        // Each face's (after v, before v) pair, in the order of `around`, so the first
        // face leading on from a ring vertex is found without revisiting the faces.
        self.fan.clear();
        for &f in around {
            let face = self.faces[f as usize];
            if let Some(k) = face.iter().position(|&w| w == v) {
                self.fan.push((face[(k + 1) % 3], face[(k + 2) % 3]));
            }
        }
        let Some(first) = self.faces[f0 as usize].into_iter().find(|&w| w != v) else { return false };
        self.cycle.push(first);
        let mut at = first;
        loop {
            let Some(&(_, b)) = self.fan.iter().find(|e| e.0 == at) else { return false };
            at = b;
            if at == first {
                break;
            }
            if self.cycle.len() > around.len() {
                return false;
            }
            self.cycle.push(at);
        }
        self.cycle.len() == around.len()
    }

    /// Whether removing either endpoint of `v`–`u` into the other keeps a closed manifold:
    /// the checks are symmetric in the two, so a refused direction need not retry them.
    /// Returns the two faces on the edge.
    fn topology_allows(&mut self, v: u32, u: u32) -> Option<[u32; 2]> {
        let (mut shared, mut opposite, mut count) = ([0u32; 2], [u32::MAX; 2], 0);
        for &f in self.around.of(v) {
            let face = self.faces[f as usize];
            if face.contains(&u) {
                if count == 2 {
                    return None;
                }
                shared[count] = f;
                opposite[count] = face.into_iter().find(|&w| w != u && w != v).unwrap_or(u);
                count += 1;
            }
        }
        if count != 2 || opposite[0] == opposite[1] {
            return None;
        }
        // Each opposite vertex loses a neighbour; below three it would be a fold.
        let degree = |w: u32| self.around.of(w).len();
        if degree(opposite[0]) <= 3 || degree(opposite[1]) <= 3 || degree(u) + degree(v) < 7 {
            return None;
        }
        // Link condition: the only common neighbours are the two opposite vertices.
        self.for_each_neighbour(u, |_| {});
        let of_u = self.stamp;
        let mut common = 0;
        self.stamp += 1;
        for &f in self.around.of(v) {
            for w in self.faces[f as usize] {
                if w != v && w != u && self.mark[w as usize] == of_u {
                    self.mark[w as usize] = self.stamp;
                    common += 1;
                }
            }
        }
        (common == 2).then_some(shared)
    }

    /// Whether moving `v` onto `u` leaves the surface unfolded and its new faces well shaped.
    fn geometry_allows(&self, v: u32, u: u32, shared: [u32; 2]) -> bool {
        let pu = self.p(u);
        self.around.of(v).iter().filter(|f| !shared.contains(f)).all(|&f| {
            let face = self.faces[f as usize];
            let [a, b, c] = face.map(|w| self.p(w));
            let before = (b - a).cross(c - a);
            let [a2, b2, c2] = face.map(|w| if w == v { pu } else { self.p(w) });
            let after = (b2 - a2).cross(c2 - a2);
            let edges = (b2 - a2).length_squared() + (c2 - b2).length_squared() + (a2 - c2).length_squared();
            let quality = 2.0 * 3f64.sqrt() * after.length() / edges.max(f64::MIN_POSITIVE);
            after.dot(before) > MIN_NORMAL_COS * after.length() * before.length() && quality > MIN_QUALITY
        })
    }

    fn collapse(&mut self, v: u32, u: u32) {
        let mut faces_v = std::mem::take(&mut self.taken);
        faces_v.clear();
        faces_v.extend_from_slice(self.around.of(v));
        self.around.clear(v);
        for &f in &faces_v {
            let face = &mut self.faces[f as usize];
            if face.contains(&u) {
                self.alive[f as usize] = false;
                for w in *face {
                    self.around.remove(w, f);
                }
            } else {
                face.iter_mut().filter(|w| **w == v).for_each(|w| *w = u);
                self.around.push(u, f);
            }
        }
        self.taken = faces_v;
    }
}

/// Per vertex, the faces around it, all in one buffer: a separately allocated list per
/// vertex cost an allocation and a free each and scattered the lists over the heap.
struct Fans {
    /// Per vertex, where its list starts in `data`, its length and its room.
    slot: Vec<(usize, u32, u32)>,
    data: Vec<u32>,
}

impl Fans {
    /// Lists with room for `degree[v]` faces each, laid out in vertex order.
    fn new(degree: &[u32]) -> Fans {
        let mut start = 0;
        let slot = degree
            .iter()
            .map(|&d| {
                start += d as usize;
                (start - d as usize, 0, d)
            })
            .collect();
        Fans { slot, data: vec![0; start] }
    }

    fn of(&self, v: u32) -> &[u32] {
        let (start, len, _) = self.slot[v as usize];
        &self.data[start..start + len as usize]
    }

    fn push(&mut self, v: u32, f: u32) {
        let (mut start, len, mut room) = self.slot[v as usize];
        if len == room {
            // Move to the end with twice the room; the old space is not reused.
            let moved = self.data.len();
            room = (2 * room).max(4);
            self.data.extend_from_within(start..start + len as usize);
            self.data.resize(moved + room as usize, 0);
            start = moved;
        }
        self.data[start + len as usize] = f;
        self.slot[v as usize] = (start, len + 1, room);
    }

    /// Remove `f` from `v`'s list, keeping the order of the rest. A face is listed once.
    fn remove(&mut self, v: u32, f: u32) {
        let (start, len, room) = self.slot[v as usize];
        let list = &mut self.data[start..start + len as usize];
        if let Some(i) = list.iter().position(|&g| g == f) {
            list.copy_within(i + 1.., i);
            self.slot[v as usize] = (start, len - 1, room);
        }
    }

    fn clear(&mut self, v: u32) {
        self.slot[v as usize].1 = 0;
    }
}

/// Append the mean-value weights of `centre` over its cyclic `cycle` (Floater 2003), from
/// 3-D angles, to `ring`; positive whenever every angle between consecutive ring vertices
/// is below π, and all 1 otherwise. `d` and `lengths` are scratch.
fn push_mean_value_weights(
    points: &[[f64; 3]],
    centre: u32,
    cycle: &[u32],
    (d, lengths): (&mut Vec<DVec3>, &mut Vec<f64>),
    ring: &mut Vec<(u32, f64)>,
) {
    let c = DVec3::from_array(points[centre as usize]);
    d.clear();
    d.extend(cycle.iter().map(|&w| DVec3::from_array(points[w as usize]) - c));
    let m = d.len();
    if m == 0 {
        return;
    }
    // Consecutive entries share a half-angle and every angle uses two lengths, so each
    // is computed once (the same operations on the same values, so the same floats).
    lengths.clear();
    lengths.extend(d.iter().map(|a| a.length()));
    let half_tan = |i: usize, j: usize| {
        // tan(α/2) = |a×b| / (|a||b| + a·b)
        let denominator = lengths[i] * lengths[j] + d[i].dot(d[j]);
        d[i].cross(d[j]).length() / denominator.max(f64::MIN_POSITIVE)
    };
    let from = ring.len();
    let mut positive = true;
    let mut before = half_tan(m - 1, 0);
    for i in 0..m {
        let after = half_tan(i, (i + 1) % m);
        let weight = (before + after) / lengths[i].max(f64::MIN_POSITIVE);
        before = after;
        positive &= weight.is_finite() && weight > 0.0;
        ring.push((cycle[i], weight));
    }
    if !positive {
        ring[from..].iter_mut().for_each(|e| e.1 = 1.0);
    }
}

/// Collapse the closed, consistently oriented manifold `faces` over `points` to about
/// `target` vertices (fewer collapses if no more pass the checks), shortest edges first.
pub(super) fn coarsen(points: &[[f64; 3]], faces: &[[u32; 3]], target: usize, levels: &[usize]) -> Hierarchy {
    let n = points.len();
    let mut degree = vec![0u32; n];
    faces.iter().flatten().for_each(|&v| degree[v as usize] += 1);
    let mut around = Fans::new(&degree);
    for (f, face) in faces.iter().enumerate() {
        face.iter().for_each(|&v| around.push(v, f as u32));
    }
    let mut mesh = Mesh {
        points,
        faces: faces.to_vec(),
        alive: vec![true; faces.len()],
        around,
        mark: vec![0; n],
        stamp: 0,
        fan: Vec::new(),
        cycle: Vec::new(),
        taken: Vec::new(),
    };
    let length = |a: u32, b: u32| (DVec3::from_array(points[a as usize]) - DVec3::from_array(points[b as usize])).length();
    let mut queue = EdgeQueue::default();
    for face in faces {
        for k in 0..3 {
            let (a, b) = (face[k], face[(k + 1) % 3]);
            if a < b {
                queue.push(length(a, b), a, b);
            }
        }
    }
    let mut vertex_alive = vec![true; n];
    let mut remaining = n;
    let (mut removed, mut start, mut ring) = (Vec::new(), vec![0usize], Vec::new());
    let mut snapshots = Vec::new();
    let (mut offsets, mut lengths) = (Vec::new(), Vec::new());
    let mut last = None;
    let mut sizes = levels.iter().copied().filter(|&l| l > target && l < n).collect::<Vec<_>>();
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    let mut sizes = sizes.into_iter().peekable();
    while remaining > target.max(4) {
        let Some(entry) = queue.pop() else { break };
        // Equal entries pop one after another with no change to the mesh in between.
        if last == Some(entry) {
            continue;
        }
        last = Some(entry);
        // Each collapse queues every edge at the kept vertex again (a neighbour's change can
        // let a refused edge pass), so an edge can be queued many times; vertices never
        // move, so every entry of an edge has the same length.
        let (_, a, b) = entry;
        if !(vertex_alive[a as usize] && vertex_alive[b as usize]) {
            continue;
        }
        // Remove the endpoint with the smaller ring: its neighbours' new edges stay short.
        let (v, u) = if mesh.around.of(a).len() <= mesh.around.of(b).len() { (a, b) } else { (b, a) };
        let Some(shared) = mesh.topology_allows(v, u) else { continue };
        let (v, u) = if mesh.geometry_allows(v, u, shared) {
            (v, u)
        } else if mesh.geometry_allows(u, v, shared) {
            (u, v)
        } else {
            continue;
        };
        if !mesh.ordered_ring(v) {
            continue;
        }
        push_mean_value_weights(points, v, &mesh.cycle, (&mut offsets, &mut lengths), &mut ring);
        mesh.collapse(v, u);
        vertex_alive[v as usize] = false;
        remaining -= 1;
        removed.push(v);
        start.push(ring.len());
        mesh.for_each_neighbour(u, |w| queue.push(length(u, w), u.min(w), u.max(w)));
        if sizes.peek() == Some(&remaining) {
            sizes.next();
            snapshots.push((removed.len(), mesh.faces.iter().zip(&mesh.alive).filter(|(_, &a)| a).map(|(f, _)| *f).collect()));
        }
    }
    let mut coarse_index = vec![u32::MAX; n];
    let mut fine_index = Vec::with_capacity(remaining);
    for v in 0..n {
        if vertex_alive[v] {
            coarse_index[v] = fine_index.len() as u32;
            fine_index.push(v as u32);
        }
    }
    let coarse_faces = mesh.faces.iter().zip(&mesh.alive).filter(|(_, &a)| a).map(|(f, _)| f.map(|v| coarse_index[v as usize])).collect();
    Hierarchy {
        points: fine_index.iter().map(|&v| points[v as usize]).collect(),
        faces: coarse_faces,
        fine_index,
        removed,
        start,
        ring,
        fine_vertices: n,
        levels: snapshots,
    }
}

/// Edges by length, shortest first, in buckets of about 0.8% relative width: the order of
/// collapses only needs to be roughly shortest first, and a bucket queue costs O(1) per
/// edge where a binary heap of the half-million entries cost a third of the coarsening.
#[derive(Default)]
struct EdgeQueue {
    buckets: Vec<Vec<(u32, u32)>>,
    /// Key of `buckets[0]`; lower keys grow the table downwards.
    base: u32,
    /// Lowest bucket that may be non-empty.
    cursor: usize,
}

impl EdgeQueue {
    /// Non-negative floats order like their bit patterns; dropping the low 45 bits keeps
    /// the exponent and 7 mantissa bits.
    fn key(length: f64) -> u32 {
        (length.to_bits() >> 45) as u32
    }

    fn push(&mut self, length: f64, a: u32, b: u32) {
        let key = Self::key(length);
        if self.buckets.is_empty() {
            self.base = key;
        }
        if key < self.base {
            let grow = (self.base - key) as usize;
            self.buckets.splice(0..0, (0..grow).map(|_| Vec::new()));
            self.cursor += grow;
            self.base = key;
        }
        let slot = (key - self.base) as usize;
        if slot >= self.buckets.len() {
            self.buckets.resize_with(slot + 1, Vec::new);
        }
        self.buckets[slot].push((a, b));
        self.cursor = self.cursor.min(slot);
    }

    /// The key and endpoints of a shortest queued edge.
    fn pop(&mut self) -> Option<(u32, u32, u32)> {
        while self.cursor < self.buckets.len() {
            if let Some((a, b)) = self.buckets[self.cursor].pop() {
                return Some((self.base + self.cursor as u32, a, b));
            }
            self.cursor += 1;
        }
        None
    }
}

impl Hierarchy {
    /// Fine vertices removed by the collapses.
    #[cfg(test)]
    pub(super) fn removed(&self) -> usize {
        self.removed.len()
    }

    /// Faces of the intermediate levels (over fine indices), finest first.
    pub(super) fn level_faces(&self) -> impl Iterator<Item = &[[u32; 3]]> {
        self.levels.iter().map(|(_, faces)| faces.as_slice())
    }

    /// The mean-value combination of split `i`'s ring over the values `fine`.
    fn combine(&self, i: usize, fine: &[[f64; 3]]) -> DVec3 {
        let entries = &self.ring[self.start[i]..self.start[i + 1]];
        let total: f64 = entries.iter().map(|e| e.1).sum();
        entries.iter().fold(DVec3::ZERO, |acc, &(w, weight)| acc + weight * DVec3::from_array(fine[w as usize])) / total
    }

    /// Prolong per-coarse-vertex values linearly: coarse vertices keep theirs, each removed
    /// vertex gets the mean-value combination of its ring at removal (undone last-removed
    /// first). Tests the weights; the map uses [`Hierarchy::prolong_on_sphere`].
    #[cfg(test)]
    fn prolong(&self, coarse: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let mut fine = vec![[0.0; 3]; self.fine_vertices];
        for (c, &f) in self.fine_index.iter().enumerate() {
            fine[f as usize] = coarse[c];
        }
        for i in (0..self.removed.len()).rev() {
            fine[self.removed[i] as usize] = self.combine(i, &fine).to_array();
        }
        fine
    }

    /// Prolong a flip-free sphere map of the coarse mesh to every fine vertex without
    /// folding a face: each split puts the vertex at the normalised mean-value combination
    /// of its ring, or, if that folds a face of its fan, at the centroid of the ring's
    /// kernel. The faces a split replaces tile the ring polygon from a ring vertex, so a
    /// vertex inside its kernel tiles the same polygon and no face folds; only an empty
    /// kernel (a ring too distorted by the coarse map) can leave flips, which the caller
    /// counts.
    pub(super) fn prolong_on_sphere(&self, coarse: &[[f64; 3]], mut at_level: impl FnMut(&mut [[f64; 3]], &[[u32; 3]])) -> Vec<[f64; 3]> {
        let mut next = self.levels.len();
        let mut fine = vec![[0.0; 3]; self.fine_vertices];
        for (c, &f) in self.fine_index.iter().enumerate() {
            fine[f as usize] = coarse[c];
        }
        let mut link = Vec::new();
        for i in (0..self.removed.len()).rev() {
            let entries = &self.ring[self.start[i]..self.start[i + 1]];
            let point = |w: u32| DVec3::from_array(fine[w as usize]);
            let mean = self.combine(i, &fine).normalize_or_zero();
            let m = entries.len();
            link.clear();
            link.extend((0..m).map(|k| (point(entries[k].0), point(entries[(k + 1) % m].0))));
            let positive = mean != DVec3::ZERO && link.iter().all(|&(b, c)| mean.dot(b.cross(c)) > 0.0);
            let chosen = if positive {
                mean
            } else {
                let guess = if mean == DVec3::ZERO { link.iter().fold(DVec3::ZERO, |acc, e| acc + e.0).normalize_or_zero() } else { mean };
                super::link_kernel(guess, &link).unwrap_or(guess)
            };
            fine[self.removed[i] as usize] = chosen.to_array();
            while next > 0 && self.levels[next - 1].0 == i {
                at_level(&mut fine, &self.levels[next - 1].1);
                next -= 1;
            }
        }
        fine
    }
}
