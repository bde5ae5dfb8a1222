fn main() {
    let lmax = 2000;
    let lg = shrs::sh::Legendre::new(lmax);
    let k = shrs::sh::num_coefficients(lmax);
    let mut row = vec![0.0; k];
    let mut scratch = vec![0.0; lmax + 1];
    let mut worst = (0.0f64, 0usize, 0.0f64);
    for i in 0..400 {
        let theta = if i < 200 { 1e-6 * 10f64.powf(i as f64 / 40.0) } else { std::f64::consts::PI * (i - 200) as f64 / 200.0 };
        for t in [theta, std::f64::consts::PI - theta] {
        shrs::sh::fill_row(&lg, t, 0.3, &mut row, &mut scratch);
        for l in 0..=lmax {
            let s: f64 = row[l * l..(l + 1) * (l + 1)].iter().map(|v| v * v).sum();
            let w = (2 * l + 1) as f64 / (4.0 * std::f64::consts::PI);
            let e = ((s - w) / w).abs();
            if e > worst.0 { worst = (e, l, t); }
        }}
    }
    println!("worst rel err {:e} at l={} theta={}", worst.0, worst.1, worst.2);
}
