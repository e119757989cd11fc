//! Step throughput of the built-in parallel HEV: directly, as an exported FMU
//! through the in-process importer, and through the out-of-process worker.
//! 100 communication steps of 0.1 s along a speed ramp per iteration.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::model::DynamicModel;
use capsimo_fmi::export::{export_fmu, locate_library, ExportOptions};
use capsimo_fmi::worker::{WorkerCommand, WorkerInstance};
use capsimo_fmi::{Fmu, InstanceOptions};
use criterion::{criterion_group, criterion_main, Criterion};

fn run_100(m: &mut dyn DynamicModel, vr: usize, fuel: usize) -> f64 {
    m.reset().unwrap();
    let mut sum = 0.0;
    for k in 0..100 {
        m.set(vr, 0.15 * k as f64).unwrap();
        m.step(0.1).unwrap();
        sum += m.get(fuel).unwrap();
    }
    sum
}

fn bench(c: &mut Criterion) {
    // Without the library there is nothing to measure: fail, never report a bench that did not run.
    let Some(library) = locate_library() else {
        eprintln!("libcapsimo_fmu.so not found next to the bench binary: build it with `cargo bench -p capsimo-fmu`");
        std::process::exit(1);
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("parallel.fmu");
    export_fmu(&ExportOptions {
        source: "builtin:parallel".into(),
        vehicle: None,
        library,
        out: path.clone(),
        version: capsimo_fmi::FmiVersion::V2,
    })
    .unwrap();
    let mut direct = capsimo_vehicles::builtin("parallel", None).unwrap();
    let fmu = Fmu::open(&path).unwrap();
    let mut imported = fmu.instantiate(&InstanceOptions::default()).unwrap();
    let vr = direct.signal_index("speed_ref").unwrap();
    let fuel = direct.signal_index("fuel_flow").unwrap();
    let mut g = c.benchmark_group("parallel_hev_100_steps");
    g.bench_function("builtin", |b| b.iter(|| run_100(direct.as_mut(), vr, fuel)));
    g.bench_function("fmu_in_process", |b| b.iter(|| run_100(&mut imported, vr, fuel)));
    if let Some(worker) = std::env::var_os("CAPSIMO_FMI_WORKER") {
        let cmd = WorkerCommand {
            program: worker.into(),
            args: vec![],
        };
        let mut w = WorkerInstance::spawn(&path, &cmd, &[]).unwrap();
        g.bench_function("fmu_worker", |b| b.iter(|| run_100(&mut w, vr, fuel)));
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
