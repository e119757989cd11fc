//! `capsimo optimize STUDY [--out DIR]`: the optimal power split alone, on
//! maps and traces given by the study (maps from elsewhere), by the library's
//! study runner (`capsimo::pipeline::run_study` without models); results.json,
//! trajectories.csv, the plots and report.html.

use std::path::PathBuf;

use capsimo::pipeline::{run_study, Mode, NoModels, RunOptions};
use capsimo::study::Study;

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

pub fn run(args: Args) -> anyhow::Result<()> {
    let study = Study::load(&args.study)?;
    let out_dir = super::plan::open_out(&args.out)?;
    let opts = RunOptions {
        mode: Mode::MapsOnly,
        convergence: args.convergence,
        cache_dir: args.out.join("cache"),
    };
    let outcome = run_study(&study, &NoModels, &super::observe::Log::new(), &opts)?;
    super::render::print_convergence(&outcome);
    super::render::write_study(&study, &outcome, out_dir.path())?;
    super::render::print_results(&outcome);
    super::plan::commit(out_dir)?;
    super::render::print_report_path(&args.out);
    Ok(())
}
