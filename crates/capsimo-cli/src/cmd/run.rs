//! `capsimo run [STUDY] [--out DIR]`: the main job. For every configuration:
//! simplify its model into maps (cached), validate them, drive the model over
//! the cycle with its own controller for the trace; then optimise the split,
//! replay the optimum in the dynamic model and write the report. Without a
//! study file it runs the built-in default study (paper Example 1).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::Context;
use capsimo::io::write_atomic;
use capsimo::map::{write_csv, write_json, write_mat, write_npz, MapSet};
use capsimo::model::{BoundModel, ModelFactory};
use capsimo::optimize::{replay_split, trace_from_run, SplitPlan};
use capsimo::sim::{run_cycle, CycleRun, CycleRunOptions};
use capsimo::simplify::{generate, Job, Observer, Progress};
use capsimo::study::Study;

use super::optimize::{evaluate_all, prepare_from_files, print_summary, sanitize, write_outputs, Prepared};
use super::plan;
use super::simplify::{factory_for_with, study_cycle, FmuRunOptions};

/// Arguments of `capsimo run`.
#[derive(clap::Args)]
pub struct Args {
    /// The study file (TOML); default: the built-in paper Example 1 (studies/paper-example-1.toml).
    pub study: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = "capsimo-out")]
    pub out: PathBuf,
    /// Also sweep the DP soc and control grid resolution and print fuel against them.
    #[arg(long)]
    pub convergence: bool,
    /// Map cache folder (default: the study's cache_dir, else OUT/cache).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// Load FMUs into capsimo itself instead of running every FMU instance in its own worker
    /// process (the default): no faster since the settle loop runs in the worker (0.95-1× measured), and an
    /// FMU that crashes then takes capsimo down.
    #[arg(long)]
    pub in_process_fmu: bool,
    /// Worker processes for FMUs: the default (kept for older scripts).
    #[arg(long, hide = true, conflicts_with = "in_process_fmu")]
    pub isolate_fmu: bool,
}

/// Prints phases and notes, and progress at most every few seconds (only on a terminal).
struct Log {
    last: Mutex<std::time::Instant>,
    tty: bool,
}

impl Observer for Log {
    fn phase(&self, message: &str) {
        eprintln!("  {message}");
    }
    fn note(&self, message: &str) {
        eprintln!("  note: {message}");
    }
    fn progress(&self, p: &Progress) {
        if !self.tty {
            return;
        }
        if let Ok(mut last) = self.last.lock() {
            if last.elapsed().as_secs_f64() >= 3.0 || p.chains_done == p.chains_total {
                *last = std::time::Instant::now();
                let eta = if p.eta_s.is_finite() {
                    format!("{:.0} s", p.eta_s)
                } else {
                    "?".into()
                };
                eprintln!(
                    "  {} round {}: {}/{} points, {}/{} chains, ETA {eta}",
                    p.map, p.round, p.points_done, p.points_total, p.chains_done, p.chains_total
                );
            }
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let study = match &args.study {
        Some(p) => Study::load(p)?,
        None => Study::default_study()?,
    };
    let cycle = study_cycle(&study)?;
    let cache_dir = args
        .cache_dir
        .clone()
        .or_else(|| study.study.cache_dir.as_ref().map(|p| study.resolve(p)))
        .unwrap_or_else(|| args.out.join("cache"));
    let out_dir = plan::open_out(&args.out)?;
    let out = out_dir.path().to_path_buf();
    let log = Log {
        last: Mutex::new(std::time::Instant::now()),
        tty: std::io::stderr().is_terminal(),
    };
    let mut prepared: Vec<Prepared> = Vec::new();
    let mut factories: Vec<(String, Box<dyn ModelFactory>)> = Vec::new();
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
            for q in &p {
                let points = q.maps.maps.values().map(|m| m.map.grid().len()).sum();
                plans.push(plan::files_plan(&q.name, q.powertrain, q.trace.duration_s(), points));
            }
            prepared.extend(p);
            made.push(None);
            continue;
        }
        let factory = factory_for_with(&study, c, FmuRunOptions::from_flags(args.in_process_fmu))?;
        plans.push(plan::model_plan(&study, c, factory.as_ref())?);
        made.push(Some(factory));
    }
    plan::estimate(&study, cycle.duration_s(), plans, args.convergence)?;
    for (c, factory) in study.configurations.iter().zip(made) {
        let Some(factory) = factory else { continue };
        eprintln!(
            "{}: simplifying {} into quasi-static maps ...",
            c.name,
            factory.identity().name
        );
        let job = Job {
            factory: factory.as_ref(),
            powertrain: c.powertrain,
            cycle: Some(&cycle),
            settings: &study.simplify,
            soc_window: (study.optimize.soc_min, study.optimize.soc_max),
            cache_dir: Some(&cache_dir),
            compare_fixed_stop: false,
        };
        let outcome = generate(&job, &log).with_context(|| format!("simplifying configuration '{}'", c.name))?;
        for r in &outcome.report.maps {
            let fits: Vec<String> = r.fit_percent.iter().map(|(k, v)| format!("{k} fit {v:.1} %")).collect();
            eprintln!(
                "{}: {}: {} operational points, {:.1} s; {}",
                c.name,
                r.map,
                r.operational_points,
                r.wall_s,
                fits.join(", ")
            );
        }
        eprintln!("{}: driving the cycle with the model's own controller ...", c.name);
        let mut model = BoundModel::new(
            factory.create().map_err(|e| anyhow::anyhow!("{}", e.0))?,
            &factory.spec(),
        )?;
        let opts = CycleRunOptions {
            comm_step_s: study.simplify.comm_step_s,
            soc_initial: Some(study.optimize.soc_initial),
            ..CycleRunOptions::default()
        };
        let own: CycleRun =
            run_cycle(&mut model, &cycle, &opts).with_context(|| format!("configuration '{}'", c.name))?;
        let trace = trace_from_run(&own, &format!("{} (own controller)", c.name))?;
        let dir = out.join(sanitize(&c.name));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        write_atomic(&dir.join("trace.csv"), trace.to_csv().as_bytes())?;
        let mut maps = MapSet::new();
        for (kind, q) in &outcome.maps.maps {
            write_json(q, &dir.join(format!("{kind}.json")))?;
            write_mat(q, &dir.join(format!("{kind}.mat")))?;
            write_npz(q, &dir.join(format!("{kind}.npz")))?;
            write_csv(&q.map, &dir.join(format!("{kind}.csv")))?;
            maps.insert(q.clone());
        }
        prepared.push(Prepared {
            name: c.name.clone(),
            powertrain: c.powertrain,
            maps,
            trace,
            validations: outcome.validations,
            source: factory.identity().name,
        });
        factories.push((c.name.clone(), factory));
    }
    let comm = study.simplify.comm_step_s;
    let soc0 = study.optimize.soc_initial;
    let replay = |name: &str, plan: &SplitPlan<'_>| -> anyhow::Result<Option<CycleRun>> {
        let Some((_, f)) = factories.iter().find(|(n, _)| n == name) else {
            return Ok(None);
        };
        let mut m = BoundModel::new(f.create().map_err(|e| anyhow::anyhow!("{}", e.0))?, &f.spec())?;
        Ok(Some(replay_split(&mut m, &cycle, plan, soc0, comm)?))
    };
    let has_models = !factories.is_empty();
    let evs = evaluate_all(&study, prepared, if has_models { Some(&replay) } else { None })?;
    write_outputs(&study, &evs, &out, args.convergence)?;
    plan::commit(out_dir)?;
    print_summary(&study, &args.out)
}
