//! The battery pack of identical cells (parallel HEV): open-circuit voltage and internal
//! resistance by soc, current and voltage limits, coulombic efficiency.

use crate::check::Check;
use crate::tables::{fmax, fmin, CellTables};
use crate::Error;
use serde::{Deserialize, Serialize};

/// Battery pack parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatteryParams {
    pub cell_csv: Option<String>,
    /// Temperature whose rows are used [°C] (must be in the file).
    pub temperature_c: f64,
    pub cells_series: u32,
    pub cells_parallel: u32,
    /// Cell current limit, both directions [A].
    pub cell_current_max_a: f64,
    pub cell_voltage_min_v: f64,
    pub cell_voltage_max_v: f64,
    pub soc_min: f64,
    pub soc_max: f64,
    pub soc_initial: f64,
}

impl BatteryParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        let c = Check::new(origin, "battery");
        c.open("temperature_c", self.temperature_c, -50.0, 100.0)?;
        if self.cells_series == 0 || self.cells_series > 1000 {
            return Err(c.bad("cells_series", "must be in 1..=1000"));
        }
        if self.cells_parallel == 0 || self.cells_parallel > 100 {
            return Err(c.bad("cells_parallel", "must be in 1..=100"));
        }
        c.open("cell_current_max_a", self.cell_current_max_a, 0.0, 1e4)?;
        c.open("cell_voltage_min_v", self.cell_voltage_min_v, 0.0, 10.0)?;
        c.open(
            "cell_voltage_max_v",
            self.cell_voltage_max_v,
            self.cell_voltage_min_v,
            10.0,
        )?;
        c.open("soc_min", self.soc_min, 0.0, 1.0)?;
        c.open("soc_max", self.soc_max, 0.0, 1.0)?;
        if self.soc_min >= self.soc_max {
            return Err(c.bad(
                "soc_min",
                format!(
                    "soc window inverted: soc_min {} ≥ soc_max {}",
                    self.soc_min, self.soc_max
                ),
            ));
        }
        c.closed("soc_initial", self.soc_initial, 0.0, 1.0)
    }
}

/// The pack at one soc: open-circuit voltage [V], discharge and charge resistance [Ω], and
/// the power limits at the terminals [W] (discharge ≥ 0, charge ≤ 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pack {
    pub voc: f64,
    pub r_dis: f64,
    pub r_chg: f64,
    pub p_max: f64,
    pub p_min: f64,
}

impl Pack {
    /// The pack before the first step (no power either way).
    pub const IDLE: Pack = Pack {
        voc: 0.0,
        r_dis: 1.0,
        r_chg: 1.0,
        p_max: 0.0,
        p_min: 0.0,
    };
}

/// The pack, ready for the hot loop.
#[derive(Debug, Clone)]
pub struct Battery {
    pub cell: CellTables,
    pub n_s: f64,
    pub i_max: f64,
    pub soc_min: f64,
    pub soc_max: f64,
    pub inv_q_as: f64,
    /// n_s/n_p (cell to pack resistance), n_s·v_cell_min and n_s·v_cell_max [V].
    pub r_scale: f64,
    pub v_pack_min: f64,
    pub v_pack_max: f64,
}

impl Battery {
    pub fn new(cell: CellTables, b: &BatteryParams) -> Self {
        Battery {
            inv_q_as: 1.0 / (cell.capacity_ah * 3600.0 * b.cells_parallel as f64),
            r_scale: b.cells_series as f64 / b.cells_parallel as f64,
            v_pack_min: b.cells_series as f64 * b.cell_voltage_min_v,
            v_pack_max: b.cells_series as f64 * b.cell_voltage_max_v,
            cell,
            n_s: b.cells_series as f64,
            i_max: b.cell_current_max_a * b.cells_parallel as f64,
            soc_min: b.soc_min,
            soc_max: b.soc_max,
        }
    }

    /// The pack at `soc`.
    #[inline]
    pub fn pack(&self, soc: f64) -> Pack {
        let s = soc.clamp(0.0, 1.0);
        let loc = self.cell.ocv_v.locate(s);
        let voc = self.n_s * self.cell.ocv_v.at(loc);
        let rd = self.r_scale * self.cell.r_dis_ohm.at(loc);
        let rc = self.r_scale * self.cell.r_chg_ohm.at(loc);
        let i_dis = fmin(self.i_max, fmax(voc - self.v_pack_min, 0.0) / rd);
        let p_max = fmin(voc * i_dis - rd * i_dis * i_dis, 0.999 * voc * voc / (4.0 * rd));
        let i_chg = fmin(self.i_max, fmax(self.v_pack_max - voc, 0.0) / rc);
        let p_min = -(voc * i_chg + rc * i_chg * i_chg);
        Pack {
            voc,
            r_dis: rd,
            r_chg: rc,
            p_max,
            p_min,
        }
    }
}
