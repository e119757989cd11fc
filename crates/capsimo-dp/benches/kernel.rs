//! Speed of the fast 1-D kernel against the generic engine on one synthetic parallel-HEV-like
//! problem: SOC on 401 points, 201 EM-force controls, 1180 stages (NEDC at 1 s).

use capsimo_dp::{
    backward, backward_1d, kernel_stage, CostLayout, CostToGo1d, Dim, DpError, Problem, Problem1d, RegularGrid,
    StageTables, StateGrid, Terminal,
};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rayon::prelude::*;

const NX: usize = 401;
const NU: usize = 201;
const NEDC: usize = 1180;

/// A synthetic HEV: per stage a wheel-force demand; control u is an EM force; the ICE supplies
/// the rest (fuel ~ affine in its power, infeasible above its limit); SOC changes by the EM
/// electrical power over an SOC-dependent open-circuit voltage.
struct Hev {
    n: usize,
    /// a[k][u]: SOC increment at unit voltage factor (NaN = EM limit exceeded).
    a: Vec<Vec<f64>>,
    /// fuel[k][u] in g (+inf = ICE limit exceeded).
    fuel: Vec<Vec<f64>>,
    f_em: Vec<f64>,
}

impl Hev {
    fn new(n: usize) -> Self {
        let f_em: Vec<f64> = (0..NU).map(|u| -2000.0 + 4000.0 * u as f64 / (NU - 1) as f64).collect();
        let mut a = Vec::with_capacity(n);
        let mut fuel = Vec::with_capacity(n);
        for k in 0..n {
            let t = k as f64;
            let v = 10.0 + 8.0 * (t / 60.0).sin().abs();
            let f_w = 1500.0 * (t / 23.0).sin() + 300.0;
            let em_max = 1600.0 + 300.0 * (t / 90.0).cos();
            a.push(
                f_em.iter()
                    .map(|&f| {
                        if f.abs() > em_max {
                            f64::NAN
                        } else {
                            let p = f * v;
                            let p_el = if p > 0.0 { p / 0.9 } else { p * 0.9 };
                            -p_el / (300.0 * 3600.0 * 6.5)
                        }
                    })
                    .collect(),
            );
            fuel.push(
                f_em.iter()
                    .map(|&f| {
                        let f_ice = f_w - f;
                        if f_ice > 2500.0 {
                            f64::INFINITY
                        } else {
                            let p = f_ice.max(0.0) * v;
                            if p > 0.0 {
                                0.2 + p * 7.0e-5
                            } else {
                                0.0
                            }
                        }
                    })
                    .collect(),
            );
        }
        Hev { n, a, fuel, f_em }
    }
    #[inline]
    fn volt(x: f64) -> f64 {
        1.0 / (0.9 + 0.3 * x)
    }
}

impl Problem1d for Hev {
    fn stages(&self) -> usize {
        self.n
    }
    fn controls(&self) -> usize {
        NU
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerControl
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let (cost, dx) = t.tables_mut();
        cost.copy_from_slice(&self.fuel[k]);
        let a = &self.a[k];
        // rows are independent: fill them on all workers, as a real problem's table fill does
        dx.par_chunks_exact_mut(NU).enumerate().for_each(|(i, row)| {
            let s = Self::volt(grid.value(i));
            for (d, av) in row.iter_mut().zip(a) {
                *d = av * s;
            }
        });
        Ok(())
    }
    fn fill_at(&self, k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        cost.copy_from_slice(&self.fuel[k]);
        let s = Self::volt(x);
        for (d, av) in dx.iter_mut().zip(&self.a[k]) {
            *d = av * s;
        }
        Ok(())
    }
}

impl Problem for Hev {
    fn stages(&self) -> usize {
        self.n
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn controls(&self, _k: usize, _x: &[f64], out: &mut Vec<f64>) {
        out.extend_from_slice(&self.f_em);
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64> {
        let ui = ((u[0] + 2000.0) * (NU - 1) as f64 / 4000.0).round() as usize;
        let d = self.a[k][ui] * Self::volt(x[0]);
        if !d.is_finite() {
            return None;
        }
        next[0] = x[0] + d;
        Some(self.fuel[k][ui])
    }
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

/// CPU time of the calling thread in ns (Linux `/proc/thread-self/schedstat`), so that the
/// per-core rate can be read off even on a machine shared with other jobs.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Evaluations per CPU-second of `f` (which does `evals` evaluations), on one worker thread.
fn per_core_rate(evals: usize, reps: usize, mut f: impl FnMut() + Send) -> Option<f64> {
    pool(1).install(|| {
        f();
        let t0 = thread_cpu_ns()?;
        for _ in 0..reps {
            f();
        }
        let t1 = thread_cpu_ns()?;
        Some((evals * reps) as f64 / ((t1 - t0) as f64 * 1e-9))
    })
}

fn bench(c: &mut Criterion) {
    let grid = RegularGrid::new(0.3, 0.7, NX).expect("grid");
    let term = Terminal::penalty(vec![0.5], vec![1e4]);
    let hev = Hev::new(NEDC);

    // One stage of the kernel alone (tables filled outside the timed closure).
    let mut tables = StageTables::new(NX, NU, CostLayout::PerControl);
    hev.fill(500, &grid, &mut tables).expect("fill");
    let mut next = CostToGo1d::new(&grid);
    let jn: Vec<f64> = grid.values().iter().map(|x| 30.0 * (x - 0.52).powi(2)).collect();
    next.rebuild(&jn, capsimo_dp::Boundary::whole(&grid, &jn));
    let mut j_out = vec![0.0; NX];
    let mut arg = vec![0u32; NX];
    let generic_short = Hev::new(12);
    let sg1 = StateGrid::new(vec![Dim::Continuous(grid.values())]).expect("grid");
    let r_kernel = per_core_rate(NX * NU, 400, || {
        kernel_stage(500, &tables, &next, &mut j_out, &mut arg).expect("stage");
    });
    let r_backward = per_core_rate(NX * NU * NEDC, 2, || {
        backward_1d(&hev, &grid, &term).expect("backward");
    });
    let window = Terminal::window(0.499, 0.501);
    let r_lines = per_core_rate(NX * NU * NEDC, 2, || {
        backward_1d(&hev, &grid, &window).expect("backward");
    });
    let r_generic = per_core_rate(NX * NU * 12, 2, || {
        backward(&generic_short, &sg1, &term).expect("backward");
    });
    if let (Some(k), Some(b), Some(bl), Some(gn)) = (r_kernel, r_backward, r_lines, r_generic) {
        println!("per-core rates (thread CPU time, 1 worker):");
        println!("  kernel_stage alone       {:.3e} evaluations/s/core", k);
        println!(
            "  backward_1d incl. fill   {:.3e} evaluations/s/core ({:.3} s CPU for 401x201x1180)",
            b,
            (NX * NU * NEDC) as f64 / b
        );
        println!(
            "  backward_1d boundary line {:.3e} evaluations/s/core ({:.3} s CPU)",
            bl,
            (NX * NU * NEDC) as f64 / bl
        );
        println!("  generic backward         {:.3e} evaluations/s/core", gn);
        println!(
            "  kernel / generic         {:.1}x (backward_1d incl. fill / generic: {:.1}x)",
            k / gn,
            b / gn
        );
    }

    let mut g = c.benchmark_group("kernel_stage");
    g.throughput(Throughput::Elements((NX * NU) as u64));
    for threads in [1, 2] {
        let p = pool(threads);
        g.bench_function(BenchmarkId::new("401x201", format!("{threads}t")), |b| {
            b.iter(|| p.install(|| kernel_stage(500, &tables, &next, &mut j_out, &mut arg).expect("stage")))
        });
    }
    g.finish();

    // Full backward recursion over the NEDC, table filling included.
    let mut g = c.benchmark_group("backward_1d");
    g.sample_size(10);
    g.throughput(Throughput::Elements((NX * NU * NEDC) as u64));
    for threads in [1, 2] {
        let p = pool(threads);
        g.bench_function(BenchmarkId::new("401x201x1180_penalty", format!("{threads}t")), |b| {
            b.iter(|| p.install(|| backward_1d(&hev, &grid, &term).expect("backward")))
        });
    }
    let p = pool(2);
    g.bench_function(BenchmarkId::new("401x201x1180_boundary_line", "2t"), |b| {
        b.iter(|| p.install(|| backward_1d(&hev, &grid, &window).expect("backward")))
    });
    g.finish();

    // The generic engine on the same problem (fewer stages; compare elements per second).
    let short = Hev::new(118);
    let sg = StateGrid::new(vec![Dim::Continuous(grid.values())]).expect("grid");
    let mut g = c.benchmark_group("generic");
    g.sample_size(10);
    g.throughput(Throughput::Elements((NX * NU * 118) as u64));
    for threads in [1, 2] {
        let p = pool(threads);
        g.bench_function(BenchmarkId::new("401x201x118_penalty", format!("{threads}t")), |b| {
            b.iter(|| p.install(|| backward(&short, &sg, &term).expect("backward")))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
