//! Throughput of the built-in vehicles: simulated seconds per wall-clock second for one
//! instance of each model on each solver, driving the WLTC class 3b reference at 0.1 s
//! communication steps. Criterion's "elements/s" is the real-time factor.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::cycle::DriveCycle;
use capsimo::model::DynamicModel;
use capsimo_vehicles::params::SolverKind;
use capsimo_vehicles::VehicleParams;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn drive(m: &mut dyn DynamicModel, refs: &[f64], sr: usize) {
    m.reset().unwrap();
    for &v in refs {
        m.set(sr, v).unwrap();
        m.step(0.1).unwrap();
    }
}

fn bench(c: &mut Criterion) {
    let cycle = DriveCycle::builtin("wltc3b").unwrap();
    let dt = 0.1;
    let n = (cycle.duration_s() / dt) as usize;
    let refs: Vec<f64> = (1..=n).map(|k| cycle.speed_at(k as f64 * dt)).collect();
    let mut g = c.benchmark_group("vehicle_throughput");
    g.sample_size(10);
    g.throughput(Throughput::Elements((n as f64 * dt) as u64));
    for name in ["conventional", "parallel"] {
        for (solver, label) in [(SolverKind::Rk4, "rk4"), (SolverKind::Dopri, "dopri")] {
            let mut p = VehicleParams::defaults_for(name).unwrap();
            p.solver.method = solver;
            let mut m = capsimo_vehicles::builtin(name, Some(&p)).unwrap();
            let sr = m.signal_index("speed_ref").unwrap();
            g.bench_function(format!("{name}/{label}/wltc3b"), |b| {
                b.iter(|| drive(m.as_mut(), &refs, sr))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
