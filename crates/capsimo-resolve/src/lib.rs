//! The model resolver of capsimo's front ends (the CLI, the Python package):
//! a study's `model = "builtin:NAME"` becomes a built-in vehicle of
//! capsimo-vehicles (with the configuration's vehicle file over its
//! defaults), `model = "path.fmu"` an FMU of capsimo-fmi bound through the
//! configuration's signal map, else through the FMU's own spec (FMUs exported
//! by capsimo name their variables after the roles). It implements
//! [`capsimo::pipeline::ModelResolver`], so that `capsimo` itself never
//! depends on either crate.
#![forbid(unsafe_code)]

use std::path::{Path, PathBuf};

use capsimo::model::{InterfaceSpec, ModelFactory, Role};
use capsimo::pipeline::{ModelRef, ModelResolver};
use capsimo::Error;
use capsimo_fmi::import::signals_of;
use capsimo_fmi::worker::{WorkerCommand, WorkerFactory};
use capsimo_fmi::{read_description, Fmu, FmuFactory, InstanceOptions, ModelDescription};
use capsimo_vehicles::{VehicleFactory, VehicleParams};

/// How FMU models are run.
#[derive(Debug, Clone)]
pub enum FmuRun {
    /// Every instance in its own worker process, started by `command` with the
    /// FMU path appended (the CLI: `capsimo fmu worker`), so that an FMU that
    /// crashes fails the call with an error instead of taking the caller
    /// down; finished chains stay in the journal. Map generation runs its
    /// settle loop inside the worker (one message per grid point), which
    /// costs little over an in-process run (benches/simplify_isolation.rs in
    /// capsimo-fmu).
    Isolated(WorkerCommand),
    /// The FMU's library loaded into the caller.
    InProcess,
}

/// Resolves built-in vehicles and FMUs.
#[derive(Debug, Clone)]
pub struct Resolver {
    pub fmu: FmuRun,
}

impl Resolver {
    /// FMUs isolated in worker processes started by `program args… FMU`.
    pub fn isolated(program: PathBuf, args: Vec<String>) -> Self {
        Resolver {
            fmu: FmuRun::Isolated(WorkerCommand { program, args }),
        }
    }

    /// FMUs loaded into this process.
    pub fn in_process() -> Self {
        Resolver { fmu: FmuRun::InProcess }
    }
}

fn resolve_err(r: &ModelRef, message: impl std::fmt::Display) -> Error {
    Error::Resolve {
        reference: r.model.clone(),
        message: message.to_string(),
    }
}

impl ModelResolver for Resolver {
    fn resolve(&self, r: &ModelRef) -> capsimo::Result<Box<dyn ModelFactory>> {
        if let Some(name) = r.model.strip_prefix("builtin:") {
            let params = match &r.vehicle {
                Some(path) => {
                    let text = capsimo::io::read_text(path, "vehicle file")?;
                    let base = VehicleParams::defaults_for(name)
                        .ok_or_else(|| resolve_err(r, format!("unknown built-in model '{}'", r.model)))?;
                    Some(VehicleParams::from_toml_over(
                        &text,
                        &path.display().to_string(),
                        &base,
                    )?)
                }
                None => None,
            };
            return Ok(Box::new(VehicleFactory::new(name, params.as_ref())?));
        }
        if r.model.to_ascii_lowercase().ends_with(".fmu") {
            return self.fmu_factory(r, &r.path).map_err(|e| match e {
                e @ Error::Resolve { .. } => e,
                other => other.context(format!("model '{}'", r.model)),
            });
        }
        Err(resolve_err(
            r,
            format!(
                "neither builtin:NAME ({}) nor a path to an .fmu",
                capsimo_vehicles::builtin_names().join(", ")
            ),
        ))
    }
}

impl Resolver {
    fn fmu_factory(&self, r: &ModelRef, path: &Path) -> capsimo::Result<Box<dyn ModelFactory>> {
        let fmi = |e: capsimo_fmi::FmiError| resolve_err(r, e);
        if r.vehicle.is_some() {
            return Err(resolve_err(
                r,
                "'vehicle' is a parameter file for built-in models; an FMU carries its own parameters",
            ));
        }
        let map_spec = match &r.signal_map {
            Some(map) => {
                let text = capsimo::io::read_text(map, "signal map")?;
                Some(InterfaceSpec::from_toml(&text, &map.display().to_string())?)
            }
            None => None,
        };
        let no_spec = || {
            resolve_err(
                r,
                format!(
                    "{} was not exported by capsimo, so its variables are not named after the roles: \
                     give configuration '{}' a signal_map (a TOML file with a [roles] table)",
                    path.display(),
                    r.configuration
                ),
            )
        };
        match &self.fmu {
            FmuRun::Isolated(command) => {
                let md = read_description(path).map_err(fmi)?;
                let spec = match map_spec {
                    Some(s) => s,
                    None => capsimo_default_spec(&md).ok_or_else(no_spec)?,
                };
                // No start values: map generation runs the FMU as it comes, like the
                // built-in model; a cycle run's soc_initial is set after its reset
                // (the importer re-initializes an FMU for a fixed parameter set there).
                Ok(Box::new(
                    WorkerFactory::new(path, command.clone(), Vec::new(), spec).map_err(fmi)?,
                ))
            }
            FmuRun::InProcess => {
                let fmu = Fmu::open(path).map_err(fmi)?;
                let spec = match map_spec {
                    Some(s) => s,
                    None => fmu.default_spec().ok_or_else(no_spec)?,
                };
                Ok(Box::new(
                    FmuFactory::new(fmu, InstanceOptions::default(), spec).map_err(fmi)?,
                ))
            }
        }
    }
}

/// The spec `Fmu::default_spec` gives, from the description alone, so that
/// isolated runs never load the FMU's library into the caller itself.
fn capsimo_default_spec(md: &ModelDescription) -> Option<InterfaceSpec> {
    if !md.generation_tool.starts_with("capsimo") {
        return None;
    }
    let (signals, _) = signals_of(md);
    let roles: Vec<Role> = Role::ALL
        .iter()
        .copied()
        .filter(|r| signals.iter().any(|s| s.name == r.key() && r.accepts(s.causality)))
        .collect();
    Some(InterfaceSpec::identity(&roles))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn model_ref(model: &str) -> ModelRef {
        ModelRef {
            configuration: "c".into(),
            model: model.into(),
            path: PathBuf::from(model),
            vehicle: None,
            signal_map: None,
        }
    }

    #[test]
    fn a_builtin_resolves_with_its_identity() {
        let f = Resolver::in_process().resolve(&model_ref("builtin:parallel")).unwrap();
        assert!(f.identity().name.contains("parallel"), "{}", f.identity().name);
        assert!(f.create().is_ok());
    }

    #[test]
    fn an_unknown_reference_is_named() {
        let e = Resolver::in_process()
            .resolve(&model_ref("builtin:tram"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("tram"), "{e}");
        let e = Resolver::in_process().resolve(&model_ref("model.zip")).err().unwrap();
        assert!(matches!(e.root(), Error::Resolve { .. }), "{e}");
        assert!(
            e.to_string().contains("model.zip") && e.to_string().contains(".fmu"),
            "{e}"
        );
    }

    #[test]
    fn a_missing_fmu_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("absent.fmu");
        let mut r = model_ref("absent.fmu");
        r.path = p;
        let e = Resolver::in_process().resolve(&r).err().unwrap().to_string();
        assert!(e.contains("absent.fmu"), "{e}");
    }
}
