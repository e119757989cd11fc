//! `capsimo optimize STUDY [--out DIR]`: the optimal power split alone, on
//! maps and traces given by the study (maps from elsewhere); and the shared
//! back half of `capsimo run`: evaluate every configuration on the
//! quasi-static level, optionally replay the optimum in the dynamic model,
//! and write results.json, trajectories.csv, the plots and report.html.

use std::path::{Path, PathBuf};

use super::hybrid_report;
use anyhow::{bail, Context};
use capsimo::map::{names, MapSet, QuasiStaticMap};
use capsimo::model::Powertrain;
use capsimo::optimize::{convergence, evaluate_conventional, evaluate_hybrid, DpSetup, HybridEvaluation};
use capsimo::quasistatic::{drain_unknown, l_per_100km, EmMap, IceMap, Run, Stage, Trace};
use capsimo::sim::CycleRun;
use capsimo::simplify::Validation;
use capsimo::study::{FinalState, Study};
use capsimo_report::{
    figures, write_report, ConfigurationResult, DpStats, Figure, Report, Results, Section, Table, TextTable,
};

/// Arguments of `capsimo optimize`.
#[derive(clap::Args)]
pub struct Args {
    /// The study file (TOML) whose configurations give `maps` and `trace`.
    pub study: PathBuf,
    /// Output folder.
    #[arg(long, default_value = "capsimo-out")]
    pub out: PathBuf,
    /// Also sweep the soc and control grid resolution and print fuel against them.
    #[arg(long)]
    pub convergence: bool,
}

/// What one configuration brings to the optimizer.
pub struct Prepared {
    pub name: String,
    pub powertrain: Powertrain,
    pub maps: MapSet,
    /// The car's own trace (true v_w, F_w, gear; fuel and soc when recorded).
    pub trace: Trace,
    pub validations: Vec<Validation>,
    /// Where the maps came from, for the report.
    pub source: String,
}

/// Replays an optimal split in a configuration's dynamic model: (config name,
/// stages, F_EM per stage, F_ICE per stage) → the recorded run.
/// `Ok(None)` when the configuration has no dynamic model.
pub type Replayer<'a> = &'a dyn Fn(&str, &capsimo::optimize::SplitPlan<'_>) -> anyhow::Result<Option<CycleRun>>;

fn load_map(path: &Path, kind: &str) -> anyhow::Result<QuasiStaticMap> {
    Ok(capsimo::map::read_for_study(path, kind)?)
}

/// The configurations of a study that bring maps and a trace.
pub fn prepare_from_files(study: &Study) -> anyhow::Result<Vec<Prepared>> {
    let mut out = Vec::new();
    for c in &study.configurations {
        let (Some(m), Some(t)) = (&c.maps, &c.trace) else {
            bail!(
                "{}: configuration '{}' has a model, not maps and a trace; use `capsimo run` for it",
                study.origin,
                c.name
            );
        };
        let mut set = MapSet::new();
        let p = study.resolve(&m.f_ice);
        set.insert(load_map(&p, names::F_ICE).with_context(|| format!("configuration '{}': maps.f_ice", c.name))?);
        if let Some(e) = &m.f_em {
            let p = study.resolve(e);
            set.insert(load_map(&p, names::F_EM).with_context(|| format!("configuration '{}': maps.f_em", c.name))?);
        }
        if let Some(a) = &m.f_aux {
            let p = study.resolve(a);
            set.insert(load_map(&p, names::F_AUX).with_context(|| format!("configuration '{}': maps.f_aux", c.name))?);
        }
        let tp = study.resolve(t);
        let trace = Trace::from_csv_path(&tp).with_context(|| format!("configuration '{}': trace", c.name))?;
        out.push(Prepared {
            name: c.name.clone(),
            powertrain: c.powertrain,
            maps: set,
            trace,
            validations: Vec::new(),
            source: format!("maps from {}", p.display()),
        });
    }
    Ok(out)
}

/// A configuration after evaluation.
pub struct Evaluated {
    pub prepared: Prepared,
    pub stages: Vec<Stage>,
    /// The quasi-static run: the optimum (hybrid) or the f_ICE replay (conventional).
    pub run: Run,
    pub hybrid: Option<HybridEvaluation>,
    pub clamped_stages: usize,
    pub replay: Option<CycleRun>,
    /// The quasi-static optimum forced to end at the replay's final soc [l/100 km],
    /// so that the replay can be compared at equal battery energy; or why it cannot be.
    pub predicted_at_replay_soc: Option<Result<f64, String>>,
    /// Stages of the optimum where the machine gives no force and neither f_EM nor
    /// a drain map knows d soc/dt (read as 0); only without an f_aux map.
    pub drain_unknown_stages: usize,
    /// The launch speed per gear of f_ICE (None: no launch rule there).
    pub launch_speeds: Vec<(u32, Option<f64>)>,
}

/// f_ICE as the optimizer reads it: the launch rule on for maps capsimo made,
/// as the study says for maps from elsewhere.
pub fn ice_map<'a>(study: &Study, q: &'a QuasiStaticMap) -> capsimo::Result<IceMap<'a>> {
    let made_here = q.meta.provenance.source == "simplify";
    IceMap::with_launch(q, made_here || study.optimize.launch_clutch_slip)
}

/// f_EM with the configuration's no-traction drain, when it has one.
pub fn em_map(maps: &MapSet) -> capsimo::Result<EmMap<'_>> {
    EmMap::with_drain(maps.require(names::F_EM)?, maps.get(names::F_AUX))
}

/// Evaluates every configuration on the quasi-static level (and replays hybrids when a replayer is given).
pub fn evaluate_all(
    study: &Study,
    prepared: Vec<Prepared>,
    replay: Option<Replayer<'_>>,
) -> anyhow::Result<Vec<Evaluated>> {
    let setup = DpSetup::from_settings(&study.optimize);
    let dt = study.optimize.dt_s;
    let mut out = Vec::new();
    for p in prepared {
        let ice_q = p.maps.require(names::F_ICE)?;
        let ice = ice_map(study, ice_q)?;
        let launch_speeds = ice_q.map.axes()[0]
            .values()
            .iter()
            .map(|&g| (g as u32, ice.launch_speed_mps(g as u32)))
            .collect();
        let ctx = || format!("configuration '{}'", p.name);
        let ev = match p.powertrain {
            Powertrain::Conventional => {
                let (stages, run, clamped) = evaluate_conventional(&p.trace, &ice, dt).with_context(ctx)?;
                Evaluated {
                    prepared: p,
                    stages,
                    run,
                    hybrid: None,
                    clamped_stages: clamped,
                    replay: None,
                    predicted_at_replay_soc: None,
                    drain_unknown_stages: 0,
                    launch_speeds,
                }
            }
            Powertrain::Parallel => {
                let em = em_map(&p.maps)?;
                eprintln!("{}: optimising the power split by dynamic programming ...", p.name);
                let mut h = evaluate_hybrid(&p.trace, &ice, &em, &setup, dt, true, study.optimize.battery_energy_kwh)
                    .with_context(ctx)?;
                let gears: Vec<u32> = ice_q.map.axes()[0].values().iter().map(|&g| g as u32).collect();
                h.multi_state =
                    capsimo::optimize::multistate::evaluate_multi_state(&h.stages, &ice, &em, &study.optimize, &gears)
                        .with_context(ctx)?;
                if let Some(m) = &h.multi_state {
                    eprintln!(
                        "{}: multi-state DP ({} modes): {:.1} g fuel ({:.3} l/100 km; one-state optimum {:.3}), \
                         soc_f {:.4}, {} engine starts, {} gear shifts",
                        p.name,
                        m.modes,
                        1e3 * m.run.fuel_kg,
                        m.run.l_per_100km(),
                        h.optimum.run.l_per_100km(),
                        m.run.soc_final(),
                        m.starts,
                        m.shifts
                    );
                    for n in &m.notes {
                        eprintln!("{}: note: multi-state DP: {n}", p.name);
                    }
                }
                let replayed = match replay {
                    Some(f) => {
                        eprintln!("{}: replaying the optimal split in the dynamic model ...", p.name);
                        let fe: Vec<f64> = h.optimum.run.split.iter().map(|s| s.f_em_n).collect();
                        let fi: Vec<f64> = h.optimum.run.split.iter().map(|s| s.f_ice_n).collect();
                        f(
                            &p.name,
                            &capsimo::optimize::SplitPlan {
                                stages: &h.stages,
                                f_em_n: &fe,
                                f_ice_n: &fi,
                                soc: &h.optimum.run.soc,
                            },
                        )
                        .with_context(ctx)?
                    }
                    None => None,
                };
                // The optimum forced to end where the replay ended, when that lies in the window.
                let predicted_at_replay_soc = replayed
                    .as_ref()
                    .and_then(|r| r.soc.as_ref()?.last().copied())
                    .map(|end| {
                        if (setup.soc_min..=setup.soc_max).contains(&end) {
                            let s = DpSetup {
                                final_soc: capsimo::optimize::FinalSoc::Exact { soc_f: end },
                                ..setup
                            };
                            capsimo::optimize::optimize_parallel(&h.stages, &ice, &em, &s)
                                .map(|o| o.run.l_per_100km())
                                .map_err(|e| format!("the optimum ending at the replay's final soc {end:.4} could not be solved: {e}"))
                        } else {
                            Err(format!(
                                "the replay ended at soc {end:.4}, outside the study's window [{}, {}], where no optimum of the study may end; compare the charge-corrected figures instead",
                                setup.soc_min, setup.soc_max
                            ))
                        }
                    });
                let drain_unknown_stages = if em.has_drain() {
                    0
                } else {
                    h.stages
                        .iter()
                        .zip(&h.optimum.run.soc)
                        .zip(&h.optimum.run.split)
                        .filter(|((s, &soc), sp)| sp.f_em_n == 0.0 && drain_unknown(&em, s, soc))
                        .count()
                };
                Evaluated {
                    predicted_at_replay_soc,
                    stages: h.stages.clone(),
                    run: h.optimum.run.clone(),
                    hybrid: Some(h),
                    clamped_stages: 0,
                    replay: replayed,
                    prepared: p,
                    drain_unknown_stages,
                    launch_speeds,
                }
            }
            other => bail!(
                "configuration '{}': the {other:?} powertrain is not optimised by this version",
                p.name
            ),
        };
        out.push(ev);
    }
    Ok(out)
}

/// The soc and control grids of the convergence sweep around the study's defaults.
fn sweep_grids(nx: usize, nu: usize) -> Vec<(usize, usize)> {
    let mut g = Vec::new();
    for f in [8, 4, 2, 1] {
        g.push(((nx - 1) / f + 1, nu));
    }
    g.push((2 * (nx - 1) + 1, nu));
    for f in [8, 4, 2] {
        g.push((nx, (nu - 1) / f + 1));
    }
    g.push((nx, 2 * (nu - 1) + 1));
    g.push((2 * (nx - 1) + 1, 2 * (nu - 1) + 1));
    g.retain(|&(a, b)| a >= 3 && b >= 2);
    g
}

fn fmt_opt(x: Option<f64>, digits: usize) -> String {
    x.filter(|v| v.is_finite())
        .map_or("–".to_string(), |v| format!("{v:.digits$}"))
}

/// Runs the convergence sweep on the first hybrid; prints and returns the JSON rows.
fn convergence_sweep(study: &Study, ev: &Evaluated) -> anyhow::Result<serde_json::Value> {
    let setup = DpSetup::from_settings(&study.optimize);
    let ice = ice_map(study, ev.prepared.maps.require(names::F_ICE)?)?;
    let em = em_map(&ev.prepared.maps)?;
    let grids = sweep_grids(setup.soc_points, setup.control_points);
    eprintln!("{}: convergence sweep over {} grids ...", ev.prepared.name, grids.len());
    let pts = convergence(&ev.stages, &ice, &em, &setup, &grids)?;
    let finest = pts.last().map_or(f64::NAN, |p| p.fuel_kg);
    outln!(
        "\nConvergence of the optimum ({}), fuel against the DP grid:",
        ev.prepared.name
    );
    outln!(
        "{:>10} {:>14} {:>12} {:>10} {:>14} {:>9}",
        "soc pts",
        "control pts",
        "l/100 km",
        "fuel g",
        "vs finest %",
        "wall s"
    );
    let mut rows = Vec::new();
    for p in &pts {
        let rel = 100.0 * (p.fuel_kg - finest) / finest;
        outln!(
            "{:>10} {:>14} {:>12.4} {:>10.2} {:>14.3} {:>9.2}",
            p.soc_points,
            p.control_points,
            p.fuel_l_per_100km,
            p.fuel_kg * 1000.0,
            rel,
            p.wall_s
        );
        rows.push(serde_json::json!({
            "soc_points": p.soc_points, "control_points": p.control_points,
            "fuel_l_per_100km": p.fuel_l_per_100km, "fuel_kg": p.fuel_kg,
            "soc_final": p.soc_final, "relative_to_finest_percent": rel, "wall_s": p.wall_s,
        }));
    }
    let default = pts
        .iter()
        .find(|p| p.soc_points == setup.soc_points && p.control_points == setup.control_points)
        .map(|p| 100.0 * (p.fuel_kg - finest) / finest);
    Ok(serde_json::json!({ "configuration": ev.prepared.name, "points": rows,
        "default_vs_finest_percent": default }))
}

/// Builds and writes the report of evaluated configurations; prints a summary.
pub fn write_outputs(study: &Study, evs: &[Evaluated], out: &Path, sweep: bool) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let base_name = study.baseline().name.clone();
    let base = evs
        .iter()
        .find(|e| e.prepared.name == base_name)
        .context("the baseline configuration was not evaluated")?;
    let base_l = base.run.l_per_100km();
    let improvement = |l: f64| (base_l > 0.0).then(|| 100.0 * (base_l - l) / base_l);

    let mut configs = Vec::new();
    let mut all_figures: Vec<(String, Vec<capsimo_report::FuelFigure>)> = Vec::new();
    for e in evs {
        let distance_m = e.run.distance_m;
        let own_l = e
            .prepared
            .trace
            .fuel_kg()
            .map(|kg| l_per_100km(kg, e.prepared.trace.distance_m()));
        let own_soc = e.prepared.trace.soc.as_ref().and_then(|s| s.last().copied());
        let (rep_l, rep_kg, rep_soc) = match (&e.replay, e.hybrid.is_some()) {
            (Some(r), _) => (
                Some(l_per_100km(r.fuel_kg(), r.distance_m())),
                Some(r.fuel_kg()),
                r.soc.as_ref().and_then(|s| s.last().copied()),
            ),
            // The conventional car has no split: its dynamic run is the real thing.
            (None, false) => (own_l, e.prepared.trace.fuel_kg(), None),
            (None, true) => (None, None, None),
        };
        let figs = hybrid_report::figures_of(study, e);
        let corrected_of = |what: &str| {
            figs.iter()
                .find(|f| f.what == what)
                .and_then(|f| f.charge_corrected_l_per_100km)
        };
        let cc = if e.hybrid.is_some() {
            corrected_of("optimum")
        } else {
            None
        };
        let is_base = e.prepared.name == base_name;
        configs.push(ConfigurationResult {
            name: e.prepared.name.clone(),
            powertrain: format!("{:?}", e.prepared.powertrain).to_lowercase(),
            fuel_l_per_100km: e.run.l_per_100km(),
            fuel_kg: e.run.fuel_kg,
            soc_final: e.hybrid.as_ref().map(|_| e.run.soc_final()),
            fuel_l_per_100km_replayed: rep_l,
            fuel_kg_replayed: rep_kg,
            soc_final_replayed: rep_soc,
            fuel_l_per_100km_own_controller: if e.hybrid.is_some() { own_l } else { None },
            soc_final_own_controller: if e.hybrid.is_some() { own_soc } else { None },
            distance_km: distance_m / 1000.0,
            improvement_percent: if is_base {
                None
            } else {
                improvement(e.run.l_per_100km())
            },
            fuel_l_per_100km_charge_corrected: cc,
            improvement_charge_corrected_percent: if is_base { None } else { cc.and_then(improvement) },
            figures: figs.clone(),
        });
        all_figures.push((e.prepared.name.clone(), figs));
    }
    let first_hybrid = evs.iter().find(|e| e.hybrid.is_some());
    let dp = first_hybrid.and_then(|e| e.hybrid.as_ref()).map(|h| DpStats {
        soc_points: h.optimum.soc_points,
        control_points: h.optimum.control_points,
        stages: h.optimum.stages,
        dt_s: study.optimize.dt_s,
        final_state: match study.optimize.final_state {
            FinalState::Exact => "exact".into(),
            FinalState::Penalty => "penalty".into(),
            FinalState::Window => "window".into(),
        },
        wall_s: h.optimum.wall_s,
        evaluations_per_s: h.optimum.evaluations_per_s(),
    });
    let mut extra = serde_json::Map::new();
    let mut notes = vec![
        "Quasi-static fuel: the hybrid's engine is off and burns nothing when it delivers no force (F_ICE = 0: braking, coasting, standstill), as in the paper; the conventional car cannot stop its engine, so its replay burns its own f_ICE value at every (gear, v_w, F_w) including F_w <= 0 (fuel cut-off or idling, as the map says) and the map's idle flow (F_w = 0 at v_w = 0) at standstill and in neutral, so the improvement includes what stop-start saves.".to_string(),
        "Conventional car: its own f_ICE replayed on its own dynamic trace (true v_w, F_w, gear); fuel_l_per_100km_replayed is its dynamic run itself, which idles at standstill.".to_string(),
        "Parallel HEV: fuel_l_per_100km_replayed is the dynamic model driven over the cycle with the optimal split commanded (split_command_enable, split_em_force, ice_enable); it tracks the optimal soc with a bounded EM-force correction but still ends elsewhere (dynamic engine starts, machine and battery losses): every figure therefore carries its final soc and a charge-corrected value (net battery energy zero; see the charge correction), which is what compares.".to_string(),
        "d soc/dt where the machine gives no force: f_EM at zero force where it has a value, else the no-traction drain f_aux (auxiliaries and the idle machine, measured through the model with the engine holding the speed).".to_string(),
    ];
    for e in evs {
        if let Some(h) = &e.hybrid {
            let mut obj = serde_json::Map::new();
            if let Some((name, o)) = &h.alternative {
                obj.insert(
                    "final_state_comparison".into(),
                    serde_json::json!({
                        "study_mode": study_final(study), "study_fuel_l_per_100km": e.run.l_per_100km(),
                        "study_soc_final": e.run.soc_final(),
                        "other_mode": name, "other_fuel_l_per_100km": o.run.l_per_100km(),
                        "other_soc_final": o.run.soc_final(), "other_wall_s": o.wall_s,
                    }),
                );
            }
            if let Some(rb) = &h.rule_based {
                obj.insert(
                    "rule_based".into(),
                    serde_json::json!({
                        "quasi_static_fuel_l_per_100km": rb.run.l_per_100km(),
                        "quasi_static_soc_final": rb.run.soc_final(),
                        "dynamic_fuel_l_per_100km": rb.dynamic_l_per_100km(),
                        "dynamic_soc_final": rb.dynamic_soc_final,
                        "electric_stages": rb.electric_stages,
                        "soc_window": [rb.soc_window.0, rb.soc_window.1],
                        "classes": rb.classes,
                    }),
                );
            }
            obj.insert("charge_correction".into(), serde_json::to_value(&h.charge)?);
            obj.insert("dp_dj_dsoc0_kg".into(), serde_json::json!(h.optimum.dj_dsoc0_kg));
            if let Some(b) = &h.brute_force {
                obj.insert("dp_vs_brute_force".into(), serde_json::to_value(b)?);
            }
            obj.insert("assumption_variants".into(), serde_json::to_value(&h.variants)?);
            obj.insert("engine_use".into(), serde_json::to_value(h.engine_use)?);
            if let Some(m) = &h.multi_state {
                obj.insert("multi_state".into(), serde_json::to_value(m)?);
            }
            extra.insert(e.prepared.name.clone(), serde_json::Value::Object(obj));
            for n in &h.notes {
                notes.push(format!("{}: {n}", e.prepared.name));
            }
        }
        if e.clamped_stages > 0 {
            notes.push(format!(
                "{}: {} stages needed slightly more than F_ICE,max of the map (within 2 %) and were clamped to it.",
                e.prepared.name, e.clamped_stages
            ));
        }
        if e.drain_unknown_stages > 0 {
            notes.push(format!(
                "{}: {} stages of the optimum have the machine at zero force where neither f_EM nor a drain map (maps.f_aux) has a value: d soc/dt is taken as 0 there (no accessory drain known).",
                e.prepared.name, e.drain_unknown_stages
            ));
        }
        let launching: Vec<String> = e
            .launch_speeds
            .iter()
            .filter_map(|(g, v)| v.filter(|v| *v > 0.0).map(|v| format!("gear {g} below {v} m/s")))
            .collect();
        if !launching.is_empty() {
            notes.push(format!(
                "{}: launch rule in use (f_ICE has no speed line below): {} run as on the lowest line, the clutch slipping at idle.",
                e.prepared.name,
                launching.join(", ")
            ));
        }
    }
    let mut fits = Vec::new();
    for e in evs {
        for v in &e.prepared.validations {
            fits.push(
                serde_json::json!({"configuration": e.prepared.name, "map": v.map.name(),
                "output": v.output, "soc_hold": v.soc_hold,
                "fit_percent": v.fit_percent.is_finite().then_some(v.fit_percent),
                "coverage": v.coverage}),
            );
        }
    }
    extra.insert("validation".into(), serde_json::Value::Array(fits));
    let mut conv_rows = None;
    if sweep {
        if let Some(e) = first_hybrid {
            let c = convergence_sweep(study, e)?;
            conv_rows = Some(c.clone());
            extra.insert("convergence".into(), c);
        }
    }
    if let Some(e) = first_hybrid {
        if let Some(r) = &e.replay {
            let (pred, why) = match &e.predicted_at_replay_soc {
                Some(Ok(l)) => (Some(*l), None),
                Some(Err(w)) => (None, Some(w.clone())),
                None => (None, None),
            };
            extra.insert(
                "replay".into(),
                serde_json::json!({ "configuration": e.prepared.name,
                    "soc_final": r.soc.as_ref().and_then(|s| s.last().copied()),
                    "predicted_fuel_l_per_100km_at_replay_soc": pred,
                    "predicted_fuel_l_per_100km_at_replay_soc_missing_because": why,
                    "distance_km": r.distance_m() / 1000.0,
                    "max_speed_error_mps": r.v_ref_mps.iter().zip(&r.v_w_mps).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) }),
            );
        }
    }
    let hybrid_of = evs.iter().find(|e| e.hybrid.is_some() && e.prepared.name != base_name);
    let hybrid_improvement = hybrid_of.and_then(|e| improvement(e.run.l_per_100km()));
    let peak_kw = match hybrid_of {
        Some(e) => {
            let em = em_map(&e.prepared.maps)?;
            let mut gears: Vec<u32> = e.stages.iter().map(|s| s.gear).filter(|&g| g > 0).collect();
            gears.sort_unstable();
            gears.dedup();
            let v_max = e.stages.iter().map(|s| s.v_mps).fold(1.0, f64::max);
            capsimo::optimize::variants::machine_peak_power_w(&em, &gears, v_max, study.optimize.soc_initial) / 1000.0
        }
        None => f64::NAN,
    };
    let against = hybrid_of.and_then(|h| hybrid_report::against_the_paper(study, base, h, peak_kw));
    if let Some(a) = &against {
        extra.insert("against_the_paper".into(), serde_json::json!(a));
    }
    let results = Results {
        study: study.study.name.clone(),
        cycle: study.study.cycle.clone(),
        baseline: base_name.clone(),
        configurations: configs,
        improvement_percent: hybrid_improvement,
        dp,
        extra,
        notes: notes.clone(),
    };

    // Figures.
    let mut figs: Vec<Figure> = Vec::new();
    let mut soc_runs: Vec<(String, Run)> = Vec::new();
    for e in evs {
        if let Some(h) = &e.hybrid {
            soc_runs.push((format!("{} optimum", e.prepared.name), h.optimum.run.clone()));
            if let Some(rb) = &h.rule_based {
                soc_runs.push((format!("{} own controller", e.prepared.name), rb.run.clone()));
            }
        }
    }
    if !soc_runs.is_empty() {
        let refs: Vec<(&str, &Run)> = soc_runs.iter().map(|(n, r)| (n.as_str(), r)).collect();
        let mut f = figures::soc(&refs, study.optimize.soc_min, study.optimize.soc_max);
        for e in evs {
            if let (Some(r), Some(soc)) = (&e.replay, e.replay.as_ref().and_then(|r| r.soc.clone())) {
                f.series.push(capsimo_report::Series::new(
                    format!("{} optimum replayed in the dynamic model", e.prepared.name),
                    r.time_s.clone(),
                    soc,
                    capsimo_report::Style::Dashed,
                ));
            }
            if let Some(soc) = &e.prepared.trace.soc {
                if e.hybrid.is_some() {
                    f.series.push(capsimo_report::Series::new(
                        format!("{} own controller, dynamic model", e.prepared.name),
                        e.prepared.trace.time_s.clone(),
                        soc.clone(),
                        capsimo_report::Style::Dashed,
                    ));
                }
            }
        }
        figs.push(f);
    }
    for e in evs {
        let id = format!("forces-{}", sanitize(&e.prepared.name));
        let title = if e.hybrid.is_some() {
            format!("Optimal split, {}", e.prepared.name)
        } else {
            format!("Forces, {}", e.prepared.name)
        };
        figs.push(figures::forces(&id, &title, &e.stages, &e.run));
    }
    let map_owner = first_hybrid.unwrap_or(base);
    let bg = ice_map(study, map_owner.prepared.maps.require(names::F_ICE)?)?;
    let all_runs: Vec<(&str, &[Stage], &Run)> = evs
        .iter()
        .map(|e| (e.prepared.name.as_str(), e.stages.as_slice(), &e.run))
        .collect();
    let v_max = evs
        .iter()
        .flat_map(|e| e.stages.iter().map(|s| s.v_mps))
        .fold(1.0, f64::max);
    let mut gears = Vec::new();
    for e in evs {
        for g in figures::gears_used(&e.stages, &[&e.run]) {
            if !gears.contains(&g) {
                gears.push(g);
            }
        }
    }
    gears.sort_unstable();
    for g in gears {
        let mut f = figures::ice_map(&bg, g, v_max * 1.05, &all_runs);
        f.caption
            .push_str(&format!(" Background map: f_ICE of '{}'.", map_owner.prepared.name));
        figs.push(f);
    }
    let ice_maps: Vec<IceMap> = evs
        .iter()
        .map(|e| e.prepared.maps.require(names::F_ICE).and_then(|q| ice_map(study, q)))
        .collect::<capsimo::Result<_>>()?;
    let hist_runs: Vec<(&str, &dyn capsimo::quasistatic::FuelMap, &[Stage], &Run)> = evs
        .iter()
        .zip(&ice_maps)
        .map(|(e, m)| {
            (
                e.prepared.name.as_str(),
                m as &dyn capsimo::quasistatic::FuelMap,
                e.stages.as_slice(),
                &e.run,
            )
        })
        .collect();
    figs.push(figures::ice_histogram(&hist_runs));
    figs.push(figures::cumulative_fuel(&all_runs));
    for e in evs {
        for v in &e.prepared.validations {
            figs.push(figures::validation_of(&e.prepared.name, v));
        }
    }

    // Trajectories.
    let mut t = Table::default();
    let t_col: Vec<f64> = base.stages.iter().map(|s| s.t_s).collect();
    t.push("time_s", t_col);
    for e in evs {
        let n = sanitize(&e.prepared.name);
        t.push(&format!("{n}.v_w_mps"), e.stages.iter().map(|s| s.v_mps).collect());
        t.push(&format!("{n}.F_w_n"), e.stages.iter().map(|s| s.f_w_n).collect());
        t.push(&format!("{n}.gear"), e.stages.iter().map(|s| s.gear as f64).collect());
        t.push(&format!("{n}.F_ICE_n"), e.run.split.iter().map(|s| s.f_ice_n).collect());
        if e.hybrid.is_some() {
            t.push(&format!("{n}.F_EM_n"), e.run.split.iter().map(|s| s.f_em_n).collect());
            t.push(&format!("{n}.F_brk_n"), e.run.split.iter().map(|s| s.f_brk_n).collect());
            t.push(
                &format!("{n}.soc_start"),
                e.run.soc[..e.run.soc.len().saturating_sub(1)].to_vec(),
            );
        } else {
            t.push(&format!("{n}.F_brk_n"), e.run.split.iter().map(|s| s.f_brk_n).collect());
        }
        t.push(&format!("{n}.fuel_kg_s"), e.run.fuel_kg_s.clone());
        if let Some(r) = &e.replay {
            let at = |y: &[f64]| -> Vec<f64> { e.stages.iter().map(|s| sample(&r.time_s, y, s.t_s)).collect() };
            if let Some(soc) = &r.soc {
                t.push(&format!("{n}.replay_soc"), at(soc));
            }
            t.push(&format!("{n}.replay_fuel_kg_s"), at(&r.fuel_flow_kg_s));
            t.push(&format!("{n}.replay_v_w_mps"), at(&r.v_w_mps));
        }
    }

    // Sections of the page.
    let mut sections = Vec::new();
    let header = vec![
        "configuration".to_string(),
        "fuel [l/100 km]".into(),
        "fuel [g]".into(),
        "final soc".into(),
        "charge-corrected [l/100 km]".into(),
        "improvement [%]".into(),
        "improvement, charge-corrected [%]".into(),
        "replayed in the dynamic model [l/100 km]".into(),
        "own controller (dynamic) [l/100 km]".into(),
        "distance [km]".into(),
    ];
    let rows = results
        .configurations
        .iter()
        .map(|c| {
            vec![
                c.name.clone(),
                format!("{:.3}", c.fuel_l_per_100km),
                format!("{:.1}", c.fuel_kg * 1000.0),
                fmt_opt(c.soc_final, 4),
                fmt_opt(c.fuel_l_per_100km_charge_corrected, 3),
                fmt_opt(c.improvement_percent, 1),
                fmt_opt(c.improvement_charge_corrected_percent, 1),
                fmt_opt(c.fuel_l_per_100km_replayed, 3),
                fmt_opt(c.fuel_l_per_100km_own_controller, 3),
                format!("{:.3}", c.distance_km),
            ]
        })
        .collect();
    let mut summary = vec![format!(
        "Study '{}' on cycle '{}', baseline '{}'.",
        study.study.name, study.study.cycle, base_name
    )];
    if let (Some(i), Some(e)) = (hybrid_improvement, hybrid_of) {
        let c = results.configurations.iter().find(|c| c.name == e.prepared.name);
        let corrected = c.and_then(|c| {
            c.fuel_l_per_100km_charge_corrected
                .zip(c.improvement_charge_corrected_percent)
        });
        summary.push(format!(
            "The optimal power split of {} saves {i:.1} % fuel against the baseline on the quasi-static model ({:.3} against {base_l:.3} l/100 km, final soc {:.4} from {:.4}{}).",
            e.prepared.name,
            e.run.l_per_100km(),
            e.run.soc_final(),
            study.optimize.soc_initial,
            match corrected {
                Some((l, ic)) => format!("; charge-corrected {l:.3} l/100 km, {ic:.1} %"),
                None => "; not charge-corrected, see the figures' notes".to_string(),
            }
        ));
    }
    if let Some(a) = &against {
        summary.push(a.clone());
    }
    for e in evs {
        summary.push(format!(
            "{}: maps and trace from {}.",
            e.prepared.name, e.prepared.source
        ));
    }
    sections.push(Section {
        title: "Fuel consumption".into(),
        paragraphs: summary,
        table: Some(TextTable { header, rows }),
    });
    sections.push(Section {
        title: "Every fuel figure, with its final soc".into(),
        paragraphs: vec![
            "A hybrid's fuel is meaningless without its final soc: each figure is given with it, with the fuel corrected to net battery energy zero, the soc range on the way, and why a value is missing.".into(),
        ],
        table: Some(hybrid_report::figures_table(&all_figures)),
    });
    for e in evs {
        if let Some(h) = &e.hybrid {
            sections.push(hybrid_report::charge_section(study, &e.prepared.name, h));
            sections.push(hybrid_report::checks_section(&e.prepared.name, h));
        }
    }
    if let Some(d) = &results.dp {
        sections.push(Section {
            title: "Dynamic programming".into(),
            paragraphs: vec![format!(
                "{} soc points × up to {} EM forces × {} stages of {} s, final soc {}: {:.2} s wall time, {:.3e} evaluations/s.",
                d.soc_points, d.control_points, d.stages, d.dt_s, d.final_state, d.wall_s, d.evaluations_per_s
            )],
            table: None,
        });
    }
    if let Some(c) = &conv_rows {
        let rows = c["points"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|p| {
                        vec![
                            p["soc_points"].to_string(),
                            p["control_points"].to_string(),
                            format!("{:.4}", p["fuel_l_per_100km"].as_f64().unwrap_or(0.0)),
                            format!("{:.3}", p["relative_to_finest_percent"].as_f64().unwrap_or(0.0)),
                            format!("{:.2}", p["wall_s"].as_f64().unwrap_or(0.0)),
                        ]
                    })
                    .collect()
            })
            .unwrap_or_default();
        sections.push(Section {
            title: "Grid convergence".into(),
            paragraphs: vec![],
            table: Some(TextTable {
                header: vec![
                    "soc points".into(),
                    "control points".into(),
                    "l/100 km".into(),
                    "vs finest [%]".into(),
                    "wall [s]".into(),
                ],
                rows,
            }),
        });
    }
    let mut vrows = Vec::new();
    for e in evs {
        for v in &e.prepared.validations {
            vrows.push(vec![
                e.prepared.name.clone(),
                v.map.name().to_string(),
                v.output.clone(),
                v.soc_hold.map_or("–".to_string(), |s| format!("{s:.3}")),
                format!("{:.1}", v.fit_percent),
                format!("{:.1}", 100.0 * v.coverage),
            ]);
        }
    }
    if !vrows.is_empty() {
        sections.push(Section {
            title: "Validation of the quasi-static model (eq. 18)".into(),
            paragraphs: vec![format!(
                "fit_lim = {} %, coverage_lim = {} %: a map is refined while either is missed. The fit is eq. 18 over the whole cycle, a sample the map cannot replay counted as the dynamic signal's mean (so a map that replays nothing scores 0 %); f_EM is validated with soc held at the lowest, middle and highest soc of the window. The figures below compare the dynamic and quasi-static outputs over the cycle (paper Figure 7).",
                study.simplify.fit_lim_percent, study.simplify.coverage_lim_percent
            )],
            table: Some(TextTable {
                header: vec![
                    "configuration".into(),
                    "map".into(),
                    "output".into(),
                    "soc held".into(),
                    "fit [%]".into(),
                    "coverage [%]".into(),
                ],
                rows: vrows,
            }),
        });
    }
    sections.push(Section {
        title: "How to read the numbers".into(),
        paragraphs: notes,
        table: None,
    });
    let report = Report {
        title: format!("capsimo — {}", study.study.name),
        subtitle: study.study.description.clone(),
        results: &results,
        sections,
        figures: figs,
        trajectories: &t,
    };
    write_report(out, &report)?;
    capsimo::io::write_atomic(&out.join("study.effective.toml"), study.effective_toml()?.as_bytes())?;

    // Summary on stdout: every figure with its final soc and charge-corrected value.
    outln!(
        "\n{:<14} {:<52} {:>9} {:>9} {:>11} {:>11} {:>8}",
        "configuration",
        "figure",
        "l/100 km",
        "final soc",
        "corrected",
        "kWh/100 km",
        "impr. %"
    );
    for c in &results.configurations {
        for (i, f) in c.figures.iter().enumerate() {
            outln!(
                "{:<14} {:<52} {:>9.3} {:>9} {:>11} {:>11} {:>8}{}",
                if i == 0 { c.name.as_str() } else { "" },
                f.what.chars().take(52).collect::<String>(),
                f.fuel_l_per_100km,
                fmt_opt(f.soc_final, 4),
                fmt_opt(f.charge_corrected_l_per_100km, 3),
                fmt_opt(f.electricity_kwh_per_100km, 2),
                if i == 0 {
                    fmt_opt(c.improvement_percent, 1)
                } else {
                    String::new()
                },
                if f.leaves_soc_window == Some(true) {
                    "  (soc leaves the window)"
                } else {
                    ""
                }
            );
        }
    }
    outln!("(corrected: fuel at net battery energy zero, see report.html; kWh/100 km: a charge-depleting study's electricity)");
    if let Some(d) = &results.dp {
        outln!(
            "DP: {} soc × {} controls × {} stages, {:.2} s, {:.3e} evaluations/s",
            d.soc_points,
            d.control_points,
            d.stages,
            d.wall_s,
            d.evaluations_per_s
        );
    }
    Ok(())
}

/// The last line of `run` and `optimize`, once the outputs are in place.
pub fn print_summary(_study: &Study, root: &Path) -> anyhow::Result<()> {
    outln!("report: {}", root.join("report.html").display());
    Ok(())
}

fn study_final(study: &Study) -> &'static str {
    match study.optimize.final_state {
        FinalState::Exact => "exact",
        FinalState::Penalty => "penalty",
        FinalState::Window => "window",
    }
}

/// Linear interpolation of (t, y) at x, held outside.
fn sample(t: &[f64], y: &[f64], x: f64) -> f64 {
    if t.is_empty() || y.len() != t.len() {
        return f64::NAN;
    }
    let i = t.partition_point(|&ti| ti <= x);
    if i == 0 {
        return y[0];
    }
    if i >= t.len() {
        return y[t.len() - 1];
    }
    let w = (x - t[i - 1]) / (t[i] - t[i - 1]);
    y[i - 1] + w * (y[i] - y[i - 1])
}

/// A name usable in file names and CSV headers.
pub fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let study = Study::load(&args.study)?;
    let out_dir = super::plan::open_out(&args.out)?;
    let prepared = prepare_from_files(&study)?;
    let plans = prepared
        .iter()
        .map(|p| {
            let points = p.maps.maps.values().map(|m| m.map.grid().len()).sum();
            super::plan::files_plan(&p.name, p.powertrain, p.trace.duration_s(), points)
        })
        .collect();
    super::plan::estimate(&study, 0.0, plans, args.convergence)?;
    let evs = evaluate_all(&study, prepared, None)?;
    write_outputs(&study, &evs, out_dir.path(), args.convergence)?;
    super::plan::commit(out_dir)?;
    print_summary(&study, &args.out)
}
