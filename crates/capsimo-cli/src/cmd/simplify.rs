//! `capsimo simplify`: turn each configuration's dynamic model into validated
//! quasi-static maps (f_ICE, f_EM) and write them with a report; finished
//! chains are journaled in the cache, so an interrupted run resumes. The work
//! is the library's (`capsimo::pipeline::simplify_study`); this writes the
//! validation figures beside the library's files.

use std::path::PathBuf;

use capsimo::io::write_atomic;
use capsimo::pipeline::{simplify_study, SimplifyOptions};
use capsimo::study::Study;

use super::observe::{resolver, Bar};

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

pub fn run(args: Args) -> anyhow::Result<()> {
    let study = Study::load(&args.study)?;
    capsimo::pipeline::study_cycle(&study)?;
    let cache_dir = args
        .cache_dir
        .clone()
        .or_else(|| study.study.cache_dir.as_ref().map(|p| study.resolve(p)))
        .unwrap_or_else(|| args.out.join("cache"));
    let resolver = resolver(args.in_process_fmu)?;
    let opts = SimplifyOptions {
        only: args.config.clone(),
        cache_dir,
        compare_fixed_stop: args.compare_fixed_stop,
    };
    let out_dir = super::plan::open_out(&args.out)?;
    let bar = Bar::new();
    let done = simplify_study(&study, &resolver, &bar, &opts)?;
    bar.bar.finish_and_clear();
    let out = out_dir.path();
    done.write_data(&study, out)?;
    for (name, outcome) in &done.configurations {
        let dir = out.join(name);
        for v in &outcome.validations {
            // the paper's Figure 7, for reports
            let fig = capsimo_report::figures::validation_of(name, v);
            write_atomic(
                &dir.join(format!("validation_{}.svg", v.label())),
                capsimo_report::svg::to_svg(&fig).as_bytes(),
            )?;
            write_atomic(
                &dir.join(format!("validation_{}.png", v.label())),
                &capsimo_report::png::to_png(&fig),
            )?;
        }
    }
    super::plan::commit(out_dir)
}
