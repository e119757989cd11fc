//! Validation of a generated map (paper Section 3.7): run the dynamic model
//! over the cycle with one power source, replay the quasi-static model on the
//! true v_w, F_w and γ, and measure the fit of eq. 18.

use super::chain::SOC_HOLD_TAU_S;
use super::grid::MapKind;
use crate::cycle::DriveCycle;
use crate::map::QuasiStaticMap;
use crate::model::{BoundModel, Role};
use crate::quasistatic::{EmMap, FuelMap, IceMap, SocMap};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Fit of eq. 18 in percent: 100·(1 − ‖z̃ − z‖ / ‖z − z̄‖) over the whole
/// cycle (uniform sampling, so the integrals are sums), with z̃ := z̄ at a
/// sample the map cannot replay (NaN): such a sample is no better than the
/// mean, so a map that replays nothing scores 0 %, and a fit cannot be bought
/// by leaving the hard samples out. Samples where the dynamic signal itself is
/// not finite are not part of the cycle's signal. Returns NaN when fewer than
/// two samples are usable or z is constant.
pub fn fit_percent(dynamic: &[f64], quasi_static: &[f64]) -> f64 {
    let pairs = || dynamic.iter().zip(quasi_static).filter(|(a, _)| a.is_finite());
    let n = pairs().count();
    if n < 2 {
        return f64::NAN;
    }
    let mean = pairs().map(|(a, _)| a).sum::<f64>() / n as f64;
    let err: f64 = pairs()
        .map(|(a, b)| {
            let q = if b.is_finite() { *b } else { mean };
            (q - a) * (q - a)
        })
        .sum();
    let var: f64 = pairs().map(|(a, _)| (a - mean) * (a - mean)).sum();
    if var <= 0.0 {
        return f64::NAN;
    }
    100.0 * (1.0 - (err / var).sqrt())
}

/// Share of the samples [0, 1] where the map replayed a value.
pub fn coverage(quasi_static: &[f64]) -> f64 {
    if quasi_static.is_empty() {
        return 0.0;
    }
    quasi_static.iter().filter(|q| q.is_finite()).count() as f64 / quasi_static.len() as f64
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
    /// The soc level the run was held at (f_EM), or None.
    #[serde(default)]
    pub soc_hold: Option<f64>,
    /// eq. 18 fit [%] over the whole cycle, z̃ := z̄ where the map cannot replay
    /// (NaN if it could not be computed).
    pub fit_percent: f64,
    /// Share of cycle samples the map could replay [0, 1].
    pub coverage: f64,
    /// Samples where F_w lay beyond the map's force limits and was clamped to them
    /// (the brakes or a transient overshoot took the rest, eq. 4).
    pub clamped_samples: usize,
    pub trace: ValidationTrace,
}

/// Run the dynamic model over `cycle` with only the source of `map` enabled
/// (the model's own gear choice, brakes available), stepping as
/// [`crate::sim::run_cycle`] does (reference at the end of each step), and
/// replay the quasi-static map on the recorded γ, v_w, F_w (and soc).
///
/// For f_EM, soc is held at `soc_hold` by the disturbance ν (eq. 11, as
/// during generation): an electric-only NEDC would otherwise drain the battery
/// far below the mapped soc levels. The compared d soc/dt is the model's own,
/// without ν. `drain` (f_aux) is replayed where the machine gives no force and
/// f_EM has no value, as the optimizer does. The f_aux map itself is not
/// validated on a cycle (it is an error to ask).
pub fn validate_map(
    m: &mut BoundModel,
    map: &QuasiStaticMap,
    kind: MapKind,
    cycle: &DriveCycle,
    dt_s: f64,
    soc_hold: Option<f64>,
    drain: Option<&QuasiStaticMap>,
) -> Result<Validation> {
    // The replay goes through the same quasi-static model the optimizer uses.
    let model = match kind {
        MapKind::Ice => Replay::Ice(IceMap::new(map)?),
        MapKind::Em => Replay::Em(EmMap::with_drain(map, drain)?),
        MapKind::Aux => {
            return Err(Error::Unsupported {
                what: "the no-traction drain f_aux".into(),
                message: "is not validated on a cycle".into(),
            })
        }
    };
    let hold_applied = soc_hold.filter(|_| m.has(Role::Soc) && m.has(Role::SocDot) && m.has(Role::SocDisturbance));
    let run = run_single_source(m, kind, cycle, dt_s, soc_hold)?;
    let n = run.time_s.len();
    let output = map.map.outputs().first().map(|o| o.name.clone()).unwrap_or_default();
    let mut clamped = 0;
    let mut quasi_static = Vec::with_capacity(n);
    for i in 0..n {
        // A car at rest may read a hair below 0 m/s; the map starts at 0.
        // soc held at a level is replayed at the level: the hold keeps the model's soc within
        // ~1e-4 of it, and at a window edge the small excursions would leave the map.
        let soc = hold_applied.unwrap_or(run.soc[i]);
        let (g, v, f) = (run.gear[i], run.v_w_mps[i].max(0.0), run.f_w_n[i]);
        let gear = if g >= 0.0 { g as u32 } else { u32::MAX };
        // Quasi-static replay (eq. 4, 6): the source takes F_w within its limits,
        // the brakes (or the transient) the rest.
        let mut f_src = f;
        if let Some((lo, hi)) = model.limits(gear, v, soc) {
            if f < lo || f > hi {
                clamped += 1;
                f_src = f.clamp(lo, hi);
            }
        }
        quasi_static.push(model.value(gear, v, f_src, soc));
    }
    let trace = ValidationTrace {
        map: kind,
        output: output.clone(),
        time_s: run.time_s,
        v_w_mps: run.v_w_mps,
        f_w_n: run.f_w_n,
        gear: run.gear,
        soc: run.soc,
        dynamic: run.y,
        quasi_static,
    };
    Ok(Validation {
        map: kind,
        output,
        soc_hold: hold_applied,
        fit_percent: fit_percent(&trace.dynamic, &trace.quasi_static),
        coverage: coverage(&trace.quasi_static),
        clamped_samples: clamped,
        trace,
    })
}

impl Validation {
    /// A name for files and figures: the map, with the soc it was held at
    /// (`f_ice`, `f_em-soc0.40`).
    pub fn label(&self) -> String {
        match self.soc_hold {
            Some(s) => format!("{}-soc{s:.2}", self.map.name()),
            None => self.map.name().to_string(),
        }
    }
}

/// The quasi-static model of one map, as the optimizer sees it.
enum Replay<'a> {
    Ice(IceMap<'a>),
    Em(EmMap<'a>),
}

impl Replay<'_> {
    fn limits(&self, gear: u32, v_mps: f64, soc: f64) -> Option<(f64, f64)> {
        match self {
            Replay::Ice(m) => m.ice_force_limits_n(gear, v_mps),
            Replay::Em(m) => m.em_force_limits_n(gear, v_mps, soc),
        }
    }
    /// ṁ_f [kg/s] or d soc/dt [1/s] with the source giving `f_n`.
    fn value(&self, gear: u32, v_mps: f64, f_n: f64, soc: f64) -> f64 {
        match self {
            Replay::Ice(m) => m.fuel_kg_s(gear, v_mps, f_n),
            Replay::Em(m) => m.soc_dot_per_s(gear, v_mps, f_n, soc),
        }
    }
}

/// The recorded signals of a single-source run.
struct Run {
    time_s: Vec<f64>,
    v_w_mps: Vec<f64>,
    f_w_n: Vec<f64>,
    gear: Vec<f64>,
    soc: Vec<f64>,
    y: Vec<f64>,
}

fn run_single_source(
    m: &mut BoundModel,
    kind: MapKind,
    cycle: &DriveCycle,
    dt_s: f64,
    soc_hold: Option<f64>,
) -> Result<Run> {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return Err(Error::config(
            "simplify settings",
            "simplify.comm_step_s",
            format!("{dt_s} must be > 0"),
        ));
    }
    let (ice, em) = match kind {
        MapKind::Ice | MapKind::Aux => (1.0, 0.0),
        MapKind::Em => (0.0, 1.0),
    };
    m.reset()?;
    m.set(Role::GearRequest, 0.0)?;
    m.set_if_bound(Role::IceEnable, ice)?; // required for f_EM, absent in a conventional car
    m.set_if_bound(Role::EmEnable, em)?;
    m.set(Role::BrakeEnable, 1.0)?;
    m.set(Role::WheelLoadForce, 0.0)?;
    m.set_if_bound(Role::SocDisturbance, 0.0)?;
    let hold = soc_hold.filter(|_| m.has(Role::Soc) && m.has(Role::SocDot) && m.has(Role::SocDisturbance));
    let t0 = cycle.time_s.first().copied().unwrap_or(0.0);
    let n = (cycle.duration_s() / dt_s - 1e-9).ceil().max(0.0) as usize;
    let mut r = Run {
        time_s: Vec::with_capacity(n),
        v_w_mps: Vec::with_capacity(n),
        f_w_n: Vec::with_capacity(n),
        gear: Vec::with_capacity(n),
        soc: Vec::with_capacity(n),
        y: Vec::with_capacity(n),
    };
    for k in 1..=n {
        let t = (k as f64 * dt_s).min(cycle.duration_s());
        let h = t - r.time_s.last().copied().unwrap_or(0.0);
        m.set(Role::SpeedRef, cycle.speed_at(t0 + t))?;
        m.set_if_bound(Role::SlopeRef, cycle.slope_at(t0 + t))?;
        if let Some(level) = hold {
            let (soc, soc_dot) = (m.get(Role::Soc)?, m.get(Role::SocDot)?);
            m.set(Role::SocDisturbance, -soc_dot + (level - soc) / SOC_HOLD_TAU_S)?;
        }
        m.step(h)?;
        r.time_s.push(t);
        r.v_w_mps.push(m.get(Role::WheelSpeed)?);
        r.f_w_n.push(m.get(Role::WheelForce)?);
        r.gear.push(m.get(Role::Gear)?.round());
        r.soc.push(if m.has(Role::Soc) { m.get(Role::Soc)? } else { f64::NAN });
        r.y.push(match kind {
            MapKind::Ice => m.get(Role::FuelFlow)?,
            MapKind::Em | MapKind::Aux => m.get(Role::SocDot)?,
        });
    }
    Ok(r)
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
        // A sample the map cannot replay counts as the mean (z̃ := z̄), not as left out:
        // a map that replays nothing scores 0 %, one that replays part of the cycle
        // exactly scores less than 100 %.
        let nothing = vec![f64::NAN; z.len()];
        assert!(fit_percent(&z, &nothing).abs() < 1e-9);
        let mut q = z.clone();
        q[3] = f64::NAN;
        let f = fit_percent(&z, &q);
        let expect = 100.0 * (1.0 - ((z[3] - mean).powi(2) / z.iter().map(|a| (a - mean).powi(2)).sum::<f64>()).sqrt());
        assert!((f - expect).abs() < 1e-9 && f < 100.0, "{f} vs {expect}");
        assert_eq!(coverage(&q), (z.len() - 1) as f64 / z.len() as f64);
        assert_eq!(coverage(&nothing), 0.0);
        assert!(fit_percent(&[1.0, 1.0], &[1.0, 1.0]).is_nan());
    }
}
