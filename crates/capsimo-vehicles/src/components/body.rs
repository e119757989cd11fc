//! Body and road load: mass, aerodynamic drag, rolling resistance, grade and the external
//! wheel load, with a smooth sign at standstill.

use crate::check::Check;
use crate::tables::fclamp;
use crate::Error;
use serde::{Deserialize, Serialize};

/// Gravitational acceleration [m/s²].
pub const G: f64 = 9.81;
/// Speed below which rolling resistance and brakes fade linearly to zero [m/s] (a smooth
/// sign: standing still is an equilibrium and reversing is possible).
pub const V_EPS: f64 = 0.05;

/// Body and road-load parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyParams {
    /// Test mass incl. driver and cargo [kg].
    pub mass_kg: f64,
    /// Aerodynamic drag coefficient [1].
    pub cd: f64,
    pub frontal_area_m2: f64,
    /// Rolling-resistance coefficient [1].
    pub crr: f64,
    pub wheel_radius_m: f64,
    /// All wheels together [kg·m²].
    pub wheel_inertia_kg_m2: f64,
    pub air_density_kg_m3: f64,
}

impl BodyParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        let c = Check::new(origin, "body");
        c.open("mass_kg", self.mass_kg, 0.0, 1e5)?;
        c.open("cd", self.cd, 0.0, 2.0)?;
        c.open("frontal_area_m2", self.frontal_area_m2, 0.0, 20.0)?;
        c.open("crr", self.crr, 0.0, 0.1)?;
        c.open("wheel_radius_m", self.wheel_radius_m, 0.05, 2.0)?;
        c.open("wheel_inertia_kg_m2", self.wheel_inertia_kg_m2, 0.0, 1e3)?;
        c.open("air_density_kg_m3", self.air_density_kg_m3, 0.0, 5.0)
    }
}

/// The road-load forces at one instant [N], each positive against the motion.
#[derive(Debug, Clone, Copy)]
pub struct RoadLoad {
    /// Smooth sign of the speed (±1 beyond `V_EPS`).
    pub sv: f64,
    pub aero_n: f64,
    pub rolling_n: f64,
    pub grade_n: f64,
    /// Aero + rolling + grade + the external load.
    pub total_n: f64,
}

/// The body, with the parameter products the derivative needs formed once, in the order the
/// unfactored expressions multiplied them (so results are bit for bit theirs).
#[derive(Debug, Clone)]
pub struct Body {
    pub mass_kg: f64,
    /// Wheel inertia as a mass at the tyre [kg].
    pub wheel_mass_kg: f64,
    pub wheel_radius_m: f64,
    pub inv_r: f64,
    /// ½ρ·c_d·A [kg/m].
    pub c_aero: f64,
    /// c_rr·m·g [N].
    pub f_roll0: f64,
    /// m·g [N].
    pub m_g: f64,
}

impl Body {
    pub fn new(p: &BodyParams) -> Self {
        let m = p.mass_kg;
        Body {
            mass_kg: m,
            wheel_mass_kg: p.wheel_inertia_kg_m2 / (p.wheel_radius_m * p.wheel_radius_m),
            wheel_radius_m: p.wheel_radius_m,
            inv_r: 1.0 / p.wheel_radius_m,
            c_aero: 0.5 * p.air_density_kg_m3 * p.cd * p.frontal_area_m2,
            f_roll0: p.crr * m * G,
            m_g: m * G,
        }
    }

    /// Road load at speed `v` [m/s] on a slope of sine/cosine `sin_a`/`cos_a`, with the
    /// external load `f_load` [N].
    #[inline(always)]
    pub fn road_load(&self, v: f64, sin_a: f64, cos_a: f64, f_load: f64) -> RoadLoad {
        let sv = fclamp(v * (1.0 / V_EPS), -1.0, 1.0);
        let aero_n = self.c_aero * v * v.abs();
        let rolling_n = self.f_roll0 * cos_a * sv;
        let grade_n = self.m_g * sin_a;
        RoadLoad {
            sv,
            aero_n,
            rolling_n,
            grade_n,
            total_n: aero_n + rolling_n + grade_n + f_load,
        }
    }
}
