//! Throughput of the built-in vehicles: simulated seconds per wall-clock second for one
//! instance of each model on each solver, driving the WLTC class 3b reference at 0.1 s
//! communication steps. Criterion's "elements/s" is the real-time factor.
//!
//! Wall time on a shared, loaded machine understates the model's speed, so after the
//! criterion groups the bench also prints the real-time factor per second of this thread's
//! CPU time (Linux scheduler accounting), which does not depend on the load.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::cycle::DriveCycle;
use capsimo::model::DynamicModel;
use capsimo_vehicles::params::SolverKind;
use capsimo_vehicles::VehicleParams;
use criterion::{criterion_group, Criterion, Throughput};

const DT: f64 = 0.1;
const MODELS: [&str; 2] = ["conventional", "parallel"];
const SOLVERS: [(SolverKind, &str); 2] = [(SolverKind::Rk4, "rk4"), (SolverKind::Dopri, "dopri")];

fn drive(m: &mut dyn DynamicModel, refs: &[f64], sr: usize) {
    m.reset().unwrap();
    for &v in refs {
        m.set(sr, v).unwrap();
        m.step(DT).unwrap();
    }
}

fn wltc_refs() -> Vec<f64> {
    let cycle = DriveCycle::builtin("wltc3b").unwrap();
    let n = (cycle.duration_s() / DT) as usize;
    (1..=n).map(|k| cycle.speed_at(k as f64 * DT)).collect()
}

fn model(name: &str, solver: SolverKind) -> (Box<dyn DynamicModel>, usize) {
    let mut p = VehicleParams::defaults_for(name).unwrap();
    p.solver.method = solver;
    let m = capsimo_vehicles::builtin(name, Some(&p)).unwrap();
    let sr = m.signal_index("speed_ref").unwrap();
    (m, sr)
}

fn bench(c: &mut Criterion) {
    let refs = wltc_refs();
    let mut g = c.benchmark_group("vehicle_throughput");
    g.sample_size(10);
    g.throughput(Throughput::Elements((refs.len() as f64 * DT) as u64));
    for name in MODELS {
        for (solver, label) in SOLVERS {
            let (mut m, sr) = model(name, solver);
            g.bench_function(format!("{name}/{label}/wltc3b"), |b| {
                b.iter(|| drive(m.as_mut(), &refs, sr))
            });
        }
    }
    g.finish();
}

/// CPU time of the calling thread [s] (NaN where /proc does not tell).
fn thread_cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()))
        .map_or(f64::NAN, |ns| ns * 1e-9)
}

/// Simulated seconds per CPU second, best of five runs of at least 0.5 s CPU time each.
fn cpu_rates() {
    let refs = wltc_refs();
    let sim_s = refs.len() as f64 * DT;
    println!("vehicle_throughput per CPU second (WLTC 3b, 0.1 s communication steps):");
    for name in MODELS {
        for (solver, label) in SOLVERS {
            let (mut m, sr) = model(name, solver);
            drive(m.as_mut(), &refs, sr); // warm-up
            let mut best = 0.0_f64;
            for _ in 0..5 {
                let (c0, mut runs) = (thread_cpu_s(), 0usize);
                while thread_cpu_s() - c0 < 0.5 {
                    drive(m.as_mut(), &refs, sr);
                    runs += 1;
                }
                best = best.max(runs as f64 * sim_s / (thread_cpu_s() - c0));
            }
            println!("  {name}/{label}/wltc3b: {best:.0} simulated s per CPU s");
        }
    }
}

criterion_group!(benches, bench);

fn main() {
    benches();
    // `cargo bench` passes --bench; `cargo test --benches` does not (and should stay quick)
    if std::env::args().any(|a| a == "--bench") {
        cpu_rates();
    }
    Criterion::default().configure_from_args().final_summary();
}
