//! Dense SPD solve: faer's blocked parallel Cholesky against nalgebra's, on normal-matrix
//! sized problems. Prints one markdown row per size; results are recorded in
//! docs/design.md. Run with `cargo bench --bench linalg`.

use std::time::Instant;

fn spd(k: usize) -> Vec<f64> {
    // AᵀA + I for a deterministic pseudo-random A (k + 64) × k: well conditioned, dense.
    let rows = k + 64;
    let mut state = 0x9e3779b97f4a7c15u64;
    let a: Vec<f64> = (0..rows * k)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        })
        .collect();
    let a = faer::MatRef::from_row_major_slice(&a, rows, k);
    let mut g = faer::Mat::<f64>::identity(k, k);
    faer::linalg::matmul::matmul(g.as_mut(), faer::Accum::Add, a.transpose(), a, 1.0, faer::Par::rayon(0));
    (0..k * k).map(|i| g[(i % k, i / k)]).collect()
}

fn median(mut runs: Vec<f64>) -> f64 {
    runs.sort_by(|a, b| a.partial_cmp(b).unwrap());
    runs[runs.len() / 2]
}

fn main() {
    let threads = rayon::current_num_threads();
    println!("| k | shrs blocked (faer), {threads} threads (s) | faer's own LLᵀ, {threads} threads (s) | shrs blocked, 1 thread (s) | nalgebra (s) | nalgebra / shrs |");
    println!("|---|---|---|---|---|---|");
    for &k in &[1681usize, 3721, 6561, 10201] {
        let data = spd(k);
        let faer_time = |threads: usize| {
            shrs::parallel::set_num_threads(threads).unwrap();
            median(
                (0..3)
                    .map(|_| {
                        let m = faer::MatRef::from_column_major_slice(&data, k, k).to_owned();
                        let t = Instant::now();
                        let l = shrs::fit::cholesky(m, k, &shrs::fit::never).unwrap();
                        std::hint::black_box(&l);
                        t.elapsed().as_secs_f64()
                    })
                    .collect(),
            )
        };
        let parallel = faer_time(threads);
        let serial = faer_time(1);
        shrs::parallel::set_num_threads(threads).unwrap();
        faer::set_global_parallelism(faer::Par::rayon(threads));
        let native = median(
            (0..3)
                .map(|_| {
                    let m = faer::MatRef::from_column_major_slice(&data, k, k).to_owned();
                    let t = Instant::now();
                    let llt = faer::linalg::solvers::Llt::new(m.as_ref(), faer::Side::Lower).unwrap();
                    std::hint::black_box(&llt);
                    t.elapsed().as_secs_f64()
                })
                .collect(),
        );
        if k > 7000 {
            // nalgebra's unblocked O(k³) loop takes minutes here; faer's figure alone is shown.
            println!("| {k} | {parallel:.3} | {native:.3} | {serial:.3} | (not run) | |");
            continue;
        }
        let runs = if k > 6000 { 1 } else { 3 };
        let nalgebra_time = median(
            (0..runs)
                .map(|_| {
                    let m = nalgebra::DMatrix::from_column_slice(k, k, &data);
                    let t = Instant::now();
                    let c = nalgebra::Cholesky::new(m).unwrap();
                    std::hint::black_box(&c);
                    t.elapsed().as_secs_f64()
                })
                .collect(),
        );
        println!("| {k} | {parallel:.3} | {native:.3} | {serial:.3} | {nalgebra_time:.3} | {:.1}× |", nalgebra_time / parallel);
    }
}
