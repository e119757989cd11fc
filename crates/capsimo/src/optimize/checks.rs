//! Checks of the optimum that can fail (paper Section 3.9 says nothing about
//! checking a DP; a tool must):
//! * the DP against brute force on a short slice of the real problem: the
//!   same stages, maps and control sets, every control sequence enumerated;
//! * the model's own (rule-based) controller recomputed on the quasi-static
//!   model against the same controller in the dynamic model, stage by stage,
//!   with the difference split by whether the engine ran in either.

use capsimo_dp::{backward_1d, RegularGrid, Terminal};
use serde::{Deserialize, Serialize};

use super::{DpSetup, Kernel, Optimum, SocHeld};
use crate::quasistatic::{
    mean_linear, soc_rate_per_s, FuelMap, ParallelProblem, Run, SocMap, Stage, Trace, FUEL_DENSITY_KG_PER_L,
};
use crate::{Error, Result};

/// Stages in the brute-force slice.
pub const SLICE_STAGES: usize = 6;
/// EM forces per stage in the brute-force slice (F_EM = 0 and F_w come on top when inside).
pub const SLICE_CONTROL_POINTS: usize = 4;
/// soc grid points of the slice's DP (the finer of the two solves has 2·n − 1).
pub const SLICE_SOC_POINTS: usize = 1001;

/// The DP against brute force on a slice of the problem.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BruteForceCheck {
    /// The slice: stages `first_stage..first_stage + stages` of the study's problem.
    pub first_stage: usize,
    pub stages: usize,
    /// Controls per stage (the DP and the enumeration use the same sets).
    pub controls_per_stage: Vec<usize>,
    /// Control sequences enumerated.
    pub sequences: u64,
    /// soc at the slice's start (the optimum's there) and the window of the slice.
    pub soc_start: f64,
    pub soc_window: (f64, f64),
    /// Value of charge at the slice's end [kg per unit soc]: the terminal cost is −λ·soc_N.
    pub lambda_kg_per_soc: f64,
    /// Lowest cost over every sequence [kg].
    pub brute_cost_kg: f64,
    /// Cost of the DP's trajectory (re-evaluated exactly) with `soc_points` and with
    /// 2·soc_points − 1 grid points [kg].
    pub dp_cost_kg: f64,
    pub dp_cost_fine_kg: f64,
    pub soc_points: usize,
    /// |DP (fine) − brute| allowed: the change from the coarse to the fine grid
    /// (the fine grid's own error is smaller), and never less than 1e-9 relative.
    pub tolerance_kg: f64,
    pub passed: bool,
}

/// Total cost of a control sequence on `p` from `soc0` with terminal −λ·soc_N; None
/// when it leaves [lo, hi] or a step is infeasible.
fn sequence_cost(p: &ParallelProblem<'_>, idx: &[usize], soc0: f64, lambda: f64, lo: f64, hi: f64) -> Option<f64> {
    let mut soc = soc0;
    let mut cost = 0.0;
    for (k, &i) in idx.iter().enumerate() {
        let c = p.fuel_kg(k)[i];
        if !c.is_finite() {
            return None;
        }
        cost += c;
        soc = p.soc_next(k, soc, p.controls_n(k)[i]);
        if !(soc.is_finite() && soc >= lo - 1e-12 && soc <= hi + 1e-12) {
            return None;
        }
    }
    Some(cost - lambda * soc)
}

/// The slice: the [`SLICE_STAGES`] consecutive moving stages (gear engaged, no
/// standstill) with the most control freedom (the product of their control
/// counts `n[k]`), the most traction energy among equals; None if the cycle has none.
fn pick_slice(stages: &[Stage], n: &[usize]) -> Option<usize> {
    let w = SLICE_STAGES;
    if stages.len() < w {
        return None;
    }
    (0..=stages.len() - w)
        .filter(|&k| stages[k..k + w].iter().all(|s| !s.standstill() && s.gear > 0))
        .map(|k| {
            let freedom: u64 = n[k..k + w].iter().map(|&x| x as u64).product();
            let e: f64 = stages[k..k + w].iter().map(|s| s.f_w_n.abs() * s.v_mps * s.dt_s).sum();
            (k, freedom, e)
        })
        .fold(None, |best: Option<(usize, u64, f64)>, c| match best {
            Some(b) if (b.1, b.2) >= (c.1, c.2) => Some(b),
            _ => Some(c),
        })
        .map(|(k, _, _)| k)
}

/// The DP against brute force on a slice of `stages` (the real problem's maps and
/// stages): from the optimum's soc at the slice start, terminal cost −λ·soc_N with
/// λ the optimum's marginal value of charge, every sequence of the slice's control
/// sets enumerated. The DP is solved on two soc grids; it passes when the finer
/// one is within the coarse-to-fine change of the enumeration's minimum and never
/// below it (a DP trajectory is one of the sequences).
pub fn brute_force_slice(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    optimum: &Optimum,
    soc_window: (f64, f64),
) -> Result<BruteForceCheck> {
    let whole = ParallelProblem::new(
        stages.to_vec(),
        fuel,
        em,
        SLICE_CONTROL_POINTS,
        soc_window.0,
        soc_window.1,
    )?;
    let counts: Vec<usize> = (0..whole.len()).map(|k| whole.controls_n(k).len()).collect();
    let first = pick_slice(stages, &counts)
        .ok_or_else(|| Error::CheckNotMade(format!("no {SLICE_STAGES} consecutive moving stages to check on")))?;
    brute_force_slice_at(stages, fuel, em, optimum, soc_window, first)
}

/// As [`brute_force_slice`], on the slice starting at stage `first`.
pub fn brute_force_slice_at(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    optimum: &Optimum,
    soc_window: (f64, f64),
    first: usize,
) -> Result<BruteForceCheck> {
    if first + SLICE_STAGES > stages.len() {
        return Err(Error::CheckNotMade(format!(
            "a slice of {SLICE_STAGES} stages from stage {first} does not fit in {} stages",
            stages.len()
        )));
    }
    let slice = stages[first..first + SLICE_STAGES].to_vec();
    let soc0 = optimum.run.soc.get(first).copied().unwrap_or(f64::NAN);
    let lambda = optimum.dj_dsoc0_kg.map_or(0.0, |d| -d).max(0.0);
    // The window the slice can reach: the study's window around soc0 by the largest
    // soc change any control of each stage makes.
    let wide = ParallelProblem::new(
        slice.clone(),
        fuel,
        em,
        SLICE_CONTROL_POINTS,
        soc_window.0,
        soc_window.1,
    )?;
    let mut reach = 0.0;
    for (k, s) in slice.iter().enumerate() {
        let r = wide
            .controls_n(k)
            .iter()
            .map(|&u| (s.dt_s * soc_rate_per_s(em, s, u, soc0)).abs())
            .filter(|r| r.is_finite())
            .fold(0.0, |a: f64, r| if r > a { r } else { a });
        reach += r;
    }
    let lo = (soc0 - 1.5 * reach).max(soc_window.0);
    let hi = (soc0 + 1.5 * reach).min(soc_window.1);
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return Err(Error::CheckNotMade(
            "the slice cannot move soc: nothing to check".to_string(),
        ));
    }
    let p = ParallelProblem::new(slice, fuel, em, SLICE_CONTROL_POINTS, lo, hi)?;
    let n: Vec<usize> = (0..p.len()).map(|k| p.controls_n(k).len()).collect();
    let sequences: u64 = n.iter().map(|&x| x as u64).product();
    // enumerate every sequence (odometer order)
    let mut idx = vec![0usize; p.len()];
    let mut brute = f64::INFINITY;
    'outer: loop {
        if let Some(c) = sequence_cost(&p, &idx, soc0, lambda, lo, hi) {
            if c < brute {
                brute = c;
            }
        }
        for k in (0..idx.len()).rev() {
            idx[k] += 1;
            if idx[k] < n[k] {
                continue 'outer;
            }
            idx[k] = 0;
        }
        break;
    }
    if !brute.is_finite() {
        return Err(Error::CheckNotMade(
            "no control sequence of the slice is feasible".to_string(),
        ));
    }
    let solve = |points: usize| -> Result<f64> {
        let grid = RegularGrid::new(lo, hi, points).map_err(|e| Error::CheckNotMade(e.to_string()))?;
        let kernel = Kernel::new(&p, &grid);
        let terminal = Terminal::Values(grid.values().iter().map(|&x| -lambda * x).collect());
        let sol = backward_1d(&kernel, &grid, &terminal).map_err(|e| Error::CheckNotMade(format!("slice DP: {e}")))?;
        let traj = sol
            .forward(&kernel, soc0)
            .map_err(|e| Error::CheckNotMade(format!("slice DP forward: {e}")))?;
        sequence_cost(&p, &traj.u, soc0, lambda, lo, hi)
            .ok_or_else(|| Error::CheckNotMade("the slice DP's trajectory leaves the window".to_string()))
    };
    let dp = solve(SLICE_SOC_POINTS)?;
    let dp_fine = solve(2 * SLICE_SOC_POINTS - 1)?;
    let tol = (dp - dp_fine).abs().max(1e-9 * brute.abs());
    let passed = dp_fine >= brute - 1e-12 * brute.abs().max(1e-9) && dp_fine - brute <= tol;
    Ok(BruteForceCheck {
        first_stage: first,
        stages: p.len(),
        controls_per_stage: n,
        sequences,
        soc_start: soc0,
        soc_window: (lo, hi),
        lambda_kg_per_soc: lambda,
        brute_cost_kg: brute,
        dp_cost_kg: dp,
        dp_cost_fine_kg: dp_fine,
        soc_points: SLICE_SOC_POINTS,
        tolerance_kg: tol,
        passed,
    })
}

/// One class of stages in the rule-based comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageClass {
    /// `engine on in both`, `engine off in both`, `engine on in the dynamic model only`,
    /// `engine on in the quasi-static model only`.
    pub name: String,
    pub stages: usize,
    pub dynamic_fuel_kg: f64,
    pub quasi_static_fuel_kg: f64,
}

/// The model's own controller on both levels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RuleBasedCheck {
    /// The controller's split, recovered from the dynamic run, replayed on the quasi-static model.
    pub run: Run,
    /// The dynamic run's fuel over the same stages [kg] and its final soc.
    pub dynamic_fuel_kg: f64,
    pub dynamic_soc_final: f64,
    /// The soc window the recovery used (the study's, widened to the controller's own excursion).
    pub soc_window: (f64, f64),
    /// Stages where the dynamic engine delivered no fuel while the wheels needed
    /// traction: replayed electric (F_EM = F_w).
    pub electric_stages: usize,
    pub classes: Vec<StageClass>,
}

impl RuleBasedCheck {
    /// Dynamic fuel in l/100 km over the quasi-static run's distance.
    pub fn dynamic_l_per_100km(&self) -> f64 {
        crate::quasistatic::l_per_100km(self.dynamic_fuel_kg, self.run.distance_m)
    }
}

/// The model's own controller recomputed on the quasi-static model: its split is
/// recovered from the dynamic run — where the dynamic engine burnt no fuel while
/// the wheels needed traction the car drove electrically (F_EM = F_w, engine off:
/// the soc trace alone cannot tell a small engine share from none, and a sliver of
/// engine force costs its idle fuel); elsewhere the EM force whose f_EM rate gives
/// the recorded soc change ([`super::recover_em_policy`]) — and replayed from soc_0.
/// The fuel of every stage is compared with the dynamic run's and classed by
/// whether the engine ran in either.
pub fn rule_based_check(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    settings: &DpSetup,
    trace: &Trace,
) -> Result<RuleBasedCheck> {
    let soc = trace.soc.as_ref().ok_or_else(|| Error::TraceLacks {
        trace: trace.name.clone(),
        what: "soc".into(),
    })?;
    let flow = trace.fuel_kg_s.as_ref().ok_or_else(|| Error::TraceLacks {
        trace: trace.name.clone(),
        what: "fuel flow".into(),
    })?;
    let t = &trace.time_s;
    let at = |x: f64, y: &[f64]| super::at_time(t, y, x);
    let mut soc_at: Vec<f64> = stages.iter().map(|s| at(s.t_s, soc)).collect();
    let end = stages.last().map_or(0.0, |s| s.t_s + s.dt_s);
    soc_at.push(at(end, soc));
    let lo = soc_at.iter().copied().fold(settings.soc_min, f64::min);
    let hi = soc_at.iter().copied().fold(settings.soc_max, f64::max);
    let held = SocHeld::new(em, settings.soc_min, settings.soc_max);
    let em_held: &dyn SocMap = &held;
    let p = ParallelProblem::new(stages.to_vec(), fuel, em_held, settings.control_points, lo, hi)?;
    // The dynamic fuel of each stage, and where the engine delivered none.
    let off_below = 1e-3 * fuel.idle_fuel_kg_s().unwrap_or(1e-4);
    let dyn_kg: Vec<f64> = stages
        .iter()
        .map(|s| mean_linear(t, flow, s.t_s, s.t_s + s.dt_s) * s.dt_s)
        .collect();
    let mut fixed = vec![None; stages.len()];
    let mut electric = 0;
    for (k, s) in stages.iter().enumerate() {
        if dyn_kg[k] <= off_below * s.dt_s && s.f_w_n > 0.0 && !s.standstill() && s.gear > 0 {
            let u = p.controls_n(k);
            fixed[k] = Some(s.f_w_n.clamp(u[0], u[u.len() - 1]));
            electric += 1;
        }
    }
    let policy = super::recover_em_policy_fixed(&p, &soc_at, &fixed)?;
    let run = p.simulate(settings.soc_initial, &policy)?;
    let mut classes = vec![
        StageClass {
            name: "engine on in both".into(),
            stages: 0,
            dynamic_fuel_kg: 0.0,
            quasi_static_fuel_kg: 0.0,
        },
        StageClass {
            name: "engine off in both".into(),
            stages: 0,
            dynamic_fuel_kg: 0.0,
            quasi_static_fuel_kg: 0.0,
        },
        StageClass {
            name: "engine on in the dynamic model only (idling, dwell, cranking)".into(),
            stages: 0,
            dynamic_fuel_kg: 0.0,
            quasi_static_fuel_kg: 0.0,
        },
        StageClass {
            name: "engine on in the quasi-static model only".into(),
            stages: 0,
            dynamic_fuel_kg: 0.0,
            quasi_static_fuel_kg: 0.0,
        },
    ];
    for (k, s) in stages.iter().enumerate() {
        let d_on = dyn_kg[k] > off_below * s.dt_s;
        let q = run.fuel_kg_s[k] * s.dt_s;
        let q_on = q > 0.0;
        let c = match (d_on, q_on) {
            (true, true) => 0,
            (false, false) => 1,
            (true, false) => 2,
            (false, true) => 3,
        };
        classes[c].stages += 1;
        classes[c].dynamic_fuel_kg += dyn_kg[k];
        classes[c].quasi_static_fuel_kg += q;
    }
    Ok(RuleBasedCheck {
        dynamic_fuel_kg: dyn_kg.iter().sum(),
        dynamic_soc_final: soc_at.last().copied().unwrap_or(f64::NAN),
        run,
        soc_window: (lo, hi),
        electric_stages: electric,
        classes,
    })
}

/// Litres of a fuel mass.
pub fn litres(kg: f64) -> f64 {
    kg / FUEL_DENSITY_KG_PER_L
}
