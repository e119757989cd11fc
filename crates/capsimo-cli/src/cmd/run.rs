//! `capsimo run [STUDY] [--out DIR]`: the main job. For every configuration:
//! simplify its model into maps (cached), validate them, drive the model over
//! the cycle with its own controller for the trace; then optimise the split,
//! replay the optimum in the dynamic model and write the report. Without a
//! study file it runs the built-in default study (paper Example 1).

use std::path::PathBuf;

use capsimo::pipeline::{run_study, study_cycle, Mode, RunOptions};
use capsimo::study::Study;

use super::{observe, plan, render};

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

pub fn run(args: Args) -> anyhow::Result<()> {
    let study = match &args.study {
        Some(p) => Study::load(p)?,
        None => Study::default_study()?,
    };
    // The cycle before the output folder is touched.
    study_cycle(&study)?;
    let cache_dir = args
        .cache_dir
        .clone()
        .or_else(|| study.study.cache_dir.as_ref().map(|p| study.resolve(p)))
        .unwrap_or_else(|| args.out.join("cache"));
    let out_dir = plan::open_out(&args.out)?;
    let resolver = observe::resolver(args.in_process_fmu)?;
    let opts = RunOptions {
        mode: Mode::Run,
        convergence: args.convergence,
        cache_dir,
    };
    let outcome = run_study(&study, &resolver, &observe::Log::new(), &opts)?;
    render::print_convergence(&outcome);
    render::write_study(&study, &outcome, out_dir.path())?;
    render::print_results(&outcome);
    plan::commit(out_dir)?;
    render::print_report_path(&args.out);
    Ok(())
}
