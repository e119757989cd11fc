//! The back half of a study: every configuration's maps and trace evaluated on
//! the quasi-static level (the conventional car's f_ICE replay, the hybrid's
//! optimum with its checks and comparisons), the hybrid's optimum replayed in
//! its dynamic model when it has one, and the grid-convergence sweep.

use crate::error::{Error, Result};
use crate::map::{names, MapSet, QuasiStaticMap};
use crate::model::Powertrain;
use crate::optimize::{
    convergence, evaluate_conventional, evaluate_hybrid, multistate, optimize_parallel, replay_split, switching,
    ConvergencePoint, DpSetup, FinalSoc, HybridEvaluation, SplitPlan,
};
use crate::quasistatic::{drain_unknown, EmMap, IceMap, Run, Stage, Trace};
use crate::sim::CycleRun;
use crate::simplify::Validation;
use crate::study::Study;

use super::{Event, StudyObserver};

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

/// A configuration after evaluation.
pub struct Evaluated {
    pub prepared: Prepared,
    pub stages: Vec<Stage>,
    /// The quasi-static run: the optimum (hybrid) or the f_ICE replay (conventional).
    pub run: Run,
    pub hybrid: Option<HybridEvaluation>,
    pub clamped_stages: usize,
    pub replay: Option<CycleRun>,
    /// The multi-state optimum replayed in the dynamic model following its engine plan
    /// (and gears), with its report (issue 12 item 5).
    pub modal_replay: Option<crate::optimize::ModalReplay>,
    /// The quasi-static optimum forced to end at the replay's final soc [l/100 km],
    /// so that the replay can be compared at equal battery energy; or why it cannot be.
    pub predicted_at_replay_soc: Option<std::result::Result<f64, String>>,
    /// Stages of the optimum where the machine gives no force and neither f_EM nor
    /// a drain map knows d soc/dt (read as 0); only without an f_aux map.
    pub drain_unknown_stages: usize,
    /// The launch speed per gear of f_ICE (None: no launch rule there).
    pub launch_speeds: Vec<(u32, Option<f64>)>,
}

/// The configurations' dynamic models, for what the evaluation does in them (replay the
/// optima, measure what a switch costs): `model(name)` gives a fresh bound model of a
/// configuration, `Ok(None)` when it has none; `cycle` is the study's cycle.
pub struct Dynamic<'a> {
    pub model: &'a dyn Fn(&str) -> Result<Option<crate::model::BoundModel>>,
    pub cycle: &'a crate::cycle::DriveCycle,
}

/// How the evaluation reaches the dynamic models (`None`: maps and traces only).
pub type Replayer<'a> = &'a Dynamic<'a>;

/// f_ICE as the optimizer reads it: the launch rule on for maps capsimo made,
/// as the study says for maps from elsewhere.
pub fn ice_map<'a>(study: &Study, q: &'a QuasiStaticMap) -> Result<IceMap<'a>> {
    let made_here = q.meta.provenance.source == "simplify";
    IceMap::with_launch(q, made_here || study.optimize.launch_clutch_slip)
}

/// f_EM with the configuration's no-traction drain, when it has one.
pub fn em_map(maps: &MapSet) -> Result<EmMap<'_>> {
    EmMap::with_drain(maps.require(names::F_EM)?, maps.get(names::F_AUX))
}

/// The configurations of a study that bring maps and a trace, loaded by format
/// (native JSON, .mat, .npz, long CSV: [`crate::map::read_for_study`]).
pub fn prepare_from_files(study: &Study) -> Result<Vec<Prepared>> {
    let mut out = Vec::new();
    for c in &study.configurations {
        let (Some(m), Some(t)) = (&c.maps, &c.trace) else {
            return Err(Error::ModelNeeded {
                origin: study.origin.clone(),
                configuration: c.name.clone(),
            });
        };
        let mut set = MapSet::new();
        let p = study.resolve(&m.f_ice);
        let load = |path: &std::path::Path, kind: &str, field: &str| {
            crate::map::read_for_study(path, kind)
                .map_err(|e| e.context(format!("configuration '{}': {field}", c.name)))
        };
        set.insert(load(&p, names::F_ICE, "maps.f_ice")?);
        if let Some(e) = &m.f_em {
            set.insert(load(&study.resolve(e), names::F_EM, "maps.f_em")?);
        }
        if let Some(a) = &m.f_aux {
            set.insert(load(&study.resolve(a), names::F_AUX, "maps.f_aux")?);
        }
        let tp = study.resolve(t);
        let trace = Trace::from_csv_path(&tp).map_err(|e| e.context(format!("configuration '{}': trace", c.name)))?;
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

/// Evaluates every configuration on the quasi-static level (and replays hybrids when a replayer is given).
pub fn evaluate_all(
    study: &Study,
    prepared: Vec<Prepared>,
    replay: Option<Replayer<'_>>,
    observer: &dyn StudyObserver,
) -> Result<Vec<Evaluated>> {
    let mut out = Vec::new();
    let total = prepared.len();
    for p in prepared {
        super::check_stop(
            observer,
            "the evaluation of the study",
            (out.len(), total),
            "configurations",
        )?;
        let name = p.name.clone();
        let ev = evaluate_one(study, p, replay, observer).map_err(|e| e.context(format!("configuration '{name}'")))?;
        observer.checkpoint(&super::Checkpoint::Evaluated { configuration: &name });
        out.push(ev);
    }
    Ok(out)
}

fn evaluate_one(
    study: &Study,
    p: Prepared,
    replay: Option<Replayer<'_>>,
    observer: &dyn StudyObserver,
) -> Result<Evaluated> {
    let setup = DpSetup::from_settings(&study.optimize);
    let dt = study.optimize.dt_s;
    let ice_q = p.maps.require(names::F_ICE)?;
    let ice = ice_map(study, ice_q)?;
    let launch_speeds = ice_q.map.axes()[0]
        .values()
        .iter()
        .map(|&g| (g as u32, ice.launch_speed_mps(g as u32)))
        .collect();
    match p.powertrain {
        Powertrain::Conventional => {
            let (stages, run, clamped) = evaluate_conventional(&p.trace, &ice, dt)?;
            Ok(Evaluated {
                prepared: p,
                stages,
                run,
                hybrid: None,
                clamped_stages: clamped,
                replay: None,
                modal_replay: None,
                predicted_at_replay_soc: None,
                drain_unknown_stages: 0,
                launch_speeds,
            })
        }
        Powertrain::Parallel => {
            let em = em_map(&p.maps)?;
            observer.event(&Event::Optimising { configuration: &p.name });
            let mut h = evaluate_hybrid(&p.trace, &ice, &em, &setup, dt, true, study.optimize.battery_energy_kwh)?;
            let gears: Vec<u32> = ice_q.map.axes()[0].values().iter().map(|&g| g as u32).collect();
            let model_of = |d: &Dynamic<'_>| (d.model)(&p.name);
            // What one start, stop and shift cost in the dynamic model, when the study says "measured".
            let measured = match replay {
                Some(d) if study.optimize.measures_switch_costs() => match model_of(d)? {
                    Some(mut m) => {
                        let speeds = switching::measurement_speeds(d.cycle, study.simplify.speed_step_mps)?;
                        let setup = switching::SwitchMeasureSetup::from_study(study, &gears);
                        Some(switching::measure_switch_costs(&mut m, &speeds, &setup)?)
                    }
                    None => None,
                },
                _ => None,
            };
            let kg_per_soc = h.charge.kg_per_soc;
            h.multi_state = multistate::evaluate_multi_state_with(
                &h.stages,
                &ice,
                &em,
                &study.optimize,
                &gears,
                measured.as_ref(),
                kg_per_soc,
            )?;
            if let Some(c1) = &study.optimize.c1_sweep_kg {
                let sweep = crate::optimize::c1_sweep::SweepInputs {
                    measured: measured.as_ref(),
                    kg_per_soc,
                    correction: Some(&h.charge),
                };
                h.switching_sweep = crate::optimize::c1_sweep::sweep_engine_start_cost(
                    &h.stages,
                    &ice,
                    &em,
                    &study.optimize,
                    &gears,
                    c1,
                    &sweep,
                )?;
            }
            if let Some(m) = &h.multi_state {
                observer.event(&Event::MultiState {
                    configuration: &p.name,
                    optimum: m,
                    one_state_l_per_100km: h.optimum.run.l_per_100km(),
                });
            }
            let replayed = match replay {
                Some(d) => match model_of(d)? {
                    Some(mut m) => {
                        observer.event(&Event::Replaying { configuration: &p.name });
                        let fe: Vec<f64> = h.optimum.run.split.iter().map(|s| s.f_em_n).collect();
                        let fi: Vec<f64> = h.optimum.run.split.iter().map(|s| s.f_ice_n).collect();
                        let plan = SplitPlan {
                            stages: &h.stages,
                            f_em_n: &fe,
                            f_ice_n: &fi,
                            soc: &h.optimum.run.soc,
                        };
                        let o = &study.optimize;
                        Some(replay_split(
                            &mut m,
                            d.cycle,
                            &plan,
                            o.soc_initial,
                            study.simplify.comm_step_s,
                        )?)
                    }
                    None => None,
                },
                None => None,
            };
            let modal_replay = match (replay, &h.multi_state) {
                (Some(d), Some(ms)) => match model_of(d)? {
                    Some(mut m) => {
                        observer.event(&Event::Replaying { configuration: &p.name });
                        let o = &study.optimize;
                        let settings = crate::optimize::ModalReplaySettings {
                            soc_initial: o.soc_initial,
                            // a window has no one target: the plan's own end is what the replay tracks
                            soc_target: match o.final_state {
                                crate::study::FinalState::Window => ms.run.soc_final(),
                                _ => o.soc_final,
                            },
                            soc_min: o.soc_min,
                            soc_max: o.soc_max,
                            comm_step_s: study.simplify.comm_step_s,
                            charge: Some(h.charge.clone()),
                            switching_physical: o.switching_costs_physical(),
                        };
                        Some(crate::optimize::replay_modal(
                            &mut m, d.cycle, &h.stages, ms, &settings,
                        )?)
                    }
                    None => None,
                },
                _ => None,
            };
            // The optimum forced to end where the replay ended, when that lies in the window.
            let predicted_at_replay_soc = replayed
                .as_ref()
                .and_then(|r| r.soc.as_ref()?.last().copied())
                .map(|end| {
                    if (setup.soc_min..=setup.soc_max).contains(&end) {
                        let s = DpSetup {
                            final_soc: FinalSoc::Exact { soc_f: end },
                            ..setup
                        };
                        optimize_parallel(&h.stages, &ice, &em, &s)
                            .map(|o| o.run.l_per_100km())
                            .map_err(|e| {
                                format!("the optimum ending at the replay's final soc {end:.4} could not be solved: {e}")
                            })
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
            Ok(Evaluated {
                predicted_at_replay_soc,
                stages: h.stages.clone(),
                run: h.optimum.run.clone(),
                hybrid: Some(h),
                clamped_stages: 0,
                replay: replayed,
                modal_replay,
                prepared: p,
                drain_unknown_stages,
                launch_speeds,
            })
        }
        other => Err(Error::Unsupported {
            what: format!("the {other:?} powertrain"),
            message: "is not optimised by this version".into(),
        }),
    }
}

/// The soc and control grids of the convergence sweep around the study's defaults.
pub fn sweep_grids(nx: usize, nu: usize) -> Vec<(usize, usize)> {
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

/// The optimum's fuel against the DP grid (soc points, control points) on one hybrid.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvergenceSweep {
    pub configuration: String,
    pub points: Vec<ConvergencePoint>,
    /// The study's own grid against the finest of the sweep [%] (None when the sweep lacks it).
    pub default_vs_finest_percent: Option<f64>,
}

impl ConvergenceSweep {
    /// Fuel of the finest grid [kg].
    pub fn finest_kg(&self) -> f64 {
        self.points.last().map_or(f64::NAN, |p| p.fuel_kg)
    }

    /// A point's fuel against the finest grid's [%].
    pub fn relative_to_finest_percent(&self, p: &ConvergencePoint) -> f64 {
        let finest = self.finest_kg();
        100.0 * (p.fuel_kg - finest) / finest
    }

    /// The sweep as results.json holds it (`extra.convergence`).
    pub fn to_json(&self) -> serde_json::Value {
        let rows: Vec<serde_json::Value> = self
            .points
            .iter()
            .map(|p| {
                serde_json::json!({
                    "soc_points": p.soc_points, "control_points": p.control_points,
                    "fuel_l_per_100km": p.fuel_l_per_100km, "fuel_kg": p.fuel_kg,
                    "soc_final": p.soc_final, "relative_to_finest_percent": self.relative_to_finest_percent(p),
                    "wall_s": p.wall_s,
                })
            })
            .collect();
        serde_json::json!({ "configuration": self.configuration, "points": rows,
            "default_vs_finest_percent": self.default_vs_finest_percent })
    }
}

/// Runs the convergence sweep on one hybrid's problem.
pub fn convergence_sweep(study: &Study, ev: &Evaluated, observer: &dyn StudyObserver) -> Result<ConvergenceSweep> {
    let setup = DpSetup::from_settings(&study.optimize);
    let ice = ice_map(study, ev.prepared.maps.require(names::F_ICE)?)?;
    let em = em_map(&ev.prepared.maps)?;
    let grids = sweep_grids(setup.soc_points, setup.control_points);
    observer.event(&Event::ConvergenceSweep {
        configuration: &ev.prepared.name,
        grids: grids.len(),
    });
    let points = convergence(&ev.stages, &ice, &em, &setup, &grids)?;
    let finest = points.last().map_or(f64::NAN, |p| p.fuel_kg);
    let default_vs_finest_percent = points
        .iter()
        .find(|p| p.soc_points == setup.soc_points && p.control_points == setup.control_points)
        .map(|p| 100.0 * (p.fuel_kg - finest) / finest);
    Ok(ConvergenceSweep {
        configuration: ev.prepared.name.clone(),
        points,
        default_vs_finest_percent,
    })
}
