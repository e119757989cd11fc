//! Which model an exported FMU holds: the model source names (`builtin:NAME`
//! for the built-in vehicles, `test:first-order` for the reference model of
//! this crate) resolved to a fresh `DynamicModel`.

use crate::testmodel::FirstOrderVehicle;
use crate::{FmiError, Result};
use capsimo::model::DynamicModel;

/// Model sources this build can export, for help texts.
pub const KNOWN_SOURCES: &[&str] = &["builtin:conventional", "builtin:parallel", "test:first-order"];

/// Make the model named by `source`; `vehicle_toml` is the text of a vehicle
/// parameter file (built-in vehicles only), `origin` names it in errors.
pub fn resolve(source: &str, vehicle_toml: Option<&str>, origin: &str) -> Result<Box<dyn DynamicModel>> {
    let unknown = || FmiError::Input {
        origin: origin.to_string(),
        message: format!("unknown model '{source}'; known: {}", KNOWN_SOURCES.join(", ")),
    };
    if let Some(name) = source.strip_prefix("builtin:") {
        return builtin(name, vehicle_toml, origin);
    }
    match source {
        "test:first-order" => {
            if vehicle_toml.is_some() {
                return Err(FmiError::Input {
                    origin: origin.to_string(),
                    message: "test:first-order takes no vehicle file".into(),
                });
            }
            Ok(Box::new(FirstOrderVehicle::new()))
        }
        _ => Err(unknown()),
    }
}

fn builtin(name: &str, vehicle_toml: Option<&str>, origin: &str) -> Result<Box<dyn DynamicModel>> {
    let input_err = |message: String| FmiError::Input {
        origin: origin.to_string(),
        message,
    };
    let defaults = capsimo_vehicles::VehicleParams::defaults_for(name).ok_or_else(|| {
        input_err(format!(
            "unknown built-in vehicle '{name}'; known: {}",
            capsimo_vehicles::builtin_names().join(", ")
        ))
    })?;
    let params = match vehicle_toml {
        None => None,
        Some(text) => {
            let p = capsimo_vehicles::VehicleParams::from_toml_over(text, origin, &defaults)
                .map_err(|e| input_err(e.to_string()))?;
            // An FMU must be self-contained: data files named by path would
            // not travel with it.
            let effective = toml::to_string(&p).map_err(|e| input_err(e.to_string()))?;
            if let Some(line) = effective.lines().find(|l| l.contains("_csv =")) {
                return Err(input_err(format!(
                    "'{}': a vehicle that reads component data from files cannot be exported yet; \
                     use the bundled data",
                    line.trim()
                )));
            }
            Some(p)
        }
    };
    capsimo_vehicles::builtin(name, params.as_ref()).map_err(|e| input_err(e.to_string()))
}
