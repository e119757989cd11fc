//! The gearbox (any number of gears) with its losses and shift schedule, and the final
//! drive. Losses are a torque at the final-drive output, `L = c0(γ, ω_out) + c1(γ, ω_out)·|T_out|`,
//! from one of three models:
//!
//! * `map`: an efficiency map over (gear, output speed, output torque), fitted per gear and
//!   speed (the bundled NREL ADVISOR map of the Saturn 5-speed);
//! * `mesh_drag`: the default for any number of gears: a constant mesh efficiency η and a
//!   drag at the gearbox input (reflected through the overall ratio) plus one at the output,
//!   rising with output speed as `1 − exp(−ω_out/ω_d)`. The default numbers are a
//!   least-squares fit of this form to the ADVISOR Saturn map over all five gears (η = 0.974,
//!   input drag 1.13 N·m, output drag 3.1 N·m, ω_d = 36 rad/s; efficiency RMS error 1.0 % at
//!   T_out ≥ 50 N·m), the only measured transmission data bundled;
//! * `constant`: FASTSim's constant driveline efficiency (`c0 = 0`).
//!
//! The vehicle takes the loss from the torque the gearbox is driven with (`L = c0 + c1·|i·T_in|`,
//! output `i·T_in − L`), so for the last two models `c1 = 1 − η`: driven, the output is exactly
//! η·i·T_in, as in FASTSim. (The map's coefficients are fitted on the output torque; at its
//! c1 ≈ 0.025 the two readings differ by 0.06 %.)

use crate::check::Check;
use crate::tables::{Uniform1, UniformPair};
use crate::Error;
use serde::{Deserialize, Serialize};

/// rad/s per rpm.
const RPM: f64 = std::f64::consts::PI / 30.0;

/// Which loss model the gearbox has (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GearboxEfficiency {
    /// An efficiency map (`efficiency_csv`, default the bundled Saturn 5-speed map).
    Map,
    /// Constant mesh efficiency plus a speed-dependent drag.
    #[default]
    MeshDrag,
    /// One constant efficiency (FASTSim's driveline efficiency).
    Constant,
}

/// Gearbox parameters, shift schedule included.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GearboxParams {
    /// Gear ratios, input over output, 1st first, strictly decreasing.
    pub ratios: Vec<f64>,
    /// Loss model.
    pub efficiency: GearboxEfficiency,
    /// User gearbox efficiency CSV (gear, output speed, output torque) for `map`;
    /// `None` = the bundled 5-speed map.
    #[serde(default)]
    pub efficiency_csv: Option<String>,
    /// Mesh efficiency of gearbox and final drive together (`mesh_drag`) [1].
    #[serde(default = "default_mesh")]
    pub mesh_efficiency: f64,
    /// Drag torque at the gearbox input at full speed-dependence (`mesh_drag`) [N·m].
    #[serde(default = "default_input_drag")]
    pub input_drag_nm: f64,
    /// Drag torque at the final-drive output at full speed-dependence (`mesh_drag`) [N·m].
    #[serde(default = "default_output_drag")]
    pub output_drag_nm: f64,
    /// Output speed at which the drag reaches 1 − 1/e of its full value (`mesh_drag`) [rad/s].
    #[serde(default = "default_drag_speed")]
    pub drag_speed_rad_s: f64,
    /// Efficiency of gearbox and final drive (`constant`) [1].
    #[serde(default = "default_constant")]
    pub constant_efficiency: f64,
    /// Gearbox input shaft inertia [kg·m²] (clutch disc or turbine side, input shaft).
    pub input_inertia_kg_m2: f64,
    /// Upshift input-shaft speed at zero and full accelerator [rpm]. The schedule's
    /// "accelerator" is the driver's power demand over the engine's rated power
    /// (gear-independent, so an upshift does not call for the downshift back). With the
    /// input speed tied to the vehicle speed in each gear, this is a vehicle speed/load
    /// schedule.
    pub upshift_rpm: [f64; 2],
    /// Downshift input-shaft speed at zero and full accelerator [rpm] (same accelerator).
    pub downshift_rpm: [f64; 2],
    /// Minimum time between shifts [s].
    pub min_shift_interval_s: f64,
}

fn default_mesh() -> f64 {
    0.974
}
fn default_input_drag() -> f64 {
    1.13
}
fn default_output_drag() -> f64 {
    3.1
}
fn default_drag_speed() -> f64 {
    36.0
}
fn default_constant() -> f64 {
    0.875
}

impl GearboxParams {
    /// Check the gearbox; `idle_rpm` bounds the upshift speeds from below.
    pub fn validate(&self, origin: &str, idle_rpm: f64) -> Result<(), Error> {
        let c = Check::new(origin, "gearbox");
        if self.ratios.is_empty() || self.ratios.len() > 12 {
            return Err(c.bad("ratios", "need 1 to 12 gears"));
        }
        for (k, r) in self.ratios.iter().enumerate() {
            c.open(&format!("ratios[{k}]"), *r, 0.0, 20.0)?;
        }
        if self.ratios.windows(2).any(|w| w[1] >= w[0]) {
            return Err(c.bad("ratios", "must be strictly decreasing (1st gear first)"));
        }
        match self.efficiency {
            GearboxEfficiency::Map => {
                if self.efficiency_csv.is_none() && self.ratios.len() != 5 {
                    return Err(c.bad(
                        "efficiency",
                        format!(
                            "the bundled efficiency map has 5 gears, this gearbox {}: give efficiency = \"mesh_drag\" (the default loss model), \"constant\", or your own efficiency_csv",
                            self.ratios.len()
                        ),
                    ));
                }
            }
            GearboxEfficiency::MeshDrag => {
                c.closed("mesh_efficiency", self.mesh_efficiency, 0.5, 1.0)?;
                c.from("input_drag_nm", self.input_drag_nm, 0.0, 100.0)?;
                c.from("output_drag_nm", self.output_drag_nm, 0.0, 1000.0)?;
                c.open("drag_speed_rad_s", self.drag_speed_rad_s, 0.0, 1e4)?;
            }
            GearboxEfficiency::Constant => c.closed("constant_efficiency", self.constant_efficiency, 0.3, 1.0)?,
        }
        if self.efficiency != GearboxEfficiency::Map && self.efficiency_csv.is_some() {
            return Err(c.bad("efficiency_csv", "applies to efficiency = \"map\" only"));
        }
        c.open("input_inertia_kg_m2", self.input_inertia_kg_m2, 0.0, 10.0)?;
        for k in 0..2 {
            c.open(&format!("upshift_rpm[{k}]"), self.upshift_rpm[k], idle_rpm, 10000.0)?;
            c.open(
                &format!("downshift_rpm[{k}]"),
                self.downshift_rpm[k],
                0.0,
                self.upshift_rpm[k],
            )?;
        }
        // hysteresis: after an upshift the engine must land above the downshift speed
        let worst_step = self.ratios.windows(2).map(|w| w[1] / w[0]).fold(1.0, f64::min);
        for k in 0..2 {
            if self.ratios.len() > 1 && self.upshift_rpm[k] * worst_step <= self.downshift_rpm[k] {
                return Err(c.bad(
                    &format!("downshift_rpm[{k}]"),
                    format!(
                        "no hysteresis: after an upshift at {} rpm the engine lands at {:.0} rpm, below the downshift speed",
                        self.upshift_rpm[k],
                        self.upshift_rpm[k] * worst_step
                    ),
                ));
            }
        }
        c.from("min_shift_interval_s", self.min_shift_interval_s, 0.0, 60.0)
    }
}

/// Final drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinalDriveParams {
    /// Ratio, input over output [1]. Its losses are in the gearbox loss model.
    pub ratio: f64,
}

impl FinalDriveParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        Check::new(origin, "final_drive").open("ratio", self.ratio, 0.0, 30.0)
    }
}

/// Loss coefficients per gear: c0 [N·m] and c1 [1] over output speed [rad/s].
#[derive(Debug, Clone, PartialEq)]
pub struct GearboxLosses {
    pub c0_nm: Vec<Uniform1>,
    pub c1: Vec<Uniform1>,
    /// c1 is of the driving torque (`mesh_drag`, `constant`) rather than fitted on the output.
    pub input_side: bool,
}

impl GearboxLosses {
    /// The `mesh_drag` model for overall ratios `overall` (gearbox × final drive), tabulated
    /// every 1 rad/s of output speed up to the speed where the input reaches `w_in_max`.
    pub fn mesh_drag(p: &GearboxParams, overall: &[f64], w_in_max: f64) -> Self {
        let c1v = 1.0 - p.mesh_efficiency;
        let mut c0s = Vec::new();
        let mut c1s = Vec::new();
        for &ig in overall {
            let w_top = (w_in_max / ig).max(10.0);
            let n = (w_top.ceil() as usize + 1).max(2);
            let ws: Vec<f64> = (0..n).map(|k| k as f64 * w_top / (n - 1) as f64).collect();
            let full = p.input_drag_nm * ig + p.output_drag_nm;
            let c0: Vec<f64> = ws
                .iter()
                .map(|w| full * (1.0 - (-w / p.drag_speed_rad_s).exp()))
                .collect();
            c0s.push(Uniform1::resample(&ws, &c0, n));
            c1s.push(Uniform1::resample(&[0.0, w_top], &[c1v, c1v], n));
        }
        GearboxLosses {
            c0_nm: c0s,
            c1: c1s,
            input_side: true,
        }
    }

    /// FASTSim's constant efficiency η for `n` gears.
    pub fn constant(eta: f64, n: usize) -> Self {
        let c1v = 1.0 - eta;
        let flat = |v: f64| Uniform1::resample(&[0.0, 1.0], &[v, v], 2);
        GearboxLosses {
            c0_nm: (0..n).map(|_| flat(0.0)).collect(),
            c1: (0..n).map(|_| flat(c1v)).collect(),
            input_side: true,
        }
    }
}

/// Constants of one gear, read by the derivative with one bounds check.
#[derive(Debug, Clone)]
pub struct GearK {
    /// Input speed per vehicle speed [rad/m].
    pub k: f64,
    /// Overall ratio (gearbox × final drive) and its reciprocal.
    pub ig: f64,
    pub inv_ig: f64,
    /// Effective mass with the launch device open / locked [kg], and reciprocals.
    pub m_eff: [f64; 2],
    pub inv_m_eff: [f64; 2],
    /// Loss coefficients (c0 [N·m], c1 [1]) over output speed [rad/s].
    pub loss: UniformPair,
    /// The coefficients are of the driving torque (`mesh_drag`, `constant`), not fitted on the
    /// output torque (`map`): the driver's demand inverts them exactly.
    pub input_side: bool,
}

/// The gearbox with final drive, per gear.
#[derive(Debug, Clone)]
pub struct Gearbox {
    /// Overall ratios (gearbox × final drive), 1st first.
    pub ratios: Vec<f64>,
    pub gears: Vec<GearK>,
    /// Input-side inertia that shifts with the gear: input shaft (+ turbine, + machine) [kg·m²].
    pub j_shaft: f64,
    /// Schedule thresholds [rpm] at zero and full accelerator.
    pub upshift_rpm: [f64; 2],
    pub downshift_rpm: [f64; 2],
    pub min_shift_interval_s: f64,
}

/// The gearbox's discrete state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GearboxState {
    /// Engaged gear, 1-based.
    pub gear: usize,
    /// Time of the last shift [s].
    pub t_last_shift: f64,
}

/// The loss torque at the output at output speed `w_w` [rad/s], and the input torque that
/// gives the output torque `t_out` through it.
#[derive(Debug, Clone, Copy)]
pub struct LossAt {
    /// Smooth sign of the output speed (spin losses fade to zero at standstill).
    pub sw: f64,
    pub c0: f64,
    pub c1: f64,
}

/// Output-shaft speed below which gearbox spin losses fade to zero [rad/s].
pub const W_EPS: f64 = 0.5;

impl Gearbox {
    /// Per-gear constants. `j_in` is the inertia turning with the gearbox input (shaft,
    /// machine), `j_e` the engine's (turning with it when the launch device is locked),
    /// `m_out` the vehicle mass plus the wheels' [kg].
    pub fn new(
        p: &GearboxParams,
        fd: &FinalDriveParams,
        losses: &GearboxLosses,
        r: f64,
        m_out: f64,
        j_in: f64,
        j_e: f64,
    ) -> Self {
        let ratios: Vec<f64> = p.ratios.iter().map(|g| g * fd.ratio).collect();
        let gears = ratios
            .iter()
            .enumerate()
            .map(|(g, &ig)| {
                let k = ig / r;
                let open = m_out + j_in * k * k;
                let m_eff = [open, open + j_e * k * k];
                GearK {
                    k,
                    ig,
                    inv_ig: 1.0 / ig,
                    m_eff,
                    inv_m_eff: [1.0 / m_eff[0], 1.0 / m_eff[1]],
                    loss: match (losses.c0_nm.get(g), losses.c1.get(g)) {
                        (Some(c0), Some(c1)) => UniformPair::zip(c0, c1),
                        // validated parameters and parsed tables always agree on the gear
                        // count; a missing gear reads NaN (and stops the run as a non-finite state)
                        _ => UniformPair::nan(),
                    },
                    input_side: losses.input_side,
                }
            })
            .collect();
        Gearbox {
            ratios,
            gears,
            j_shaft: j_in,
            upshift_rpm: p.upshift_rpm,
            downshift_rpm: p.downshift_rpm,
            min_shift_interval_s: p.min_shift_interval_s,
        }
    }

    pub fn n(&self) -> usize {
        self.gears.len()
    }

    /// Input speed per vehicle speed in `gear` (1-based) [rad/m].
    #[inline]
    pub fn k(&self, gear: usize) -> f64 {
        self.gears[gear - 1].k
    }

    /// Loss coefficients at output speed `w_w`.
    #[inline(always)]
    pub fn loss_at(gk: &GearK, w_w: f64) -> LossAt {
        let sw = crate::tables::fclamp(w_w * (1.0 / W_EPS), -1.0, 1.0);
        let (c0, c1) = gk.loss.eval(w_w.abs());
        LossAt { sw, c0, c1 }
    }

    /// Input torque that gives the output torque `t_out_dem` (compensating the loss). Map
    /// coefficients are fitted on the output torque and are applied to it; the others are of
    /// the driving torque `T = i·T_in`, with output `T − sw·(c0 + c1·|T|)`, and are inverted
    /// exactly.
    #[inline(always)]
    pub fn input_for(gk: &GearK, l: &LossAt, t_out_dem: f64) -> f64 {
        if gk.input_side {
            let t = t_out_dem + l.sw * l.c0;
            let s = if t < 0.0 { -1.0 } else { 1.0 };
            t / (1.0 - l.sw * s * l.c1) * gk.inv_ig
        } else {
            (t_out_dem + l.sw * (l.c0 + l.c1 * t_out_dem.abs())) * gk.inv_ig
        }
    }

    /// The shift schedule's upshift and downshift input speeds at accelerator `pedal` [rad/s].
    pub fn schedule(&self, pedal: f64) -> (f64, f64) {
        let (u, d) = (self.upshift_rpm, self.downshift_rpm);
        let up = (u[0] + pedal * (u[1] - u[0])) * RPM;
        let down = (d[0] + pedal * (d[1] - d[0])) * RPM;
        (up, down)
    }
}
