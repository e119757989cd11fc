//! The launch clutch of a manual gearbox (and the P2 HEV's clutch between engine and
//! machine): torque capacity, slip dynamics while engaging, and the driver's engagement time.

use crate::check::Check;
use crate::Error;
use serde::{Deserialize, Serialize};

/// Clutch slip at which the commanded clutch torque is fully transmitted [rad/s].
pub const SLIP_FULL: f64 = 30.0;

/// Launch clutch parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClutchParams {
    /// Torque capacity [N·m].
    pub max_torque_nm: f64,
    /// Clutch torque per slip speed while engaging [N·m/(rad/s)].
    pub slip_gain_nm_s: f64,
    /// Engine speed held while launching at full accelerator, above idle [rpm].
    pub launch_rpm_above_idle: f64,
    /// Time within which the driver has the clutch fully in once it can lock (gearbox input
    /// at or above 0.9·idle) [s]; the clutch then clamps and the remaining slip closes.
    pub engage_s: f64,
}

impl ClutchParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        let c = Check::new(origin, "clutch");
        c.open("max_torque_nm", self.max_torque_nm, 0.0, 1e4)?;
        c.open("slip_gain_nm_s", self.slip_gain_nm_s, 0.0, 1e3)?;
        c.open("launch_rpm_above_idle", self.launch_rpm_above_idle, 0.0, 5000.0)?;
        c.open("engage_s", self.engage_s, 0.0, 10.0)
    }
}

/// Whether the launch device (clutch, or torque converter with its lock-up clutch) couples
/// engine and gearbox.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CouplingMode {
    /// Clutch open (a torque converter is never open).
    Open,
    /// Clutch slipping, or the converter transmitting hydrodynamically.
    Slip,
    /// Clutch or lock-up clutch locked.
    Locked,
}

/// The launch device's discrete state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CouplingState {
    pub mode: CouplingMode,
    /// Slip at the last event, to detect a sign change [rad/s].
    pub last_slip: f64,
    /// When the slipping clutch could first have locked in this episode (engine running,
    /// gearbox input at or above 0.9·idle) [s]; `None` while it cannot.
    pub lockable_since: Option<f64>,
}
