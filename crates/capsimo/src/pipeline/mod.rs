//! The study pipeline as a library: one entry point per job a user runs.
//!
//! - [`run_study`]: for every configuration, its model simplified into maps
//!   (cached, journaled) and validated, the model driven over the cycle with its
//!   own controller for the trace, or its maps and trace loaded from files; then
//!   every configuration evaluated on the quasi-static level, the hybrid's
//!   optimum replayed in its dynamic model, the comparisons made, and the typed
//!   [`results::Results`] built. `capsimo run` and `capsimo optimize` are this.
//! - [`simplify_study`]: the maps alone (`capsimo simplify`).
//!
//! Models are reached only through a [`ModelResolver`] (the built-in vehicles
//! and FMUs are resolved by the `capsimo-resolve` crate, so that this crate
//! never depends on them), and the caller follows the work through a
//! [`StudyObserver`] in the manner of argmin's observers: typed events at each
//! step, map-generation progress, a checkpoint whenever finished work is kept,
//! and `should_stop`, asked between steps and before every chain of map
//! generation, which ends the call with a resumable [`Error::Interrupted`].
//! Nothing here prints; the caller renders the events and the results.

mod build;
pub mod evaluate;
pub mod results;

use std::path::{Path, PathBuf};

pub use build::{against_the_paper, build_results, figure, figures_of, headline_of, Headline, HeadlineBasis, SocTrace};
pub use evaluate::{
    convergence_sweep, em_map, evaluate_all, ice_map, prepare_from_files, ConvergenceSweep, Dynamic, Evaluated,
    Prepared, Replayer,
};

use crate::cycle::{DriveCycle, SpeedUnit};
use crate::error::{Error, Result};
use crate::estimate::{measure_model_rate, ConfigPlan, Plan, Source, StudyEstimate};
use crate::map::{write_csv, write_json, write_mat, write_npz, MapSet};
use crate::model::{check_soc_window, BoundModel, ModelFactory, Powertrain};
use crate::optimize::multistate::ModalOptimum;
use crate::optimize::trace_from_run;
use crate::sim::{run_cycle, CycleRun, CycleRunOptions};
use crate::simplify::{generate, Job, Observer, SimplifyOutcome, SimplifyReport};
use crate::study::{Configuration, Study};

/// A configuration's model as the study names it, with its files resolved
/// against the study's folder: `builtin:NAME` (with an optional vehicle
/// parameter file) or a path to an `.fmu` (with an optional signal map, the
/// TOML file binding its variables to the roles).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelRef {
    /// The configuration the model belongs to (for messages).
    pub configuration: String,
    /// `builtin:NAME` or the `.fmu` path as the study writes it.
    pub model: String,
    /// `model` resolved against the study's folder when it is a path.
    pub path: PathBuf,
    /// The vehicle parameter file of a built-in model, resolved.
    pub vehicle: Option<PathBuf>,
    /// The signal map of an FMU, resolved.
    pub signal_map: Option<PathBuf>,
}

impl ModelRef {
    /// The model of configuration `c`, or None when it brings its own maps.
    pub fn of(study: &Study, c: &Configuration) -> Option<ModelRef> {
        let model = c.model.as_ref()?;
        Some(ModelRef {
            configuration: c.name.clone(),
            model: model.clone(),
            path: study.resolve(Path::new(model)),
            vehicle: c.vehicle.as_ref().map(|p| study.resolve(p)),
            signal_map: c.signal_map.as_ref().map(|p| study.resolve(p)),
        })
    }
}

/// Turns a model reference into the factory of its instances. The factory
/// makes each [`crate::model::DynamicModel`] (bound through its
/// [`ModelFactory::spec`] into a [`BoundModel`]) and gives the
/// [`crate::model::ModelIdentity`] the map cache is keyed by.
pub trait ModelResolver: Sync {
    /// The factory of the model `r` names.
    fn resolve(&self, r: &ModelRef) -> Result<Box<dyn ModelFactory>>;
}

/// A resolver that knows no model: for studies whose configurations all bring
/// their maps and traces (`capsimo optimize`).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoModels;

impl ModelResolver for NoModels {
    fn resolve(&self, r: &ModelRef) -> Result<Box<dyn ModelFactory>> {
        Err(Error::Resolve {
            reference: r.model.clone(),
            message: "this caller resolves no models; give the configuration maps and a trace".into(),
        })
    }
}

/// A step of a study, as the observer sees it.
#[non_exhaustive]
pub enum Event<'a> {
    /// The up-front estimate of the whole study, before any work (refused after
    /// this event when it exceeds `[limits]`).
    Estimate(&'a StudyEstimate),
    /// A configuration's model is being simplified into maps.
    Simplifying { configuration: &'a str, model: &'a str },
    /// A configuration's maps are made and validated.
    MapsMade {
        configuration: &'a str,
        report: &'a SimplifyReport,
    },
    /// The model drives the cycle with its own controller.
    DrivingOwnController { configuration: &'a str },
    /// The power split is being optimised.
    Optimising { configuration: &'a str },
    /// The multi-state optimum (engine state, gear) of a configuration.
    MultiState {
        configuration: &'a str,
        optimum: &'a ModalOptimum,
        one_state_l_per_100km: f64,
    },
    /// The optimum is being replayed in the dynamic model.
    Replaying { configuration: &'a str },
    /// The grid-convergence sweep begins.
    ConvergenceSweep { configuration: &'a str, grids: usize },
}

/// Finished work that is kept: what a resumed call will not redo.
#[derive(Debug)]
#[non_exhaustive]
pub enum Checkpoint<'a> {
    /// A configuration's maps are in the cache (journal and map files under `cache_dir`).
    MapsCached {
        configuration: &'a str,
        cache_dir: &'a Path,
    },
    /// A configuration is evaluated (held in memory until the call returns).
    Evaluated { configuration: &'a str },
}

/// The observer of a study: map generation's [`Observer`] (phases, notes,
/// progress, `should_stop` before each chain) and the study's own events and
/// checkpoints. Every method has a no-op default; all are called from the
/// calling thread except the map-generation ones, which come from workers.
pub trait StudyObserver: Observer {
    /// A step of the study.
    fn event(&self, _e: &Event<'_>) {}
    /// Finished work is kept.
    fn checkpoint(&self, _c: &Checkpoint<'_>) {}
}

/// A study observer that shows nothing and never stops.
#[derive(Debug, Clone, Copy, Default)]
pub struct Quiet;

impl Observer for Quiet {}
impl StudyObserver for Quiet {}

/// Ends the call with [`Error::Interrupted`] when the observer asks to stop.
pub(crate) fn check_stop(
    observer: &dyn StudyObserver,
    what: &str,
    (finished, total): (usize, usize),
    unit: &str,
) -> Result<()> {
    if observer.should_stop() {
        return Err(Error::Interrupted {
            what: what.to_string(),
            finished,
            total,
            unit: unit.to_string(),
            kept_in: None,
            resume: "maps already made are kept in the cache; the same call resumes from them".into(),
        });
    }
    Ok(())
}

/// Which job [`run_study`] does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Every configuration: a model (simplified, driven, replayed) or maps and a trace from files.
    Run,
    /// Maps and traces from files only (no cycle is read, no model is run).
    MapsOnly,
}

/// Options of [`run_study`].
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub mode: Mode,
    /// Also sweep the DP's soc and control grids (on the first hybrid).
    pub convergence: bool,
    /// The map cache (journals and finished maps).
    pub cache_dir: PathBuf,
}

/// What [`run_study`] returns: everything the caller renders or writes.
pub struct StudyOutcome {
    /// The estimate made before any work.
    pub estimate: StudyEstimate,
    /// Every configuration, evaluated (those from files first, in study order, then those with a model).
    pub evaluated: Vec<Evaluated>,
    /// The names of the configurations whose maps and trace were made from their model.
    pub simplified: Vec<String>,
    /// The grid-convergence sweep, when asked for.
    pub convergence: Option<ConvergenceSweep>,
    /// results.json.
    pub results: results::Results,
    /// trajectories.csv.
    pub trajectories: results::Table,
    /// The map cache used.
    pub cache_dir: PathBuf,
}

/// The study's cycle: a built-in name, or a CSV path relative to the study.
pub fn study_cycle(study: &Study) -> Result<DriveCycle> {
    let units: Option<SpeedUnit> = match &study.study.cycle_speed_unit {
        Some(u) => Some(u.parse().map_err(|e| Error::Config {
            file: study.origin.clone(),
            field: "study.cycle_speed_unit".into(),
            message: format!("{e}"),
        })?),
        None => None,
    };
    let name = &study.study.cycle;
    if DriveCycle::builtin_names().contains(&name.as_str()) {
        return DriveCycle::resolve(name);
    }
    let path = study.resolve(Path::new(name));
    DriveCycle::resolve_with_units(&path.display().to_string(), units)
}

/// The factory of a configuration's model, through the resolver.
pub fn factory_of(study: &Study, c: &Configuration, resolver: &dyn ModelResolver) -> Result<Box<dyn ModelFactory>> {
    let Some(r) = ModelRef::of(study, c) else {
        return Err(Error::NoModel {
            configuration: c.name.clone(),
        });
    };
    resolver.resolve(&r)
}

fn new_bound(factory: &dyn ModelFactory, configuration: &str) -> Result<BoundModel> {
    let model = factory.create().map_err(|e| Error::Model {
        model: factory.identity().name,
        message: format!("configuration '{configuration}': {}", e.0),
    })?;
    BoundModel::new(model, &factory.spec())
}

/// What the estimate needs of a configuration with a model: its gears, its
/// measured speed and the workers map generation will use; the study's soc
/// window is checked against the pack's first.
pub fn model_plan(study: &Study, c: &Configuration, factory: &dyn ModelFactory) -> Result<ConfigPlan> {
    let ctx = |e: Error, step: &str| e.context(format!("configuration '{}'{step}", c.name));
    if c.powertrain != Powertrain::Conventional {
        let bound = new_bound(factory, &c.name)?;
        check_soc_window(
            &bound,
            (study.optimize.soc_min, study.optimize.soc_max),
            &study.simplify.soc_levels,
            &study.origin,
        )
        .map_err(|e| ctx(e, ""))?;
    }
    let gears = crate::simplify::model_gears(factory, &study.simplify).map_err(|e| ctx(e, ": finding its gears"))?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let want = if study.simplify.threads == 0 {
        cores
    } else {
        study.simplify.threads
    };
    let workers = want.clamp(1, factory.max_instances().max(1));
    let model_rate =
        measure_model_rate(factory, study.simplify.comm_step_s, workers).map_err(|e| ctx(e, ": timing the model"))?;
    Ok(ConfigPlan {
        name: c.name.clone(),
        powertrain: c.powertrain,
        source: Source::Model {
            gears: gears.len(),
            model_rate,
            workers,
        },
    })
}

/// The configuration of maps and a trace from files, for the estimate.
pub fn files_plan(p: &Prepared) -> ConfigPlan {
    ConfigPlan {
        name: p.name.clone(),
        powertrain: p.powertrain,
        source: Source::Files {
            trace_duration_s: p.trace.duration_s(),
            map_points: p.maps.maps.values().map(|m| m.map.grid().len()).sum(),
        },
    }
}

/// The estimate of the study, told to the observer and refused when it exceeds the limits.
pub fn estimate(
    study: &Study,
    cycle_duration_s: f64,
    configurations: Vec<ConfigPlan>,
    convergence: bool,
    observer: &dyn StudyObserver,
) -> Result<StudyEstimate> {
    let plan = Plan {
        study,
        cycle_duration_s,
        configurations,
        convergence,
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let e = StudyEstimate::new(&plan);
    observer.event(&Event::Estimate(&e));
    e.check(&study.origin)?;
    Ok(e)
}

/// The whole study (see the module documentation); `Mode::MapsOnly` refuses a
/// configuration with a model.
pub fn run_study(
    study: &Study,
    resolver: &dyn ModelResolver,
    observer: &dyn StudyObserver,
    opts: &RunOptions,
) -> Result<StudyOutcome> {
    if opts.mode == Mode::MapsOnly {
        let prepared = prepare_from_files(study)?;
        let plans = prepared.iter().map(files_plan).collect();
        let estimate = estimate(study, 0.0, plans, opts.convergence, observer)?;
        let evaluated = evaluate_all(study, prepared, None, observer)?;
        return finish(study, estimate, evaluated, Vec::new(), opts, observer);
    }
    let cycle = study_cycle(study)?;
    let mut prepared: Vec<Prepared> = Vec::new();
    // The models first, and the estimate of the whole study before any work.
    let mut plans = Vec::new();
    let mut made: Vec<Option<Box<dyn ModelFactory>>> = Vec::new();
    for c in &study.configurations {
        if c.model.is_none() {
            // Maps from elsewhere sit in the same study as models.
            let one = Study {
                configurations: vec![c.clone()],
                ..study.clone()
            };
            let p = prepare_from_files(&one)?;
            plans.extend(p.iter().map(files_plan));
            prepared.extend(p);
            made.push(None);
            continue;
        }
        let factory = factory_of(study, c, resolver).map_err(|e| e.context(format!("configuration '{}'", c.name)))?;
        plans.push(model_plan(study, c, factory.as_ref())?);
        made.push(Some(factory));
    }
    let estimate = estimate(study, cycle.duration_s(), plans, opts.convergence, observer)?;
    let mut factories: Vec<(String, Box<dyn ModelFactory>)> = Vec::new();
    let mut simplified = Vec::new();
    let with_model = made.iter().filter(|f| f.is_some()).count();
    for (c, factory) in study.configurations.iter().zip(made) {
        let Some(factory) = factory else { continue };
        check_stop(observer, "the study", (simplified.len(), with_model), "configurations")?;
        let model_name = factory.identity().name;
        observer.event(&Event::Simplifying {
            configuration: &c.name,
            model: &model_name,
        });
        let outcome = simplify_one(study, c, factory.as_ref(), &cycle, &opts.cache_dir, false, observer)?;
        observer.event(&Event::MapsMade {
            configuration: &c.name,
            report: &outcome.report,
        });
        observer.event(&Event::DrivingOwnController { configuration: &c.name });
        let ctx = |e: Error| e.context(format!("configuration '{}'", c.name));
        let mut model = new_bound(factory.as_ref(), &c.name)?;
        let run_opts = CycleRunOptions {
            comm_step_s: study.simplify.comm_step_s,
            soc_initial: Some(study.optimize.soc_initial),
            ..CycleRunOptions::default()
        };
        let own: CycleRun = run_cycle(&mut model, &cycle, &run_opts).map_err(ctx)?;
        let trace = trace_from_run(&own, &format!("{} (own controller)", c.name))?;
        let mut maps = MapSet::new();
        for q in outcome.maps.maps.values() {
            maps.insert(q.clone());
        }
        prepared.push(Prepared {
            name: c.name.clone(),
            powertrain: c.powertrain,
            maps,
            trace,
            validations: outcome.validations,
            source: model_name,
        });
        simplified.push(c.name.clone());
        factories.push((c.name.clone(), factory));
    }
    let model = |name: &str| -> Result<Option<crate::model::BoundModel>> {
        match factories.iter().find(|(n, _)| n == name) {
            Some((_, f)) => new_bound(f.as_ref(), name).map(Some),
            None => Ok(None),
        }
    };
    let replay = Dynamic {
        model: &model,
        cycle: &cycle,
    };
    let has_models = !factories.is_empty();
    let evaluated = evaluate_all(study, prepared, if has_models { Some(&replay) } else { None }, observer)?;
    finish(study, estimate, evaluated, simplified, opts, observer)
}

fn finish(
    study: &Study,
    estimate: StudyEstimate,
    evaluated: Vec<Evaluated>,
    simplified: Vec<String>,
    opts: &RunOptions,
    observer: &dyn StudyObserver,
) -> Result<StudyOutcome> {
    let convergence = match (opts.convergence, evaluated.iter().find(|e| e.hybrid.is_some())) {
        (true, Some(e)) => Some(convergence_sweep(study, e, observer)?),
        _ => None,
    };
    let (results, trajectories) = build_results(study, &evaluated, convergence.as_ref())?;
    Ok(StudyOutcome {
        estimate,
        evaluated,
        simplified,
        convergence,
        results,
        trajectories,
        cache_dir: opts.cache_dir.clone(),
    })
}

fn simplify_one(
    study: &Study,
    c: &Configuration,
    factory: &dyn ModelFactory,
    cycle: &DriveCycle,
    cache_dir: &Path,
    compare_fixed_stop: bool,
    observer: &dyn StudyObserver,
) -> Result<SimplifyOutcome> {
    let job = Job {
        factory,
        powertrain: c.powertrain,
        cycle: Some(cycle),
        settings: &study.simplify,
        soc_window: (study.optimize.soc_min, study.optimize.soc_max),
        cache_dir: Some(cache_dir),
        compare_fixed_stop,
    };
    let outcome = generate(&job, observer).map_err(|e| {
        e.context(format!(
            "simplifying configuration '{}' (finished chains are kept in {}; the same command resumes)",
            c.name,
            cache_dir.display()
        ))
    })?;
    observer.checkpoint(&Checkpoint::MapsCached {
        configuration: &c.name,
        cache_dir,
    });
    Ok(outcome)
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

/// Writes a map set as native JSON, .mat, .npz and long CSV (`<kind>.<ext>`) into `dir`.
pub fn write_map_files<'a>(
    maps: impl IntoIterator<Item = (&'a str, &'a crate::map::QuasiStaticMap)>,
    dir: &Path,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    for (kind, q) in maps {
        write_json(q, &dir.join(format!("{kind}.json")))?;
        write_mat(q, &dir.join(format!("{kind}.mat")))?;
        write_npz(q, &dir.join(format!("{kind}.npz")))?;
        write_csv(&q.map, &dir.join(format!("{kind}.csv")))?;
    }
    Ok(())
}

impl StudyOutcome {
    /// Writes the data outputs of the study into `dir`: per configuration with
    /// a model its own-controller trace (`<name>/trace.csv`) and its maps in
    /// every format; results.json, trajectories.csv and study.effective.toml.
    /// The figures and report.html are capsimo-report's.
    pub fn write_data(&self, study: &Study, dir: &Path) -> Result<()> {
        for e in self
            .evaluated
            .iter()
            .filter(|e| self.simplified.contains(&e.prepared.name))
        {
            let d = dir.join(sanitize(&e.prepared.name));
            std::fs::create_dir_all(&d).map_err(|err| Error::io(&d, err))?;
            crate::io::write_atomic(&d.join("trace.csv"), e.prepared.trace.to_csv().as_bytes())?;
            write_map_files(e.prepared.maps.maps.iter().map(|(k, q)| (k.as_str(), q)), &d)?;
        }
        for e in &self.evaluated {
            if let Some(h) = e.hybrid.as_ref().filter(|h| !h.switching_sweep.is_empty()) {
                let name = format!("switching_sweep_{}.csv", sanitize(&e.prepared.name));
                let csv = crate::optimize::c1_sweep::sweep_csv(&h.switching_sweep);
                crate::io::write_atomic(&dir.join(name), csv.as_bytes())?;
            }
        }
        results::write_data(dir, &self.results, &self.trajectories)?;
        crate::io::write_atomic(&dir.join("study.effective.toml"), study.effective_toml()?.as_bytes())
    }
}

/// Options of [`simplify_study`].
#[derive(Debug, Clone)]
pub struct SimplifyOptions {
    /// Only this configuration (default: every configuration with a model).
    pub only: Option<String>,
    /// The map cache (journals and finished maps).
    pub cache_dir: PathBuf,
    /// Also simulate every operating point for the slowest settling time (paper Section 6.1).
    pub compare_fixed_stop: bool,
}

/// What [`simplify_study`] returns.
pub struct SimplifiedStudy {
    pub estimate: StudyEstimate,
    /// The cycle the maps were validated on.
    pub cycle: String,
    pub cache_dir: PathBuf,
    /// Each configuration with a model and its maps, validations and report.
    pub configurations: Vec<(String, SimplifyOutcome)>,
}

/// Each configuration's model (or only `opts.only`) simplified into validated maps.
pub fn simplify_study(
    study: &Study,
    resolver: &dyn ModelResolver,
    observer: &dyn StudyObserver,
    opts: &SimplifyOptions,
) -> Result<SimplifiedStudy> {
    let cycle = study_cycle(study)?;
    let configs: Vec<&Configuration> = study
        .configurations
        .iter()
        .filter(|c| opts.only.as_ref().is_none_or(|n| &c.name == n))
        .filter(|c| c.model.is_some())
        .collect();
    if configs.is_empty() {
        return Err(Error::NoConfiguration {
            origin: study.origin.clone(),
            name: opts.only.clone(),
        });
    }
    let mut made = Vec::new();
    let mut plans = Vec::new();
    for c in configs {
        let factory = factory_of(study, c, resolver).map_err(|e| e.context(format!("configuration '{}'", c.name)))?;
        plans.push(model_plan(study, c, factory.as_ref())?);
        made.push((c, factory));
    }
    let estimate = estimate(study, cycle.duration_s(), plans, false, observer)?;
    let mut configurations = Vec::new();
    for (c, factory) in made {
        let outcome = simplify_one(
            study,
            c,
            factory.as_ref(),
            &cycle,
            &opts.cache_dir,
            opts.compare_fixed_stop,
            observer,
        )?;
        observer.event(&Event::MapsMade {
            configuration: &c.name,
            report: &outcome.report,
        });
        configurations.push((c.name.clone(), outcome));
    }
    Ok(SimplifiedStudy {
        estimate,
        cycle: cycle.name,
        cache_dir: opts.cache_dir.clone(),
        configurations,
    })
}

impl SimplifiedStudy {
    /// simplify.json: the study, cycle, cache and each configuration's map reports.
    pub fn report_json(&self, study: &Study) -> Result<serde_json::Value> {
        let ser = |e: serde_json::Error| Error::Serialize {
            what: "simplify.json".into(),
            message: e.to_string(),
        };
        let mut entries = Vec::new();
        for (name, outcome) in &self.configurations {
            let maps: serde_json::Map<String, serde_json::Value> = outcome
                .report
                .maps
                .iter()
                .map(|r| Ok((r.map.name().to_string(), serde_json::to_value(r).map_err(ser)?)))
                .collect::<Result<_>>()?;
            entries.push(serde_json::json!({
                "name": name,
                "model": outcome.report.model,
                "gears": outcome.report.gears,
                "threads": outcome.report.threads,
                "maps": maps,
            }));
        }
        Ok(serde_json::json!({
            "study": study.study.name,
            "cycle": self.cycle,
            "cache_dir": self.cache_dir,
            "configurations": entries,
        }))
    }

    /// Writes each configuration's maps (every format) and validation traces
    /// (`<name>/validation_<label>.csv`) and simplify.json into `dir`; the
    /// validation figures are capsimo-report's.
    pub fn write_data(&self, study: &Study, dir: &Path) -> Result<()> {
        for (name, outcome) in &self.configurations {
            let d = dir.join(name);
            let maps = outcome
                .report
                .maps
                .iter()
                .map(|r| Ok((r.map.name(), outcome.maps.require(r.map.name())?)))
                .collect::<Result<Vec<_>>>()?;
            write_map_files(maps, &d)?;
            for v in &outcome.validations {
                let path = d.join(format!("validation_{}.csv", v.label()));
                crate::io::write_atomic(&path, v.trace.to_csv_string().as_bytes())?;
            }
        }
        let report = self.report_json(study)?;
        let text = serde_json::to_string_pretty(&report).map_err(|e| Error::Serialize {
            what: "simplify.json".into(),
            message: e.to_string(),
        })? + "\n";
        crate::io::write_atomic(&dir.join("simplify.json"), text.as_bytes())
    }
}
