//! The parallel HEV's own power-split controller f_ctrl: electric driving at low speed and
//! power, load-point shifting toward a target soc, engine on/off with a minimum dwell, and
//! the starter.

use crate::check::Check;
use crate::Error;
use serde::{Deserialize, Serialize};

/// The HEV's own power-split controller f_ctrl.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HevControlParams {
    /// Pure electric driving allowed below this speed [km/h]...
    pub ev_max_speed_kmh: f64,
    /// ...and this wheel power [kW].
    pub ev_max_power_kw: f64,
    /// soc the load-point shift steers to [1].
    pub soc_target: f64,
    /// Extra engine power per unit soc below target [kW] (load-point shifting).
    pub charge_gain_kw: f64,
    /// Minimum engine on and off time [s].
    pub min_engine_state_s: f64,
    /// Starter torque while cranking [N·m] and its efficiency from the battery.
    pub starter_torque_nm: f64,
    pub starter_efficiency: f64,
}

impl HevControlParams {
    /// Check the controller against the pack's soc window.
    pub fn validate(&self, origin: &str, soc_min: f64, soc_max: f64) -> Result<(), Error> {
        let c = Check::new(origin, "hev");
        c.open("ev_max_speed_kmh", self.ev_max_speed_kmh, -1e-9, 300.0)?;
        c.open("ev_max_power_kw", self.ev_max_power_kw, -1e-9, 1e3)?;
        if !(self.soc_target > soc_min && self.soc_target < soc_max) {
            return Err(c.bad("soc_target", "must lie inside (battery.soc_min, battery.soc_max)"));
        }
        c.open("charge_gain_kw", self.charge_gain_kw, -1e-9, 1e4)?;
        c.open("min_engine_state_s", self.min_engine_state_s, -1e-9, 60.0)?;
        c.open("starter_torque_nm", self.starter_torque_nm, 0.0, 1e3)?;
        c.open("starter_efficiency", self.starter_efficiency, 0.0, 1.0 + 1e-12)
    }
}

/// The controller in SI units.
#[derive(Debug, Clone)]
pub struct HevControl {
    pub ev_max_v: f64,
    pub ev_max_p: f64,
    pub soc_target: f64,
    pub charge_gain_w: f64,
    pub min_state_s: f64,
    pub t_start: f64,
    pub inv_eta_start: f64,
}

impl HevControl {
    pub fn new(h: &HevControlParams) -> Self {
        HevControl {
            ev_max_v: h.ev_max_speed_kmh / 3.6,
            ev_max_p: h.ev_max_power_kw * 1e3,
            soc_target: h.soc_target,
            charge_gain_w: h.charge_gain_kw * 1e3,
            min_state_s: h.min_engine_state_s,
            t_start: h.starter_torque_nm,
            inv_eta_start: 1.0 / h.starter_efficiency,
        }
    }
}
