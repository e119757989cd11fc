//! Throughput of map interpolation: 3-D f_ICE(γ, v, F) and 4-D f_EM(γ, v, F, soc)
//! on the paper's default grid density (1 m/s, 50–100 N), single output,
//! all outputs at once, clamped, and the load limits.

use capsimo::map::{Axis, ForceLimits, Grid, GridMap, OutputInfo};
use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

const N_QUERIES: usize = 4096;

/// Deterministic pseudo-random numbers in [0, 1) (no extra dependency).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn build(axes: Vec<Axis>, n_out: usize) -> GridMap {
    let grid = Grid::new(axes).expect("grid");
    let outputs = (0..n_out).map(|k| OutputInfo::new(format!("y{k}"), "-")).collect();
    let mut m = GridMap::new(grid, outputs).expect("map");
    let nd = m.grid().ndim();
    let mut x = vec![0.0; nd];
    for p in 0..m.grid().len() {
        m.grid().coords(p, &mut x);
        for k in 0..n_out {
            let v = x.iter().enumerate().map(|(d, xi)| (d + k + 1) as f64 * xi).sum::<f64>() * 1e-4;
            m.set_at(p, k, v).expect("set");
        }
    }
    m
}

fn queries(m: &GridMap, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = Lcg(seed);
    (0..N_QUERIES)
        .map(|_| {
            m.axes()
                .iter()
                .map(|a| {
                    if a.is_discrete() {
                        a.values()[(rng.next() * a.len() as f64) as usize]
                    } else {
                        a.min() + rng.next() * (a.max() - a.min())
                    }
                })
                .collect()
        })
        .collect()
}

fn bench_interp(c: &mut Criterion) {
    let gear = Axis::discrete("gear", "-", vec![1.0, 2.0, 3.0, 4.0, 5.0]).expect("axis");
    let speed = Axis::regular("v_w", "m/s", 0.0, 1.0, 71).expect("axis");
    let f_ice = build(
        vec![
            gear.clone(),
            speed.clone(),
            Axis::regular("f_w", "N", 0.0, 50.0, 101).expect("axis"),
        ],
        1,
    );
    let f_em = build(
        vec![
            gear,
            speed,
            Axis::regular("f_w", "N", -5000.0, 100.0, 101).expect("axis"),
            Axis::regular("soc", "-", 0.3, 0.1, 5).expect("axis"),
        ],
        2,
    );
    let limits = ForceLimits::from_map(&f_em, 2, None).expect("limits");

    let mut g = c.benchmark_group("interp");
    g.throughput(Throughput::Elements(N_QUERIES as u64));
    for (name, m) in [("3d_f_ice", &f_ice), ("4d_f_em", &f_em)] {
        let qs = queries(m, 42);
        g.bench_with_input(BenchmarkId::new("single", name), &qs, |b, qs| {
            b.iter(|| {
                let mut acc = 0.0;
                for q in qs {
                    acc += m.interp(0, black_box(q)).unwrap_or(0.0);
                }
                acc
            })
        });
        g.bench_with_input(BenchmarkId::new("clamped", name), &qs, |b, qs| {
            b.iter(|| {
                let mut acc = 0.0;
                for q in qs {
                    acc += m.interp_clamped(0, black_box(q)).unwrap_or(0.0);
                }
                acc
            })
        });
        let mut out = vec![0.0; m.n_outputs()];
        g.bench_with_input(BenchmarkId::new("all_outputs", name), &qs, |b, qs| {
            b.iter(|| {
                let mut acc = 0.0;
                for q in qs {
                    if m.interp_into(black_box(q), &mut out) {
                        acc += out[0];
                    }
                }
                acc
            })
        });
    }
    // f_EM's limits vary over (gear, v_w) and the soc after the load axis
    let lq: Vec<[f64; 3]> = queries(&f_em, 7).iter().map(|q| [q[0], q[1], q[3]]).collect();
    g.bench_function("limits_at", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for q in &lq {
                if let Some((lo, hi)) = limits.limits_at(black_box(q)) {
                    acc += hi - lo;
                }
            }
            acc
        })
    });
    g.finish();
}

criterion_group!(benches, bench_interp);
criterion_main!(benches);
