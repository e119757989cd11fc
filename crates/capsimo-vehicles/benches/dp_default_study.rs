//! The real DP problem of the default study (paper Example 1): the built-in
//! parallel HEV's f_ICE, f_EM and f_aux (the no-traction drain) at the paper's default grid, its own trace over
//! NEDC, 401 soc points × 201 EM forces × 1180 stages, exact final soc
//! (boundary lines, then the last stage moved onto soc_f), tables filled from
//! the maps (real map lookups per stage). What is timed is
//! `capsimo::optimize::optimize_parallel`, end to end: problem build, backward
//! and forward pass. The synthetic kernel bench (`capsimo-dp --bench kernel`)
//! times the backward pass alone on invented tables.
//!
//! The maps are made through the library outside the timed part, with the map
//! cache in `target/capsimo-bench-cache` (the first run generates them, about
//! 20 s on 2 cores; later runs load them).
//!
//! `cargo bench -p capsimo-vehicles --bench dp_default_study`
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code: a failed unwrap is a failed bench

use std::path::PathBuf;

use capsimo::cycle::DriveCycle;
use capsimo::map::names;
use capsimo::model::{BoundModel, ModelFactory, Powertrain};
use capsimo::optimize::{optimize_parallel, trace_from_run, DpSetup};
use capsimo::quasistatic::{stages_from_trace, EmMap, IceMap};
use capsimo::sim::{run_cycle, CycleRunOptions};
use capsimo::simplify::{generate, Job, Silent};
use capsimo::study::Study;
use capsimo_vehicles::VehicleFactory;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn bench(c: &mut Criterion) {
    let study = Study::default_study().unwrap();
    let cfg = study
        .configurations
        .iter()
        .find(|c| c.powertrain == Powertrain::Parallel)
        .unwrap();
    let name = cfg.model.as_deref().unwrap().strip_prefix("builtin:").unwrap();
    let factory = VehicleFactory::new(name, None).unwrap();
    let cycle = DriveCycle::resolve(&study.study.cycle).unwrap();
    let cache = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/capsimo-bench-cache");
    let job = Job {
        factory: &factory,
        powertrain: cfg.powertrain,
        cycle: Some(&cycle),
        settings: &study.simplify,
        soc_window: (study.optimize.soc_min, study.optimize.soc_max),
        cache_dir: Some(&cache),
        compare_fixed_stop: false,
    };
    let t0 = std::time::Instant::now();
    let outcome = generate(&job, &Silent).unwrap();
    eprintln!(
        "maps of {} ready in {:.1} s (cache {})",
        factory.identity().name,
        t0.elapsed().as_secs_f64(),
        cache.display()
    );
    let mut model = BoundModel::new(factory.create().unwrap(), &factory.spec()).unwrap();
    let opts = CycleRunOptions {
        comm_step_s: study.simplify.comm_step_s,
        soc_initial: Some(study.optimize.soc_initial),
        ..CycleRunOptions::default()
    };
    let run = run_cycle(&mut model, &cycle, &opts).unwrap();
    let trace = trace_from_run(&run, "parallel (own controller)").unwrap();
    let stages = stages_from_trace(&trace, study.optimize.dt_s).unwrap();
    let ice = IceMap::new(outcome.maps.require(names::F_ICE).unwrap()).unwrap();
    // as `capsimo run` reads it: with the no-traction drain where f_EM has no value
    let em = EmMap::with_drain(
        outcome.maps.require(names::F_EM).unwrap(),
        Some(outcome.maps.require(names::F_AUX).unwrap()),
    )
    .unwrap();
    let setup = DpSetup::from_settings(&study.optimize);
    let once = optimize_parallel(&stages, &ice, &em, &setup).unwrap();
    eprintln!(
        "{} soc × {} controls × {} stages: {:.4} l/100 km, final soc {:.6} (target {}), {:.3e} evaluations",
        once.soc_points,
        once.control_points,
        once.stages,
        once.run.l_per_100km(),
        once.run.soc_final(),
        study.optimize.soc_final,
        once.evaluations as f64
    );
    assert!(
        (once.run.soc_final() - study.optimize.soc_final).abs() < 1e-9,
        "exact final soc"
    );
    let mut g = c.benchmark_group("dp_default_study");
    g.sample_size(10);
    g.throughput(Throughput::Elements(once.evaluations));
    g.bench_function("parallel_nedc_401x201_exact", |b| {
        b.iter(|| optimize_parallel(&stages, &ice, &em, &setup).unwrap().predicted_cost_kg)
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
