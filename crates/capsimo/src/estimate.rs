//! The up-front estimate of a study: before any work starts, how many grid
//! points each map has (first round and after every refinement the study
//! allows), how many seconds of model time the simplification and the cycle
//! runs simulate, how large the DP's tables and policy are, the peak memory of
//! it all and the wall time at measured rates. [`StudyEstimate::check`] refuses
//! a study whose peak memory exceeds the limit (`limits.memory_gb`, default half
//! of the machine's RAM) with the study field that drives it named.
//!
//! This is the one place where the size of a study is worked out: a new kind of
//! work (a multi-state DP, the combined powertrain, a sweep) adds its [`Line`]s
//! here, with the bytes per element derived from the data structures it
//! allocates, rather than checking sizes somewhere of its own.

use std::fmt::Write as _;

use crate::model::{BoundModel, ModelFactory, Powertrain, Role};
use crate::study::Study;
use crate::{Error, Result};

/// Bytes per map grid point kept for the whole run: the map in the
/// simplification outcome and its copy in the configuration's map set (one
/// `f64` per point and output each).
pub const MAP_BYTES_PER_POINT_KEPT: f64 = 16.0;
/// Bytes per map grid point while a map is made and written: the round's map
/// and the best round's (8 + 8), and the cache writer's JSON image of the
/// values (`Option<f64>`, 16); the file writers stream, so the text is never
/// held whole.
pub const MAP_BYTES_PER_POINT_MAKING: f64 = 32.0;
/// Bytes per recorded sample of a cycle run: up to 24 signals of 8 bytes
/// (time, references, wheel speed and force, gear, fuel, soc, d soc/dt and the
/// extra signals of `capsimo simulate`) plus the vectors' growth slack (×4/3).
pub const CYCLE_BYTES_PER_SAMPLE: f64 = 256.0;
/// Bytes per DP stage outside the grid-sized tables: the stage (40), its
/// recorded run (soc, split of three forces, fuel: 48) and the replay plan (24).
pub const DP_BYTES_PER_STAGE: f64 = 112.0;

/// Model seconds simulated per map grid point, measured on the built-in
/// parallel HEV at the default study's grid (`capsimo simplify
/// studies/paper-example-1.toml`, simplify.json): f_ICE simulates 68,098 of
/// its 284,355 points (the rest lie outside the operating region) for
/// 441,668 s, 1.55 s per grid point.
pub const SIM_S_PER_POINT_ICE: f64 = 1.55;
/// As [`SIM_S_PER_POINT_ICE`] for f_EM: 54,762 of 1,421,775 points for
/// 636,925 s, 0.45 s per grid point.
pub const SIM_S_PER_POINT_EM: f64 = 0.45;
/// As [`SIM_S_PER_POINT_ICE`] for f_aux (the no-traction drain, F_w = 0 only,
/// never refined): 895 of its 1,775 points (`capsimo run`, 2026-12-17, the
/// chains' journal) for 27,967 s, 15.8 s per grid point.
pub const SIM_S_PER_POINT_AUX: f64 = 15.8;
/// Validation runs of f_EM per round: the lowest, middle and highest soc of the
/// window (`simplify::validate`).
pub const VALIDATION_SOCS_EM: f64 = 3.0;
/// (State, control) evaluations per second and thread of the real DP, end to
/// end (problem build, table fill with map lookups, backward and forward pass):
/// `cargo bench -p capsimo-vehicles --bench dp_default_study` measured 7.2e7
/// evaluations in 3.07 s on 2 threads of the shared 2-core machine (load
/// average about 5); an idle machine is several times faster, so the DP's wall
/// time is a generous figure.
pub const DP_EVALUATIONS_PER_S_PER_THREAD: f64 = 1.2e7;
/// Gears assumed for the multi-state DP's estimate on maps from elsewhere when neither
/// `optimize.gears` nor `simplify.gears` lists them: ten, more than any production car's
/// gearbox, so the estimate is an upper bound (the maps are not read for the estimate).
pub const FILES_GEARS_BOUND: usize = 10;
/// DP solves of one hybrid configuration in `capsimo run`, at most: the optimum,
/// the charge correction's two further final socs (three when the target lies
/// at the window's edge or the final state is a penalty), the other final-state
/// handling, the three assumption variants (no electric driving, half the
/// machine, half the soc window) and the optimum at the replay's final soc
/// (`optimize::evaluate_hybrid`, `optimize::charge`, `optimize::variants`).
pub const DP_SOLVES_PER_HYBRID: f64 = 9.0;
/// Controls of a DP stage beyond `optimize.control_points`: F_EM = F_w and
/// F_EM = 0 are exact members of every stage's control set.
pub const DP_EXTRA_CONTROLS: f64 = 2.0;

/// What the estimate needs to know of one configuration that the study file
/// alone does not say.
#[derive(Debug, Clone)]
pub enum Source {
    /// A dynamic model to simplify and drive over the cycle.
    Model {
        /// Gears a map covers ([`crate::simplify::model_gears`]).
        gears: usize,
        /// Model seconds per wall second of one instance ([`measure_model_rate`]).
        model_rate: f64,
        /// Instances run in parallel during map generation.
        workers: usize,
    },
    /// Maps and a trace from files.
    Files {
        /// Duration of the trace [s].
        trace_duration_s: f64,
        /// Grid points of the maps read.
        map_points: usize,
    },
}

/// One configuration of the plan.
#[derive(Debug, Clone)]
pub struct ConfigPlan {
    pub name: String,
    pub powertrain: Powertrain,
    pub source: Source,
}

/// The work of a study, as [`StudyEstimate::new`] needs it.
#[derive(Debug, Clone)]
pub struct Plan<'a> {
    pub study: &'a Study,
    /// Duration of the study's cycle [s] (the configurations with a model drive it).
    pub cycle_duration_s: f64,
    pub configurations: Vec<ConfigPlan>,
    /// `--convergence`: the DP also runs on grids up to twice as fine.
    pub convergence: bool,
    /// Threads the DP runs on.
    pub threads: usize,
}

/// A study field that sets the size of a line, and how far it is from its default.
#[derive(Debug, Clone, PartialEq)]
pub struct Driver {
    /// The field (`optimize.soc_points`) or `study.cycle` for the cycle's length.
    pub field: String,
    /// Its factor in the line's size relative to the default study's (≥ 1 means larger).
    pub ratio: f64,
}

/// One piece of work of the estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    pub configuration: String,
    /// `f_ice map`, `f_em map`, `cycle runs`, `DP`.
    pub what: String,
    /// The sizes, as text (grid points, stages, tables).
    pub detail: String,
    /// Memory held until the report is written [bytes], when every refinement runs.
    pub kept_bytes: f64,
    /// Memory held while this piece runs [bytes], on top of what is kept, when every refinement runs.
    pub working_bytes: f64,
    /// The same two without refinement (the first round's grid) [bytes].
    pub kept_bytes_first: f64,
    pub working_bytes_first: f64,
    /// Model time it simulates when no refinement is needed [s].
    pub simulated_s: f64,
    /// Wall time at the measured rates when no refinement is needed [s].
    pub wall_s: f64,
    /// Model time and wall time when every refinement the study allows runs [s].
    pub simulated_s_max: f64,
    pub wall_s_max: f64,
    pub drivers: Vec<Driver>,
}

/// The estimate of a whole study.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyEstimate {
    pub lines: Vec<Line>,
    /// The memory limit it is checked against [bytes], and where it comes from.
    pub limit_bytes: f64,
    pub limit_source: String,
}

/// Physical memory of this machine [bytes], from `/proc/meminfo` (Linux); `None` elsewhere.
pub fn machine_memory_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// Share of the machine's RAM a study may use by default.
pub const DEFAULT_MEMORY_SHARE: f64 = 0.5;
/// Default limit when the machine's RAM cannot be read [bytes]: 4 GiB.
pub const FALLBACK_MEMORY_LIMIT_BYTES: f64 = 4.0 * 1024.0 * 1024.0 * 1024.0;

/// The memory limit of a study and where it comes from: `limits.memory_gb`,
/// else [`DEFAULT_MEMORY_SHARE`] of the machine's RAM.
pub fn memory_limit(study: Option<&Study>) -> (f64, String) {
    if let Some(gb) = study.and_then(|s| s.limits.memory_gb) {
        return (gb * 1e9, format!("limits.memory_gb = {gb}"));
    }
    match machine_memory_bytes() {
        Some(b) => (
            DEFAULT_MEMORY_SHARE * b,
            format!(
                "half of this machine's {} of RAM; set limits.memory_gb to change it",
                bytes(b)
            ),
        ),
        None => (
            FALLBACK_MEMORY_LIMIT_BYTES,
            "4 GiB (the machine's RAM is unknown); set limits.memory_gb to change it".to_string(),
        ),
    }
}

/// Model seconds one instance simulates per wall second while `workers`
/// instances run at once, as map generation runs them: each steps 20 s of model
/// time at the communication step, driving at 10 m/s when the model takes a
/// speed reference. Measured in parallel so that the cores' load (other
/// processes, the workers themselves) is in the figure. The generator steps the
/// model the same way; its own bookkeeping and the detector cost little beside it.
pub fn measure_model_rate(factory: &dyn ModelFactory, comm_step_s: f64, workers: usize) -> Result<f64> {
    let steps = (20.0 / comm_step_s).ceil().clamp(1.0, 10_000.0) as usize;
    let one = || -> Result<()> {
        let model = factory.create().map_err(|e| Error::Model {
            model: factory.identity().name,
            message: format!("create: {}", e.0),
        })?;
        let mut m = BoundModel::new(model, &factory.spec())?;
        m.reset()?;
        if m.has(Role::SpeedRef) {
            m.set(Role::SpeedRef, 10.0)?;
        }
        for _ in 0..steps {
            m.step(comm_step_s)?;
        }
        Ok(())
    };
    let t0 = std::time::Instant::now();
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers.max(1)).map(|_| s.spawn(one)).collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(Error::Internal("a timing worker panicked".into())))
            })
            .collect::<Result<Vec<()>>>()
    })?;
    let wall = t0.elapsed().as_secs_f64().max(1e-6);
    Ok(steps as f64 * comm_step_s / wall)
}

/// Bytes as text (B, kB, MB, GB, TB; powers of 1000).
pub fn bytes(b: f64) -> String {
    let units = ["B", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut x = b;
    let mut i = 0;
    while x >= 1000.0 && i + 1 < units.len() {
        x /= 1000.0;
        i += 1;
    }
    if !b.is_finite() {
        "an unbounded amount".to_string()
    } else if i == 0 {
        format!("{x:.0} {}", units[i])
    } else {
        format!("{x:.1} {}", units[i])
    }
}

/// Seconds as text (s, min, h, days).
pub fn duration(s: f64) -> String {
    if !s.is_finite() {
        "unbounded".to_string()
    } else if s < 120.0 {
        format!("{s:.1} s")
    } else if s < 7200.0 {
        format!("{:.1} min", s / 60.0)
    } else if s < 3.0 * 86400.0 {
        format!("{:.1} h", s / 3600.0)
    } else {
        format!("{:.0} days", s / 86400.0)
    }
}

/// Number of grid points along an axis from 0 (or −max) to max by step, as the
/// map grid builds it; f64 so that absurd settings give a large number, not an overflow.
fn axis_points(max: f64, step: f64, symmetric: bool) -> f64 {
    let half = (max / step + 1e-9).floor();
    if symmetric {
        2.0 * half + 1.0
    } else {
        half + 1.0
    }
}

/// Points of an axis of `n` points after `r` halvings.
fn refined(n: f64, r: u32) -> f64 {
    (n - 1.0) * 2f64.powi(r as i32) + 1.0
}

impl StudyEstimate {
    /// Works the estimate out; pure arithmetic in f64 (no overflow, no allocation by size).
    pub fn new(plan: &Plan<'_>) -> StudyEstimate {
        let s = plan.study;
        let sim = &s.simplify;
        let opt = &s.optimize;
        let (limit_bytes, limit_source) = memory_limit(Some(s));
        let mut lines = Vec::new();
        // The default study's sizes, against which the drivers are measured.
        let d = Study::default_study().ok();
        let (d_sim, d_opt) = match &d {
            Some(d) => (d.simplify.clone(), d.optimize.clone()),
            None => (sim.clone(), opt.clone()),
        };
        const DEFAULT_CYCLE_S: f64 = 1180.0; // NEDC, the default study's cycle
        let n_v = axis_points(sim.speed_max_mps, sim.speed_step_mps, false);
        let n_f = axis_points(sim.force_max_n, sim.force_step_n, true);
        let n_soc = if sim.soc_levels.is_empty() {
            sim.soc_level_count as f64
        } else {
            sim.soc_levels.len() as f64
        };
        let r = sim.max_refinements.min(60) as u32;
        let speed_drivers = |refine_dims: f64| {
            vec![
                Driver {
                    field: "simplify.speed_max_mps".into(),
                    ratio: sim.speed_max_mps / d_sim.speed_max_mps,
                },
                Driver {
                    field: "simplify.speed_step_mps".into(),
                    ratio: d_sim.speed_step_mps / sim.speed_step_mps,
                },
                Driver {
                    field: "simplify.force_max_n".into(),
                    ratio: sim.force_max_n / d_sim.force_max_n,
                },
                Driver {
                    field: "simplify.force_step_n".into(),
                    ratio: d_sim.force_step_n / sim.force_step_n,
                },
                Driver {
                    field: "simplify.max_refinements".into(),
                    ratio: 2f64.powf(refine_dims * (r as f64 - d_sim.max_refinements as f64)),
                },
            ]
        };
        for c in &plan.configurations {
            match &c.source {
                Source::Model {
                    gears,
                    model_rate,
                    workers,
                } => {
                    // (map, soc axis, force axis, validated and refined on the cycle)
                    let kinds: &[(&str, bool, bool, bool)] = match c.powertrain {
                        Powertrain::Conventional => &[("f_ice", false, true, true)],
                        _ => &[
                            ("f_ice", false, true, true),
                            ("f_aux", true, false, false),
                            ("f_em", true, true, true),
                        ],
                    };
                    let rate = model_rate.max(1e-9) * (*workers).max(1) as f64;
                    let g = *gears as f64;
                    for &(kind, em, force, refines) in kinds {
                        let r = if refines { r } else { 0 };
                        let n_f = if force { n_f } else { 1.0 };
                        let socs = |n: f64| if em { n } else { 1.0 };
                        let n0 = g * n_v * n_f * socs(n_soc);
                        let dims = 1.0 + f64::from(u8::from(force)) + f64::from(u8::from(em));
                        let nr = g * refined(n_v, r) * refined(n_f, r) * socs(refined(n_soc, r));
                        let per_pt = match (em, force) {
                            (false, _) => SIM_S_PER_POINT_ICE,
                            (true, true) => SIM_S_PER_POINT_EM,
                            (true, false) => SIM_S_PER_POINT_AUX,
                        };
                        let mut drivers = speed_drivers(dims);
                        if !refines {
                            drivers.retain(|d| d.field != "simplify.max_refinements");
                        }
                        if !force {
                            drivers.retain(|d| !d.field.starts_with("simplify.force_"));
                        }
                        drivers.push(Driver {
                            field: "simplify.gears".into(),
                            ratio: g / 5.0,
                        });
                        if em {
                            drivers.push(Driver {
                                field: if sim.soc_levels.is_empty() {
                                    "simplify.soc_level_count".into()
                                } else {
                                    "simplify.soc_levels".into()
                                },
                                ratio: n_soc / d_sim.soc_level_count as f64,
                            });
                        }
                        let forces = if force {
                            format!(" × {n_f} forces")
                        } else {
                            " at F_w = 0".to_string()
                        };
                        lines.push(Line {
                            configuration: c.name.clone(),
                            what: format!("{kind} map"),
                            detail: format!(
                                "{} grid points ({gears} gears × {n_v} speeds{forces}{}), {} after {r} refinement(s)",
                                count(n0),
                                if em {
                                    format!(" × {n_soc} soc levels")
                                } else {
                                    String::new()
                                },
                                count(nr)
                            ),
                            kept_bytes: nr * MAP_BYTES_PER_POINT_KEPT,
                            working_bytes: nr * MAP_BYTES_PER_POINT_MAKING,
                            kept_bytes_first: n0 * MAP_BYTES_PER_POINT_KEPT,
                            working_bytes_first: n0 * MAP_BYTES_PER_POINT_MAKING,
                            simulated_s: n0 * per_pt,
                            wall_s: n0 * per_pt / rate,
                            simulated_s_max: nr * per_pt,
                            wall_s_max: nr * per_pt / rate,
                            drivers,
                        });
                    }
                    // Own-controller run, the validation runs of every round (f_ICE one, f_EM
                    // one per validation soc), the replay of the optimum.
                    let (validations, hybrid) = if c.powertrain == Powertrain::Conventional {
                        (1.0, 0.0)
                    } else {
                        (1.0 + VALIDATION_SOCS_EM, 1.0)
                    };
                    let runs = 1.0 + validations + hybrid;
                    let runs_max = 1.0 + validations * (r as f64 + 1.0) + hybrid;
                    let samples = plan.cycle_duration_s / sim.comm_step_s + 1.0;
                    let one_rate = model_rate.max(1e-9);
                    lines.push(Line {
                        configuration: c.name.clone(),
                        what: "cycle runs".into(),
                        detail: format!(
                            "{runs} to {runs_max} runs of {} samples ({} s at {} s)",
                            count(samples),
                            plan.cycle_duration_s,
                            sim.comm_step_s
                        ),
                        kept_bytes: 2.0 * samples * CYCLE_BYTES_PER_SAMPLE,
                        working_bytes: samples * CYCLE_BYTES_PER_SAMPLE,
                        kept_bytes_first: 2.0 * samples * CYCLE_BYTES_PER_SAMPLE,
                        working_bytes_first: samples * CYCLE_BYTES_PER_SAMPLE,
                        simulated_s: runs * plan.cycle_duration_s,
                        wall_s: runs * plan.cycle_duration_s / one_rate,
                        simulated_s_max: runs_max * plan.cycle_duration_s,
                        wall_s_max: runs_max * plan.cycle_duration_s / one_rate,
                        drivers: vec![
                            Driver {
                                field: "study.cycle".into(),
                                ratio: plan.cycle_duration_s / DEFAULT_CYCLE_S,
                            },
                            Driver {
                                field: "simplify.comm_step_s".into(),
                                ratio: d_sim.comm_step_s / sim.comm_step_s,
                            },
                        ],
                    });
                }
                Source::Files {
                    trace_duration_s,
                    map_points,
                } => lines.push(Line {
                    configuration: c.name.clone(),
                    what: "maps and trace".into(),
                    detail: format!("{map_points} map points, a trace of {trace_duration_s} s"),
                    kept_bytes: *map_points as f64 * MAP_BYTES_PER_POINT_KEPT,
                    working_bytes: 0.0,
                    kept_bytes_first: *map_points as f64 * MAP_BYTES_PER_POINT_KEPT,
                    working_bytes_first: 0.0,
                    simulated_s: 0.0,
                    wall_s: 0.0,
                    simulated_s_max: 0.0,
                    wall_s_max: 0.0,
                    drivers: vec![],
                }),
            }
            let duration = match &c.source {
                Source::Files { trace_duration_s, .. } => *trace_duration_s,
                Source::Model { .. } => plan.cycle_duration_s,
            };
            let stages = (duration / opt.dt_s).ceil().max(1.0);
            // The length of the stages' time: the study's cycle, or the configuration's own trace.
            let length_field = match &c.source {
                Source::Model { .. } => "study.cycle".to_string(),
                Source::Files { .. } => match s.configurations.iter().position(|k| k.name == c.name) {
                    Some(i) => format!("configurations[{i}].trace"),
                    None => format!("the trace of configuration '{}'", c.name),
                },
            };
            let mut stage_drivers = vec![
                Driver {
                    field: "optimize.dt_s".into(),
                    ratio: d_opt.dt_s / opt.dt_s,
                },
                Driver {
                    field: length_field,
                    ratio: duration / DEFAULT_CYCLE_S,
                },
            ];
            if c.powertrain == Powertrain::Conventional {
                lines.push(Line {
                    configuration: c.name.clone(),
                    what: "replay".into(),
                    detail: format!("{} stages of {} s", count(stages), opt.dt_s),
                    kept_bytes: stages * DP_BYTES_PER_STAGE,
                    working_bytes: 0.0,
                    kept_bytes_first: stages * DP_BYTES_PER_STAGE,
                    working_bytes_first: 0.0,
                    simulated_s: 0.0,
                    wall_s: 0.0,
                    simulated_s_max: 0.0,
                    wall_s_max: 0.0,
                    drivers: stage_drivers,
                });
                continue;
            }
            let (mut nx, mut nu) = (opt.soc_points as f64, opt.control_points as f64);
            if plan.convergence {
                // The sweep's finest grid: both resolutions doubled.
                nx = 2.0 * (nx - 1.0) + 1.0;
                nu = 2.0 * (nu - 1.0) + 1.0;
            }
            let nu_stage = nu + DP_EXTRA_CONTROLS;
            // Backward pass (capsimo-dp kernel): cost-to-go of every stage (f64) and the
            // policy as u32 argmins, one stage's tables (dx: nx·nu f64, cost: nu f64); the
            // problem's control and fuel tables per stage; the stages and their run.
            let cost_to_go = (stages + 1.0) * nx * 8.0;
            let policy = stages * nx * 4.0;
            let tables = nx * nu_stage * 8.0 + nu_stage * 8.0;
            // per stage and control the EM force and the fuel (f64 each), per stage an offset
            let problem = stages * (nu_stage * 16.0 + 8.0);
            let evaluations = stages * nx * nu_stage;
            let solves = DP_SOLVES_PER_HYBRID + if plan.convergence { 10.0 } else { 0.0 };
            let dp_wall = solves * evaluations / (DP_EVALUATIONS_PER_S_PER_THREAD * plan.threads.max(1) as f64);
            let mut drivers = vec![
                Driver {
                    field: "optimize.soc_points".into(),
                    ratio: nx / d_opt.soc_points as f64,
                },
                Driver {
                    field: "optimize.control_points".into(),
                    ratio: nu / d_opt.control_points as f64,
                },
            ];
            drivers.append(&mut stage_drivers);
            lines.push(Line {
                configuration: c.name.clone(),
                what: "DP".into(),
                detail: format!(
                    "{} stages × {} soc points × {} controls{}: cost-to-go {}, policy {}, stage tables {}, problem tables {}",
                    count(stages),
                    count(nx),
                    count(nu),
                    if plan.convergence { " (finest grid of the convergence sweep)" } else { "" },
                    bytes(cost_to_go),
                    bytes(policy),
                    bytes(tables),
                    bytes(problem)
                ),
                kept_bytes: stages * DP_BYTES_PER_STAGE,
                working_bytes: cost_to_go + policy + tables + problem,
                kept_bytes_first: stages * DP_BYTES_PER_STAGE,
                working_bytes_first: cost_to_go + policy + tables + problem,
                simulated_s: 0.0,
                wall_s: dp_wall,
                simulated_s_max: 0.0,
                wall_s_max: dp_wall,
                drivers: drivers.clone(),
            });
            // The multi-state DP (`optimize.states` with `engine`): one solve over engine on/off
            // (× neutral and the gears when `gear` is a state), sized by capsimo-dp's own
            // `mode_memory` (cost-to-go, policy and the backward pass's working memory). The gear
            // set is `optimize.gears`, else neutral and `simplify.gears` (f_ICE's gears when the
            // model makes the maps, as many as the model has when that list is empty; for maps
            // from elsewhere without either, [`FILES_GEARS_BOUND`] gears as an upper bound).
            let map_gears: Vec<u32> = if !s.simplify.gears.is_empty() {
                s.simplify.gears.clone()
            } else {
                let n = match &c.source {
                    Source::Model { gears, .. } => *gears,
                    Source::Files { .. } => FILES_GEARS_BOUND,
                };
                (1..=n.min(255) as u32).collect()
            };
            if let Some(setup) = crate::optimize::multistate::ModalSetup::from_settings(opt, &map_gears) {
                let mut setup = setup;
                setup.dp.soc_points = nx as usize;
                setup.dp.control_points = nu as usize;
                let modes = match &setup.gears {
                    crate::optimize::multistate::GearChoice::FromTrace => 2.0,
                    crate::optimize::multistate::GearChoice::Optimize(g) => 2.0 * g.len() as f64,
                };
                // Stage counts beyond what a u64 byte count holds are refused by the DP line above.
                let mem = crate::optimize::multistate::modal_memory(stages.min(1e12) as usize, &setup).ok();
                let (ctg, pol, work) = match mem {
                    Some(m) => (m.cost_to_go as f64, m.policy as f64, m.working as f64),
                    // Too large to count in bytes: the same sizes in f64, so the check refuses it.
                    None => (
                        (stages + 1.0) * modes * nx * 4.0,
                        stages * modes * nx * 3.0,
                        modes * nx * nu_stage * 16.0,
                    ),
                };
                let evaluations = modes * stages * nx * nu_stage;
                let wall = evaluations / (DP_EVALUATIONS_PER_S_PER_THREAD * plan.threads.max(1) as f64);
                let mut drivers = drivers;
                drivers.push(Driver {
                    field: "optimize.states".into(),
                    ratio: modes,
                });
                lines.push(Line {
                    configuration: c.name.clone(),
                    what: "multi-state DP".into(),
                    detail: format!(
                        "{} stages × {} modes × {} soc points × {} controls: cost-to-go {}, policy {}, working {}",
                        count(stages),
                        count(modes),
                        count(nx),
                        count(nu),
                        bytes(ctg),
                        bytes(pol),
                        bytes(work)
                    ),
                    kept_bytes: stages * DP_BYTES_PER_STAGE,
                    working_bytes: ctg + pol + work,
                    kept_bytes_first: stages * DP_BYTES_PER_STAGE,
                    working_bytes_first: ctg + pol + work,
                    simulated_s: 0.0,
                    wall_s: wall,
                    simulated_s_max: 0.0,
                    wall_s_max: wall,
                    drivers,
                });
            }
        }
        StudyEstimate {
            lines,
            limit_bytes,
            limit_source,
        }
    }

    /// Peak memory when every refinement the study allows runs [bytes]:
    /// everything kept, plus the largest working set. This is what [`StudyEstimate::check`] checks.
    pub fn peak_bytes(&self) -> f64 {
        let kept: f64 = self.lines.iter().map(|l| l.kept_bytes).sum();
        let working = self.lines.iter().map(|l| l.working_bytes).fold(0.0, f64::max);
        kept + working
    }

    /// Peak memory when no refinement is needed [bytes].
    pub fn peak_bytes_first(&self) -> f64 {
        let kept: f64 = self.lines.iter().map(|l| l.kept_bytes_first).sum();
        let working = self.lines.iter().map(|l| l.working_bytes_first).fold(0.0, f64::max);
        kept + working
    }

    /// Model time simulated in all, without refinement [s].
    pub fn simulated_s(&self) -> f64 {
        self.lines.iter().map(|l| l.simulated_s).sum()
    }

    /// Wall time at the measured rates, without refinement [s].
    pub fn wall_s(&self) -> f64 {
        self.lines.iter().map(|l| l.wall_s).sum()
    }

    /// Wall time at the measured rates when every refinement the study allows runs [s].
    pub fn wall_s_max(&self) -> f64 {
        self.lines.iter().map(|l| l.wall_s_max).sum()
    }

    /// The line that needs the most memory, kept and working together.
    fn largest(&self) -> Option<&Line> {
        self.lines
            .iter()
            .max_by(|a, b| (a.kept_bytes + a.working_bytes).total_cmp(&(b.kept_bytes + b.working_bytes)))
    }

    /// Refuses a study whose peak memory exceeds the limit; the error names the
    /// study field that makes the largest piece larger than the default study's
    /// (`origin` names the study file).
    pub fn check(&self, origin: &str) -> Result<()> {
        let peak = self.peak_bytes();
        if peak <= self.limit_bytes {
            return Ok(());
        }
        let Some(line) = self.largest() else {
            return Ok(());
        };
        let driver = line
            .drivers
            .iter()
            .filter(|d| d.ratio.is_finite())
            .max_by(|a, b| a.ratio.total_cmp(&b.ratio));
        let field = driver.map_or("limits.memory_gb".to_string(), |d| d.field.clone());
        let hint = match driver {
            Some(d) if d.ratio > 1.0 => format!(
                " ({field} makes it {} times the default study's)",
                if d.ratio < 1e6 {
                    format!("{:.0}", d.ratio)
                } else {
                    format!("{:.1e}", d.ratio)
                }
            ),
            _ => String::new(),
        };
        Err(Error::config(
            origin,
            field,
            format!(
                "the study would need about {} of memory, above the limit of {} ({}); the largest part is \
                 '{}' of configuration '{}': {}, {}{hint}",
                bytes(peak),
                bytes(self.limit_bytes),
                self.limit_source,
                line.what,
                line.configuration,
                line.detail,
                bytes(line.kept_bytes + line.working_bytes)
            ),
        ))
    }
}

fn count(x: f64) -> String {
    if x < 1e7 {
        format!("{x:.0}")
    } else {
        format!("{x:.2e}")
    }
}

impl std::fmt::Display for StudyEstimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "estimate: {} of model time, wall time about {}, peak memory {} (if every refinement runs: {} and {}; \
             memory limit {})",
            duration(self.simulated_s()),
            duration(self.wall_s()),
            bytes(self.peak_bytes_first()),
            duration(self.wall_s_max()),
            bytes(self.peak_bytes()),
            bytes(self.limit_bytes),
        );
        for l in &self.lines {
            let time = if l.simulated_s > 0.0 {
                format!(
                    "; {} simulated, about {}{}",
                    duration(l.simulated_s),
                    duration(l.wall_s),
                    if l.simulated_s_max > l.simulated_s * 1.0001 {
                        format!(
                            " ({} and {} with refinements)",
                            duration(l.simulated_s_max),
                            duration(l.wall_s_max)
                        )
                    } else {
                        String::new()
                    }
                )
            } else if l.wall_s > 0.0 {
                format!("; about {}", duration(l.wall_s))
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                "  {}: {}: {}; memory {} kept + {} while it runs{time}",
                l.configuration,
                l.what,
                l.detail,
                bytes(l.kept_bytes),
                bytes(l.working_bytes),
            );
        }
        f.write_str(s.trim_end())
    }
}

/// The estimate of one dynamic run of `duration_s` at `comm_step_s` (`capsimo
/// simulate`), checked against the default memory limit.
pub fn check_cycle_run(model: &str, cycle: &str, duration_s: f64, comm_step_s: f64) -> Result<()> {
    let samples = duration_s / comm_step_s + 1.0;
    let need = samples * CYCLE_BYTES_PER_SAMPLE;
    let (limit, source) = memory_limit(None);
    if need > limit {
        return Err(Error::TooLarge(format!(
            "{model} on cycle '{cycle}': {} s at {comm_step_s} s steps is {} samples, about {} of memory, \
             above the limit of {} ({source})",
            duration_s,
            count(samples),
            bytes(need),
            bytes(limit)
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan_for(study: &Study, convergence: bool) -> Plan<'_> {
        Plan {
            study,
            cycle_duration_s: 1180.0,
            configurations: vec![
                ConfigPlan {
                    name: "conventional".into(),
                    powertrain: Powertrain::Conventional,
                    source: Source::Model {
                        gears: 5,
                        model_rate: 20_000.0,
                        workers: 2,
                    },
                },
                ConfigPlan {
                    name: "parallel".into(),
                    powertrain: Powertrain::Parallel,
                    source: Source::Model {
                        gears: 5,
                        model_rate: 20_000.0,
                        workers: 2,
                    },
                },
            ],
            convergence,
            threads: 2,
        }
    }

    fn with_limit(mut s: Study, gb: f64) -> Study {
        s.limits.memory_gb = Some(gb);
        s
    }

    #[test]
    fn the_default_study_fits_in_a_few_gigabytes() {
        let s = with_limit(Study::default_study().unwrap(), 8.0);
        let e = StudyEstimate::new(&plan_for(&s, false));
        // f_EM: 5 × 71 × 801 × 5 = 1,421,775 points, the figure simplify.json reports.
        assert!(
            e.lines.iter().any(|l| l.detail.starts_with("1421775 grid points")),
            "{e}"
        );
        // f_aux: 5 gears × 71 speeds × 5 soc levels at F_w = 0, never refined.
        let aux = e.lines.iter().find(|l| l.what == "f_aux map").expect("an f_aux line");
        assert!(
            aux.detail.starts_with("1775 grid points") && aux.detail.ends_with("1775 after 0 refinement(s)"),
            "{}",
            aux.detail
        );
        // The DP: 1180 stages × 401 soc points × (201 + 2) controls per solve.
        let dp = e.lines.iter().find(|l| l.what == "DP").unwrap();
        let evaluations = 1180.0 * 401.0 * 203.0;
        let want = DP_SOLVES_PER_HYBRID * evaluations / (DP_EVALUATIONS_PER_S_PER_THREAD * 2.0);
        assert!((dp.wall_s - want).abs() < 1e-9 * want, "{} vs {want}", dp.wall_s);
        assert!(e.peak_bytes() < 5e9, "{e}");
        e.check("s.toml").unwrap();
        let text = e.to_string();
        assert!(text.contains("peak memory") && text.contains("DP"), "{text}");
    }

    /// The multi-state DP has its own line, sized by capsimo-dp's `mode_memory`, and its memory
    /// counts against the limit (a 12-mode solve is not the one-state tables).
    #[test]
    fn the_multi_state_dp_is_estimated_and_checked() {
        use crate::study::DpState;
        let mut s = with_limit(Study::default_study().unwrap(), 8.0);
        // the paper's one-state problem alone (the default study also solves the multi-state one)
        s.optimize.states = vec![DpState::Soc];
        s.optimize.c1_kg = None;
        s.optimize.c1_sweep_kg = None;
        let e = StudyEstimate::new(&plan_for(&s, false));
        assert!(e.lines.iter().all(|l| l.what != "multi-state DP"), "soc only: no line");
        s.optimize.states = vec![DpState::Soc, DpState::Engine, DpState::Gear];
        let e = StudyEstimate::new(&plan_for(&s, false));
        let line = e
            .lines
            .iter()
            .find(|l| l.what == "multi-state DP")
            .expect("a multi-state line");
        let setup = crate::optimize::multistate::ModalSetup::from_settings(&s.optimize, &[1, 2, 3, 4, 5]).unwrap();
        let m = crate::optimize::multistate::modal_memory(1180, &setup).unwrap();
        assert_eq!(
            line.working_bytes,
            (m.cost_to_go + m.policy + m.working) as f64,
            "{}",
            line.detail
        );
        // neutral + the 5 gears, engine on/off: 12 modes
        assert!(line.detail.contains("12 modes"), "{}", line.detail);
        let small = with_limit(s.clone(), line.working_bytes / 2.0 / 1e9);
        let err = StudyEstimate::new(&plan_for(&small, false))
            .check("s.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("memory_gb"), "{err}");
    }

    #[test]
    fn absurd_sizes_are_refused_naming_the_field() {
        let base = Study::default_study().unwrap();
        for (field, edit) in [
            (
                "optimize.soc_points",
                (|s: &mut Study| s.optimize.soc_points = 100_000_000) as fn(&mut Study),
            ),
            ("optimize.control_points", |s| s.optimize.control_points = 100_000_000),
            ("optimize.dt_s", |s| s.optimize.dt_s = 1e-6),
            ("simplify.force_step_n", |s| s.simplify.force_step_n = 1e-4),
            ("simplify.speed_step_mps", |s| s.simplify.speed_step_mps = 1e-5),
            ("simplify.max_refinements", |s| s.simplify.max_refinements = 12),
        ] {
            let mut s = with_limit(base.clone(), 8.0);
            edit(&mut s);
            let e = StudyEstimate::new(&plan_for(&s, false))
                .check("s.toml")
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("s.toml: field '") && e.contains(field), "{field}: {e}");
        }
        // A cycle of 1e9 s: the cycle itself is named.
        let s = with_limit(base.clone(), 8.0);
        let mut p = plan_for(&s, false);
        p.cycle_duration_s = 1e9;
        let e = StudyEstimate::new(&p).check("s.toml").unwrap_err().to_string();
        assert!(e.contains("study.cycle"), "{e}");
        // Maps and a trace from elsewhere: a trace of 1e9 s names that configuration's trace.
        let mut s = with_limit(base.clone(), 8.0);
        s.configurations[1].name = "given".into();
        let mut p = plan_for(&s, false);
        p.configurations[1] = ConfigPlan {
            name: "given".into(),
            powertrain: Powertrain::Parallel,
            source: Source::Files {
                trace_duration_s: 1e9,
                map_points: 10_000,
            },
        };
        let e = StudyEstimate::new(&p).check("s.toml").unwrap_err().to_string();
        assert!(e.contains("field 'configurations[1].trace'"), "{e}");
    }
}
