//! The torque converter of an automatic gearbox, with its lock-up clutch. The hydrodynamic
//! characteristic is the NREL ADVISOR `TX_AUTO4` converter (JDM & Associates data): torque
//! ratio TR and capacity factor K = ω_pump/√T_pump over the speed ratio SR = ω_turbine/ω_pump.
//!
//! * Drive (SR ≤ 1): T_pump = C(SR)·ω_pump² with C = 1/K², T_turbine = TR(SR)·T_pump.
//!   ADVISOR's last point (SR = 1, finite K) stands in for K → ∞; here C(1) = 0 (a fluid
//!   coupling transmits nothing at zero slip), linear from the SR = 0.95 point.
//! * Coast (SR > 1, turbine faster): no coast data exist for this converter (the data set
//!   says so); it is taken as the drive characteristic run backwards, as a fluid coupling:
//!   the turbine drives the pump with T = C(1/SR)·ω_turbine², TR = 1.
//! * Lock-up: the lock-up clutch closes from `lockup_min_gear` at or above `lockup_min_rpm`
//!   of turbine speed once the slip is small, opens for a shift, below 0.9 × that speed and
//!   at full accelerator (for the converter's torque multiplication).

use crate::check::Check;
use crate::tables::{fclamp, Csv, Uniform1};
use crate::Error;
use serde::{Deserialize, Serialize};

/// Torque converter parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorqueConverterParams {
    /// Characteristic CSV (columns as the bundled ADVISOR file); `None` = bundled.
    #[serde(default)]
    pub characteristic_csv: Option<String>,
    /// Impeller (pump) inertia, turning with the engine [kg·m²] (ADVISOR TX_AUTO4: 0.109).
    #[serde(default = "default_impeller")]
    pub impeller_inertia_kg_m2: f64,
    /// Turbine inertia, turning with the gearbox input [kg·m²] (ADVISOR TX_AUTO4: 0.056).
    #[serde(default = "default_turbine")]
    pub turbine_inertia_kg_m2: f64,
    /// Lowest gear in which the lock-up clutch closes.
    #[serde(default = "default_lockup_gear")]
    pub lockup_min_gear: usize,
    /// Lowest turbine speed at which it closes [rpm].
    #[serde(default = "default_lockup_rpm")]
    pub lockup_min_rpm: f64,
}

fn default_impeller() -> f64 {
    0.109
}
fn default_turbine() -> f64 {
    0.056
}
fn default_lockup_gear() -> usize {
    3
}
fn default_lockup_rpm() -> f64 {
    1200.0
}

impl Default for TorqueConverterParams {
    fn default() -> Self {
        TorqueConverterParams {
            characteristic_csv: None,
            impeller_inertia_kg_m2: default_impeller(),
            turbine_inertia_kg_m2: default_turbine(),
            lockup_min_gear: default_lockup_gear(),
            lockup_min_rpm: default_lockup_rpm(),
        }
    }
}

impl TorqueConverterParams {
    /// Check the converter for a gearbox of `n_gears`.
    pub fn validate(&self, origin: &str, n_gears: usize) -> Result<(), Error> {
        let c = Check::new(origin, "torque_converter");
        c.from("impeller_inertia_kg_m2", self.impeller_inertia_kg_m2, 0.0, 10.0)?;
        c.from("turbine_inertia_kg_m2", self.turbine_inertia_kg_m2, 0.0, 10.0)?;
        if self.lockup_min_gear == 0 || self.lockup_min_gear > n_gears {
            return Err(c.bad("lockup_min_gear", format!("must be a gear, 1..={n_gears}")));
        }
        c.open("lockup_min_rpm", self.lockup_min_rpm, 300.0, 10000.0)
    }
}

/// Samples of the characteristic over SR ∈ [0, 1].
const N_SR: usize = 201;

/// The converter, ready for the hot loop.
#[derive(Debug, Clone)]
pub struct TorqueConverter {
    /// Capacity factor C = 1/K² [N·m/(rad/s)²] over SR ∈ [0, 1].
    pub capacity: Uniform1,
    /// Torque ratio over SR ∈ [0, 1].
    pub torque_ratio: Uniform1,
    pub lockup_min_gear: usize,
    /// [rad/s]
    pub lockup_min_rad_s: f64,
}

/// Pump and turbine torque [N·m] at one operating point.
#[derive(Debug, Clone, Copy)]
pub struct ConverterTorques {
    /// Torque the converter takes from the engine (negative when it drives the engine).
    pub pump_nm: f64,
    /// Torque it gives the gearbox input.
    pub turbine_nm: f64,
    /// Torque ratio at this point (1 on the coast side).
    pub ratio: f64,
}

impl TorqueConverter {
    /// Parse the characteristic (`speed_ratio_out_over_in`, `torque_ratio_out_over_in`,
    /// `K_input_rad_s_per_sqrtNm`).
    pub fn parse(csv: &Csv, p: &TorqueConverterParams) -> Result<Self, Error> {
        let sr = csv.col("speed_ratio_out_over_in")?;
        let tr = csv.col("torque_ratio_out_over_in")?;
        let k = csv.col("K_input_rad_s_per_sqrtNm")?;
        let bad = |m: &str| Error::Data {
            file: "torque converter characteristic".into(),
            line: 0,
            message: m.to_string(),
        };
        if sr.len() < 3 || sr[0] != 0.0 || sr.windows(2).any(|w| w[1] <= w[0]) || sr[sr.len() - 1] != 1.0 {
            return Err(bad("speed_ratio_out_over_in must rise strictly from 0 to 1"));
        }
        if tr.iter().any(|t| !(*t >= 1.0 && *t < 10.0)) || k.iter().any(|k| *k <= 0.0) {
            return Err(bad("torque ratios must be in [1, 10) and K > 0"));
        }
        // C = 1/K²; the SR = 1 point's finite K stands in for K → ∞: C(1) = 0
        let mut c: Vec<f64> = k.iter().map(|k| 1.0 / (k * k)).collect();
        let last = c.len() - 1;
        c[last] = 0.0;
        Ok(TorqueConverter {
            capacity: Uniform1::resample(&sr, &c, N_SR),
            torque_ratio: Uniform1::resample(&sr, &tr, N_SR),
            lockup_min_gear: p.lockup_min_gear,
            lockup_min_rad_s: p.lockup_min_rpm * std::f64::consts::PI / 30.0,
        })
    }

    /// Torques at pump (engine) speed `wp` and turbine (gearbox input) speed `wt` [rad/s].
    #[inline(always)]
    pub fn torques(&self, wp: f64, wt: f64) -> ConverterTorques {
        let wp = wp.max(0.0);
        let wt = wt.max(0.0);
        if wt <= wp {
            let sr = if wp > 0.0 { wt / wp } else { 1.0 };
            let pump = self.capacity.eval(sr) * wp * wp;
            let ratio = self.torque_ratio.eval(sr);
            ConverterTorques {
                pump_nm: pump,
                turbine_nm: ratio * pump,
                ratio,
            }
        } else {
            let inv = fclamp(wp / wt, 0.0, 1.0);
            let t = -self.capacity.eval(inv) * wt * wt;
            ConverterTorques {
                pump_nm: t,
                turbine_nm: t,
                ratio: 1.0,
            }
        }
    }
}
