//! Built-in dynamic vehicle models (`builtin:conventional`, `builtin:parallel`).
//! They implement `capsimo::model::DynamicModel`; nothing in `capsimo` knows their insides.
//!
//! Component data (engine, gearbox, machine, battery) come from NREL ADVISOR and
//! are bundled in `data/` (see `data/SOURCES.md`); they are parsed once, when a
//! model is built.
#![forbid(unsafe_code)]

pub mod params;
pub mod tables;
mod vehicle;

pub use params::VehicleParams;
pub use vehicle::{Vehicle, MODEL_VERSION};

use capsimo::model::{DynamicModel, InterfaceSpec, ModelError, ModelFactory, ModelIdentity, ModelResult};
use sha2::{Digest, Sha256};
use tables::{CellTables, Csv, EngineTables, GearboxTables, MachineTables};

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
            other => capsimo::Error::Other(other.to_string()),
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

const ENGINE_MAP: &str = include_str!("../data/engine_SI95_saturn19_fuel_map.csv");
const ENGINE_LIM: &str = include_str!("../data/engine_SI95_saturn19_torque_limits.csv");
const GEARBOX: &str = include_str!("../data/gearbox_5spd_saturn_eff_map.csv");
const MOTOR_MAP: &str = include_str!("../data/motor_PM49_honda_eff_map.csv");
const MOTOR_LIM: &str = include_str!("../data/motor_PM49_honda_torque_limits.csv");
const CELL: &str = include_str!("../data/battery_LI7_saft6Ah_cell_ocv_rint.csv");
/// Gear ratio table; the defaults in [`VehicleParams`] are its Saturn rows (checked in tests).
pub const GEAR_RATIOS_CSV: &str = include_str!("../data/transmission_gear_ratios.csv");

/// Names of the built-in models (without the `builtin:` prefix).
pub fn builtin_names() -> &'static [&'static str] {
    &["conventional", "parallel"]
}

fn load(path: &Option<String>, bundled: &'static str, bundled_name: &str) -> Result<(String, String), Error> {
    match path {
        None => Ok((bundled.to_string(), format!("bundled {bundled_name}"))),
        Some(p) => std::fs::read_to_string(p)
            .map(|t| (t, p.clone()))
            .map_err(|source| Error::Io {
                file: p.clone(),
                source,
            }),
    }
}

/// Build a built-in model. `name` is `conventional` or `parallel` (a `builtin:` prefix is
/// accepted); `params` overrides the defaults ([`VehicleParams::defaults_for`]) and must be
/// of the same kind (machine/battery present exactly for `parallel`).
pub fn builtin(name: &str, params: Option<&VehicleParams>) -> Result<Box<dyn DynamicModel>, Error> {
    Ok(Box::new(build(name, params)?))
}

/// Like [`builtin`], returning the concrete type.
pub fn build(name: &str, params: Option<&VehicleParams>) -> Result<Vehicle, Error> {
    let short = name.strip_prefix("builtin:").unwrap_or(name);
    let defaults = VehicleParams::defaults_for(short).ok_or_else(|| Error::UnknownModel(name.to_string()))?;
    let p = params.cloned().unwrap_or(defaults);
    let origin = format!("builtin:{short} parameters");
    p.validate(&origin)?;
    let hev = short == "parallel";
    if hev != p.machine.is_some() {
        return Err(Error::Param {
            file: origin,
            field: "machine".into(),
            message: if hev {
                "the parallel HEV needs [machine], [battery] and [hev]".into()
            } else {
                "the conventional car has no [machine], [battery] or [hev]".into()
            },
        });
    }
    let mut hasher = Sha256::new();
    hasher.update(MODEL_VERSION.as_bytes());
    hasher.update(short.as_bytes());
    hasher.update(toml::to_string(&p).unwrap_or_default().as_bytes());

    let (fm, fm_o) = load(&p.engine.fuel_map_csv, ENGINE_MAP, "engine_SI95_saturn19_fuel_map.csv")?;
    let (fl, fl_o) = load(
        &p.engine.torque_limits_csv,
        ENGINE_LIM,
        "engine_SI95_saturn19_torque_limits.csv",
    )?;
    let (gb, gb_o) = load(&p.driveline.efficiency_csv, GEARBOX, "gearbox_5spd_saturn_eff_map.csv")?;
    for t in [&fm, &fl, &gb] {
        hasher.update(t.as_bytes());
    }
    let eng = EngineTables::parse(
        &Csv::parse(&fm, &fm_o)?,
        &Csv::parse(&fl, &fl_o)?,
        p.engine.torque_scale,
    )?;
    let gbt = GearboxTables::parse(&Csv::parse(&gb, &gb_o)?, p.driveline.gear_ratios.len())?;
    let electric = match (&p.machine, &p.battery) {
        (Some(m), Some(b)) => {
            let (mm, mm_o) = load(&m.efficiency_csv, MOTOR_MAP, "motor_PM49_honda_eff_map.csv")?;
            let (ml, ml_o) = load(&m.torque_limits_csv, MOTOR_LIM, "motor_PM49_honda_torque_limits.csv")?;
            let (bc, bc_o) = load(&b.cell_csv, CELL, "battery_LI7_saft6Ah_cell_ocv_rint.csv")?;
            for t in [&mm, &ml, &bc] {
                hasher.update(t.as_bytes());
            }
            let mc = MachineTables::parse(&Csv::parse(&mm, &mm_o)?, &Csv::parse(&ml, &ml_o)?, m.torque_scale)?;
            let cell = CellTables::parse(&Csv::parse(&bc, &bc_o)?, b.temperature_c)?;
            Some((mc, cell))
        }
        _ => None,
    };
    let fingerprint: String = hasher.finalize().iter().map(|b| format!("{b:02x}")).collect();
    Ok(Vehicle::new(
        &format!("builtin:{short}"),
        fingerprint,
        p,
        eng,
        gbt,
        electric,
    ))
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
