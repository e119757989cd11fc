//! Engine starts against fuel (issue 12 item 7): the multi-state optimum of the parallel HEV
//! (paper Section 4.3, eq. 26) solved for a list of engine switching costs c1, and the
//! drivability figures of each optimum — engine starts, stops, gear shifts and the engine-on
//! intervals — so that a user sees what the paper's free switching buys and what a penalty costs.
//!
//! c1 is eq. 26's coefficient: it charges a start and a stop alike (|Δx_ICE|), in kg of fuel.
//! Every other setting (states, gears, c2, the final soc) is the study's own.

use serde::{Deserialize, Serialize};

use super::charge::ChargeCorrection;
use super::multistate::{evaluate_multi_state_with, ModalOptimum};
use crate::error::{Error, Result};
use crate::quasistatic::{l_per_100km, FuelMap, SocMap, Stage};
use crate::study::{DpState, OptimizeSettings};

/// Most c1 values one sweep may solve: each is a whole multi-state DP, and a plot of more
/// points than this shows no more than 64 do.
pub const MAX_SWEEP_POINTS: usize = 64;

/// The engine-on intervals of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EngineOnTimes {
    /// Number of maximal runs of stages with the engine on.
    pub intervals: usize,
    /// Shortest and mean run [s]; `None` when the engine never runs.
    pub min_s: Option<f64>,
    pub mean_s: Option<f64>,
    /// Total engine-on time [s].
    pub total_s: f64,
}

/// The engine-on intervals of `engine_on` (one flag per stage) over `stages` (their lengths).
/// A run cut by the end of the cycle counts with the length it has.
pub fn engine_on_times(stages: &[Stage], engine_on: &[bool]) -> Result<EngineOnTimes> {
    if stages.len() != engine_on.len() {
        return Err(Error::LengthMismatch(format!(
            "engine-on times: {} stages but {} engine states",
            stages.len(),
            engine_on.len()
        )));
    }
    let mut runs: Vec<f64> = Vec::new();
    let mut current: Option<f64> = None;
    for (s, &on) in stages.iter().zip(engine_on) {
        match (on, current.as_mut()) {
            (true, Some(t)) => *t += s.dt_s,
            (true, None) => current = Some(s.dt_s),
            (false, Some(_)) => runs.extend(current.take()),
            (false, None) => {}
        }
    }
    runs.extend(current);
    let total_s: f64 = runs.iter().sum();
    Ok(EngineOnTimes {
        intervals: runs.len(),
        min_s: runs.iter().copied().reduce(f64::min),
        mean_s: (!runs.is_empty()).then(|| total_s / runs.len() as f64),
        total_s,
    })
}

/// One point of a sweep of the start cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwitchingSweepPoint {
    /// eq. 26's c1 [kg of fuel per start and per stop].
    pub c1_kg: f64,
    /// Fuel of the plan on the maps [kg] (switching costs not included) and in l/100 km.
    pub fuel_kg: f64,
    pub l_per_100km: f64,
    pub soc_final: f64,
    /// The fuel corrected to net battery energy zero [l/100 km], when the study has a correction.
    pub corrected_l_per_100km: Option<f64>,
    /// Fuel plus the switching costs charged [kg]: what the DP minimised.
    pub criterion_kg: f64,
    pub starts: usize,
    pub stops: usize,
    pub shifts: usize,
    pub engine_on: EngineOnTimes,
    /// Notes of the optimum (e.g. an exact final soc it could not land on).
    pub notes: Vec<String>,
}

/// What is wrong with a list of c1 values, if anything.
pub fn sweep_values_problem(values: &[f64]) -> Option<String> {
    if values.is_empty() {
        return Some("give at least one c1 value [kg]".into());
    }
    if values.len() > MAX_SWEEP_POINTS {
        return Some(format!(
            "{} values: at most {MAX_SWEEP_POINTS} (each is a whole multi-state DP)",
            values.len()
        ));
    }
    values
        .iter()
        .find(|v| !(v.is_finite() && **v >= 0.0))
        .map(|v| format!("{v}: every c1 must be finite and ≥ 0 kg"))
}

/// Checks a list of c1 values as the study gives it (`field` names it in errors).
pub fn check_sweep_values(values: &[f64], field: &str) -> Result<()> {
    match sweep_values_problem(values) {
        Some(m) => Err(Error::config("study", field, m)),
        None => Ok(()),
    }
}

/// What the sweep takes from the study's evaluation besides the problem: the switching costs
/// measured through the model (for the other costs the study gives as `"measured"`), the
/// charge-correction slope that values a switch's charge, and the correction of its figures.
#[derive(Debug, Clone, Copy, Default)]
pub struct SweepInputs<'a> {
    pub measured: Option<&'a super::switching::SwitchMeasurement>,
    pub kg_per_soc: Option<f64>,
    pub correction: Option<&'a ChargeCorrection>,
}

/// The multi-state optimum for each c1 of `c1_kg`, the engine a state (added when the study's
/// `states` lack it), start and stop both charged c1, everything else as in `o`. Solved one
/// after the other (each DP is parallel inside), so the memory of one solve is what it needs.
pub fn sweep_engine_start_cost(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    o: &OptimizeSettings,
    map_gears: &[u32],
    c1_kg: &[f64],
    inputs: &SweepInputs<'_>,
) -> Result<Vec<SwitchingSweepPoint>> {
    let correction = inputs.correction;
    check_sweep_values(c1_kg, "optimize.c1_sweep_kg")?;
    let distance_m: f64 = stages.iter().map(|s| s.v_mps.max(0.0) * s.dt_s).sum();
    let mut out = Vec::with_capacity(c1_kg.len());
    for &c1 in c1_kg {
        let mut states = o.states.clone();
        if !states.contains(&DpState::Engine) {
            states.insert(1.min(states.len()), DpState::Engine);
        }
        let s = OptimizeSettings {
            states,
            c1_kg: Some(crate::study::SwitchCost::Kg(c1)),
            engine_start_kg: None,
            engine_stop_kg: None,
            ..o.clone()
        };
        let m: ModalOptimum =
            evaluate_multi_state_with(stages, fuel, em, &s, map_gears, inputs.measured, inputs.kg_per_soc)?
                .ok_or_else(|| Error::Internal("the sweep's settings lost the engine state".into()))?;
        let soc_final = m.run.soc_final();
        out.push(SwitchingSweepPoint {
            c1_kg: c1,
            fuel_kg: m.run.fuel_kg,
            l_per_100km: m.run.l_per_100km(),
            soc_final,
            corrected_l_per_100km: correction
                .and_then(|c| c.corrected_kg(m.run.fuel_kg, soc_final))
                .map(|kg| l_per_100km(kg, distance_m)),
            criterion_kg: m.criterion_kg,
            starts: m.starts,
            stops: m.stops,
            shifts: m.shifts,
            engine_on: engine_on_times(stages, &m.engine_on)?,
            notes: m.notes.clone(),
        });
    }
    Ok(out)
}

/// The sweep as CSV text (one row per c1), units in the header.
pub fn sweep_csv(points: &[SwitchingSweepPoint]) -> String {
    let mut s = String::from(
        "c1_kg,fuel_kg,fuel_l_per_100km,soc_final,corrected_l_per_100km,criterion_kg,engine_starts,\
         engine_stops,gear_shifts,engine_on_intervals,engine_on_min_s,engine_on_mean_s,engine_on_total_s\n",
    );
    let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    for p in points {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            p.c1_kg,
            p.fuel_kg,
            p.l_per_100km,
            p.soc_final,
            opt(p.corrected_l_per_100km),
            p.criterion_kg,
            p.starts,
            p.stops,
            p.shifts,
            p.engine_on.intervals,
            opt(p.engine_on.min_s),
            opt(p.engine_on.mean_s),
            p.engine_on.total_s
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stages(dts: &[f64]) -> Vec<Stage> {
        let mut t = 0.0;
        dts.iter()
            .map(|&dt| {
                let s = Stage {
                    t_s: t,
                    dt_s: dt,
                    v_mps: 10.0,
                    f_w_n: 100.0,
                    gear: 1,
                };
                t += dt;
                s
            })
            .collect()
    }

    #[test]
    fn engine_on_intervals_are_measured_from_the_stage_lengths() {
        let st = stages(&[1.0, 1.0, 2.0, 1.0, 1.0, 0.5]);
        let on = [true, true, false, true, false, true];
        let t = engine_on_times(&st, &on).unwrap();
        assert_eq!(t.intervals, 3);
        assert_eq!(t.min_s, Some(0.5)); // the run cut by the cycle's end
        assert_eq!(t.total_s, 3.5);
        assert!((t.mean_s.unwrap() - 3.5 / 3.0).abs() < 1e-15);
        let none = engine_on_times(&st, &[false; 6]).unwrap();
        assert_eq!(
            (none.intervals, none.min_s, none.mean_s, none.total_s),
            (0, None, None, 0.0)
        );
        assert!(engine_on_times(&st, &on[..5]).is_err());
    }

    /// On a lattice problem (every transition lands on a soc node, so the DP is exact) a dearer
    /// start can only cut starts and add fuel: with J(c) = f + c·n optimal at c and c' > c,
    /// (c' − c)(n' − n) ≤ 0. Free switching (c1 = 0) starts most, and a start dearer than the
    /// whole drive's fuel leaves the engine in the state that needs no switch.
    #[test]
    fn dearer_starts_cut_starts_and_cost_fuel() {
        use crate::quasistatic::analytic::{LosslessBattery, QuadraticFuel};
        use crate::study::FinalState;
        let fuel = QuadraticFuel {
            a_kg_per_j: 7.0e-8,
            b_kg_s_per_w2: 2.0e-12,
            f_max_n: 300.0,
            idle_kg_s: 1.5e-4,
        };
        let batt = LosslessBattery {
            energy_j: 1.0e6,
            f_max_n: 400.0,
        };
        // F_w multiples of 100 N at 10 m/s: 100 N of EM force moves soc by one 0.001 node.
        let f = [
            200.0, 300.0, -300.0, 200.0, 300.0, 0.0, 300.0, -300.0, 200.0, 300.0, -200.0, 300.0,
        ];
        let st: Vec<Stage> = f
            .iter()
            .enumerate()
            .map(|(k, &f_w)| Stage {
                t_s: k as f64,
                dt_s: 1.0,
                v_mps: 10.0,
                f_w_n: f_w,
                gear: 1,
            })
            .collect();
        let o = OptimizeSettings {
            states: vec![DpState::Soc, DpState::Engine],
            soc_initial: 0.5,
            soc_min: 0.49,
            soc_max: 0.51,
            soc_points: 21,
            control_points: 4,
            final_state: FinalState::Window,
            soc_final_min: Some(0.49),
            soc_final_max: Some(0.51),
            ..OptimizeSettings::default()
        };
        let c1 = [0.0, 2e-5, 1e-4, 5e-4, 1.0];
        let pts = sweep_engine_start_cost(&st, &fuel, &batt, &o, &[1], &c1, &SweepInputs::default()).unwrap();
        assert_eq!(pts.len(), c1.len());
        let switches = |p: &SwitchingSweepPoint| p.starts + p.stops;
        let counts: Vec<usize> = pts.iter().map(switches).collect();
        for w in pts.windows(2) {
            assert!(switches(&w[1]) <= switches(&w[0]), "{counts:?}");
            assert!(w[1].fuel_kg >= w[0].fuel_kg - 1e-15, "{pts:?}");
            assert!(w[1].criterion_kg >= w[0].criterion_kg - 1e-15, "{pts:?}");
        }
        // the problem has a trade-off: free switching stops the engine again, a dear start does not
        assert!(counts[0] > counts[counts.len() - 1], "{counts:?}");
        let dear = pts.last().unwrap();
        assert!(dear.starts + dear.stops <= 1, "{dear:?}");
        for p in &pts {
            let charged = p.c1_kg * (p.starts + p.stops) as f64;
            assert!(
                (p.criterion_kg - p.fuel_kg - charged).abs() <= 1e-12 * p.criterion_kg.max(1.0),
                "{p:?}"
            );
            assert!(p.engine_on.intervals <= p.starts + 1);
        }
        let csv = sweep_csv(&pts);
        assert_eq!(csv.lines().count(), c1.len() + 1);
        assert!(csv.starts_with("c1_kg,fuel_kg,"));
    }

    #[test]
    fn bad_sweep_values_name_the_field() {
        for bad in [vec![], vec![-1e-4], vec![f64::NAN], vec![0.0; MAX_SWEEP_POINTS + 1]] {
            let e = check_sweep_values(&bad, "optimize.c1_sweep_kg")
                .unwrap_err()
                .to_string();
            assert!(e.contains("optimize.c1_sweep_kg"), "{e}");
        }
        check_sweep_values(&[0.0, 1e-4], "x").unwrap();
    }
}
