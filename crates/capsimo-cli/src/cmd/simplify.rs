//! `capsimo simplify`: turn each configuration's dynamic model into validated
//! quasi-static maps (f_ICE, f_EM) and write them with a report; finished
//! chains are journaled in the cache, so an interrupted run resumes.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use capsimo::cycle::{DriveCycle, SpeedUnit};
use capsimo::io::write_atomic;
use capsimo::map::{write_csv, write_json, write_mat, write_npz};
use capsimo::model::{InterfaceSpec, ModelFactory, Role};
use capsimo::simplify::{generate, Job, Observer, Progress};
use capsimo::study::{Configuration, Study};
use capsimo_fmi::import::signals_of;
use capsimo_fmi::worker::{WorkerCommand, WorkerFactory};
use capsimo_fmi::{read_description, Fmu, FmuFactory, InstanceOptions, ModelDescription};
use capsimo_vehicles::{VehicleFactory, VehicleParams};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Arguments of `capsimo simplify`.
#[derive(clap::Args)]
pub struct Args {
    /// The study file (TOML).
    pub study: PathBuf,
    /// Output folder for the maps, the validation traces and simplify.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Also simulate every operating point for the slowest settling time and
    /// report the detector's savings (paper Section 6.1); slow.
    #[arg(long)]
    pub compare_fixed_stop: bool,
    /// Only this configuration (default: every configuration with a model).
    #[arg(long)]
    pub config: Option<String>,
    /// Map cache folder (default: the study's cache_dir, else OUT/cache).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// Load FMUs into capsimo itself instead of running every FMU instance in
    /// its own worker process (the default): no faster since the settle loop
    /// runs in the worker (0.95-1× measured), and an FMU that crashes then takes capsimo down (finished chains are kept; run
    /// again to resume).
    #[arg(long)]
    pub in_process_fmu: bool,
    /// Worker processes for FMUs: the default (kept for older scripts).
    #[arg(long, hide = true, conflicts_with = "in_process_fmu")]
    pub isolate_fmu: bool,
}

/// How FMU models of a study are run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FmuRunOptions {
    /// Every instance in its own worker process (`capsimo fmu worker`), so
    /// that an FMU that crashes fails the call with an error instead of
    /// taking capsimo down; finished chains stay in the journal. The
    /// default: map generation runs its settle loop inside the worker (one
    /// message per grid point), which costs little over an in-process run
    /// (benches/simplify_isolation.rs in capsimo-fmu).
    pub isolate: bool,
}

impl Default for FmuRunOptions {
    fn default() -> Self {
        FmuRunOptions { isolate: true }
    }
}

impl FmuRunOptions {
    /// From the command line: isolated unless `--in-process-fmu`.
    pub fn from_flags(in_process: bool) -> Self {
        FmuRunOptions { isolate: !in_process }
    }
}

/// The factory of a configuration's model: a built-in vehicle (with the
/// configuration's vehicle file over its defaults) or an `.fmu` (path relative
/// to the study) bound through the configuration's signal map, else through
/// the FMU's own spec (FMUs exported by capsimo name their variables after
/// the roles).
pub fn factory_for_with(
    study: &Study,
    c: &Configuration,
    fmu_run: FmuRunOptions,
) -> anyhow::Result<Box<dyn ModelFactory>> {
    let Some(model) = &c.model else {
        bail!(
            "configuration '{}' brings its own maps; there is no model to simplify",
            c.name
        )
    };
    if let Some(name) = model.strip_prefix("builtin:") {
        let params = match &c.vehicle {
            Some(p) => {
                let path = study.resolve(p);
                let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
                let base = VehicleParams::defaults_for(name)
                    .with_context(|| format!("configuration '{}': unknown built-in model '{model}'", c.name))?;
                Some(VehicleParams::from_toml_over(
                    &text,
                    &path.display().to_string(),
                    &base,
                )?)
            }
            None => None,
        };
        return Ok(Box::new(VehicleFactory::new(name, params.as_ref())?));
    }
    if model.to_ascii_lowercase().ends_with(".fmu") {
        return fmu_factory(study, c, &study.resolve(Path::new(model)), fmu_run)
            .with_context(|| format!("configuration '{}': model '{model}'", c.name));
    }
    bail!(
        "configuration '{}': model '{model}' is neither builtin:NAME ({}) nor a path to an .fmu",
        c.name,
        capsimo_vehicles::builtin_names().join(", ")
    )
}

fn fmu_factory(
    study: &Study,
    c: &Configuration,
    path: &Path,
    fmu_run: FmuRunOptions,
) -> anyhow::Result<Box<dyn ModelFactory>> {
    if c.vehicle.is_some() {
        bail!("'vehicle' is a parameter file for built-in models; an FMU carries its own parameters");
    }
    let map_spec = match &c.signal_map {
        Some(p) => {
            let map = study.resolve(p);
            let text = std::fs::read_to_string(&map).with_context(|| format!("reading {}", map.display()))?;
            Some(InterfaceSpec::from_toml(&text, &map.display().to_string())?)
        }
        None => None,
    };
    let no_spec = || {
        anyhow::anyhow!(
            "{} was not exported by capsimo, so its variables are not named after the roles: \
             give configuration '{}' a signal_map (a TOML file with a [roles] table)",
            path.display(),
            c.name
        )
    };
    if fmu_run.isolate {
        let md = read_description(path)?;
        let spec = match map_spec {
            Some(s) => s,
            None => capsimo_default_spec(&md).ok_or_else(no_spec)?,
        };
        let command = WorkerCommand {
            program: std::env::current_exe().context("cannot find the capsimo executable for the FMU workers")?,
            args: vec!["fmu".into(), "worker".into()],
        };
        // No start values: map generation runs the FMU as it comes, like the
        // built-in model; a cycle run's soc_initial is set after its reset
        // (the importer re-initializes an FMU for a fixed parameter set there).
        return Ok(Box::new(WorkerFactory::new(path, command, Vec::new(), spec)?));
    }
    let fmu = Fmu::open(path)?;
    let spec = match map_spec {
        Some(s) => s,
        None => fmu.default_spec().ok_or_else(no_spec)?,
    };
    Ok(Box::new(FmuFactory::new(fmu, InstanceOptions::default(), spec)?))
}

/// The spec `Fmu::default_spec` gives, from the description alone, so that
/// isolated runs never load the FMU's library into capsimo itself.
fn capsimo_default_spec(md: &ModelDescription) -> Option<InterfaceSpec> {
    if !md.generation_tool.starts_with("capsimo") {
        return None;
    }
    let (signals, _) = signals_of(md);
    let roles: Vec<Role> = Role::ALL
        .iter()
        .copied()
        .filter(|r| signals.iter().any(|s| s.name == r.key() && r.accepts(s.causality)))
        .collect();
    Some(InterfaceSpec::identity(&roles))
}

/// The study's cycle: a built-in name, or a CSV path relative to the study.
pub fn study_cycle(study: &Study) -> anyhow::Result<DriveCycle> {
    let units: Option<SpeedUnit> = match &study.study.cycle_speed_unit {
        Some(u) => Some(
            u.parse()
                .map_err(|e| anyhow::anyhow!("{}: study.cycle_speed_unit: {e}", study.origin))?,
        ),
        None => None,
    };
    let name = &study.study.cycle;
    if DriveCycle::builtin_names().contains(&name.as_str()) {
        return Ok(DriveCycle::resolve(name)?);
    }
    let path = study.resolve(Path::new(name));
    Ok(DriveCycle::resolve_with_units(&path.display().to_string(), units)?)
}

/// Progress bar on stderr when it is a terminal; silent otherwise.
struct Bar {
    bar: ProgressBar,
}

impl Bar {
    fn new() -> Self {
        let bar = if std::io::stderr().is_terminal() {
            ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr())
        } else {
            ProgressBar::hidden()
        };
        let style = ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} points  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
        bar.set_style(style);
        Bar { bar }
    }
}

impl Bar {
    /// A line for the user: above the bar on a terminal, plain stderr otherwise.
    fn say(&self, line: &str) {
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }
}

impl Observer for Bar {
    fn phase(&self, message: &str) {
        if !self.bar.is_hidden() {
            self.bar.println(message);
        }
    }
    fn progress(&self, p: &Progress) {
        self.bar.set_prefix(format!("{} r{}", p.map, p.round));
        self.bar.set_length(p.points_total as u64);
        self.bar.set_position(p.points_done as u64);
        let eta = if p.eta_s.is_finite() {
            format!("{:.0} s", p.eta_s)
        } else {
            "?".into()
        };
        self.bar.set_message(format!(
            "chains {}/{}, simulated {:.0} s, ETA {eta}",
            p.chains_done, p.chains_total, p.simulated_s
        ));
    }
    fn note(&self, message: &str) {
        self.say(message);
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let study = Study::load(&args.study)?;
    let cycle = study_cycle(&study)?;
    let configs: Vec<&Configuration> = study
        .configurations
        .iter()
        .filter(|c| match &args.config {
            Some(n) => &c.name == n,
            None => true,
        })
        .filter(|c| c.model.is_some())
        .collect();
    if configs.is_empty() {
        match &args.config {
            Some(n) => bail!("{}: no configuration named '{n}' with a model", study.origin),
            None => bail!("{}: no configuration has a model to simplify", study.origin),
        }
    }
    let cache_dir = args
        .cache_dir
        .clone()
        .or_else(|| study.study.cache_dir.as_ref().map(|p| study.resolve(p)))
        .unwrap_or_else(|| args.out.join("cache"));
    let out_dir = super::plan::open_out(&args.out)?;
    let out = out_dir.path().to_path_buf();
    let bar = Bar::new();
    let mut entries = Vec::new();
    let mut made = Vec::new();
    let mut plans = Vec::new();
    for c in configs {
        let factory = factory_for_with(&study, c, FmuRunOptions::from_flags(args.in_process_fmu))?;
        plans.push(super::plan::model_plan(&study, c, factory.as_ref())?);
        made.push((c, factory));
    }
    super::plan::estimate(&study, cycle.duration_s(), plans, false)?;
    for (c, factory) in made {
        let job = Job {
            factory: factory.as_ref(),
            powertrain: c.powertrain,
            cycle: Some(&cycle),
            settings: &study.simplify,
            soc_window: (study.optimize.soc_min, study.optimize.soc_max),
            cache_dir: Some(&cache_dir),
            compare_fixed_stop: args.compare_fixed_stop,
        };
        let outcome = generate(&job, &bar).with_context(|| {
            format!(
                "simplifying configuration '{}' (finished chains are kept in {}; the same command resumes)",
                c.name,
                cache_dir.display()
            )
        })?;
        let dir = out.join(&c.name);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for r in &outcome.report.maps {
            let kind = r.map.name();
            let q = outcome.maps.require(kind)?;
            write_json(q, &dir.join(format!("{kind}.json")))?;
            write_mat(q, &dir.join(format!("{kind}.mat")))?;
            write_npz(q, &dir.join(format!("{kind}.npz")))?;
            write_csv(&q.map, &dir.join(format!("{kind}.csv")))?;
        }
        for v in &outcome.validations {
            let path = dir.join(format!("validation_{}.csv", v.label()));
            write_atomic(&path, v.trace.to_csv_string().as_bytes())?;
            // the paper's Figure 7, for reports
            let fig = capsimo_report::figures::validation_of(&c.name, v);
            let svg = dir.join(format!("validation_{}.svg", v.label()));
            write_atomic(&svg, capsimo_report::svg::to_svg(&fig).as_bytes())?;
            let png = dir.join(format!("validation_{}.png", v.label()));
            write_atomic(&png, &capsimo_report::png::to_png(&fig))?;
        }
        for r in &outcome.report.maps {
            let fits: Vec<String> = r.fit_percent.iter().map(|(k, v)| format!("{k} fit {v:.1} %")).collect();
            bar.say(&format!(
                "{}: {}: {} of {} grid points operational, {} simulated ({} unsettled), {:.0} s simulated in {:.1} s; {}",
                c.name,
                r.map,
                r.operational_points,
                r.grid_points,
                r.simulated_points,
                r.unsettled_points,
                r.simulated_s,
                r.wall_s,
                fits.join(", ")
            ));
        }
        let maps: serde_json::Map<String, serde_json::Value> = outcome
            .report
            .maps
            .iter()
            .map(|r| Ok((r.map.name().to_string(), serde_json::to_value(r)?)))
            .collect::<anyhow::Result<_>>()?;
        entries.push(serde_json::json!({
            "name": c.name,
            "model": outcome.report.model,
            "gears": outcome.report.gears,
            "threads": outcome.report.threads,
            "maps": maps,
        }));
    }
    bar.bar.finish_and_clear();
    let report = serde_json::json!({
        "study": study.study.name,
        "cycle": cycle.name,
        "cache_dir": cache_dir,
        "configurations": entries,
    });
    let path = out.join("simplify.json");
    write_atomic(&path, (serde_json::to_string_pretty(&report)? + "\n").as_bytes())?;
    super::plan::commit(out_dir)
}
