//! `capsimo simulate`: drive a dynamic model over a cycle and write the trace
//! (trace.csv), a summary (summary.json) and the effective vehicle file.

use anyhow::{bail, Context, Result};
use capsimo::cycle::DriveCycle;
use capsimo::model::{BoundModel, DynamicModel, InterfaceSpec};
use capsimo::sim::{run_cycle, CycleRunOptions};
use capsimo_vehicles::params::SolverKind;
use capsimo_vehicles::VehicleParams;
use capsimo_vehicles::{ENERGY_IN_SIGNALS, ENERGY_OUT_SIGNALS as OUT_TERMS};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Arguments of `capsimo simulate`.
#[derive(clap::Args)]
pub struct Args {
    /// The model: `builtin:conventional` or `builtin:parallel`.
    #[arg(long)]
    pub model: String,
    /// Drive cycle: a built-in name (see `capsimo cycles`) or a CSV file.
    #[arg(long)]
    pub cycle: String,
    /// Output folder (created). A folder holding another command's outputs (a `run`'s
    /// results.json, maps, report) is refused, since simulate's files would replace them
    /// there; give another folder, or --force to replace them.
    #[arg(long)]
    pub out: PathBuf,
    /// Write into --out even when it holds another command's outputs, which are then removed.
    #[arg(long)]
    pub force: bool,
    /// Vehicle file (TOML) overriding the built-in model's parameters.
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// ODE solver of a built-in model.
    #[arg(long, value_parser = ["rk4", "dopri"])]
    pub solver: Option<String>,
    /// Solver step [s]: the fixed RK4 step, or the largest Dormand–Prince step.
    #[arg(long)]
    pub step: Option<f64>,
    /// Communication step [s] at which the reference is fed and the trace recorded.
    #[arg(long, default_value_t = 0.1)]
    pub comm_step: f64,
    /// Initial soc (HEV); default from the vehicle parameters.
    #[arg(long)]
    pub soc_initial: Option<f64>,
}

/// A model ready to run: the instance, its interface spec and (for built-ins) its parameters.
pub struct LoadedModel {
    pub model: Box<dyn DynamicModel>,
    pub spec: InterfaceSpec,
    pub params: Option<VehicleParams>,
}

/// Resolve a model argument. Built-in models take an optional vehicle file and solver
/// overrides; other kinds of model (FMUs) are added as further branches here.
pub fn load_model(model: &str, vehicle: Option<&Path>, solver: Option<&str>, step: Option<f64>) -> Result<LoadedModel> {
    if let Some(name) = model.strip_prefix("builtin:") {
        let base = VehicleParams::defaults_for(name).with_context(|| {
            format!(
                "unknown built-in model '{model}'; known: {}",
                capsimo_vehicles::builtin_names()
                    .iter()
                    .map(|n| format!("builtin:{n}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?;
        let mut params = match vehicle {
            Some(path) => {
                let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
                VehicleParams::from_toml_over(&text, &path.display().to_string(), &base)?
            }
            None => base,
        };
        match solver {
            Some("rk4") => params.solver.method = SolverKind::Rk4,
            Some("dopri") => params.solver.method = SolverKind::Dopri,
            Some(other) => bail!("unknown solver '{other}' (rk4 or dopri)"),
            None => {}
        }
        if let Some(s) = step {
            match params.solver.method {
                SolverKind::Rk4 => params.solver.step_s = s,
                SolverKind::Dopri => params.solver.max_step_s = s,
            }
        }
        params.validate("--step/--solver")?;
        let m = capsimo_vehicles::builtin(name, Some(&params))?;
        let spec = m.default_spec().unwrap_or_default();
        return Ok(LoadedModel {
            model: m,
            spec,
            params: Some(params),
        });
    }
    if model.ends_with(".fmu") {
        // An FMU: its signal map comes from --map (FMUs exported by capsimo bind their roles themselves).
        let fmu = capsimo_fmi::Fmu::open(model)?;
        let m = fmu.instantiate(&capsimo_fmi::InstanceOptions::default())?;
        let spec = fmu.default_spec().unwrap_or_default();
        return Ok(LoadedModel {
            model: Box::new(m),
            spec,
            params: None,
        });
    }
    bail!("unknown model '{model}': use builtin:conventional, builtin:parallel (or an .fmu file where supported)")
}

const TRACE: [(&str, &str, f64); 14] = [
    ("engine_speed", "engine_speed_rpm", 30.0 / std::f64::consts::PI),
    ("engine_torque", "engine_torque_nm", 1.0),
    ("machine_torque", "machine_torque_nm", 1.0),
    ("battery_power", "battery_power_w", 1.0),
    ("battery_current", "battery_current_a", 1.0),
    ("brake_force", "brake_force_n", 1.0),
    ("accel_pedal", "accel_pedal", 1.0),
    ("brake_pedal", "brake_pedal", 1.0),
    ("clutch_state", "clutch_state", 1.0),
    ("clutch_slip", "clutch_slip_rad_s", 1.0),
    ("ice_on", "ice_on", 1.0),
    ("road_load_force", "road_load_force_n", 1.0),
    ("power_limited", "power_limited", 1.0),
    ("fuel_mass", "fuel_mass_kg", 1.0),
];

pub fn run(args: Args) -> Result<()> {
    let loaded = load_model(&args.model, args.vehicle.as_deref(), args.solver.as_deref(), args.step)?;
    let cycle = DriveCycle::resolve(&args.cycle)?;
    let extra: Vec<String> = TRACE
        .iter()
        .filter(|(s, _, _)| loaded.model.signal_index(s).is_some())
        .map(|(s, _, _)| s.to_string())
        .collect();
    let params = loaded.params.clone();
    let mut bound = BoundModel::new(loaded.model, &loaded.spec)?;
    let opts = CycleRunOptions {
        comm_step_s: args.comm_step,
        extra_signals: extra.clone(),
        soc_initial: args.soc_initial,
        ..Default::default()
    };
    capsimo::estimate::check_cycle_run(&args.model, &cycle.name, cycle.duration_s(), args.comm_step)?;
    refuse_foreign_outputs(&args.out, args.force)?;
    let out_dir = super::plan::open_out(&args.out)?;
    let out = out_dir.path().to_path_buf();
    let run = run_cycle(&mut bound, &cycle, &opts)?;

    // trace.csv, built in memory (a cycle run's trace is small; the estimate above checked it)
    let path = out.join("trace.csv");
    let mut w: Vec<u8> = Vec::new();
    let mut header = String::from("time_s,speed_ref_kmh,speed_kmh,wheel_force_n,gear,fuel_flow_g_s");
    if run.soc.is_some() {
        header += ",soc";
    }
    if run.soc_dot.is_some() {
        header += ",soc_dot_1_s";
    }
    for (s, col, _) in TRACE.iter() {
        if extra.iter().any(|e| e == s) {
            header += ",";
            header += col;
        }
    }
    writeln!(w, "{header}")?;
    for i in 0..run.time_s.len() {
        let mut line = format!(
            "{:.3},{:.4},{:.4},{:.2},{},{:.5}",
            run.time_s[i],
            run.v_ref_mps[i] * 3.6,
            run.v_w_mps[i] * 3.6,
            run.f_w_n[i],
            run.gear[i],
            run.fuel_flow_kg_s[i] * 1e3
        );
        if let Some(s) = &run.soc {
            line += &format!(",{:.6}", s[i]);
        }
        if let Some(s) = &run.soc_dot {
            line += &format!(",{:.4e}", s[i]);
        }
        for (s, _, scale) in TRACE.iter() {
            if let Some(v) = run.extra(s) {
                line += &format!(",{:.4}", v[i] * scale);
            }
        }
        writeln!(w, "{line}")?;
    }
    capsimo::io::write_atomic(&path, &w)?;

    // summary.json
    let m = bound.model();
    let sig = |n: &str| m.signal_index(n).and_then(|i| m.get(i).ok());
    let (density, lhv) = params.as_ref().map_or((0.749, 42.6e6), |p| {
        (p.engine.fuel_density_kg_l, p.engine.fuel_lhv_j_kg)
    });
    let fuel_kg = sig("fuel_mass").unwrap_or_else(|| run.fuel_kg());
    let dist_km = run.distance_m() / 1000.0;
    let per100 = |kg: f64| {
        if dist_km > 0.0 {
            kg / density / dist_km * 100.0
        } else {
            f64::NAN
        }
    };
    let dt: Vec<f64> = run.time_s.windows(2).map(|t| t[1] - t[0]).collect();
    let limited: Vec<bool> = match run.extra("power_limited") {
        Some(v) => v.iter().map(|x| *x > 0.5).collect(),
        None => vec![false; run.time_s.len()],
    };
    let power_limited_s: f64 = 0.0
        + (1..run.time_s.len())
            .filter(|&i| limited[i])
            .map(|i| dt[i - 1])
            .sum::<f64>();
    let err: Vec<f64> = run
        .v_ref_mps
        .iter()
        .zip(&run.v_w_mps)
        .map(|(a, b)| (a - b) * 3.6)
        .collect();
    let rms = |sel: &dyn Fn(usize) -> bool| {
        let v: Vec<f64> = (0..err.len()).filter(|&i| sel(i)).map(|i| err[i] * err[i]).collect();
        if v.is_empty() {
            0.0
        } else {
            (v.iter().sum::<f64>() / v.len() as f64).sqrt()
        }
    };
    let rms_all = rms(&|_| true);
    let rms_free = rms(&|i| !limited[i]);
    let max_err = err.iter().fold(0.0f64, |a, e| a.max(e.abs()));
    let max_err_free = (0..err.len())
        .filter(|&i| !limited[i])
        .fold(0.0f64, |a, i| a.max(err[i].abs()));
    let e_fuel = sig(ENERGY_IN_SIGNALS[0]);
    let e_batt = sig(ENERGY_IN_SIGNALS[1]).unwrap_or(0.0);
    let balance = e_fuel.map(|ef| {
        let e_in = ef + e_batt;
        let e_out: f64 = OUT_TERMS.iter().filter_map(|n| sig(n)).sum();
        ((e_in - e_out) / e_in.abs().max(1.0), e_in, e_out)
    });
    let sim_s = run.duration_s();
    let mut s = serde_json::Map::new();
    use serde_json::json;
    s.insert("model".into(), json!(args.model));
    s.insert("fingerprint".into(), json!(m.identity().fingerprint));
    s.insert("cycle".into(), json!(cycle.name));
    if let Some(p) = &params {
        s.insert("solver".into(), json!(format!("{:?}", p.solver.method).to_lowercase()));
        s.insert("solver_step_s".into(), json!(p.solver.step_s));
        s.insert("solver_max_step_s".into(), json!(p.solver.max_step_s));
    }
    s.insert("comm_step_s".into(), json!(args.comm_step));
    s.insert("fuel_kg".into(), json!(fuel_kg));
    s.insert("fuel_l_per_100km".into(), json!(per100(fuel_kg)));
    s.insert("distance_km".into(), json!(dist_km));
    s.insert("cycle_distance_km".into(), json!(cycle.distance_m() / 1000.0));
    s.insert("fuel_density_kg_l".into(), json!(density));
    s.insert("fuel_lhv_mj_kg".into(), json!(lhv / 1e6));
    s.insert("speed_error_rms_kmh".into(), json!(rms_all));
    s.insert("speed_error_max_kmh".into(), json!(max_err));
    s.insert("power_limited_s".into(), json!(power_limited_s));
    s.insert("speed_error_rms_excl_power_limited_kmh".into(), json!(rms_free));
    s.insert("speed_error_max_excl_power_limited_kmh".into(), json!(max_err_free));
    if let Some((rel, e_in, e_out)) = balance {
        s.insert("energy_balance_error_rel".into(), json!(rel));
        s.insert("energy_in_j".into(), json!(e_in));
        s.insert("energy_out_j".into(), json!(e_out));
        let mut terms = serde_json::Map::new();
        for n in ENERGY_IN_SIGNALS.iter().chain(OUT_TERMS.iter()) {
            if let Some(v) = sig(n) {
                terms.insert(format!("{n}_j"), json!(v));
            }
        }
        s.insert("energy_terms".into(), serde_json::Value::Object(terms));
    }
    s.insert("simulated_s".into(), json!(sim_s));
    s.insert("wall_s".into(), json!(run.wall_s));
    s.insert("realtime_factor".into(), json!(sim_s / run.wall_s.max(1e-9)));
    if let Some(soc) = &run.soc {
        let (s0, s1) = (soc[0], soc[soc.len() - 1]);
        s.insert("soc_initial".into(), json!(s0));
        s.insert("soc_final".into(), json!(s1));
        s.insert(
            "soc_min".into(),
            json!(soc.iter().cloned().fold(f64::INFINITY, f64::min)),
        );
        s.insert(
            "soc_max".into(),
            json!(soc.iter().cloned().fold(f64::NEG_INFINITY, f64::max)),
        );
        if let Some(ef) = e_fuel {
            // soc correction: the battery's net chemical energy (∫OCV·I dt, > 0 when discharged) is
            // converted to fuel at the cycle's mean engine efficiency (net brake work / fuel energy).
            let brake_work = ef - sig("loss_engine").unwrap_or(0.0);
            let eta = if ef > 0.0 { brake_work / ef } else { 0.3 };
            let eta = if eta > 0.05 { eta } else { 0.3 };
            let corr = fuel_kg + e_batt / (lhv * eta);
            s.insert("battery_energy_net_j".into(), json!(e_batt));
            s.insert("mean_engine_efficiency".into(), json!(eta));
            s.insert("fuel_soc_corrected_kg".into(), json!(corr));
            s.insert("fuel_soc_corrected_l_per_100km".into(), json!(per100(corr)));
            s.insert(
                "soc_correction_method".into(),
                json!("fuel + E_batt/(LHV·η_ICE): E_batt = ∫OCV·I dt (battery net chemical energy, > 0 discharged), η_ICE = net engine brake work / fuel energy over the cycle"),
            );
        }
    } else {
        s.insert("soc_initial".into(), serde_json::Value::Null);
        s.insert("soc_final".into(), serde_json::Value::Null);
    }
    // A hybrid's fuel is meaningless without its soc: say where it ended and what the
    // charge-corrected figure is, beside the fuel.
    let soc_note = match (
        &run.soc,
        s.get("fuel_soc_corrected_l_per_100km").and_then(|v| v.as_f64()),
    ) {
        (Some(soc), corr) if !soc.is_empty() => format!(
            " (soc {:.3} → {:.3}, lowest {:.3}{})",
            soc[0],
            soc[soc.len() - 1],
            soc.iter().copied().fold(f64::INFINITY, f64::min),
            corr.map_or(String::new(), |c| format!("; soc-corrected {c:.2} l/100 km"))
        ),
        _ => String::new(),
    };
    let path = out.join("summary.json");
    capsimo::io::write_atomic(
        &path,
        (serde_json::to_string_pretty(&serde_json::Value::Object(s))? + "\n").as_bytes(),
    )?;
    if let Some(p) = &params {
        let path = out.join("vehicle.toml");
        capsimo::io::write_atomic(&path, toml::to_string(p)?.as_bytes())?;
    }
    super::plan::commit(out_dir)?;
    super::outln!(
        "{} on {}: {:.2} l/100 km{soc_note} over {:.2} km, speed error RMS {:.2} km/h (power-limited {:.1} s), energy balance {}, {:.0}× real time → {}",
        args.model,
        cycle.name,
        per100(fuel_kg),
        dist_km,
        rms_all,
        power_limited_s,
        balance.map_or("n/a".to_string(), |b| format!("{:.1e}", b.0)),
        sim_s / run.wall_s.max(1e-9),
        args.out.display()
    );
    Ok(())
}

/// The files `simulate` writes; any other file a previous run listed in the
/// folder's manifest belongs to another command (`run`, `optimize`, `simplify`).
const SIMULATE_FILES: [&str; 3] = ["trace.csv", "summary.json", "vehicle.toml"];

/// Refuses an output folder holding another command's outputs, which the
/// commit would remove, unless `force`.
fn refuse_foreign_outputs(root: &Path, force: bool) -> Result<()> {
    let mut foreign: Vec<PathBuf> = capsimo::io::OutputDir::previous_files(root)
        .into_iter()
        .filter(|f| !SIMULATE_FILES.iter().any(|s| f.as_os_str() == *s))
        .collect();
    // The top-level files (results.json, report.html) name the command best: first.
    foreign.sort_by_key(|f| (f.components().count(), f.clone()));
    if foreign.is_empty() || force {
        return Ok(());
    }
    let mut named: Vec<String> = foreign.iter().take(4).map(|f| f.display().to_string()).collect();
    if foreign.len() > named.len() {
        named.push(format!("… {} files in all", foreign.len()));
    }
    bail!(
        "{} holds the outputs of another capsimo command ({}); simulating into it would remove them. \
         Give another --out folder, or --force to replace them",
        root.display(),
        named.join(", ")
    )
}
