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
    /// Inspect, simulate and export FMUs (FMI 2.0 and 3.0; co-simulation and Model Exchange).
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

/// Whether a panic is `println!`/`eprintln!` failing on a closed pipe (EPIPE,
/// errno 32), as when the output goes to `head`: the standard library panics
/// there because Rust programs ignore SIGPIPE.
fn is_broken_pipe(info: &std::panic::PanicHookInfo<'_>) -> bool {
    let msg = info
        .payload()
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| info.payload().downcast_ref::<&str>().copied())
        .unwrap_or("");
    (msg.starts_with("failed printing to stdout") || msg.starts_with("failed printing to stderr"))
        && msg.contains("(os error 32)")
}

fn main() -> std::process::ExitCode {
    // A reader that stops reading (`capsimo fmu info x.fmu | head -2`) ends the
    // output, not the program with a panic: exit quietly, as `cat` would. This is
    // done for every print of every command here, rather than by restoring the
    // SIGPIPE default, because the FMU worker pipes must stay errors, not signals.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if is_broken_pipe(info) {
            std::process::exit(0);
        }
        default_hook(info);
    }));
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
