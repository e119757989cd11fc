//! Before a command works: the library's up-front estimate of the study
//! (printed, and refused when it exceeds the memory limit), and the locked,
//! staged output folder whose files replace the previous run's when the
//! command has written them all.

use std::path::Path;

use anyhow::Context;
use capsimo::estimate::{measure_model_rate, ConfigPlan, Plan, Source, StudyEstimate};
use capsimo::io::OutputDir;
use capsimo::model::{check_soc_window, BoundModel, ModelFactory, Powertrain};
use capsimo::study::{Configuration, Study};

/// What the estimate needs of a configuration with a model: its gears, its
/// measured speed and the workers map generation will use.
pub fn model_plan(study: &Study, c: &Configuration, factory: &dyn ModelFactory) -> anyhow::Result<ConfigPlan> {
    if c.powertrain != Powertrain::Conventional {
        // The study's soc window against the pack's, before any map is made.
        let model = factory
            .create()
            .map_err(|e| anyhow::anyhow!("configuration '{}': {}", c.name, e.0))?;
        let bound = BoundModel::new(model, &factory.spec())?;
        check_soc_window(
            &bound,
            (study.optimize.soc_min, study.optimize.soc_max),
            &study.simplify.soc_levels,
            &study.origin,
        )
        .with_context(|| format!("configuration '{}'", c.name))?;
    }
    let gears = capsimo::simplify::model_gears(factory, &study.simplify)
        .with_context(|| format!("configuration '{}': finding its gears", c.name))?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let want = if study.simplify.threads == 0 {
        cores
    } else {
        study.simplify.threads
    };
    let workers = want.clamp(1, factory.max_instances().max(1));
    let model_rate = measure_model_rate(factory, study.simplify.comm_step_s, workers)
        .with_context(|| format!("configuration '{}': timing the model", c.name))?;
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

/// Prints the estimate of the study to stderr and refuses it when it exceeds the limit.
pub fn estimate(
    study: &Study,
    cycle_duration_s: f64,
    configurations: Vec<ConfigPlan>,
    convergence: bool,
) -> anyhow::Result<StudyEstimate> {
    let plan = Plan {
        study,
        cycle_duration_s,
        configurations,
        convergence,
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let e = StudyEstimate::new(&plan);
    eprintln!("{e}");
    e.check(&study.origin)?;
    Ok(e)
}

/// The configuration of maps and a trace from files, for the estimate.
pub fn files_plan(name: &str, powertrain: capsimo::model::Powertrain, trace_s: f64, points: usize) -> ConfigPlan {
    ConfigPlan {
        name: name.to_string(),
        powertrain,
        source: Source::Files {
            trace_duration_s: trace_s,
            map_points: points,
        },
    }
}

/// Locks `root` for this run and opens its staging folder.
pub fn open_out(root: &Path) -> anyhow::Result<OutputDir> {
    Ok(OutputDir::open(root)?)
}

/// Moves the run's files into place and says what was replaced.
pub fn commit(out: OutputDir) -> anyhow::Result<()> {
    let root = out.root().to_path_buf();
    let r = out.commit()?;
    if !r.removed.is_empty() {
        eprintln!(
            "{}: {} file(s) of the previous run that this run did not write were removed",
            root.display(),
            r.removed.len()
        );
    }
    let foreign: Vec<String> = r
        .foreign
        .iter()
        .filter(|p| p.as_os_str() != "cache")
        .map(|p| p.display().to_string())
        .collect();
    if !foreign.is_empty() {
        eprintln!(
            "{}: left alone (not written by a capsimo run): {}",
            root.display(),
            foreign.join(", ")
        );
    }
    Ok(())
}
