//! A hybrid's fuel figure is meaningless without its final soc: the charge
//! correction of SAE J1711 done natively (the DP solved at three final socs
//! around the target gives fuel against net battery energy; the slope is
//! checked against the DP's own marginal value of charge ∂J*/∂soc), a
//! mean-efficiency correction as the documented fallback, soc excursions out
//! of the window, and the electricity of a charge-depleting run.

use serde::{Deserialize, Serialize};

use super::{optimize_parallel, DpSetup, FinalSoc, Optimum};
use crate::quasistatic::{FuelMap, SocMap, Stage, FUEL_LHV_J_PER_KG};

/// Joules per kWh.
pub const J_PER_KWH: f64 = 3.6e6;

/// The spread of the three final socs of the regression, as a share of the
/// soc window: wide enough that the fuel differences are many DP grid steps
/// (the default grid: 40 steps of 0.0005 over ±0.02), narrow enough that the
/// fuel curve is near its tangent.
pub const REGRESSION_SPREAD_OF_WINDOW: f64 = 0.1;

/// Whether the study's soc target depletes the battery by design.
pub fn charge_depleting(setup: &DpSetup) -> bool {
    let target = setup.final_soc.target();
    target < setup.soc_initial - 1e-9
}

/// Fuel against final soc from the DP itself (the J1711 regression, in soc).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChargeRegression {
    /// The final socs solved (exact final soc), ascending.
    pub soc_final: Vec<f64>,
    /// The optimum's fuel at each [kg].
    pub fuel_kg: Vec<f64>,
    /// Least-squares slope d fuel / d soc_f [kg per unit soc].
    pub slope_kg_per_soc: f64,
    /// The slopes of the two secants (first–middle, middle–last) [kg per unit soc].
    pub secant_slopes_kg_per_soc: (f64, f64),
    /// The DP's own marginal value of charge at the target, −∂J*/∂soc_0 of the
    /// optimum (fuel saved per unit of initial charge = fuel it costs to end
    /// with one more unit) [kg per unit soc].
    pub dp_marginal_kg_per_soc: Option<f64>,
    /// |slope − DP marginal| allowed: the secants' spread (the curvature over the
    /// regression span) plus the slope's resolution, 2·slope·h/span for a soc grid step h.
    pub tolerance_kg_per_soc: f64,
    /// Whether the DP's marginal value lies within the tolerance of the slope.
    pub consistent: Option<bool>,
}

/// How fuel is corrected for the net battery energy of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum ChargeMethod {
    /// SAE J1711-style regression of the DP's own fuel against final soc.
    Regression(ChargeRegression),
    /// Fallback: the battery energy valued at the optimum's mean engine efficiency,
    /// Δfuel = E_batt / (η_ICE · LHV).
    MeanEfficiency {
        /// Mean engine efficiency of the optimum (engine work at the wheels over fuel energy).
        eta_ice: f64,
        /// Why the regression could not be made.
        regression_failed: String,
    },
    /// No correction: the reason.
    None { reason: String },
}

/// The charge correction of a study's hybrid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChargeCorrection {
    /// The soc a corrected figure is referred to: net battery energy zero.
    pub soc_reference: f64,
    /// Fuel per unit soc of net charge [kg] (None: not corrected).
    pub kg_per_soc: Option<f64>,
    pub method: ChargeMethod,
    /// Battery energy per unit soc [kWh], when known.
    pub battery_energy_kwh: Option<f64>,
}

impl ChargeCorrection {
    /// The fuel of a run ending at `soc_final` corrected to net battery energy
    /// zero [kg]: fuel − (d fuel/d soc)·(soc_final − soc_reference).
    pub fn corrected_kg(&self, fuel_kg: f64, soc_final: f64) -> Option<f64> {
        let b = self.kg_per_soc?;
        let c = fuel_kg - b * (soc_final - self.soc_reference);
        c.is_finite().then_some(c)
    }

    /// The span of final socs the regression solved, when the correction is a regression: a
    /// run ending outside it is corrected by extrapolating the slope beyond where it was measured.
    pub fn regression_span(&self) -> Option<(f64, f64)> {
        match &self.method {
            ChargeMethod::Regression(r) => {
                let lo = r.soc_final.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = r.soc_final.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (lo <= hi).then_some((lo, hi))
            }
            _ => None,
        }
    }

    /// Net battery energy a run put in (> 0) or took out (< 0) [kWh], when the pack energy is known.
    pub fn net_battery_kwh(&self, soc_final: f64) -> Option<f64> {
        self.battery_energy_kwh.map(|e| e * (soc_final - self.soc_reference))
    }
}

/// The three final socs of the regression: the target and one spread either
/// side, shifted inside the window when the target lies near an edge.
pub fn regression_socs(setup: &DpSetup, target: f64) -> Vec<f64> {
    let d = REGRESSION_SPREAD_OF_WINDOW * (setup.soc_max - setup.soc_min);
    let mid = target.clamp(setup.soc_min + d, setup.soc_max - d);
    vec![mid - d, mid, mid + d]
}

/// Least-squares slope of y against x.
fn ls_slope(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    sxy / sxx
}

/// Mean engine efficiency of a run: engine work at the wheels over fuel energy.
pub fn mean_engine_efficiency(stages: &[Stage], run: &crate::quasistatic::Run) -> Option<f64> {
    let work: f64 = stages
        .iter()
        .zip(&run.split)
        .map(|(s, sp)| sp.f_ice_n.max(0.0) * s.v_mps * s.dt_s)
        .sum();
    let fuel_j = run.fuel_kg * FUEL_LHV_J_PER_KG;
    (fuel_j > 0.0 && work > 0.0).then(|| work / fuel_j)
}

/// The charge correction of the study's hybrid: the regression of the DP's own
/// fuel against three final socs around `optimum`'s (exact final soc, the
/// study's grids), checked against the optimum's ∂J*/∂soc_0; where that cannot
/// be made, the mean-efficiency fallback (needs the pack energy); for a
/// charge-depleting study none (its fuel and electricity are reported apart).
pub fn charge_correction(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    setup: &DpSetup,
    optimum: &Optimum,
    battery_energy_kwh: Option<f64>,
) -> ChargeCorrection {
    let soc_reference = setup.soc_initial;
    if charge_depleting(setup) {
        return ChargeCorrection {
            soc_reference,
            kg_per_soc: None,
            method: ChargeMethod::None {
                reason: "charge-depleting by design (soc_final < soc_initial): fuel and electricity are reported \
                         separately, not corrected"
                    .to_string(),
            },
            battery_energy_kwh,
        };
    }
    let target = setup.final_soc.target();
    let socs = regression_socs(setup, target);
    let mut fuel_kg = Vec::with_capacity(3);
    let mut failed = None;
    for &soc_f in &socs {
        // the optimum itself, when it is the exact solve at this final soc
        if let FinalSoc::Exact { soc_f: own } = setup.final_soc {
            if own == soc_f {
                fuel_kg.push(optimum.run.fuel_kg);
                continue;
            }
        }
        let s = DpSetup {
            final_soc: FinalSoc::Exact { soc_f },
            ..*setup
        };
        match optimize_parallel(stages, fuel, em, &s) {
            Ok(o) => fuel_kg.push(o.run.fuel_kg),
            Err(e) => {
                failed = Some(format!("the DP at final soc {soc_f:.4} could not be solved: {e}"));
                break;
            }
        }
    }
    if let Some(why) = failed {
        return fallback(stages, optimum, soc_reference, battery_energy_kwh, why);
    }
    let slope = ls_slope(&socs, &fuel_kg);
    let s1 = (fuel_kg[1] - fuel_kg[0]) / (socs[1] - socs[0]);
    let s2 = (fuel_kg[2] - fuel_kg[1]) / (socs[2] - socs[1]);
    let span = socs[2] - socs[0];
    let h = (setup.soc_max - setup.soc_min) / (setup.soc_points - 1) as f64;
    // Each fuel value is resolved to about one soc grid step's worth of fuel (b·h), so the
    // slope over the span to about 2·b·h/span; the curvature adds the secants' spread.
    let tol = (s2 - s1).abs() + 2.0 * slope.abs() * h / span;
    let dp = optimum.dj_dsoc0_kg.map(|d| -d);
    ChargeCorrection {
        soc_reference,
        kg_per_soc: slope.is_finite().then_some(slope),
        method: ChargeMethod::Regression(ChargeRegression {
            soc_final: socs,
            fuel_kg,
            slope_kg_per_soc: slope,
            secant_slopes_kg_per_soc: (s1, s2),
            dp_marginal_kg_per_soc: dp,
            tolerance_kg_per_soc: tol,
            consistent: dp.map(|d| (d - slope).abs() <= tol),
        }),
        battery_energy_kwh,
    }
}

fn fallback(
    stages: &[Stage],
    optimum: &Optimum,
    soc_reference: f64,
    battery_energy_kwh: Option<f64>,
    why: String,
) -> ChargeCorrection {
    let eta = mean_engine_efficiency(stages, &optimum.run);
    match (eta, battery_energy_kwh) {
        (Some(eta), Some(e)) => ChargeCorrection {
            soc_reference,
            kg_per_soc: Some(e * J_PER_KWH / (eta * FUEL_LHV_J_PER_KG)),
            method: ChargeMethod::MeanEfficiency {
                eta_ice: eta,
                regression_failed: why,
            },
            battery_energy_kwh,
        },
        (None, _) => ChargeCorrection {
            soc_reference,
            kg_per_soc: None,
            method: ChargeMethod::None {
                reason: format!("{why}; and the optimum burns no fuel, so no mean engine efficiency is known"),
            },
            battery_energy_kwh,
        },
        (Some(_), None) => ChargeCorrection {
            soc_reference,
            kg_per_soc: None,
            method: ChargeMethod::None {
                reason: format!(
                    "{why}; the mean-efficiency fallback needs the pack energy (optimize.battery_energy_kwh)"
                ),
            },
            battery_energy_kwh,
        },
    }
}

/// How far a soc trace left the window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SocExcursion {
    pub soc_min: f64,
    pub t_min_s: f64,
    pub soc_max: f64,
    pub t_max_s: f64,
    /// Time spent below the window's lower edge and above its upper edge [s].
    pub below_s: f64,
    pub above_s: f64,
}

impl SocExcursion {
    /// Whether the trace left the window (by more than round-off).
    pub fn outside(&self) -> bool {
        self.below_s > 0.0 || self.above_s > 0.0
    }
}

/// Extremes of a soc trace and the time it spent outside [lo, hi]
/// (a sample more than 1e-9 beyond an edge counts, for its share of time).
pub fn soc_excursion(time_s: &[f64], soc: &[f64], lo: f64, hi: f64) -> SocExcursion {
    let mut e = SocExcursion {
        soc_min: f64::INFINITY,
        t_min_s: f64::NAN,
        soc_max: f64::NEG_INFINITY,
        t_max_s: f64::NAN,
        below_s: 0.0,
        above_s: 0.0,
    };
    let n = time_s.len().min(soc.len());
    for i in 0..n {
        let (t, x) = (time_s[i], soc[i]);
        if x < e.soc_min {
            e.soc_min = x;
            e.t_min_s = t;
        }
        if x > e.soc_max {
            e.soc_max = x;
            e.t_max_s = t;
        }
        // each sample stands for half the interval to either neighbour
        let left = if i > 0 { 0.5 * (t - time_s[i - 1]) } else { 0.0 };
        let right = if i + 1 < n { 0.5 * (time_s[i + 1] - t) } else { 0.0 };
        if x < lo - 1e-9 {
            e.below_s += left + right;
        }
        if x > hi + 1e-9 {
            e.above_s += left + right;
        }
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quasistatic::analytic::{LosslessBattery, QuadraticFuel};

    fn stages(f: &[f64]) -> Vec<Stage> {
        f.iter()
            .enumerate()
            .map(|(k, &f)| Stage {
                t_s: k as f64,
                dt_s: 1.0,
                v_mps: 10.0,
                f_w_n: f,
                gear: 1,
            })
            .collect()
    }

    fn setup(soc_f: f64) -> DpSetup {
        DpSetup {
            soc_initial: 0.5,
            soc_min: 0.4,
            soc_max: 0.6,
            soc_points: 401,
            control_points: 201,
            final_soc: FinalSoc::Exact { soc_f },
            electric_driving: true,
        }
    }

    /// Convex fuel, lossless battery: every final soc costs fuel at the same
    /// marginal rate (the derivative of the fuel at the mean power), so the
    /// regression slope, both secants and the DP's ∂J*/∂soc agree, and a run
    /// corrected to net energy zero reads the charge-sustaining optimum.
    #[test]
    fn regression_slope_matches_the_dp_marginal_value_of_charge() {
        let fuel = QuadraticFuel {
            a_kg_per_j: 7e-8,
            b_kg_s_per_w2: 7e-12,
            f_max_n: 3000.0,
            idle_kg_s: 0.0,
        };
        let em = LosslessBattery {
            energy_j: 2e6,
            f_max_n: 1500.0,
        };
        let f: Vec<f64> = (0..40).map(|k| if k % 2 == 0 { 400.0 } else { 1600.0 }).collect();
        let st = stages(&f);
        let o = optimize_parallel(&st, &fuel, &em, &setup(0.5)).unwrap();
        let c = charge_correction(&st, &fuel, &em, &setup(0.5), &o, Some(0.555));
        let ChargeMethod::Regression(r) = &c.method else {
            panic!("{:?}", c.method)
        };
        // analytic: d fuel/d soc_f = E · (a + 2 b P_mean) with P_mean = 10 kW
        let want = 2e6 * (7e-8 + 2.0 * 7e-12 * 10_000.0);
        assert!((r.slope_kg_per_soc - want).abs() < 0.01 * want, "{r:?} vs {want}");
        assert_eq!(r.consistent, Some(true), "{r:?}");
        // a run 0.02 above the reference is charged the fuel of that charge back
        let corr = c.corrected_kg(o.run.fuel_kg + 0.02 * want, 0.52).unwrap();
        assert!(
            (corr - o.run.fuel_kg).abs() < 0.01 * 0.02 * want,
            "{corr} vs {}",
            o.run.fuel_kg
        );
        assert!((c.net_battery_kwh(0.45).unwrap() + 0.05 * 0.555).abs() < 1e-12);
        // the span the slope was measured over: the three final socs around the target
        let (lo, hi) = c.regression_span().unwrap();
        assert!(lo < 0.5 && 0.5 < hi && (hi - lo - 0.04).abs() < 1e-12, "{lo} {hi}");
        // a charge-depleting study is not corrected
        let cd = charge_correction(&st, &fuel, &em, &setup(0.45), &o, None);
        assert!(cd.kg_per_soc.is_none() && matches!(cd.method, ChargeMethod::None { .. }));
    }

    #[test]
    fn excursions_are_timed() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        let soc = [0.5, 0.39, 0.38, 0.45, 0.61];
        let e = soc_excursion(&t, &soc, 0.4, 0.6);
        assert_eq!((e.soc_min, e.t_min_s, e.soc_max, e.t_max_s), (0.38, 2.0, 0.61, 4.0));
        assert_eq!((e.below_s, e.above_s), (2.0, 0.5));
        assert!(e.outside());
        assert!(!soc_excursion(&t, &[0.5; 5], 0.4, 0.6).outside());
    }
}
