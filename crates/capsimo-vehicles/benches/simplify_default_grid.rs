//! Wall time of the whole f_ICE + f_EM generation for the built-in parallel HEV at the
//! paper's default grid (0–70 m/s by 1 m/s, ±20 kN by 50 N, 5 soc levels over the
//! default study's window 0.4–0.6), on all cores, without validation: the issue's
//! goal is ≤ 60 s on the 2-core CI machine. One run per invocation (a criterion loop
//! of ten half-minute runs would take minutes); it prints what dominates.
//!
//! `cargo bench -p capsimo-vehicles --bench simplify_default_grid`

use capsimo::model::Powertrain;
use capsimo::simplify::{generate, Job, Silent};
use capsimo::study::SimplifySettings;
use capsimo_vehicles::VehicleFactory;
use std::time::Instant;

fn main() {
    // `cargo bench --no-run` only builds; under `cargo test --benches` the harness passes
    // `--bench` only for real bench runs, so a plain test invocation does nothing.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let factory = match VehicleFactory::new("parallel", None) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("builtin:parallel: {e}");
            std::process::exit(1);
        }
    };
    let settings = SimplifySettings::default();
    let job = Job {
        factory: &factory,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: &settings,
        soc_window: (0.4, 0.6),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    let t0 = Instant::now();
    let out = match generate(&job, &Silent) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("simplify failed: {e}");
            std::process::exit(1);
        }
    };
    let wall = t0.elapsed().as_secs_f64();
    let mut sim_s = 0.0;
    for m in &out.report.maps {
        sim_s += m.simulated_s;
        println!(
            "{}: {} grid points, {} operational, {} simulated, {} unsettled, {:.0} s simulated, {:.1} s wall",
            m.map, m.grid_points, m.operational_points, m.simulated_points, m.unsettled_points, m.simulated_s, m.wall_s
        );
    }
    println!(
        "f_ICE + f_EM: {wall:.1} s wall on {} worker(s) (goal <= 60 s on 2 cores); model stepping: {sim_s:.0} s simulated = {:.0} x real time per worker",
        out.report.threads,
        sim_s / wall / out.report.threads as f64
    );
}
