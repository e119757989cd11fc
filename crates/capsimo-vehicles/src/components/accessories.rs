//! Accessories: a constant power drawn from the engine shaft (conventional car) or from the
//! battery (HEV).

use crate::check::Check;
use crate::Error;
use serde::{Deserialize, Serialize};

/// Accessory load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccessoriesParams {
    /// Power [W]: on the engine shaft (conventional) or the battery (HEV).
    pub power_w: f64,
}

impl AccessoriesParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        Check::new(origin, "accessories").from("power_w", self.power_w, 0.0, 1e5)
    }
}
