//! Built-in dynamic vehicle models (`builtin:conventional`, `builtin:parallel`, and the
//! cars a vehicle file describes on top of them), composed of per-component modules.
//! They implement `capsimo::model::DynamicModel`; nothing in `capsimo` knows their insides.
//!
//! Component data (engine, gearbox, machine, battery, torque converter) come from NREL
//! ADVISOR, the 1-D engine curve from FASTSim; they are bundled in `data/` (see
//! `data/SOURCES.md`) and parsed once, when a model is built.
#![forbid(unsafe_code)]

mod build;
mod check;
pub mod components;
pub mod params;
pub mod tables;
mod vehicle;

pub use build::{build, builtin, components_of, ComponentInfo};
pub use params::VehicleParams;
pub use vehicle::{Vehicle, MODEL_VERSION};

use capsimo::model::{DynamicModel, InterfaceSpec, ModelError, ModelFactory, ModelIdentity, ModelResult};

/// Errors of the vehicle crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A parameter is out of range or a vehicle file is malformed.
    #[error("{file}: field '{field}': {message}")]
    Param {
        file: String,
        field: String,
        message: String,
    },
    /// A component data file is malformed (`line` 1-based, 0 when not known).
    #[error("{file}:{line}: {message}")]
    Data { file: String, line: usize, message: String },
    /// A user data file could not be read.
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// No built-in model of that name.
    #[error("unknown built-in model '{0}'; known: conventional, parallel")]
    UnknownModel(String),
}

impl From<Error> for capsimo::Error {
    fn from(e: Error) -> Self {
        match e {
            Error::Param { file, field, message } => capsimo::Error::Config { file, field, message },
            Error::Data { file, line, message } => capsimo::Error::Parse {
                file: file.into(),
                line,
                message,
            },
            Error::Io { file, source } => capsimo::Error::Io {
                file: file.into(),
                source,
            },
            Error::UnknownModel(name) => capsimo::Error::Resolve {
                reference: name,
                message: "no built-in model of that name; known: conventional, parallel".into(),
            },
        }
    }
}

/// Energy accumulators [J] through which energy enters the built-in vehicles since reset:
/// fuel chemical energy and battery chemical energy (∫ OCV·I dt).
pub const ENERGY_IN_SIGNALS: [&str; 2] = ["energy_fuel", "energy_battery"];

/// Energy accumulators [J] where it goes: every loss, the road-load and external-load work, the
/// accessories, and the change of kinetic energy (rotating inertias included). The balance
/// Σ in − Σ out closes to round-off; signals a model lacks count as 0.
pub const ENERGY_OUT_SIGNALS: [&str; 13] = [
    "loss_engine",
    "loss_machine",
    "loss_battery",
    "loss_gearbox",
    "loss_clutch",
    "loss_brake",
    "work_aero",
    "work_rolling",
    "work_grade",
    "work_load",
    "energy_aux",
    "loss_starter",
    "kinetic_energy",
];

/// Gear ratio table; the defaults in [`VehicleParams`] are its Saturn rows (checked in tests).
pub const GEAR_RATIOS_CSV: &str = include_str!("../data/transmission_gear_ratios.csv");

/// Names of the built-in models (without the `builtin:` prefix).
pub fn builtin_names() -> &'static [&'static str] {
    &["conventional", "parallel"]
}

/// Makes independent instances of one built-in model (one per map-generation worker).
#[derive(Debug, Clone)]
pub struct VehicleFactory {
    prototype: Vehicle,
}

impl VehicleFactory {
    /// Parse data and validate once; [`ModelFactory::create`] then clones.
    pub fn new(name: &str, params: Option<&VehicleParams>) -> Result<Self, Error> {
        Ok(VehicleFactory {
            prototype: build(name, params)?,
        })
    }
}

impl ModelFactory for VehicleFactory {
    fn identity(&self) -> ModelIdentity {
        self.prototype.identity()
    }

    fn create(&self) -> ModelResult<Box<dyn DynamicModel>> {
        let mut m = self.prototype.clone();
        m.reset().map_err(|e| ModelError::new(e.0))?;
        Ok(Box::new(m))
    }

    fn spec(&self) -> InterfaceSpec {
        self.prototype.default_spec().unwrap_or_default()
    }
}

#[cfg(test)]
mod tests;
