//! The electric machine with its inverter (parallel HEV, on the gearbox input): loss-power
//! map and motoring/generating torque limits.

use crate::check::Check;
use crate::tables::{MachineTables, UniformPair};
use crate::Error;
use serde::{Deserialize, Serialize};

/// Electric machine parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MachineParams {
    pub efficiency_csv: Option<String>,
    pub torque_limits_csv: Option<String>,
    /// Scale on torque and losses [1] (> 0).
    pub torque_scale: f64,
    pub inertia_kg_m2: f64,
}

impl MachineParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        let c = Check::new(origin, "machine");
        c.open("torque_scale", self.torque_scale, 0.0, 100.0)?;
        c.open("inertia_kg_m2", self.inertia_kg_m2, 0.0, 10.0)
    }
}

/// The machine, ready for the hot loop.
#[derive(Debug, Clone)]
pub struct Machine {
    pub tables: MachineTables,
    /// Motoring and generating torque limits together [N·m] over |ω|.
    pub lim: UniformPair,
    pub inertia_kg_m2: f64,
}

impl Machine {
    pub fn new(tables: MachineTables, p: &MachineParams) -> Self {
        Machine {
            lim: UniformPair::zip(&tables.max_torque_nm, &tables.min_torque_nm),
            tables,
            inertia_kg_m2: p.inertia_kg_m2,
        }
    }

    /// Electrical power [W] for torque `tm` at speed `w` (mechanical power plus losses).
    #[inline]
    pub fn power(&self, tm: f64, w: f64) -> f64 {
        let s = if w < 0.0 { -1.0 } else { 1.0 };
        tm * w + self.tables.loss_w.eval(w.abs(), tm * s)
    }

    /// Torque limits (lowest, highest) [N·m] at speed `w_in`, signed for the direction of
    /// rotation; zero when disabled or beyond the top speed.
    #[inline(always)]
    pub fn limits(&self, w_in: f64, enabled: bool) -> (f64, f64) {
        let (mut tm_lo, mut tm_hi) = (0.0, 0.0);
        if enabled {
            let wa = w_in.abs();
            (tm_hi, tm_lo) = self.lim.eval(wa);
            if wa > self.tables.speed_max_rad_s {
                tm_hi = 0.0;
                tm_lo = 0.0;
            }
            if w_in < 0.0 {
                std::mem::swap(&mut tm_lo, &mut tm_hi);
                tm_lo = -tm_lo.abs();
                tm_hi = tm_hi.abs();
            }
        }
        (tm_lo, tm_hi)
    }
}
