//! The optimal-control problem behind two small traits, so that a powertrain
//! (the parallel HEV of eq. 19, its multi-state form of eq. 26, a combined
//! powertrain) and a criterion (fuel, fuel plus switching penalties, a user's
//! own) plug into the DP without touching it:
//!
//! - [`PowertrainProblem`]: the states (soc, continuous, in a window; discrete
//!   modes such as engine on/off × gear), the controls (EM forces per stage and
//!   mode), the dynamics (soc after a stage, the soc a switch draws) and the
//!   feasibility (+∞ fuel or a non-finite soc);
//! - [`Criterion`]: the stage cost of a control and the cost of a switch.
//!
//! [`solve`] runs capsimo-dp's multi-mode DP on any pair through the adapter
//! [`Plugged`] (tables filled point by point from the traits; the specialised
//! kernels of `optimize_parallel` and `multistate::optimize_modal` stay the
//! fast paths of the two built-in problems, and the tests hold the three equal).

use capsimo_dp::{
    backward_modes, CostLayout, CostStorage, DpError, ModeProblem, ModeTerminal, ModeTrajectory, RegularGrid,
    StageTables, Switch,
};

use super::multistate::{ModalProblem, SwitchCosts, MAX_UPSHIFT};
use crate::error::{Error, Result};
use crate::quasistatic::{ParallelProblem, Stage};

/// What a discrete mode is, for a criterion's switching costs (`None`: not a state of the problem).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mode {
    pub engine_on: Option<bool>,
    pub gear: Option<u32>,
}

/// A quasi-static powertrain as an optimal-control problem over the stages of a trace.
pub trait PowertrainProblem: Sync {
    /// The stages (time grid, wheel speed and force, the trace's gear).
    fn stages(&self) -> &[Stage];
    /// The window of the continuous state, soc ∈ [lo, hi].
    fn soc_window(&self) -> (f64, f64);
    /// Number of discrete modes (1 when soc is the only state).
    fn modes(&self) -> usize {
        1
    }
    /// What mode `m` is (for switching costs).
    fn mode(&self, _m: usize) -> Mode {
        Mode {
            engine_on: None,
            gear: None,
        }
    }
    /// The controls of stage `k` in mode `m`: EM forces [N].
    fn controls_n(&self, k: usize, m: usize) -> &[f64];
    /// Fuel [kg] over stage `k` in mode `m` of each control (+∞: infeasible).
    fn fuel_kg(&self, k: usize, m: usize) -> &[f64];
    /// The dynamics: soc at the end of stage `k` in mode `m` from `soc` with EM
    /// force `f_em_n` (non-finite: infeasible).
    fn soc_next(&self, k: usize, m: usize, soc: f64, f_em_n: f64) -> f64;
    /// Whether stage `k` may switch from mode `from` to mode `to` (staying is always listed when allowed).
    fn switch_allowed(&self, _k: usize, _from: usize, _to: usize) -> bool {
        true
    }
    /// The soc drawn by the switch (an engine start by its starter), ≥ 0.
    fn switch_soc(&self, _from: usize, _to: usize) -> f64 {
        0.0
    }
    /// The mode the run starts in.
    fn initial_mode(&self) -> usize {
        0
    }
}

/// What the DP minimises: a stage cost and a switching cost [kg of fuel or the criterion's unit].
pub trait Criterion: Sync {
    /// The cost of stage `k` in mode `m` with EM force `f_em_n` that burns `fuel_kg` (+∞ stays infeasible).
    fn stage_cost(&self, k: usize, m: usize, stage: &Stage, f_em_n: f64, fuel_kg: f64) -> f64;
    /// The cost of switching from mode `from` to `to` at stage `k`.
    fn switching_cost(&self, _k: usize, _from: Mode, _to: Mode) -> f64 {
        0.0
    }
}

/// The paper's criterion: the fuel, switching for free (eq. 19).
#[derive(Debug, Clone, Copy, Default)]
pub struct Fuel;

impl Criterion for Fuel {
    fn stage_cost(&self, _k: usize, _m: usize, _s: &Stage, _f_em_n: f64, fuel_kg: f64) -> f64 {
        fuel_kg
    }
}

/// Fuel plus eq. 26's switching terms: a start, a stop, a gear change.
#[derive(Debug, Clone, Copy, Default)]
pub struct FuelAndSwitching {
    pub costs: SwitchCosts,
}

impl Criterion for FuelAndSwitching {
    fn stage_cost(&self, _k: usize, _m: usize, _s: &Stage, _f_em_n: f64, fuel_kg: f64) -> f64 {
        fuel_kg
    }
    fn switching_cost(&self, _k: usize, from: Mode, to: Mode) -> f64 {
        let mut c = 0.0;
        match (from.engine_on, to.engine_on) {
            (Some(false), Some(true)) => c += self.costs.start_kg,
            (Some(true), Some(false)) => c += self.costs.stop_kg,
            _ => {}
        }
        if from.gear != to.gear {
            c += self.costs.shift_kg;
        }
        c
    }
}

impl PowertrainProblem for ParallelProblem<'_> {
    fn stages(&self) -> &[Stage] {
        &self.stages
    }
    fn soc_window(&self) -> (f64, f64) {
        (self.soc_min, self.soc_max)
    }
    fn controls_n(&self, k: usize, _m: usize) -> &[f64] {
        ParallelProblem::controls_n(self, k)
    }
    fn fuel_kg(&self, k: usize, _m: usize) -> &[f64] {
        ParallelProblem::fuel_kg(self, k)
    }
    fn soc_next(&self, k: usize, _m: usize, soc: f64, f_em_n: f64) -> f64 {
        ParallelProblem::soc_next(self, k, soc, f_em_n)
    }
}

impl PowertrainProblem for ModalProblem<'_> {
    fn stages(&self) -> &[Stage] {
        &self.stages
    }
    fn soc_window(&self) -> (f64, f64) {
        ModalProblem::soc_window(self)
    }
    fn modes(&self) -> usize {
        self.mode_count()
    }
    fn mode(&self, m: usize) -> Mode {
        Mode {
            engine_on: Some(ModalProblem::engine_on(m)),
            gear: self.gears()[m / 2],
        }
    }
    fn controls_n(&self, k: usize, m: usize) -> &[f64] {
        ModalProblem::controls_n(self, k, m)
    }
    fn fuel_kg(&self, k: usize, m: usize) -> &[f64] {
        ModalProblem::fuel_kg(self, k, m)
    }
    fn soc_next(&self, k: usize, m: usize, soc: f64, f_em_n: f64) -> f64 {
        self.step(k, m, soc, f_em_n).1
    }
    fn switch_allowed(&self, _k: usize, from: usize, to: usize) -> bool {
        // Upshifts by at most MAX_UPSHIFT gears per stage (26g); downshifts free.
        match (self.gears()[from / 2], self.gears()[to / 2]) {
            (Some(a), Some(b)) => b <= a + MAX_UPSHIFT,
            _ => true,
        }
    }
    fn switch_soc(&self, from: usize, to: usize) -> f64 {
        if !ModalProblem::engine_on(from) && ModalProblem::engine_on(to) {
            self.switch_costs().start_soc
        } else {
            0.0
        }
    }
    fn initial_mode(&self) -> usize {
        ModalProblem::initial_mode(self)
    }
}

/// A problem and a criterion as one capsimo-dp [`ModeProblem`].
pub struct Plugged<'a, P: PowertrainProblem + ?Sized, C: Criterion + ?Sized> {
    pub problem: &'a P,
    pub criterion: &'a C,
    /// Controls per mode (the most any stage has; the rest is padding, infeasible).
    nu: Vec<usize>,
}

impl<'a, P: PowertrainProblem + ?Sized, C: Criterion + ?Sized> Plugged<'a, P, C> {
    /// Checks the sizes (modes, controls per mode) against the DP's limits.
    pub fn new(problem: &'a P, criterion: &'a C) -> Result<Self> {
        let modes = problem.modes();
        if modes == 0 || modes > capsimo_dp::MAX_MODES {
            return Err(Error::TooLarge(format!(
                "{modes} modes: the DP takes 1 to {}",
                capsimo_dp::MAX_MODES
            )));
        }
        let n = problem.stages().len();
        let nu: Vec<usize> = (0..modes)
            .map(|m| (0..n).map(|k| problem.controls_n(k, m).len()).max().unwrap_or(0).max(1))
            .collect();
        if let Some(&big) = nu.iter().find(|&&u| u > capsimo_dp::MAX_MODE_CONTROLS) {
            return Err(Error::TooLarge(format!(
                "{big} controls in one mode: the DP takes at most {}",
                capsimo_dp::MAX_MODE_CONTROLS
            )));
        }
        Ok(Plugged { problem, criterion, nu })
    }

    fn row(&self, k: usize, m: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) {
        let p = self.problem;
        let s = &p.stages()[k];
        let u = p.controls_n(k, m);
        let fuel = p.fuel_kg(k, m);
        for (j, (c, d)) in cost.iter_mut().zip(dx.iter_mut()).enumerate() {
            match (u.get(j), fuel.get(j)) {
                (Some(&f), Some(&kg)) if kg.is_finite() => {
                    let next = p.soc_next(k, m, x, f);
                    *c = self.criterion.stage_cost(k, m, s, f, kg);
                    *d = if next.is_finite() { next - x } else { f64::INFINITY };
                }
                _ => {
                    *c = f64::INFINITY;
                    *d = f64::INFINITY;
                }
            }
        }
    }
}

impl<P: PowertrainProblem + ?Sized, C: Criterion + ?Sized> ModeProblem for Plugged<'_, P, C> {
    fn stages(&self) -> usize {
        self.problem.stages().len()
    }
    fn modes(&self) -> usize {
        self.nu.len()
    }
    fn controls(&self, m: usize) -> usize {
        self.nu[m]
    }
    fn cost_layout(&self, _m: usize) -> CostLayout {
        // The criterion's stage cost depends on the control, not on soc.
        CostLayout::PerControl
    }
    fn next_bounds(&self, _k: usize) -> (f64, f64) {
        self.problem.soc_window()
    }
    fn switches(&self, k: usize, from: usize, out: &mut Vec<Switch>) {
        let p = self.problem;
        for to in 0..p.modes() {
            if p.switch_allowed(k, from, to) {
                let c = self.criterion.switching_cost(k, p.mode(from), p.mode(to));
                out.push(Switch::with_shift(to, c, -p.switch_soc(from, to)));
            }
        }
    }
    fn fill(&self, k: usize, m: usize, grid: &RegularGrid, t: &mut StageTables) -> std::result::Result<(), DpError> {
        let nu = t.nu();
        let (cost, dx) = t.tables_mut();
        // PerControl: the costs do not depend on soc; take them from the first row.
        let mut scratch = vec![0.0; nu];
        for (i, row) in dx.chunks_mut(nu).enumerate() {
            self.row(k, m, grid.value(i), &mut scratch, row);
            if i == 0 {
                cost[..nu].copy_from_slice(&scratch);
            }
        }
        Ok(())
    }
    fn fill_at(
        &self,
        k: usize,
        m: usize,
        x: f64,
        cost: &mut [f64],
        dx: &mut [f64],
    ) -> std::result::Result<(), DpError> {
        self.row(k, m, x, cost, dx);
        Ok(())
    }
}

/// An optimum of a plugged problem.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The DP's trajectory (modes, soc, control indices, costs).
    pub trajectory: ModeTrajectory,
    /// The EM force of each stage [N].
    pub f_em_n: Vec<f64>,
}

/// The optimum of `problem` under `criterion` from `soc0` in the problem's
/// initial mode, on `grid`, to `terminal`.
pub fn solve<P: PowertrainProblem + ?Sized, C: Criterion + ?Sized>(
    problem: &P,
    criterion: &C,
    grid: &RegularGrid,
    terminal: &ModeTerminal,
    soc0: f64,
) -> Result<Plan> {
    let plugged = Plugged::new(problem, criterion)?;
    let dp = |e: DpError| Error::Dp(e.to_string());
    let sol = backward_modes(&plugged, grid, terminal, CostStorage::F64).map_err(dp)?;
    let trajectory = sol.forward(&plugged, problem.initial_mode(), soc0).map_err(dp)?;
    let f_em_n = (0..problem.stages().len())
        .map(|k| {
            let m = trajectory.mode[k + 1];
            problem.controls_n(k, m).get(trajectory.u[k]).copied().unwrap_or(0.0)
        })
        .collect();
    Ok(Plan { trajectory, f_em_n })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::optimize::multistate::{GearChoice, ModalSetup};
    use crate::optimize::{DpSetup, FinalSoc};
    use crate::quasistatic::analytic::{LosslessBattery, QuadraticFuel};
    use capsimo_dp::Terminal;

    const FUEL: QuadraticFuel = QuadraticFuel {
        a_kg_per_j: 7e-8,
        b_kg_s_per_w2: 7e-12,
        f_max_n: 2000.0,
        idle_kg_s: 1e-4,
    };
    const BATT: LosslessBattery = LosslessBattery {
        energy_j: 1e6,
        f_max_n: 1000.0,
    };

    fn stages() -> Vec<Stage> {
        [300.0, 900.0, 1500.0, -400.0, 0.0, 1200.0, 600.0, -800.0]
            .iter()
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

    fn setup() -> DpSetup {
        DpSetup {
            soc_initial: 0.5,
            soc_min: 0.45,
            soc_max: 0.55,
            soc_points: 41,
            control_points: 9,
            final_soc: FinalSoc::Penalty { soc_f: 0.5, c_kg: 5.0 },
            electric_driving: true,
        }
    }

    /// The one-state problem through the traits: the same optimum as its own kernel.
    #[test]
    fn the_parallel_problem_plugged_equals_its_own_kernel() {
        let s = setup();
        let p = ParallelProblem::new(stages(), &FUEL, &BATT, s.control_points, s.soc_min, s.soc_max).unwrap();
        let grid = RegularGrid::new(s.soc_min, s.soc_max, s.soc_points).unwrap();
        let terminal = ModeTerminal::new(Terminal::penalty(vec![0.5], vec![5.0]));
        let plan = solve(&p, &Fuel, &grid, &terminal, 0.5).unwrap();
        let own = crate::optimize::optimize_parallel(&p.stages, &FUEL, &BATT, &s).unwrap();
        let own_f: Vec<f64> = own.run.split.iter().map(|x| x.f_em_n).collect();
        assert_eq!(plan.f_em_n, own_f, "the same control sequence");
        let run = p.simulate(0.5, &plan.f_em_n).unwrap();
        assert!((run.fuel_kg - own.run.fuel_kg).abs() <= 1e-12 * own.run.fuel_kg.max(1e-9));
    }

    /// The engine-state problem through the traits with eq. 26's switching criterion: the
    /// multi-state DP's own optimum (its switch costs and start soc come back from the criterion).
    #[test]
    fn the_modal_problem_plugged_equals_its_own_dp() {
        let s = setup();
        let costs = SwitchCosts {
            start_kg: 2e-4,
            stop_kg: 0.0,
            shift_kg: 0.0,
            start_soc: 1e-4,
        };
        let ms = ModalSetup {
            dp: s,
            gears: GearChoice::FromTrace,
            costs,
            storage: CostStorage::F64,
        };
        let grid = RegularGrid::new(s.soc_min, s.soc_max, s.soc_points).unwrap();
        let p = ModalProblem::new(stages(), &FUEL, &BATT, &ms, &grid).unwrap();
        let terminal = ModeTerminal::new(Terminal::penalty(vec![0.5], vec![5.0]));
        let plan = solve(&p, &FuelAndSwitching { costs }, &grid, &terminal, 0.5).unwrap();
        let own = backward_modes(&p, &grid, &terminal, CostStorage::F64)
            .unwrap()
            .forward(&p, p.initial_mode(), 0.5)
            .unwrap();
        assert_eq!(plan.trajectory.mode, own.mode);
        assert!(
            (plan.trajectory.total_cost - own.total_cost).abs() <= 1e-9 * own.total_cost.abs(),
            "{} vs {}",
            plan.trajectory.total_cost,
            own.total_cost
        );
        assert!(
            plan.trajectory.switch_cost.iter().any(|&c| c > 0.0),
            "the criterion charges the starts"
        );
        // A user criterion plugs in without touching the DP: charging electricity use
        // (EM force) makes the optimum use less of it.
        struct ChargeAverse;
        impl Criterion for ChargeAverse {
            fn stage_cost(&self, _k: usize, _m: usize, s: &Stage, f_em_n: f64, fuel_kg: f64) -> f64 {
                fuel_kg + 1e-7 * f_em_n.max(0.0) * s.v_mps * s.dt_s
            }
        }
        let averse = solve(&p, &ChargeAverse, &grid, &terminal, 0.5).unwrap();
        let used = |f: &[f64]| f.iter().map(|x| x.max(0.0)).sum::<f64>();
        assert!(
            used(&averse.f_em_n) < used(&plan.f_em_n),
            "{:?} vs {:?}",
            averse.f_em_n,
            plan.f_em_n
        );
    }
}
