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

fn builtin(name: &str, _vehicle_toml: Option<&str>, origin: &str) -> Result<Box<dyn DynamicModel>> {
    Err(FmiError::Input {
        origin: origin.to_string(),
        message: format!(
            "built-in vehicle '{name}' is not available in this build (capsimo-vehicles has no models yet)"
        ),
    })
}
