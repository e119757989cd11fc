//! Map generation throughput on the analytic toy model (f_ICE + f_EM, a mid-size
//! grid, all cores): what the generator itself costs around the model. The
//! built-in vehicle at the paper's default grid is timed with `capsimo simplify`
//! (see the report), because capsimo-vehicles depends on this crate.

use capsimo::model::Powertrain;
use capsimo::simplify::testmodel::{ToyFactory, ToyParams};
use capsimo::simplify::{generate, Job, Silent};
use capsimo::study::SimplifySettings;
use criterion::{criterion_group, criterion_main, Criterion};

fn bench(c: &mut Criterion) {
    let factory = ToyFactory::new(ToyParams::default());
    let settings = SimplifySettings {
        speed_max_mps: 40.0,
        speed_step_mps: 2.0,
        force_max_n: 8000.0,
        force_step_n: 200.0,
        soc_level_count: 3,
        max_refinements: 0,
        ..SimplifySettings::default()
    };
    let job = Job {
        factory: &factory,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: &settings,
        soc_window: (0.4, 0.6),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    let mut g = c.benchmark_group("simplify");
    g.sample_size(10);
    g.bench_function("toy_parallel_f_ice_f_em_2mps_200n", |b| {
        b.iter(|| generate(&job, &Silent).map(|o| o.report.maps.len()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
