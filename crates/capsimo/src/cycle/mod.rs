//! Drive cycles r(t) = [v_r(t), α_r(t)]: bundled standard cycles, CSV import
//! with validation, and NEDC built from its regulatory definition.

use serde::{Deserialize, Serialize};

/// A drive cycle sampled at strictly increasing times. Speeds in m/s (finite,
/// ≥ 0), slopes in rad (positive uphill). Between samples the reference is
/// linear in time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveCycle {
    /// Name as the user refers to it (`nedc`, `wltc3b`, or the file stem).
    pub name: String,
    /// Sample times [s], strictly increasing, starting at 0.
    pub time_s: Vec<f64>,
    /// Reference speed [m/s].
    pub speed_mps: Vec<f64>,
    /// Road slope [rad]; all zeros when the source has none.
    pub slope_rad: Vec<f64>,
}
