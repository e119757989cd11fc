//! The driver: a speed controller with feedforward (the reference's acceleration and the
//! road load at the reference speed) and PI feedback, per unit mass; anti-windup while the
//! powertrain or the brakes are saturated or the car is stopping.

use super::body::{Body, V_EPS};
use crate::check::Check;
use crate::tables::fmin;
use crate::Error;
use serde::{Deserialize, Serialize};

/// Driver (speed controller) gains, per unit mass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverParams {
    /// Proportional gain [N/(m/s) per kg] = [1/s].
    pub kp_per_s: f64,
    /// Integral gain [N/m per kg] = [1/s²].
    pub ki_per_s2: f64,
    /// Bound on the feedforward reference acceleration [m/s²].
    pub max_ff_accel_mps2: f64,
}

impl DriverParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        let c = Check::new(origin, "driver");
        c.open("kp_per_s", self.kp_per_s, 0.0, 100.0)?;
        c.from("ki_per_s2", self.ki_per_s2, 0.0, 100.0)?;
        c.open("max_ff_accel_mps2", self.max_ff_accel_mps2, 0.0, 20.0)
    }
}

/// The driver's continuous state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriverState {
    /// Integral of the speed error times k_i·m [N].
    pub integral_n: f64,
}

/// What the driver asks for at one instant.
#[derive(Debug, Clone, Copy)]
pub struct Demand {
    /// Speed error v_r − v [m/s].
    pub error_mps: f64,
    /// The reference is (about) standstill.
    pub stopping: bool,
    /// Demanded wheel force [N].
    pub force_n: f64,
}

/// The driver with its gains per unit mass multiplied out.
#[derive(Debug, Clone)]
pub struct Driver {
    /// k_p·m [N·s/m] and k_i·m [N/m].
    pub kp_m: f64,
    pub ki_m: f64,
    pub max_ff_accel_mps2: f64,
    /// Standstill holding brake force 0.3·m·g [N].
    pub f_hold: f64,
}

impl Driver {
    pub fn new(p: &DriverParams, body: &Body) -> Self {
        let m = body.mass_kg;
        Driver {
            kp_m: p.kp_per_s * m,
            ki_m: p.ki_per_s2 * m,
            max_ff_accel_mps2: p.max_ff_accel_mps2,
            f_hold: 0.3 * m * super::body::G,
        }
    }

    /// The driver's road-load estimate at the reference speed `vr` [N] (inputs only, so it is
    /// formed once per communication step).
    pub fn road_load_estimate(p: &super::body::BodyParams, m: f64, vr: f64, sin_a: f64, cos_a: f64) -> f64 {
        0.5 * p.air_density_kg_m3 * p.cd * p.frontal_area_m2 * vr * vr.abs()
            + p.crr * m * super::body::G * cos_a * (vr / V_EPS).clamp(-1.0, 1.0)
            + m * super::body::G * sin_a
    }

    /// The feedforward acceleration of a reference step from `v_prev` to `v` over `dt` [m/s²].
    pub fn feedforward(&self, v: f64, v_prev: f64, dt: f64) -> f64 {
        let ff = self.max_ff_accel_mps2;
        ((v - v_prev) / dt).clamp(-ff, ff)
    }

    /// The demanded wheel force at speed `v` with reference `vr`, effective mass `m_eff`,
    /// feedforward acceleration `a_ff` and road-load estimate `f_est`.
    #[inline(always)]
    pub fn demand(&self, s: &DriverState, v: f64, vr: f64, m_eff: f64, a_ff: f64, f_est: f64) -> Demand {
        let e = vr - v;
        let stopping = vr < 0.05;
        let mut f_dem = m_eff * a_ff + f_est + self.kp_m * e + s.integral_n;
        if stopping && v.abs() < 0.5 {
            f_dem = fmin(f_dem, 0.0);
        }
        Demand {
            error_mps: e,
            stopping,
            force_n: f_dem,
        }
    }

    /// The integral's derivative [N/s], held while saturated (`windup`).
    #[inline(always)]
    pub fn integral_rate(&self, d: &Demand, windup: bool) -> f64 {
        if windup {
            0.0
        } else {
            self.ki_m * d.error_mps
        }
    }
}
