//! Validation of a generated map (paper Section 3.7): run the dynamic model
//! over the cycle with one power source, replay the quasi-static model on the
//! true v_w, F_w and γ, and measure the fit of eq. 18.

use super::grid::MapKind;
use crate::cycle::DriveCycle;
use crate::map::QuasiStaticMap;
use crate::model::{BoundModel, Role};
use crate::sim::{run_cycle, CycleRunOptions};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Fit of eq. 18 in percent: 100·(1 − ‖z̃ − z‖ / ‖z − z̄‖) over the samples
/// where both signals are finite (uniform sampling, so the integrals are sums).
/// Returns NaN when fewer than two samples are usable or z is constant.
pub fn fit_percent(dynamic: &[f64], quasi_static: &[f64]) -> f64 {
    let pairs = || {
        dynamic
            .iter()
            .zip(quasi_static)
            .filter(|(a, b)| a.is_finite() && b.is_finite())
    };
    let n = pairs().count();
    if n < 2 {
        return f64::NAN;
    }
    let mean = pairs().map(|(a, _)| a).sum::<f64>() / n as f64;
    let err: f64 = pairs().map(|(a, b)| (b - a) * (b - a)).sum();
    let var: f64 = pairs().map(|(a, _)| (a - mean) * (a - mean)).sum();
    if var <= 0.0 {
        return f64::NAN;
    }
    100.0 * (1.0 - (err / var).sqrt())
}

/// The dynamic and quasi-static signals of one validation run (for Figure 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationTrace {
    pub map: MapKind,
    /// Name of the compared output (`mdot_f` or `dsoc_dt`).
    pub output: String,
    pub time_s: Vec<f64>,
    pub v_w_mps: Vec<f64>,
    pub f_w_n: Vec<f64>,
    pub gear: Vec<f64>,
    pub soc: Vec<f64>,
    pub dynamic: Vec<f64>,
    /// NaN where the replay is outside the map.
    pub quasi_static: Vec<f64>,
}

impl ValidationTrace {
    /// Long CSV, one row per sample.
    pub fn to_csv_string(&self) -> String {
        let mut s = format!(
            "time_s,v_w_mps,f_w_n,gear,soc,{o}_dynamic,{o}_quasi_static\n",
            o = self.output
        );
        for i in 0..self.time_s.len() {
            let q = self.quasi_static[i];
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{}",
                self.time_s[i],
                self.v_w_mps[i],
                self.f_w_n[i],
                self.gear[i],
                self.soc[i],
                self.dynamic[i],
                if q.is_finite() {
                    q.to_string()
                } else {
                    "NaN".to_string()
                }
            );
        }
        s
    }
}

/// Result of validating one map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    pub map: MapKind,
    pub output: String,
    /// eq. 18 fit [%] (NaN if it could not be computed).
    pub fit_percent: f64,
    /// Share of cycle samples the map could replay [0, 1].
    pub coverage: f64,
    /// Samples where F_w lay beyond the map's force limits and was clamped to them
    /// (the brakes or a transient overshoot took the rest, eq. 4).
    pub clamped_samples: usize,
    pub trace: ValidationTrace,
}

/// Run the dynamic model over `cycle` with only the source of `map` enabled
/// (the model's own gear choice, brakes available, soc free) through
/// [`run_cycle`], and replay the quasi-static map on the recorded γ, v_w, F_w (and soc).
pub fn validate_map(
    m: &mut BoundModel,
    map: &QuasiStaticMap,
    kind: MapKind,
    cycle: &DriveCycle,
    dt_s: f64,
) -> Result<Validation> {
    let (ice, em) = match kind {
        MapKind::Ice => (1.0, 0.0),
        MapKind::Em => (0.0, 1.0),
    };
    let mut overrides = vec![
        (Role::GearRequest, 0.0),
        (Role::IceEnable, ice),
        (Role::BrakeEnable, 1.0),
        (Role::WheelLoadForce, 0.0),
    ];
    for (role, value) in [(Role::EmEnable, em), (Role::SocDisturbance, 0.0)] {
        if m.has(role) {
            overrides.push((role, value));
        }
    }
    let opts = CycleRunOptions {
        comm_step_s: dt_s,
        overrides,
        ..CycleRunOptions::default()
    };
    let run = run_cycle(m, cycle, &opts)?;
    let n = run.time_s.len();
    let dynamic = match kind {
        MapKind::Ice => run.fuel_flow_kg_s.clone(),
        MapKind::Em => run.soc_dot.clone().ok_or_else(|| Error::MissingRole {
            model: m.name().to_string(),
            role: Role::SocDot.key().to_string(),
            what: format!("{} — needed to validate the f_em map", Role::SocDot.describe()),
        })?,
    };
    let soc = run.soc.clone().unwrap_or_else(|| vec![f64::NAN; n]);
    let output = map.map.outputs().first().map(|o| o.name.clone()).unwrap_or_default();
    let dims = map.map.grid().ndim();
    let mut clamped = 0;
    let mut quasi_static = Vec::with_capacity(n);
    for i in 0..n {
        let (g, v, f) = (run.gear[i].round(), run.v_w_mps[i], run.f_w_n[i]);
        // Quasi-static replay (eq. 4, 6): the source takes F_w within its limits,
        // the brakes (or the transient) the rest.
        let mut f_src = f;
        if let Some((lo, hi)) = map.limits.as_ref().and_then(|l| l.limits_at_conservative(&[g, v])) {
            if f < lo || f > hi {
                clamped += 1;
                f_src = f.clamp(lo, hi);
            }
        }
        let x = [g, v, f_src, soc[i]];
        quasi_static.push(map.map.interp(0, &x[..dims.min(4)]).unwrap_or(f64::NAN));
    }
    let used = quasi_static.iter().filter(|q| q.is_finite()).count();
    let trace = ValidationTrace {
        map: kind,
        output: output.clone(),
        time_s: run.time_s,
        v_w_mps: run.v_w_mps,
        f_w_n: run.f_w_n,
        gear: run.gear,
        soc,
        dynamic,
        quasi_static,
    };
    Ok(Validation {
        map: kind,
        output,
        fit_percent: fit_percent(&trace.dynamic, &trace.quasi_static),
        coverage: if n > 0 { used as f64 / n as f64 } else { 0.0 },
        clamped_samples: clamped,
        trace,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_of_identical_signals_is_100_and_of_the_mean_is_0() {
        let z: Vec<f64> = (0..50).map(|i| (i as f64 * 0.3).sin()).collect();
        assert!((fit_percent(&z, &z) - 100.0).abs() < 1e-12);
        let mean = z.iter().sum::<f64>() / z.len() as f64;
        let flat = vec![mean; z.len()];
        assert!(fit_percent(&z, &flat).abs() < 1e-9);
        // NaN samples are left out, not counted as errors
        let mut q = z.clone();
        q[3] = f64::NAN;
        assert!((fit_percent(&z, &q) - 100.0).abs() < 1e-12);
        assert!(fit_percent(&[1.0, 1.0], &[1.0, 1.0]).is_nan());
    }
}
