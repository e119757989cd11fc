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
    // a built-in vehicle also tells which of its components provides which signal and role
    let components = loaded
        .params
        .as_ref()
        .map(|p| capsimo_vehicles::components_of(p, loaded.model.as_ref()))
        .unwrap_or_default();
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        if let (Some(obj), false) = (v.as_object_mut(), components.is_empty()) {
            let list: Vec<serde_json::Value> = components
                .iter()
                .map(|c| {
                    let signals: Vec<serde_json::Value> = c
                        .signals
                        .iter()
                        .map(|(s, r)| serde_json::json!({"signal": s, "role": r.map(|r| r.key())}))
                        .collect();
                    serde_json::json!({"component": c.component, "description": c.description, "signals": signals})
                })
                .collect();
            obj.insert("components".into(), serde_json::Value::Array(list));
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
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
        if !components.is_empty() {
            println!("components (signal [role it binds]):");
            for c in &components {
                let signals: Vec<String> = c
                    .signals
                    .iter()
                    .map(|(s, r)| match r {
                        Some(r) => format!("{s} [{}]", r.key()),
                        None => s.clone(),
                    })
                    .collect();
                println!("  {:<17} {}", c.component, c.description);
                if !signals.is_empty() {
                    println!("  {:<17} {}", "", signals.join(", "));
                }
            }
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
