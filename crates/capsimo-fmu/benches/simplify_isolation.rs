//! Map generation (f_ICE, f_EM, f_aux, no validation) of the built-in
//! parallel HEV three ways in one run: the built-in model, its FMU export
//! imported in process, and the same FMU in isolated worker processes (one
//! per chain runner, the settle loop running inside the worker: one message
//! per grid point). The grid is the default study's (studies/
//! paper-example-1.toml: every gear, 5 soc levels over 0.4–0.6, ±20 kN, to
//! 70 m/s) at 2 m/s × 250 N, where issue 17 measured 73.9 s isolated against
//! 4.9 s in process and 4.7 s built-in; the ratios are the figures (issue 17,
//! item 4: isolated ≤ 1.5 × in process). The three maps must be equal bit for
//! bit, else the bench fails.
//!
//! `cargo bench -p capsimo-fmu --bench simplify_isolation [-- --fmi-version 3] [-- --speed-step 1 --force-step 50]`
//!
//! The bench binary is its own worker: it runs itself with `--capsimo-fmi-worker`.

use capsimo::model::{ModelFactory, Powertrain};
use capsimo::simplify::{generate, Job, Silent, SimplifyOutcome};
use capsimo::study::SimplifySettings;
use capsimo_fmi::export::{export_fmu, locate_library, ExportOptions};
use capsimo_fmi::worker::{WorkerCommand, WorkerFactory};
use capsimo_fmi::{FmiVersion, Fmu, FmuFactory, InstanceOptions};
use std::process::ExitCode;
use std::time::Instant;

const WORKER_ARG: &str = "--capsimo-fmi-worker";

fn run(factory: &dyn ModelFactory, s: &SimplifySettings) -> Result<(SimplifyOutcome, f64), String> {
    let job = Job {
        factory,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: s,
        soc_window: (0.4, 0.6),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    let t0 = Instant::now();
    let out = generate(&job, &Silent).map_err(|e| e.to_string())?;
    Ok((out, t0.elapsed().as_secs_f64()))
}

/// The first map value whose bits differ between `a` and `b`, if any.
fn first_difference(a: &SimplifyOutcome, b: &SimplifyOutcome) -> Option<String> {
    for r in &b.report.maps {
        let kind = r.map.name();
        let (Some(ma), Some(mb)) = (a.maps.get(kind), b.maps.get(kind)) else {
            return Some(format!("{kind} missing"));
        };
        let (ma, mb) = (&ma.map, &mb.map);
        if ma.grid().len() != mb.grid().len() {
            return Some(format!("{kind}: grids differ"));
        }
        for p in 0..ma.grid().len() {
            for o in 0..ma.n_outputs() {
                let (Some(x), Some(y)) = (ma.get_at(p, o), mb.get_at(p, o)) else {
                    return Some(format!("{kind} point {p} output {o}: no value"));
                };
                if x.to_bits() != y.to_bits() {
                    return Some(format!("{kind} point {p} output {o}: {x} against {y}"));
                }
            }
        }
    }
    None
}

fn arg_value(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some(WORKER_ARG) {
        return match capsimo_fmi::worker::worker_main(&args[2..]) {
            0 => ExitCode::SUCCESS,
            _ => ExitCode::from(1),
        };
    }
    // `cargo bench --no-run` only builds; a plain `cargo test --benches` run does nothing.
    if !args.iter().any(|a| a == "--bench") {
        return ExitCode::SUCCESS;
    }
    match bench(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("simplify_isolation: {e}");
            ExitCode::from(1)
        }
    }
}

fn bench(args: &[String]) -> Result<(), String> {
    let version = match arg_value(args, "--fmi-version").as_deref() {
        None | Some("2") => FmiVersion::V2,
        Some("3") => FmiVersion::V3,
        Some(v) => return Err(format!("--fmi-version {v}: 2 or 3")),
    };
    let num = |name: &str, default: f64| -> Result<f64, String> {
        match arg_value(args, name) {
            None => Ok(default),
            Some(v) => v.parse().map_err(|e| format!("{name} {v}: {e}")),
        }
    };
    let library = locate_library().ok_or("libcapsimo_fmu.so not found next to the bench binary")?;
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let path = dir.path().join("parallel.fmu");
    export_fmu(&ExportOptions {
        source: "builtin:parallel".into(),
        vehicle: None,
        library,
        out: path.clone(),
        version,
    })
    .map_err(|e| e.to_string())?;
    let fmu = Fmu::open(&path).map_err(|e| e.to_string())?;
    let spec = fmu.default_spec().ok_or("the export has no spec")?;
    let in_process = FmuFactory::new(fmu, InstanceOptions::default(), spec.clone()).map_err(|e| e.to_string())?;
    let command = WorkerCommand {
        program: std::env::current_exe().map_err(|e| e.to_string())?,
        args: vec![WORKER_ARG.into()],
    };
    let isolated = WorkerFactory::new(&path, command, Vec::new(), spec).map_err(|e| e.to_string())?;
    let builtin = capsimo_vehicles::VehicleFactory::new("parallel", None).map_err(|e| e.to_string())?;
    // The default study's [simplify] (paper defaults), at the 2 m/s × 250 N.
    let s = SimplifySettings {
        speed_max_mps: 70.0,
        speed_step_mps: num("--speed-step", 2.0)?,
        force_max_n: 20000.0,
        force_step_n: num("--force-step", 250.0)?,
        soc_level_count: 5,
        max_refinements: 0,
        threads: 2,
        ..SimplifySettings::default()
    };
    println!(
        "builtin:parallel, FMI {version:?} export; grid to {} m/s by {} m/s, ±{} N by {} N, {} soc levels, {} threads",
        s.speed_max_mps, s.speed_step_mps, s.force_max_n, s.force_step_n, s.soc_level_count, s.threads
    );
    let (b, t_builtin) = run(&builtin, &s)?;
    let (p, t_in) = run(&in_process, &s)?;
    let (w, t_iso) = run(&isolated, &s)?;
    let points: usize = b.report.maps.iter().map(|m| m.simulated_points).sum();
    let sim_s: f64 = b.report.maps.iter().map(|m| m.simulated_s).sum();
    println!("  {points} points simulated, {sim_s:.0} s of model time");
    println!("  built-in            {t_builtin:8.2} s");
    println!(
        "  FMU in process      {t_in:8.2} s  ({:.2} x built-in)",
        t_in / t_builtin
    );
    println!(
        "  FMU isolated        {t_iso:8.2} s  ({:.2} x in process, {:.2} x built-in; goal <= 1.5 x in process)",
        t_iso / t_in,
        t_iso / t_builtin
    );
    for (what, o) in [("in process", &p), ("isolated", &w)] {
        if let Some(d) = first_difference(o, &b) {
            return Err(format!("FMU {what} against the built-in model: {d}"));
        }
    }
    println!("  maps of all three equal bit for bit");
    Ok(())
}
