//! The DP on the real default study (paper Example 1, `capsimo run` without arguments): the
//! built-in parallel HEV simplified into f_ICE, f_EM and f_aux at the study's grid, its own
//! controller driven over the NEDC for the trace, 1 s stages, soc on 401 points, 201 EM forces,
//! the exact final soc. Times, in one run, end to end (control sets and fuel per stage, table
//! fill, backward pass, forward pass, landing, the quasi-static run):
//!
//! * `one state`: soc only, gears from the trace (today's `optimize_parallel`);
//! * `soc × engine`: the engine on/off as a mode, gears from the trace, free switching and with a
//!   start cost;
//! * `soc × engine × gear`: neutral and every gear of f_ICE as modes, start and shift costs.
//!
//! and where the time goes, the memory, f32 against f64 storage of the cost-to-go.
//! The maps are cached under `target/capsimo-bench-cache` (the first run simplifies the model, about
//! 20 s on 2 cores; later runs read the cache).
//!
//! `cargo bench -p capsimo-vehicles --bench dp_modes_default_study`

use std::path::PathBuf;
use std::time::Instant;

use capsimo::cycle::DriveCycle;
use capsimo::map::names;
use capsimo::model::{BoundModel, ModelFactory, Powertrain};
use capsimo::optimize::multistate::{modal_memory, optimize_modal, GearChoice, ModalOptimum, ModalSetup, SwitchCosts};
use capsimo::optimize::{optimize_parallel, trace_from_run, DpSetup};
use capsimo::quasistatic::{stages_from_trace, EmMap, IceMap, Stage};
use capsimo::sim::{run_cycle, CycleRunOptions};
use capsimo::simplify::{generate, Job, Silent};
use capsimo::study::Study;
use capsimo_dp::CostStorage;
use capsimo_vehicles::VehicleFactory;

const REPEAT: usize = 3;

fn fail(what: &str, e: impl std::fmt::Display) -> ! {
    eprintln!("{what}: {e}");
    std::process::exit(1);
}

fn best_of<T>(mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..REPEAT {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        last = Some(r);
    }
    match last {
        Some(r) => (best, r),
        None => fail("bench", "no run"),
    }
}

fn report(name: &str, wall: f64, o: &ModalOptimum, estimate_working: u64) {
    println!(
        "{name}: {wall:.3} s end to end ({} modes, {:.2e} evaluations): build {:.3} s, backward {:.3} s \
         (fill {:.3}, kernel {:.3}, lines {:.3}, switching {:.3}; phases summed over modes), forward+landing+run {:.3} s",
        o.modes, o.evaluations as f64, o.build_s, o.backward_s, o.fill_s, o.kernel_s, o.lines_s, o.switching_s, o.forward_s
    );
    println!(
        "    fuel {:.2} g, criterion {:.2} g, soc_f {:.4}, {} starts, {} stops, {} shifts; memory: cost-to-go {:.1} MB, policy {:.1} MB (held), working <= {:.1} MB (estimate)",
        1e3 * o.run.fuel_kg,
        1e3 * o.criterion_kg,
        o.run.soc_final(),
        o.starts,
        o.stops,
        o.shifts,
        o.memory_cost_to_go as f64 / 1e6,
        o.memory_policy as f64 / 1e6,
        estimate_working as f64 / 1e6
    );
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let study = Study::default_study().unwrap_or_else(|e| fail("default study", e));
    let cycle = DriveCycle::resolve(&study.study.cycle).unwrap_or_else(|e| fail("cycle", e));
    let factory = VehicleFactory::new("parallel", None).unwrap_or_else(|e| fail("builtin:parallel", e));
    let cache = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/capsimo-bench-cache");
    let job = Job {
        factory: &factory,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: &study.simplify,
        soc_window: (study.optimize.soc_min, study.optimize.soc_max),
        cache_dir: Some(&cache),
        compare_fixed_stop: false,
    };
    let t = Instant::now();
    let out = generate(&job, &Silent).unwrap_or_else(|e| fail("simplify", e));
    println!(
        "maps: {:.1} s (cached under {})",
        t.elapsed().as_secs_f64(),
        cache.display()
    );
    let mut model = BoundModel::new(factory.create().unwrap_or_else(|e| fail("model", e.0)), &factory.spec())
        .unwrap_or_else(|e| fail("model", e));
    let opts = CycleRunOptions {
        comm_step_s: study.simplify.comm_step_s,
        soc_initial: Some(study.optimize.soc_initial),
        ..CycleRunOptions::default()
    };
    let own = run_cycle(&mut model, &cycle, &opts).unwrap_or_else(|e| fail("own controller", e));
    let trace = trace_from_run(&own, "parallel (own controller)").unwrap_or_else(|e| fail("trace", e));
    let stages: Vec<Stage> = stages_from_trace(&trace, study.optimize.dt_s).unwrap_or_else(|e| fail("stages", e));
    let ice_q = out.maps.require(names::F_ICE).unwrap_or_else(|e| fail("f_ice", e));
    let ice = IceMap::with_launch(ice_q, true).unwrap_or_else(|e| fail("f_ice", e));
    let em = EmMap::with_drain(
        out.maps.require(names::F_EM).unwrap_or_else(|e| fail("f_em", e)),
        out.maps.get(names::F_AUX),
    )
    .unwrap_or_else(|e| fail("f_em", e));
    let map_gears: Vec<u32> = ice_q.map.axes()[0].values().iter().map(|&g| g as u32).collect();
    let dp = DpSetup::from_settings(&study.optimize);
    println!(
        "{} stages, {} soc points, {} controls, gears {map_gears:?}, {} rayon threads",
        stages.len(),
        dp.soc_points,
        dp.control_points,
        rayon::current_num_threads()
    );

    let (t1, one) = best_of(|| optimize_parallel(&stages, &ice, &em, &dp).unwrap_or_else(|e| fail("one state", e)));
    println!(
        "one state: {t1:.3} s end to end (best of {REPEAT}; target <= 0.15 s), fuel {:.2} g, soc_f {:.4}",
        1e3 * one.run.fuel_kg,
        one.run.soc_final()
    );
    let modal = |gears: GearChoice, costs: SwitchCosts, storage: CostStorage| ModalSetup {
        dp,
        gears,
        costs,
        storage,
    };
    // A start cost of the order of what a warm start burns (0.2 g), a shift 0.05 g: bench
    // settings only, not the measured physical defaults.
    let start = SwitchCosts {
        start_kg: 2.0e-4,
        stop_kg: 0.0,
        shift_kg: 5.0e-5,
        start_soc: 0.0,
    };
    let mut all_gears = vec![0];
    all_gears.extend(map_gears.iter().copied().filter(|&g| g > 0));
    let cases = [
        (
            "soc x engine, free switching",
            GearChoice::FromTrace,
            SwitchCosts::default(),
        ),
        ("soc x engine, start cost", GearChoice::FromTrace, start),
        ("soc x engine x gear", GearChoice::Optimize(all_gears), start),
    ];
    for (name, gears, costs) in cases {
        let s = modal(gears, costs, CostStorage::F32);
        let est = modal_memory(stages.len(), &s).unwrap_or_else(|e| fail(name, e));
        let (t, o) = best_of(|| optimize_modal(&stages, &ice, &em, &s).unwrap_or_else(|e| fail(name, e)));
        report(name, t, &o, est.working);
        println!(
            "    memory estimate before solving: cost-to-go {:.1} MB, policy {:.1} MB (equal to held: {})",
            est.cost_to_go as f64 / 1e6,
            est.policy as f64 / 1e6,
            est.cost_to_go == o.memory_cost_to_go && est.policy == o.memory_policy
        );
        println!("    ratio to one state: {:.2}x", t / t1);
        let s64 = ModalSetup {
            storage: CostStorage::F64,
            ..s
        };
        let o64 = optimize_modal(&stages, &ice, &em, &s64).unwrap_or_else(|e| fail(name, e));
        println!(
            "    f32 vs f64 storage: criterion {:.6} g vs {:.6} g (rel {:.1e}), same plan: {}",
            1e3 * o.criterion_kg,
            1e3 * o64.criterion_kg,
            (o.criterion_kg - o64.criterion_kg).abs() / o64.criterion_kg,
            o.engine_on == o64.engine_on && o.gear == o64.gear
        );
    }
}
