//! How the commands show a study's progress: the library's events rendered
//! as lines on stderr, map-generation progress as a periodic line (run) or a
//! progress bar (simplify), both only on a terminal.

use std::io::IsTerminal;
use std::sync::Mutex;

use capsimo::pipeline::{Event, StudyObserver};
use capsimo::simplify::{Observer, Progress, SimplifyReport};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The events of `run` and `optimize` as lines on stderr.
pub fn say_event(e: &Event<'_>, say: &dyn Fn(&str)) {
    match e {
        Event::Estimate(est) => say(&format!("{est}")),
        Event::Simplifying { configuration, model } => {
            say(&format!(
                "{configuration}: simplifying {model} into quasi-static maps ..."
            ));
        }
        Event::MapsMade { configuration, report } => short_map_lines(configuration, report, say),
        Event::DrivingOwnController { configuration } => {
            say(&format!(
                "{configuration}: driving the cycle with the model's own controller ..."
            ));
        }
        Event::Optimising { configuration } => {
            say(&format!(
                "{configuration}: optimising the power split by dynamic programming ..."
            ));
        }
        Event::MultiState {
            configuration,
            optimum: m,
            one_state_l_per_100km,
        } => {
            say(&format!(
                "{configuration}: multi-state DP ({} modes): {:.1} g fuel ({:.3} l/100 km; one-state optimum {:.3}), \
                 soc_f {:.4}, {} engine starts, {} gear shifts",
                m.modes,
                1e3 * m.run.fuel_kg,
                m.run.l_per_100km(),
                one_state_l_per_100km,
                m.run.soc_final(),
                m.starts,
                m.shifts
            ));
            for n in &m.notes {
                say(&format!("{configuration}: note: multi-state DP: {n}"));
            }
        }
        Event::Replaying { configuration } => {
            say(&format!(
                "{configuration}: replaying the optimal split in the dynamic model ..."
            ));
        }
        Event::ConvergenceSweep { configuration, grids } => {
            say(&format!("{configuration}: convergence sweep over {grids} grids ..."));
        }
        _ => {}
    }
}

fn short_map_lines(configuration: &str, report: &SimplifyReport, say: &dyn Fn(&str)) {
    for r in &report.maps {
        let fits: Vec<String> = r.fit_percent.iter().map(|(k, v)| format!("{k} fit {v:.1} %")).collect();
        say(&format!(
            "{configuration}: {}: {} operational points, {:.1} s; {}",
            r.map,
            r.operational_points,
            r.wall_s,
            fits.join(", ")
        ));
    }
}

/// `run`'s observer: phases and notes, and progress at most every few seconds (only on a terminal).
pub struct Log {
    last: Mutex<std::time::Instant>,
    tty: bool,
}

impl Log {
    pub fn new() -> Self {
        Log {
            last: Mutex::new(std::time::Instant::now()),
            tty: std::io::stderr().is_terminal(),
        }
    }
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
                eprintln!(
                    "  {} round {}: {}/{} points, {}/{} chains, ETA {}",
                    p.map,
                    p.round,
                    p.points_done,
                    p.points_total,
                    p.chains_done,
                    p.chains_total,
                    eta(p)
                );
            }
        }
    }
}

impl StudyObserver for Log {
    fn event(&self, e: &Event<'_>) {
        say_event(e, &|line| eprintln!("{line}"));
    }
}

fn eta(p: &Progress) -> String {
    if p.eta_s.is_finite() {
        format!("{:.0} s", p.eta_s)
    } else {
        "?".into()
    }
}

/// `simplify`'s observer: a progress bar on stderr when it is a terminal; lines otherwise.
pub struct Bar {
    pub bar: ProgressBar,
}

impl Bar {
    pub fn new() -> Self {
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

    /// A line for the user: above the bar on a terminal, plain stderr otherwise.
    pub fn say(&self, line: &str) {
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
        self.bar.set_message(format!(
            "chains {}/{}, simulated {:.0} s, ETA {}",
            p.chains_done,
            p.chains_total,
            p.simulated_s,
            eta(p)
        ));
    }
    fn note(&self, message: &str) {
        self.say(message);
    }
}

impl StudyObserver for Bar {
    fn event(&self, e: &Event<'_>) {
        match e {
            Event::Estimate(est) => eprintln!("{est}"),
            Event::MapsMade { configuration, report } => {
                for r in &report.maps {
                    let fits: Vec<String> = r.fit_percent.iter().map(|(k, v)| format!("{k} fit {v:.1} %")).collect();
                    self.say(&format!(
                        "{configuration}: {}: {} of {} grid points operational, {} simulated ({} unsettled), {:.0} s simulated in {:.1} s; {}",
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
            }
            other => say_event(other, &|line| self.say(line)),
        }
    }
}

/// The resolver of the CLI's models: built-ins, and FMUs isolated in
/// `capsimo fmu worker` processes unless `in_process`.
pub fn resolver(in_process: bool) -> anyhow::Result<capsimo_resolve::Resolver> {
    use anyhow::Context;
    if in_process {
        return Ok(capsimo_resolve::Resolver::in_process());
    }
    let program = std::env::current_exe().context("cannot find the capsimo executable for the FMU workers")?;
    Ok(capsimo_resolve::Resolver::isolated(
        program,
        vec!["fmu".into(), "worker".into()],
    ))
}
