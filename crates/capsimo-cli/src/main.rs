//! The `capsimo` command-line tool: a thin layer over the capsimo crates that
//! parses arguments, runs one command and maps errors to a non-zero exit code.

mod cmd;

use clap::{Parser, Subcommand};

/// capsimo: how much fuel can a hybrid powertrain save at best?
/// Simplifies a (black-box) dynamic vehicle model into quasi-static maps and
/// finds the optimal power split over a drive cycle by dynamic programming.
#[derive(Parser)]
#[command(name = "capsimo", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the built-in drive cycles, or check given cycle CSV files (name, duration, distance, speeds).
    Cycles(cmd::cycles::Args),
    /// Inspect, simulate and export FMI 2.0 co-simulation FMUs.
    Fmu(cmd::fmu::Args),
    /// Turn each configuration's dynamic model into validated quasi-static maps (f_ICE, f_EM).
    Simplify(cmd::simplify::Args),
    /// Simulate a dynamic model over a drive cycle: trace.csv and summary.json (fuel, speed error, energy balance).
    Simulate(cmd::simulate::Args),
    /// Check a model against the paper's requirements 1–6 (which roles are bound, which are missing).
    CheckModel(cmd::check_model::Args),
    /// The main job: simplify, validate, optimise the power split, replay it and report (default: paper Example 1).
    Run(cmd::run::Args),
    /// Optimise the power split alone, on maps and traces given by the study (maps from elsewhere).
    Optimize(cmd::optimize::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Cycles(a) => cmd::cycles::run(a),
        Command::Fmu(a) => cmd::fmu::run(a),
        Command::Simplify(a) => cmd::simplify::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::CheckModel(a) => cmd::check_model::run(a),
        Command::Run(a) => cmd::run::run(a),
        Command::Optimize(a) => cmd::optimize::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}
