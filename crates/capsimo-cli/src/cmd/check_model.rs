//! `capsimo check-model`: which of the paper's requirements 1–6 a model meets
//! (through its interface spec), before any long run.

use anyhow::{bail, Context, Result};
use capsimo::model::{check_requirements, InterfaceSpec, Powertrain};
use std::path::PathBuf;

/// Arguments of `capsimo check-model`.
#[derive(clap::Args)]
pub struct Args {
    /// The model: `builtin:conventional` or `builtin:parallel`.
    pub model: String,
    /// Interface spec (TOML, `[roles]` table) binding roles to the model's signals;
    /// default: the model's own spec.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Powertrain kind to check for; default: from the built-in model's name.
    #[arg(long, value_parser = ["conventional", "parallel", "combined"])]
    pub powertrain: Option<String>,
    /// Vehicle file (TOML) for a built-in model.
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let loaded = super::simulate::load_model(&args.model, args.vehicle.as_deref(), None, None)?;
    let spec = match &args.map {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            InterfaceSpec::from_toml(&text, &p.display().to_string())?
        }
        None => loaded.spec.clone(),
    };
    let pt = match args.powertrain.as_deref() {
        Some("conventional") => Powertrain::Conventional,
        Some("parallel") => Powertrain::Parallel,
        Some("combined") => Powertrain::Combined,
        Some(other) => bail!("unknown powertrain '{other}'"),
        None => match args.model.as_str() {
            "builtin:conventional" => Powertrain::Conventional,
            "builtin:parallel" => Powertrain::Parallel,
            _ => Powertrain::Parallel,
        },
    };
    let name = loaded.model.identity().name;
    let report = check_requirements(pt, &name, loaded.model.signals(), &spec);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("model {name}, checked as a {pt:?} powertrain");
        for r in &report.requirements {
            let status = if r.met {
                "met".to_string()
            } else {
                let missing: Vec<&str> = r.missing.iter().map(|m| m.key()).collect();
                format!(
                    "{}missing roles: {}",
                    if r.optional { "(optional) " } else { "NOT MET, " },
                    missing.join(", ")
                )
            };
            println!("  {}. {:<90} {status}", r.number, r.title);
        }
        for e in &report.binding_errors {
            println!("  binding error: {e}");
        }
    }
    if !report.ok {
        let failed: Vec<String> = report
            .requirements
            .iter()
            .filter(|r| !r.met && !r.optional)
            .map(|r| r.number.to_string())
            .collect();
        bail!(
            "model '{name}' does not meet requirement(s) {} for a {pt:?} powertrain{}",
            if failed.is_empty() {
                "-".to_string()
            } else {
                failed.join(", ")
            },
            if report.binding_errors.is_empty() {
                ""
            } else {
                " (and has binding errors)"
            }
        );
    }
    Ok(())
}
