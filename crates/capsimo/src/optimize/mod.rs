//! The optimal power split (paper Sections 3.8–3.9): the parallel HEV's
//! minimum-fuel problem (eq. 19) posed on the quasi-static model and solved by
//! the DP engine of `capsimo-dp` (fast one-state kernel, penalty or exact
//! final soc), plus the rule-based reference, grid-convergence sweeps and the
//! conventional car's replay, all on the same stages.

pub mod c1_sweep;
pub mod charge;
pub mod checks;
pub mod multistate;
pub mod problem;
mod replay;
pub mod switching;
pub mod variants;

pub use replay::{
    replay_modal, replay_split, trace_from_run, ModalReplay, ModalReplaySettings, ReplayAcceptance, ReplayReport,
    SplitPlan, REPLAY_SOC_GAIN_N,
};

use std::sync::Mutex;
use std::time::Instant;

use capsimo_dp::{backward_1d, CostLayout, DpError, Problem1d, RegularGrid, StageTables, Terminal};
use rayon::prelude::*;

use crate::quasistatic::{
    simulate_conventional, simulate_parallel, soc_rate_per_s, stages_from_trace, FuelMap, ParallelProblem, Run,
    SocGridRates, SocMap, Stage, Trace,
};
use crate::study::{FinalState, OptimizeSettings};
use crate::{Error, Result};

/// The optimum of one parallel configuration and what it cost to find it.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Optimum {
    /// The optimal run on the quasi-static model (soc, split, fuel per stage).
    pub run: Run,
    /// The optimal EM force per stage [N] (the policy replayed in the dynamic model).
    pub f_em_n: Vec<f64>,
    /// Cost the DP predicted from soc_0 [kg, penalty included].
    pub predicted_cost_kg: f64,
    /// The DP's own marginal value of charge at the start, ∂J*/∂soc at (t_0,
    /// soc_0) [kg per unit soc] (central difference of the cost-to-go over one
    /// grid step; one-sided at a window edge); None where J* is not finite beside soc_0.
    #[serde(default)]
    pub dj_dsoc0_kg: Option<f64>,
    /// Grid sizes used: |X|, max |U| per stage, |T|.
    pub soc_points: usize,
    pub control_points: usize,
    pub stages: usize,
    /// Wall time of building the problem, the backward and the forward pass [s].
    pub wall_s: f64,
    /// (state, control) evaluations of the backward pass.
    pub evaluations: u64,
}

impl Optimum {
    /// Backward-pass evaluations per second of wall time.
    pub fn evaluations_per_s(&self) -> f64 {
        if self.wall_s > 0.0 {
            self.evaluations as f64 / self.wall_s
        } else {
            0.0
        }
    }
}

/// [`ParallelProblem`] seen by the DP kernel: controls padded to a common
/// count with infeasible slots, soc increments evaluated from f_EM.
struct Kernel<'p, 'a> {
    p: &'p ParallelProblem<'a>,
    nu: usize,
    /// The soc grid's brackets in f_EM's soc breakpoints (None: point by point).
    rates: Option<SocGridRates>,
    /// The grid `rates` was made for (a fill on another grid goes point by point).
    grid: RegularGrid,
    /// Per-breakpoint rates of the stage last filled (stages are filled one at a time) and that
    /// stage (`usize::MAX`: none): the stage's slice of f_EM, which `fill_at` reads for the
    /// boundary-line search of the same stage instead of evaluating f_EM point by point.
    scratch: Mutex<(usize, Vec<f64>)>,
}

impl<'p, 'a> Kernel<'p, 'a> {
    fn new(p: &'p ParallelProblem<'a>, grid: &RegularGrid) -> Self {
        let nu = p.max_controls();
        let socs = grid.values();
        Kernel {
            p,
            nu,
            rates: SocGridRates::new(p.em_map(), &socs),
            grid: *grid,
            scratch: Mutex::new((usize::MAX, Vec::new())),
        }
    }
}

impl Problem1d for Kernel<'_, '_> {
    fn stages(&self) -> usize {
        self.p.len()
    }
    fn controls(&self) -> usize {
        self.nu
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerControl
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> std::result::Result<(), DpError> {
        let nu = self.nu;
        let (cost, dx) = t.tables_mut();
        let fk = self.p.fuel_kg(k);
        cost[..fk.len()].copy_from_slice(fk);
        cost[fk.len()..].fill(f64::INFINITY);
        let u = self.p.controls_n(k);
        let s = self.p.stages[k];
        let em = self.p.em_map();
        if let Some(rates) = self
            .rates
            .as_ref()
            .filter(|r| r.len() == grid.len() && *grid == self.grid)
        {
            // A poisoned lock only means an earlier fill panicked; the scratch is rewritten anyway.
            let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
            let (stage, levels) = &mut *scratch;
            rates.fill_stage(em, &s, u, nu, s.dt_s, f64::INFINITY, levels, dx);
            *stage = if s.gear == 0 { usize::MAX } else { k };
            return Ok(());
        }
        dx.par_chunks_mut(nu).enumerate().for_each(|(i, row)| {
            let soc = grid.value(i);
            for (d, &f) in row.iter_mut().zip(u) {
                *d = s.dt_s * soc_rate_per_s(em, &s, f, soc);
            }
            row[u.len()..].fill(f64::INFINITY);
        });
        Ok(())
    }
    fn fill_at(&self, k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> std::result::Result<(), DpError> {
        let fk = self.p.fuel_kg(k);
        cost[..fk.len()].copy_from_slice(fk);
        cost[fk.len()..].fill(f64::INFINITY);
        let u = self.p.controls_n(k);
        let s = self.p.stages[k];
        dx[u.len()..].fill(f64::INFINITY);
        if let Some(rates) = self.rates.as_ref() {
            let scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
            if scratch.0 == k && rates.row_at(self.p.em_map(), &s, u, s.dt_s, &scratch.1, x, dx) {
                return Ok(());
            }
        }
        for (d, &f) in dx.iter_mut().zip(u) {
            *d = s.dt_s * soc_rate_per_s(self.p.em_map(), &s, f, x);
        }
        Ok(())
    }
}

/// How the final soc is to be met.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FinalSoc {
    /// c·(soc(t_f) − soc_f)² added to the cost (paper eq. 20).
    Penalty { soc_f: f64, c_kg: f64 },
    /// soc(t_f) = soc_f: the DP solves for the boundary-line window soc_f ± h (one soc grid step
    /// h), then [`land_exactly`] moves the end of the forward run onto soc_f (see [`FinalSoc::terminal`]).
    Exact { soc_f: f64 },
    /// soc(t_f) anywhere in [lo, hi] at no cost (boundary lines; DPM's default final condition).
    /// `soc_f` is the study's reference soc (for the charge correction), not a constraint.
    Window { soc_f: f64, lo: f64, hi: f64 },
}

impl FinalSoc {
    /// From the study's `[optimize]` table.
    pub fn from_settings(o: &OptimizeSettings) -> Self {
        match o.final_state {
            FinalState::Penalty => FinalSoc::Penalty {
                soc_f: o.soc_final,
                c_kg: o.penalty,
            },
            FinalState::Exact => FinalSoc::Exact { soc_f: o.soc_final },
            FinalState::Window => FinalSoc::Window {
                soc_f: o.soc_final,
                lo: o.soc_final_min.unwrap_or(o.soc_final),
                hi: o.soc_final_max.unwrap_or(o.soc_final),
            },
        }
    }

    /// The DP terminal condition on a grid of step `h`. An exact final soc is
    /// posed as the boundary-line window soc_f ± h: with a zero-width window
    /// only the grid states from which some gridded control lands exactly on
    /// soc_f would keep a finite cost at the last stage, which starves the
    /// recursion. [`land_exactly`] then moves the end of the forward run onto
    /// soc_f.
    fn terminal(self, h: f64) -> Terminal {
        match self {
            FinalSoc::Penalty { soc_f, c_kg } => Terminal::penalty(vec![soc_f], vec![c_kg]),
            FinalSoc::Exact { soc_f } => Terminal::window(soc_f - h, soc_f + h),
            FinalSoc::Window { lo, hi, .. } => Terminal::window(lo, hi),
        }
    }

    /// The study's reference final soc (the target of exact and penalty, the reference of a window).
    pub fn target(self) -> f64 {
        match self {
            FinalSoc::Penalty { soc_f, .. } | FinalSoc::Exact { soc_f } | FinalSoc::Window { soc_f, .. } => soc_f,
        }
    }
}

/// The grids and bounds of one DP solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DpSetup {
    pub soc_initial: f64,
    pub soc_min: f64,
    pub soc_max: f64,
    pub soc_points: usize,
    pub control_points: usize,
    pub final_soc: FinalSoc,
    /// Whether the engine may be off while the wheels need traction (pure
    /// electric driving; the paper's criterion: true). False poses the mild
    /// hybrid: stop-start and regeneration, but the engine runs whenever F_w > 0.
    pub electric_driving: bool,
}

impl DpSetup {
    /// From the study's `[optimize]` table.
    pub fn from_settings(o: &OptimizeSettings) -> Self {
        DpSetup {
            soc_initial: o.soc_initial,
            soc_min: o.soc_min,
            soc_max: o.soc_max,
            soc_points: o.soc_points,
            control_points: o.control_points,
            final_soc: FinalSoc::from_settings(o),
            electric_driving: true,
        }
    }
}

/// Translates a DP failure into the library error, naming the constraint and
/// the step. `forward` says whether it came from the forward pass from soc_0.
fn dp_error(e: DpError, stages: &[Stage], setup: &DpSetup, forward: bool) -> Error {
    match e {
        DpError::Infeasible { stage, .. } if forward => {
            let t = stages
                .get(stage)
                .map_or_else(|| stages.last().map_or(0.0, |s| s.t_s + s.dt_s), |s| s.t_s);
            Error::Infeasible {
                step: stage,
                time_s: t,
                constraint: "soc(t_f) = soc_f (19e) from soc(t_0) = soc_0 (19d) within [soc_min, soc_max] (19f)"
                    .to_string(),
                message: format!(
                    "the final soc {} cannot be reached from soc_0 = {} inside [{}, {}]: the splits available from soc_0 lose the way to it here",
                    setup.final_soc.target(),
                    setup.soc_initial,
                    setup.soc_min,
                    setup.soc_max
                ),
            }
        }
        DpError::Infeasible { stage, stages: n } => {
            let t = stages
                .get(stage)
                .map_or_else(|| stages.last().map_or(0.0, |s| s.t_s + s.dt_s), |s| s.t_s);
            let (constraint, message) = if stage >= n {
                (
                    "soc(t_f) = soc_f (19e)".to_string(),
                    format!(
                        "no admissible split reaches the final soc {} from soc_0 = {} within [{}, {}]",
                        setup.final_soc.target(),
                        setup.soc_initial,
                        setup.soc_min,
                        setup.soc_max
                    ),
                )
            } else {
                (
                    "soc(t) in [soc_min, soc_max] (19f)".to_string(),
                    format!(
                        "no admissible split keeps soc inside [{}, {}] from here on",
                        setup.soc_min, setup.soc_max
                    ),
                )
            };
            Error::Infeasible {
                step: stage,
                time_s: t,
                constraint,
                message,
            }
        }
        other => Error::Dp(other.to_string()),
    }
}

/// Checks the soc window, the initial soc and the final condition against each other; errors
/// name the study field.
pub(crate) fn check_window(setup: &DpSetup) -> Result<()> {
    if setup.soc_min.partial_cmp(&setup.soc_max) != Some(std::cmp::Ordering::Less) {
        return Err(Error::config(
            "study",
            "optimize.soc_min",
            format!("the soc window [{}, {}] is empty", setup.soc_min, setup.soc_max),
        ));
    }
    let target = setup.final_soc.target();
    if !(setup.soc_min..=setup.soc_max).contains(&target) {
        return Err(Error::config(
            "study",
            "optimize.soc_final",
            format!(
                "{target} lies outside the soc window [{}, {}]: unreachable",
                setup.soc_min, setup.soc_max
            ),
        ));
    }
    if !(setup.soc_min..=setup.soc_max).contains(&setup.soc_initial) {
        return Err(Error::config(
            "study",
            "optimize.soc_initial",
            format!(
                "{} lies outside the soc window [{}, {}]",
                setup.soc_initial, setup.soc_min, setup.soc_max
            ),
        ));
    }
    if let FinalSoc::Window { lo, hi, .. } = setup.final_soc {
        if lo.partial_cmp(&hi).is_none_or(|o| o == std::cmp::Ordering::Greater) {
            return Err(Error::config(
                "study",
                "optimize.soc_final_min",
                format!("the final window [{lo}, {hi}] is empty"),
            ));
        }
        if !(lo >= setup.soc_min && hi <= setup.soc_max) {
            return Err(Error::config(
                "study",
                "optimize.soc_final_max",
                format!(
                    "the final window [{lo}, {hi}] must lie inside the soc window [{}, {}]",
                    setup.soc_min, setup.soc_max
                ),
            ));
        }
    }
    Ok(())
}

/// Solves eq. 19 for the parallel HEV on `stages` with the maps `fuel`
/// (f_ICE) and `em` (f_EM). Errors name the constraint and the time step.
pub fn optimize_parallel(stages: &[Stage], fuel: &dyn FuelMap, em: &dyn SocMap, setup: &DpSetup) -> Result<Optimum> {
    let started = Instant::now();
    check_window(setup)?;
    let p = ParallelProblem::with_rules(
        stages.to_vec(),
        fuel,
        em,
        setup.control_points,
        setup.soc_min,
        setup.soc_max,
        setup.electric_driving,
    )?;
    let grid = RegularGrid::new(setup.soc_min, setup.soc_max, setup.soc_points)
        .map_err(|e| Error::config("study", "optimize.soc_points", e.to_string()))?;
    let kernel = Kernel::new(&p, &grid);
    let sol = backward_1d(&kernel, &grid, &setup.final_soc.terminal(grid.step()))
        .map_err(|e| dp_error(e, stages, setup, false))?;
    let traj = sol
        .forward(&kernel, setup.soc_initial)
        .map_err(|e| dp_error(e, stages, setup, true))?;
    let dj_dsoc0_kg = {
        let h = grid.step();
        let x0 = setup.soc_initial;
        let j = |x: f64| {
            if (grid.min()..=grid.max()).contains(&x) {
                Some(sol.value(0, x)).filter(|v| v.is_finite())
            } else {
                None
            }
        };
        match (j(x0 - h), j(x0), j(x0 + h)) {
            (Some(a), _, Some(b)) => Some((b - a) / (2.0 * h)),
            (None, Some(c), Some(b)) => Some((b - c) / h),
            (Some(a), Some(c), None) => Some((c - a) / h),
            _ => None,
        }
    };
    let mut f_em_n: Vec<f64> = traj
        .u
        .iter()
        .enumerate()
        .map(|(k, &u)| p.controls_n(k).get(u).copied().unwrap_or(0.0))
        .collect();
    if let FinalSoc::Exact { soc_f } = setup.final_soc {
        land_exactly(&p, setup.soc_initial, soc_f, &mut f_em_n)?;
    }
    let run = simulate_parallel(stages, fuel, em, setup.soc_initial, &f_em_n)?;
    let evaluations = (0..p.len()).map(|k| (p.controls_n(k).len() * grid.len()) as u64).sum();
    Ok(Optimum {
        run,
        f_em_n,
        predicted_cost_kg: traj.total_cost,
        dj_dsoc0_kg,
        soc_points: grid.len(),
        control_points: setup.control_points,
        stages: p.len(),
        wall_s: started.elapsed().as_secs_f64(),
        evaluations,
    })
}

/// Moves the final soc of a policy exactly onto `soc_f`. The DP leaves the
/// run within a grid step of soc_f; walking back from the last stage, each
/// stage whose EM force can vary is tried at the end of its range in the
/// needed direction: where that is enough its force is re-solved by bisection
/// so that the run ends at soc_f, otherwise it stays at that end and the walk
/// goes on. A target no stage can reach is an error naming (19e).
pub fn land_exactly(p: &ParallelProblem<'_>, soc0: f64, soc_f: f64, f_em_n: &mut [f64]) -> Result<()> {
    // soc at the start of each stage under the DP's forces: the walk changes stage k and the
    // stages after it only, so a trial runs from prefix[k] on (the same operations as a run
    // from soc0, so the same bits, at a fraction of the work: the bisection below tries ~100
    // forces per stage).
    let mut prefix = Vec::with_capacity(f_em_n.len() + 1);
    let mut soc = soc0;
    for (k, &u) in f_em_n.iter().enumerate() {
        prefix.push(soc);
        soc = p.soc_next(k, soc, u);
    }
    prefix.push(soc);
    let end_from = |from: usize, f: &[f64]| -> f64 {
        let mut soc = prefix[from];
        for (k, &u) in f.iter().enumerate().skip(from) {
            soc = p.soc_next(k, soc, u);
        }
        soc
    };
    let start = prefix[f_em_n.len()];
    if (start - soc_f).abs() <= 1e-12 {
        return Ok(());
    }
    // More EM force discharges more: the end soc falls as F_EM rises.
    let want_more = start > soc_f;
    let fuel_ok = |k: usize, f: f64| {
        let s = &p.stages[k];
        let sp = crate::quasistatic::split_for_em(s, f, crate::quasistatic::engine_off_tol_n(p.fuel_map()));
        crate::quasistatic::fuel_flow_kg_s(p.fuel_map(), s, sp.f_ice_n).is_finite()
    };
    let mut trial = f_em_n.to_vec();
    for k in (0..p.len()).rev() {
        let u = p.controls_n(k);
        if u.len() < 2 {
            continue;
        }
        let limit = if want_more { u[u.len() - 1] } else { u[0] };
        let keep = trial[k];
        trial[k] = limit;
        let el = end_from(k, &trial);
        if !(el.is_finite() && fuel_ok(k, limit)) {
            trial[k] = keep;
            continue;
        }
        let reached = if want_more { el <= soc_f } else { el >= soc_f };
        if !reached {
            continue;
        }
        let (mut a, mut b) = if want_more { (keep, limit) } else { (limit, keep) };
        for _ in 0..100 {
            let m = 0.5 * (a + b);
            trial[k] = m;
            let e = end_from(k, &trial);
            // Non-finite ends (outside f_EM) count as "too far" towards `limit`'s side.
            let go_up = if e.is_finite() { e > soc_f } else { !want_more };
            if go_up {
                a = m;
            } else {
                b = m;
            }
        }
        trial[k] = 0.5 * (a + b);
        if end_from(k, &trial).is_finite() {
            f_em_n.copy_from_slice(&trial);
            return Ok(());
        }
        trial[k] = limit;
    }
    let s = p.stages.last().copied().unwrap_or(crate::quasistatic::Stage {
        t_s: 0.0,
        dt_s: 0.0,
        v_mps: 0.0,
        f_w_n: 0.0,
        gear: 0,
    });
    Err(Error::Infeasible {
        step: p.len(),
        time_s: s.t_s + s.dt_s,
        constraint: "soc(t_f) = soc_f (19e)".to_string(),
        message: format!("no EM forces within their ranges bring the final soc from {start} to {soc_f}"),
    })
}

/// Recovers, stage by stage, the EM force that reproduces a recorded soc
/// trajectory (`soc_at[k]` at the stage boundaries, from a dynamic run with the
/// model's own controller): the force whose f_EM rate matches the recorded
/// mean rate, by bisection over the stage's admissible EM range (f_EM is
/// monotone in F_EM); rates beyond the range are clamped to it. The rate is
/// taken at the soc the recovered policy itself reaches on the quasi-static
/// model (closed loop), so that model mismatch does not make the replay drift
/// away from the recorded trajectory and out of the maps.
pub fn recover_em_policy(p: &ParallelProblem<'_>, soc_at: &[f64]) -> Result<Vec<f64>> {
    recover_em_policy_fixed(p, soc_at, &vec![None; p.len()])
}

/// As [`recover_em_policy`], with the EM force of some stages given
/// (`fixed[k] = Some(F_EM)`, e.g. F_w where the dynamic engine was off): those
/// are taken as they are, the others recovered from soc.
pub fn recover_em_policy_fixed(p: &ParallelProblem<'_>, soc_at: &[f64], fixed: &[Option<f64>]) -> Result<Vec<f64>> {
    if soc_at.len() != p.len() + 1 || fixed.len() != p.len() {
        return Err(Error::LengthMismatch(format!(
            "recorded soc has {} values and {} fixed forces for {} stages (+1 soc needed)",
            soc_at.len(),
            fixed.len(),
            p.len()
        )));
    }
    let em = p.em_map();
    let mut out = Vec::with_capacity(p.len());
    let mut sim = soc_at[0];
    for k in 0..p.len() {
        let s = p.stages[k];
        let u = p.controls_n(k);
        let (lo, hi) = (u[0], u[u.len() - 1]);
        let soc = sim;
        let want = (soc_at[k + 1] - soc) / s.dt_s;
        let rate = |f: f64| soc_rate_per_s(em, &s, f, soc);
        let advance = |f: f64| {
            let r = rate(f);
            if r.is_finite() {
                soc + r * s.dt_s
            } else {
                soc
            }
        };
        if let Some(f) = fixed[k] {
            out.push(f);
            sim = advance(f);
            continue;
        }
        // Extremes that are outside the map (NaN) are pulled in until finite.
        let finite_end = |mut a: f64, b: f64| {
            for _ in 0..60 {
                if rate(a).is_finite() {
                    return Some(a);
                }
                a = 0.5 * (a + b);
            }
            None
        };
        let mid = 0.5 * (lo + hi);
        let (Some(a), Some(b)) = (finite_end(lo, mid), finite_end(hi, mid)) else {
            out.push(0.0);
            sim = advance(0.0);
            continue;
        };
        if b - a <= 0.0 {
            out.push(a);
            sim = advance(a);
            continue;
        }
        // soc rate falls as F_EM rises (discharging).
        let (ra, rb) = (rate(a), rate(b));
        let f = if want >= ra {
            a
        } else if want <= rb {
            b
        } else {
            let (mut x0, mut x1) = (a, b);
            for _ in 0..60 {
                let m = 0.5 * (x0 + x1);
                let r = rate(m);
                if !r.is_finite() || r > want {
                    x0 = m;
                } else {
                    x1 = m;
                }
            }
            0.5 * (x0 + x1)
        };
        out.push(f);
        sim = advance(f);
    }
    Ok(out)
}

/// One point of a grid-convergence sweep.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ConvergencePoint {
    pub soc_points: usize,
    pub control_points: usize,
    pub fuel_kg: f64,
    pub fuel_l_per_100km: f64,
    pub soc_final: f64,
    pub wall_s: f64,
}

/// Solves the same problem on each (soc points, control points) pair.
pub fn convergence(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    setup: &DpSetup,
    grids: &[(usize, usize)],
) -> Result<Vec<ConvergencePoint>> {
    grids
        .iter()
        .map(|&(nx, nu)| {
            let s = DpSetup {
                soc_points: nx,
                control_points: nu,
                ..*setup
            };
            let o = optimize_parallel(stages, fuel, em, &s)?;
            Ok(ConvergencePoint {
                soc_points: nx,
                control_points: nu,
                fuel_kg: o.run.fuel_kg,
                fuel_l_per_100km: o.run.l_per_100km(),
                soc_final: o.run.soc_final(),
                wall_s: o.wall_s,
            })
        })
        .collect()
}

/// Everything known about a hybrid configuration on the quasi-static level.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct HybridEvaluation {
    pub stages: Vec<Stage>,
    /// The optimum with the study's final-state handling.
    pub optimum: Optimum,
    /// The optimum with the other handling (penalty vs exact), for comparison.
    pub alternative: Option<(String, Optimum)>,
    /// The model's own controller recomputed on the quasi-static model (when the trace carries soc and fuel).
    pub rule_based: Option<checks::RuleBasedCheck>,
    /// How fuel is corrected for net battery energy (J1711-style regression, or why not).
    pub charge: charge::ChargeCorrection,
    /// The DP against brute force on a slice of this very problem.
    pub brute_force: Option<checks::BruteForceCheck>,
    /// The optimum with one assumption changed at a time (why the headline is what it is).
    pub variants: Vec<variants::Variant>,
    /// Engine starts and electric share of the optimum.
    pub engine_use: variants::EngineUse,
    /// Why a comparison could not be made (the optimum itself stands).
    pub notes: Vec<String>,
    /// The multi-state optimum (engine state, and gear, as DP states; eq. 26) when the study's
    /// `[optimize] states` ask for it ([`multistate::evaluate_multi_state`]).
    #[serde(default)]
    pub multi_state: Option<multistate::ModalOptimum>,
    /// The multi-state optimum over the study's `c1_sweep_kg` (engine starts against fuel).
    #[serde(default)]
    pub switching_sweep: Vec<c1_sweep::SwitchingSweepPoint>,
}

/// Linear interpolation of a trace signal at time `t`.
pub(crate) fn at_time(t: &[f64], y: &[f64], x: f64) -> f64 {
    let n = t.len();
    if x <= t[0] {
        return y[0];
    }
    if x >= t[n - 1] {
        return y[n - 1];
    }
    let i = t.partition_point(|&ti| ti <= x) - 1;
    y[i] + (x - t[i]) / (t[i + 1] - t[i]) * (y[i + 1] - y[i])
}

/// The conventional car on its own trace: stages, the f_ICE replay, clamped stage count.
pub fn evaluate_conventional(trace: &Trace, fuel: &dyn FuelMap, dt_s: f64) -> Result<(Vec<Stage>, Run, usize)> {
    let stages = stages_from_trace(trace, dt_s)?;
    let (run, clamped) = simulate_conventional(&stages, fuel, 0.02)?;
    Ok((stages, run, clamped))
}

/// The hybrid on its own trace: the optimum and its charge correction (with
/// `battery_energy_kwh`, the pack energy per unit soc, when known); with
/// `compare` also the other final-state handling, the rule-based controller
/// recomputed on the quasi-static model (when the trace carries soc and fuel),
/// the DP against brute force on a slice, and the assumption variants. A
/// comparison that cannot be made leaves a note saying why.
pub fn evaluate_hybrid(
    trace: &Trace,
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    setup: &DpSetup,
    dt_s: f64,
    compare: bool,
    battery_energy_kwh: Option<f64>,
) -> Result<HybridEvaluation> {
    let stages = stages_from_trace(trace, dt_s)?;
    let optimum = optimize_parallel(&stages, fuel, em, setup)?;
    let mut alternative = None;
    let mut rule_based = None;
    let mut brute_force = None;
    let mut variants = Vec::new();
    let mut notes = Vec::new();
    let charge = charge::charge_correction(&stages, fuel, em, setup, &optimum, battery_energy_kwh);
    let engine_use = variants::engine_use(&stages, &optimum.run);
    if compare {
        match checks::brute_force_slice(&stages, fuel, em, &optimum, (setup.soc_min, setup.soc_max)) {
            Ok(b) => brute_force = Some(b),
            Err(e) => notes.push(format!("the DP could not be checked against brute force: {e}")),
        }
        variants = variants::assumption_variants(&stages, fuel, em, setup);
        let (name, other) = match setup.final_soc {
            FinalSoc::Exact { soc_f } => (
                "penalty",
                FinalSoc::Penalty {
                    soc_f,
                    c_kg: DEFAULT_COMPARISON_PENALTY_KG,
                },
            ),
            FinalSoc::Penalty { soc_f, .. } | FinalSoc::Window { soc_f, .. } => ("exact", FinalSoc::Exact { soc_f }),
        };
        let s = DpSetup {
            final_soc: other,
            ..*setup
        };
        match optimize_parallel(&stages, fuel, em, &s) {
            Ok(o) => alternative = Some((name.to_string(), o)),
            Err(e) => notes.push(format!("the {name} final-state variant could not be solved: {e}")),
        }
        if trace.soc.is_some() && trace.fuel_kg_s.is_some() {
            match checks::rule_based_check(&stages, fuel, em, setup, trace) {
                Ok(rb) => rule_based = Some(rb),
                Err(e) => notes.push(format!(
                    "the rule-based controller could not be recomputed on the quasi-static model: {e}"
                )),
            }
        }
    }
    Ok(HybridEvaluation {
        stages,
        optimum,
        alternative,
        rule_based,
        charge,
        brute_force,
        variants,
        engine_use,
        notes,
        multi_state: None,
        switching_sweep: Vec::new(),
    })
}

/// f_EM held constant in soc outside [lo, hi] (the soc levels it was made
/// at): the model's own controller may leave the study's soc window, and its
/// reference run must be replayable there too.
struct SocHeld<'a> {
    inner: &'a dyn SocMap,
    lo: f64,
    hi: f64,
    /// lo, the inner breakpoints strictly between, hi: where the held map is
    /// linear in between; None unless the inner map declares breakpoints that
    /// cover [lo, hi].
    levels: Option<Vec<f64>>,
}

impl<'a> SocHeld<'a> {
    fn new(inner: &'a dyn SocMap, lo: f64, hi: f64) -> Self {
        let levels = inner.soc_breakpoints().and_then(|b| {
            let covers = lo < hi && b.first().is_some_and(|&f| f <= lo) && b.last().is_some_and(|&l| l >= hi);
            covers.then(|| {
                let mut v = vec![lo];
                v.extend(b.iter().copied().filter(|&x| x > lo && x < hi));
                v.push(hi);
                v
            })
        });
        SocHeld { inner, lo, hi, levels }
    }
}

impl SocMap for SocHeld<'_> {
    fn soc_dot_per_s(&self, gear: u32, v_mps: f64, f_em_n: f64, soc: f64) -> f64 {
        self.inner
            .soc_dot_per_s(gear, v_mps, f_em_n, soc.clamp(self.lo, self.hi))
    }
    fn em_force_limits_n(&self, gear: u32, v_mps: f64, soc: f64) -> Option<(f64, f64)> {
        self.inner.em_force_limits_n(gear, v_mps, soc.clamp(self.lo, self.hi))
    }
    fn soc_breakpoints(&self) -> Option<&[f64]> {
        self.levels.as_deref()
    }
    fn locate_soc(&self, soc: f64) -> Option<(usize, f64)> {
        crate::quasistatic::locate_in(self.levels.as_deref()?, soc.clamp(self.lo, self.hi))
    }
    fn no_traction_drain_per_s(&self, gear: u32, v_mps: f64, soc: f64) -> Option<f64> {
        self.inner
            .no_traction_drain_per_s(gear, v_mps, soc.clamp(self.lo, self.hi))
    }
}

/// Penalty coefficient used for the penalty-vs-exact comparison when the
/// study itself asks for the exact final soc [kg per unit soc²]: large enough
/// that a soc deviation of 0.01 costs far more than the fuel it would save.
pub const DEFAULT_COMPARISON_PENALTY_KG: f64 = 1000.0;

#[cfg(test)]
mod tests;
