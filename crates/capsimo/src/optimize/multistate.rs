//! The parallel HEV with the engine state and optionally the gear as DP states (paper Section 4.3,
//! eq. 26 restricted to the parallel powertrain), solved by the multi-mode DP of `capsimo-dp`.
//!
//! States: soc (continuous, on the study's regular grid), the engine on/off (discrete) and, when
//! [`GearChoice::Optimize`], the gear (discrete, neutral included). The mode index is
//! `m = 2 · slot + e` with `e = 0` engine off, `e = 1` engine on, and `slot` the position of the
//! gear in [`ModalProblem::gears`] (one slot, "the trace's gear", with [`GearChoice::FromTrace`]).
//!
//! Per stage and mode the controls are EM forces at the wheels:
//! * engine off, moving in gear with traction (F_w > 0): F_EM = F_w exactly (pure electric);
//! * engine off, braking (F_w ≤ 0): the regeneration range [max(F_EM,min, F_w), 0] on the
//!   study's control grid, the friction brakes take the rest; standstill and neutral: F_EM = 0;
//! * engine on, moving in gear: the study's control grid over the range the power balance allows
//!   (F_EM from F_w − F_ICE,max to F_w), F_EM = 0 (engine alone) and F_EM = F_w (engine on at
//!   F_ICE = 0) exact members; F_ICE = max(F_w − F_EM, 0), and an engine that is on at F_ICE = 0
//!   burns f_ICE(γ, v, 0), its drag/no-load fuel from the map (NaN there, e.g. over-speed in this
//!   gear: the mode is infeasible); standstill and neutral: idling, [`FuelMap::idle_fuel_kg_s`].
//!
//! Cost: fuel + `start_kg` per start + `stop_kg` per stop (eq. 26's `c1·|Δx_ICE|` is
//! `start_kg = stop_kg = c1`) + `shift_kg · min(|Δγ|, 1)` (eq. 26's c2; with gears from the
//! trace nothing is charged for the trace's own shifts). A start may also shift the soc
//! ([`SwitchCosts::start_soc`], the charge the starter draws). Gear changes: upshift by at most
//! [`MAX_UPSHIFT`] gears per stage (26g), downshift free, neutral is gear 0. The run starts with the
//! engine off and, with gears optimised, in neutral (eq. 26: γ(t_0) = 0, u_ICE(t_0) = 0).
//!
//! Per-stage map slices: at a stage the speed and the gear are fixed, so the fuel of every
//! control is evaluated once when the problem is built (f_ICE as a 1-D function of force), and
//! d soc/dt is evaluated once per stage and mode at f_EM's soc breakpoints and interpolated in
//! soc ([`SocGridRates`]) — exact for a multilinear map.
//!
//! Driveline inertia (an approximation, not corrected): the trace's F_w includes the inertia
//! of the shafts spinning in the trace's gear; with gears optimised the same F_w is used in
//! every gear. The error is `J_s·((i_γ' i_f)² − (i_γ i_f)²)·a / r_w²` per stage (J_s the inertia
//! on the gearbox input, a the stage's acceleration). For the built-in HEV (J_s = 0.1 engine +
//! 0.03 machine + 0.02 gearbox input = 0.15 kg·m², i_f = 4.06, r_w = 0.282 m) the shaft inertia
//! weighs 328, 102, 46, 23 and 13 kg in gears 1–5: a first-gear launch at NEDC's 1.04 m/s²
//! re-planned in second gear keeps 235 N too much (about 12 % of F_w there), zero at constant
//! speed. A black-box model does not give J_s; GUIDE.md "Multi-state DP" says so.

use std::time::Instant;

use capsimo_dp::{
    backward_modes, mode_memory, CostLayout, CostStorage, DpError, ModeMemory, ModeProblem, ModeStats, ModeTerminal,
    RegularGrid, StageTables, Switch,
};

use super::{dp_error, DpSetup, FinalSoc};
use crate::quasistatic::{
    control_set, em_envelope, engine_off_tol_n, soc_rate_per_s, FuelMap, Run, SocGridRates, SocMap, Split, Stage,
};
use crate::{Error, Result};

/// Most gears an upshift may jump in one stage (paper eq. 26g).
pub const MAX_UPSHIFT: u32 = 2;

/// Whether the gear is a DP state.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum GearChoice {
    /// The gear of each stage is the trace's (today's one-state convention).
    FromTrace,
    /// The gear is a state over these gears (0 = neutral), ascending.
    Optimize(Vec<u32>),
}

/// The switching terms of the criterion [kg of fuel] and the soc a start costs.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SwitchCosts {
    /// Charged on every engine start (off → on) [kg].
    pub start_kg: f64,
    /// Charged on every engine stop (on → off) [kg].
    pub stop_kg: f64,
    /// Charged on every gear change, `min(|Δγ|, 1)` (eq. 26's c2) [kg].
    pub shift_kg: f64,
    /// soc drawn by one start (≥ 0; subtracted from soc at the start) [1].
    pub start_soc: f64,
}

impl SwitchCosts {
    fn check(&self) -> Result<()> {
        for (v, field) in [
            (self.start_kg, "optimize.engine_start_kg"),
            (self.stop_kg, "optimize.engine_stop_kg"),
            (self.shift_kg, "optimize.gear_shift_kg"),
            (self.start_soc, "optimize.engine_start_soc"),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::config(
                    "study",
                    field,
                    format!("must be finite and ≥ 0 (got {v})"),
                ));
            }
        }
        Ok(())
    }
}

/// The multi-state problem's settings on top of the one-state [`DpSetup`].
#[derive(Debug, Clone, PartialEq)]
pub struct ModalSetup {
    pub dp: DpSetup,
    pub gears: GearChoice,
    pub costs: SwitchCosts,
    /// How the cost-to-go is stored for the forward pass.
    pub storage: CostStorage,
}

impl ModalSetup {
    /// From the study's `[optimize]` table; `map_gears` are the gears f_ICE knows (the default
    /// gear set is neutral and those). None when the study's only state is soc. A cost the study
    /// gives as `"measured"` reads 0 here (what the grids and the memory need does not depend on
    /// it); [`evaluate_multi_state_with`] resolves it from a measurement.
    pub fn from_settings(o: &crate::study::OptimizeSettings, map_gears: &[u32]) -> Option<Self> {
        if !o.engine_state() {
            return None;
        }
        let gears = if o.gear_state() {
            let mut g = o.gears.clone().unwrap_or_else(|| {
                let mut g = vec![0];
                g.extend(map_gears.iter().copied().filter(|&x| x > 0));
                g
            });
            g.sort_unstable();
            g.dedup();
            GearChoice::Optimize(g)
        } else {
            GearChoice::FromTrace
        };
        let (start, stop) = o.start_stop_kg();
        Some(ModalSetup {
            dp: DpSetup::from_settings(o),
            gears,
            costs: SwitchCosts {
                start_kg: start.kg().unwrap_or(0.0),
                stop_kg: stop.kg().unwrap_or(0.0),
                shift_kg: o.shift_kg().kg().unwrap_or(0.0),
                start_soc: o.engine_start_soc,
            },
            storage: match o.cost_storage {
                crate::study::CostStorageSetting::F32 => CostStorage::F32,
                crate::study::CostStorageSetting::F64 => CostStorage::F64,
            },
        })
    }
}

/// The parallel HEV with modes (engine × gear) for [`backward_modes`].
///
/// Invariants: `offsets.len() == stages · modes + 1`; fuel is finite or +∞, never NaN.
pub struct ModalProblem<'a> {
    /// The time grid T (gears as in the trace).
    pub stages: Vec<Stage>,
    fuel: &'a dyn FuelMap,
    em: &'a dyn SocMap,
    /// The gear of each slot (`None`: the trace's gear).
    gears: Vec<Option<u32>>,
    controls_n: Vec<f64>,
    fuel_kg: Vec<f64>,
    offsets: Vec<usize>,
    /// Whether (k, m) has any control with finite fuel.
    alive: Vec<bool>,
    /// Controls per mode (the most any stage has; the rest is padding).
    nu: Vec<usize>,
    costs: SwitchCosts,
    soc_min: f64,
    soc_max: f64,
    rates: Option<SocGridRates>,
    grid: RegularGrid,
    /// Per mode: the per-breakpoint rates of the stage last filled in that mode and that stage
    /// (`usize::MAX`: none), the stage's slice of f_EM that `fill_at` reads for the boundary-line
    /// search instead of evaluating f_EM point by point. One lock per mode: a mode's fill and
    /// its boundary search run one after the other, so the locks are never contended.
    slices: Vec<std::sync::Mutex<(usize, Vec<f64>)>>,
}

impl<'a> ModalProblem<'a> {
    /// Builds the control sets and their fuel for every stage and mode.
    pub fn new(
        stages: Vec<Stage>,
        fuel: &'a dyn FuelMap,
        em: &'a dyn SocMap,
        setup: &ModalSetup,
        grid: &RegularGrid,
    ) -> Result<Self> {
        let dp = &setup.dp;
        if dp.control_points < 2 {
            return Err(Error::config(
                "study",
                "optimize.control_points",
                "needs at least 2 points",
            ));
        }
        setup.costs.check()?;
        let gears: Vec<Option<u32>> = match &setup.gears {
            GearChoice::FromTrace => vec![None],
            GearChoice::Optimize(g) => {
                if g.is_empty() || g.windows(2).any(|w| w[0] >= w[1]) {
                    return Err(Error::config(
                        "study",
                        "optimize.gears",
                        format!("needs at least one gear, strictly ascending (got {g:?})"),
                    ));
                }
                g.iter().map(|&x| Some(x)).collect()
            }
        };
        let modes = 2 * gears.len();
        if modes > capsimo_dp::MAX_MODES {
            return Err(Error::config(
                "study",
                "optimize.gears",
                format!(
                    "{} gears give {modes} modes; at most {} are possible",
                    gears.len(),
                    capsimo_dp::MAX_MODES
                ),
            ));
        }
        let n = stages.len();
        let per = dp.control_points + 2;
        let cap = n
            .checked_mul(modes)
            .and_then(|x| x.checked_mul(per))
            .ok_or_else(|| Error::config("study", "optimize.control_points", "the control sets overflow"))?;
        let mut controls_n: Vec<f64> = Vec::new();
        let mut fuel_kg: Vec<f64> = Vec::new();
        controls_n
            .try_reserve_exact(cap)
            .and_then(|_| fuel_kg.try_reserve_exact(cap))
            .map_err(|_| Error::TooLarge(format!("cannot allocate the control sets ({cap} × 16 bytes)")))?;
        let mut offsets = Vec::with_capacity(n * modes + 1);
        let mut alive = Vec::with_capacity(n * modes);
        offsets.push(0);
        let off_tol = engine_off_tol_n(fuel);
        let idle = fuel.idle_fuel_kg_s();
        for (k, s0) in stages.iter().enumerate() {
            let mut any_stage = false;
            for g in &gears {
                let s = Stage {
                    gear: g.unwrap_or(s0.gear),
                    ..*s0
                };
                for e in 0..2 {
                    let start = controls_n.len();
                    mode_controls(&s, e == 1, fuel, em, dp, off_tol, idle, &mut controls_n, &mut fuel_kg);
                    let any = fuel_kg[start..].iter().any(|c| c.is_finite());
                    any_stage |= any;
                    alive.push(any);
                    offsets.push(controls_n.len());
                }
            }
            if !any_stage {
                return Err(Error::Infeasible {
                    step: k,
                    time_s: s0.t_s,
                    constraint: "power balance (4) with (26a-26c)".to_string(),
                    message: format!(
                        "v_w = {:.3} m/s, F_w = {:.1} N: no engine state and gear can drive this stage",
                        s0.v_mps, s0.f_w_n
                    ),
                });
            }
        }
        let mut nu = vec![1usize; modes];
        for k in 0..n {
            for (m, slot) in nu.iter_mut().enumerate() {
                let i = k * modes + m;
                *slot = (*slot).max(offsets[i + 1] - offsets[i]);
            }
        }
        Ok(ModalProblem {
            slices: (0..modes)
                .map(|_| std::sync::Mutex::new((usize::MAX, Vec::new())))
                .collect(),
            rates: SocGridRates::new(em, &grid.values()),
            grid: *grid,
            stages,
            fuel,
            em,
            gears,
            controls_n,
            fuel_kg,
            offsets,
            alive,
            nu,
            costs: setup.costs,
            soc_min: dp.soc_min,
            soc_max: dp.soc_max,
        })
    }

    /// Number of modes (2 per gear slot).
    pub fn mode_count(&self) -> usize {
        2 * self.gears.len()
    }

    /// The gears of the slots (`None` = the trace's).
    pub fn gears(&self) -> &[Option<u32>] {
        &self.gears
    }

    /// Whether the engine is on in mode `m`.
    pub fn engine_on(m: usize) -> bool {
        m % 2 == 1
    }

    /// The gear engaged in mode `m` at stage `k`.
    pub fn gear(&self, k: usize, m: usize) -> u32 {
        self.gears[m / 2].unwrap_or(self.stages[k].gear)
    }

    /// The stage `k` as mode `m` drives it (its gear).
    pub fn stage_in(&self, k: usize, m: usize) -> Stage {
        Stage {
            gear: self.gear(k, m),
            ..self.stages[k]
        }
    }

    /// EM forces [N] of stage `k` in mode `m`, ascending.
    pub fn controls_n(&self, k: usize, m: usize) -> &[f64] {
        let i = k * self.mode_count() + m;
        &self.controls_n[self.offsets[i]..self.offsets[i + 1]]
    }

    /// Fuel [kg] over stage `k` in mode `m` for each control (+∞ = infeasible).
    pub fn fuel_kg(&self, k: usize, m: usize) -> &[f64] {
        let i = k * self.mode_count() + m;
        &self.fuel_kg[self.offsets[i]..self.offsets[i + 1]]
    }

    /// The mode the run starts in: engine off, neutral when gears are optimised and neutral is
    /// one of them (eq. 26), else the lowest gear.
    pub fn initial_mode(&self) -> usize {
        0
    }

    /// Fuel [kg] and soc at the end of stage `k` in mode `m` with EM force `f_em_n` from `soc`
    /// (after any switch shift), evaluated on the maps at an arbitrary force; NaN/∞ where infeasible.
    pub fn step(&self, k: usize, m: usize, soc: f64, f_em_n: f64) -> (f64, f64, Split) {
        let s = self.stage_in(k, m);
        let on = Self::engine_on(m);
        let (fuel, split) = stage_fuel(
            &s,
            on,
            f_em_n,
            self.fuel,
            engine_off_tol_n(self.fuel),
            self.fuel.idle_fuel_kg_s(),
        );
        let soc_next = soc + s.dt_s * soc_rate_per_s(self.em, &s, split.f_em_n, soc);
        (fuel, soc_next, split)
    }

    /// The soc window [soc_min, soc_max] (for `problem::PowertrainProblem`).
    pub fn soc_window(&self) -> (f64, f64) {
        (self.soc_min, self.soc_max)
    }

    /// The switching costs and the soc a start draws (for `problem::PowertrainProblem`).
    pub fn switch_costs(&self) -> SwitchCosts {
        self.costs
    }

    /// The switch cost and soc shift from mode `a` to mode `b`.
    fn switch(&self, a: usize, b: usize) -> (f64, f64) {
        let (ea, eb) = (Self::engine_on(a), Self::engine_on(b));
        let mut c = 0.0;
        let mut dx = 0.0;
        if !ea && eb {
            c += self.costs.start_kg;
            dx -= self.costs.start_soc;
        } else if ea && !eb {
            c += self.costs.stop_kg;
        }
        if self.gears[a / 2] != self.gears[b / 2] {
            c += self.costs.shift_kg;
        }
        (c, dx)
    }
}

/// The fuel [kg over the stage] and split of one control; +∞ fuel where infeasible.
fn stage_fuel(s: &Stage, on: bool, f_em_n: f64, fuel: &dyn FuelMap, off_tol: f64, idle: Option<f64>) -> (f64, Split) {
    let brk = |f_em: f64, f_ice: f64| (s.f_w_n - f_em - f_ice).min(0.0);
    if s.standstill() || s.gear == 0 {
        let split = Split {
            f_ice_n: 0.0,
            f_em_n: 0.0,
            f_brk_n: s.f_w_n.min(0.0),
        };
        if !s.standstill() && s.f_w_n > 1e-6 {
            return (f64::INFINITY, split);
        }
        let c = if on {
            idle.map_or(f64::INFINITY, |m| m * s.dt_s)
        } else {
            0.0
        };
        return (c, split);
    }
    if !on {
        // Pure electric: the machine takes F_w where it is traction, the brakes the rest.
        let f_em = if s.f_w_n > 0.0 { s.f_w_n } else { f_em_n };
        return (
            0.0,
            Split {
                f_ice_n: 0.0,
                f_em_n: f_em,
                f_brk_n: brk(f_em, 0.0),
            },
        );
    }
    let mut f_ice = (s.f_w_n - f_em_n).max(0.0);
    if f_ice <= off_tol {
        f_ice = 0.0;
    }
    let m = fuel.fuel_kg_s(s.gear, s.v_mps, f_ice);
    let c = if m.is_finite() {
        m.max(0.0) * s.dt_s
    } else {
        f64::INFINITY
    };
    (
        c,
        Split {
            f_ice_n: f_ice,
            f_em_n,
            f_brk_n: brk(f_em_n, f_ice),
        },
    )
}

/// Appends the controls and fuel of one stage (gear already in `s`) and engine state.
#[allow(clippy::too_many_arguments)]
fn mode_controls(
    s: &Stage,
    on: bool,
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    dp: &DpSetup,
    off_tol: f64,
    idle: Option<f64>,
    u: &mut Vec<f64>,
    c: &mut Vec<f64>,
) {
    let start = u.len();
    let push_costs = |u: &mut Vec<f64>, c: &mut Vec<f64>| {
        for &f in &u[start..] {
            c.push(stage_fuel(s, on, f, fuel, off_tol, idle).0);
        }
    };
    if s.standstill() || s.gear == 0 {
        u.push(0.0);
        push_costs(u, c);
        return;
    }
    let env = em_envelope(em, s, dp.soc_min, dp.soc_max);
    if s.f_w_n <= 0.0 {
        let (lo, hi) = match env {
            Some((lo, hi)) if lo < 0.0 => (lo.max(s.f_w_n), hi.min(0.0).max(lo.max(s.f_w_n))),
            _ => (0.0, 0.0),
        };
        control_set(u, lo, hi, dp.control_points, s.f_w_n);
        push_costs(u, c);
        return;
    }
    if !on {
        u.push(s.f_w_n);
        if !dp.electric_driving {
            c.push(f64::INFINITY);
            return;
        }
        // Outside the machine's envelope the soc rate is NaN; mark it infeasible here already.
        let reachable = env.is_some_and(|(lo, hi)| s.f_w_n >= lo && s.f_w_n <= hi);
        c.push(if reachable { 0.0 } else { f64::INFINITY });
        return;
    }
    let Some((_, ice_max)) = fuel.ice_force_limits_n(s.gear, s.v_mps) else {
        u.push(s.f_w_n);
        c.push(f64::INFINITY);
        return;
    };
    let (em_lo, em_hi) = env.unwrap_or((0.0, 0.0));
    let lo = em_lo.max(s.f_w_n - ice_max.max(0.0));
    let hi = em_hi.min(s.f_w_n);
    if lo > hi {
        u.push(s.f_w_n);
        c.push(f64::INFINITY);
        return;
    }
    control_set(u, lo, hi, dp.control_points, s.f_w_n);
    push_costs(u, c);
}

impl ModeProblem for ModalProblem<'_> {
    fn stages(&self) -> usize {
        self.stages.len()
    }
    fn modes(&self) -> usize {
        self.mode_count()
    }
    fn controls(&self, m: usize) -> usize {
        self.nu[m]
    }
    fn cost_layout(&self, _m: usize) -> CostLayout {
        CostLayout::PerControl
    }
    fn next_bounds(&self, _k: usize) -> (f64, f64) {
        (self.soc_min, self.soc_max)
    }
    fn mode_feasible(&self, k: usize, m: usize) -> bool {
        self.alive[k * self.mode_count() + m]
    }
    fn switches(&self, _k: usize, from: usize, out: &mut Vec<Switch>) {
        let gf = self.gears[from / 2];
        for (slot, g) in self.gears.iter().enumerate() {
            if let (Some(a), Some(b)) = (gf, *g) {
                if b > a + MAX_UPSHIFT {
                    continue;
                }
            }
            for e in 0..2 {
                let to = 2 * slot + e;
                let (c, dx) = self.switch(from, to);
                out.push(Switch::with_shift(to, c, dx));
            }
        }
    }
    fn fill(&self, k: usize, m: usize, grid: &RegularGrid, t: &mut StageTables) -> std::result::Result<(), DpError> {
        let nu = t.nu();
        let (cost, dx) = t.tables_mut();
        let fk = self.fuel_kg(k, m);
        let u = self.controls_n(k, m);
        cost[..fk.len()].copy_from_slice(fk);
        cost[fk.len()..].fill(f64::INFINITY);
        let s = self.stage_in(k, m);
        if let Some(rates) = self
            .rates
            .as_ref()
            .filter(|r| r.len() == grid.len() && *grid == self.grid)
        {
            // Taken out of the thread-local while in use: fill_stage runs on rayon, and a worker
            // waiting inside it may start another fill on this thread (which then gets a fresh
            // buffer instead of a borrow conflict).
            // Only the controls this stage has: the padding's cost is +inf, so the kernel, the
            // boundary lines and the forward pass never read its increments.
            let mut slice = self.slices[m].lock().unwrap_or_else(|e| e.into_inner());
            let (stage, levels) = &mut *slice;
            rates.fill_stage_unpadded(self.em, &s, u, nu, s.dt_s, levels, dx);
            *stage = if s.gear == 0 { usize::MAX } else { k };
            return Ok(());
        }
        for i in 0..grid.len() {
            let soc = grid.value(i);
            let row = &mut dx[i * nu..(i + 1) * nu];
            for (d, &f) in row.iter_mut().zip(u) {
                *d = s.dt_s * soc_rate_per_s(self.em, &s, f, soc);
            }
            row[u.len()..].fill(f64::INFINITY);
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
        let fk = self.fuel_kg(k, m);
        cost[..fk.len()].copy_from_slice(fk);
        cost[fk.len()..].fill(f64::INFINITY);
        let s = self.stage_in(k, m);
        let u = self.controls_n(k, m);
        dx[fk.len()..].fill(f64::INFINITY);
        if let Some(rates) = self.rates.as_ref() {
            let slice = self.slices[m].lock().unwrap_or_else(|e| e.into_inner());
            if slice.0 == k && rates.row_at(self.em, &s, u, s.dt_s, &slice.1, x, dx) {
                return Ok(());
            }
        }
        for (d, &f) in dx.iter_mut().zip(u) {
            *d = s.dt_s * soc_rate_per_s(self.em, &s, f, x);
        }
        Ok(())
    }
}

/// The multi-state optimum: the plan (engine state, gear, EM force per stage) and its run.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ModalOptimum {
    /// The quasi-static run of the plan (soc, split, fuel per stage; fuel without switching costs).
    pub run: Run,
    /// EM force per stage [N].
    pub f_em_n: Vec<f64>,
    /// Engine on during stage k.
    pub engine_on: Vec<bool>,
    /// Gear during stage k (0 = neutral).
    pub gear: Vec<u32>,
    /// Engine starts, stops and gear changes of the plan (the trace's own shifts not counted
    /// with gears from the trace).
    pub starts: usize,
    pub stops: usize,
    pub shifts: usize,
    /// Fuel [kg] of the run plus the switching costs charged: what the criterion counts.
    pub criterion_kg: f64,
    /// Cost the DP predicted from soc_0 [kg, switching and terminal cost included].
    pub predicted_cost_kg: f64,
    pub soc_points: usize,
    pub control_points: usize,
    pub modes: usize,
    pub stages: usize,
    /// Wall times [s]: building the problem (control sets and fuel), backward pass, forward pass.
    pub build_s: f64,
    pub backward_s: f64,
    pub forward_s: f64,
    /// Backward-pass phases [s] (summed over modes): table fill, kernel, boundary lines, switching.
    pub fill_s: f64,
    pub kernel_s: f64,
    pub lines_s: f64,
    pub switching_s: f64,
    /// State-control evaluations of the backward pass.
    pub evaluations: u64,
    /// Memory of the solve [bytes]: stored cost-to-go and policy (held by the solution), and the
    /// upper bound on the backward pass's working memory ([`modal_memory`], known before solving).
    pub memory_cost_to_go: u64,
    pub memory_policy: u64,
    pub memory_working: u64,
    /// What the reader must know about this optimum (e.g. an exact final soc the landing could
    /// not reach); empty when there is nothing to say.
    #[serde(default)]
    pub notes: Vec<String>,
    /// Whether the gear was a DP state (`gear` then is the plan's choice, which a replay
    /// commands); false: the trace's gears.
    #[serde(default)]
    pub gears_optimised: bool,
    /// The switching costs the criterion charged.
    #[serde(default)]
    pub costs: SwitchCosts,
    /// Where a cost the study gave as `"measured"` came from: what one start, stop and shift cost
    /// in the dynamic model, measured through the model at the speeds it names.
    #[serde(default)]
    pub measured_costs: Option<super::switching::SwitchMeasurement>,
}

/// The memory a multi-state solve of `stages` stages needs, before building anything.
pub fn modal_memory(stages: usize, setup: &ModalSetup) -> Result<ModeMemory> {
    let slots = match &setup.gears {
        GearChoice::FromTrace => 1,
        GearChoice::Optimize(g) => g.len(),
    };
    mode_memory(
        stages,
        2 * slots,
        setup.dp.soc_points,
        setup.dp.control_points + 2,
        setup.storage,
    )
    .map_err(|e| Error::TooLarge(format!("memory estimate: {e}")))
}

/// The DP terminal for the multi-state problem (see [`FinalSoc`]).
fn terminal(f: FinalSoc, h: f64) -> ModeTerminal {
    ModeTerminal::new(f.terminal(h))
}

/// Solves eq. 26 (parallel HEV) on `stages` with the maps `fuel` and `em`.
pub fn optimize_modal(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    setup: &ModalSetup,
) -> Result<ModalOptimum> {
    let dp = &setup.dp;
    super::check_window(dp)?;
    let t0 = Instant::now();
    let grid = RegularGrid::new(dp.soc_min, dp.soc_max, dp.soc_points)
        .map_err(|e| Error::config("study", "optimize.soc_points", e.to_string()))?;
    let p = ModalProblem::new(stages.to_vec(), fuel, em, setup, &grid)?;
    let build_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let sol = backward_modes(&p, &grid, &terminal(dp.final_soc, grid.step()), setup.storage)
        .map_err(|e| dp_error(e, stages, dp, false))?;
    let backward_s = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let m0 = p.initial_mode();
    let traj = sol
        .forward(&p, m0, dp.soc_initial)
        .map_err(|e| dp_error(e, stages, dp, true))?;
    let n = p.stages.len();
    let mut f_em_n = Vec::with_capacity(n);
    let mut engine_on = Vec::with_capacity(n);
    let mut gear = Vec::with_capacity(n);
    for k in 0..n {
        let m = traj.mode[k + 1];
        f_em_n.push(p.controls_n(k, m).get(traj.u[k]).copied().unwrap_or(0.0));
        engine_on.push(ModalProblem::engine_on(m));
        gear.push(p.gear(k, m));
    }
    let modes: Vec<usize> = traj.mode[1..].to_vec();
    if let FinalSoc::Exact { soc_f } = dp.final_soc {
        land_modal(&p, dp.soc_initial, soc_f, &modes, &mut f_em_n)?;
    }
    let run = simulate_modal(&p, dp.soc_initial, &modes, &f_em_n)?;
    let forward_s = t2.elapsed().as_secs_f64();
    let mut notes = Vec::new();
    if let FinalSoc::Exact { soc_f } = dp.final_soc {
        // The DP solves for soc_f ± one grid step; the landing moves the run onto soc_f when
        // some stage's EM force can. Say so when none could (e.g. a restricted gear set).
        let miss = run.soc_final() - soc_f;
        if miss.is_nan() || miss.abs() > 1e-9 {
            notes.push(format!(
                "the exact final soc {soc_f} was not reached: the plan ends at soc {:.4} ({:+.4}, within the DP's \
                 window of one soc step {:.4}); no stage's EM force could land it exactly",
                run.soc_final(),
                miss,
                grid.step()
            ));
        }
    }
    let (mut starts, mut stops, mut shifts) = (0, 0, 0);
    let mut switching_kg = 0.0;
    for k in 0..n {
        let (a, b) = (traj.mode[k], traj.mode[k + 1]);
        match (ModalProblem::engine_on(a), ModalProblem::engine_on(b)) {
            (false, true) => starts += 1,
            (true, false) => stops += 1,
            _ => {}
        }
        if p.gears[a / 2] != p.gears[b / 2] {
            shifts += 1;
        }
        switching_kg += p.switch(a, b).0;
    }
    let stats: ModeStats = *sol.stats();
    let mem = sol.memory();
    Ok(ModalOptimum {
        criterion_kg: run.fuel_kg + switching_kg,
        run,
        f_em_n,
        engine_on,
        gear,
        starts,
        stops,
        shifts,
        predicted_cost_kg: traj.total_cost,
        soc_points: grid.len(),
        control_points: dp.control_points,
        modes: p.mode_count(),
        stages: n,
        build_s,
        backward_s,
        forward_s,
        fill_s: stats.fill.as_secs_f64(),
        kernel_s: stats.kernel.as_secs_f64(),
        lines_s: stats.lines.as_secs_f64(),
        switching_s: stats.switching.as_secs_f64(),
        evaluations: stats.evaluations,
        memory_cost_to_go: mem.cost_to_go,
        memory_policy: mem.policy,
        memory_working: modal_memory(n, setup).map_or(0, |m| m.working),
        notes,
        gears_optimised: matches!(setup.gears, GearChoice::Optimize(_)),
        costs: setup.costs,
        measured_costs: None,
    })
}

/// The multi-state optimum the study's `[optimize]` table asks for (`states` with `engine`), or
/// None when its only state is soc; `map_gears` are f_ICE's gears (the default gear set). A cost
/// the study gives as `"measured"` is refused here (no model to measure it on): see
/// [`evaluate_multi_state_with`].
pub fn evaluate_multi_state(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    o: &crate::study::OptimizeSettings,
    map_gears: &[u32],
) -> Result<Option<ModalOptimum>> {
    evaluate_multi_state_with(stages, fuel, em, o, map_gears, None, None)
}

/// The switching costs of the study's `[optimize]` table, with each `"measured"` one taken from
/// `measured` (what one switch costs in the dynamic model, [`super::switching`]): its fuel
/// equivalent, the charge it draws valued at `kg_per_soc` (the study's charge-correction slope).
/// Without a slope (a charge-depleting study) a start's charge becomes `start_soc` (the DP values
/// it itself) and a stop's or shift's charge is not charged (said in the notes). A measured cost
/// below zero is charged as 0 (said in the notes). Returns the costs and the notes.
pub fn resolve_switch_costs(
    o: &crate::study::OptimizeSettings,
    measured: Option<&super::switching::SwitchMeasurement>,
    kg_per_soc: Option<f64>,
) -> Result<(SwitchCosts, Vec<String>)> {
    use crate::study::SwitchCost;
    let mut notes = Vec::new();
    let (start, stop) = o.start_stop_kg();
    let shift = o.shift_kg();
    let field_start = if o.c1_kg.is_some() {
        "optimize.c1_kg"
    } else {
        "optimize.engine_start_kg"
    };
    let field_stop = if o.c1_kg.is_some() {
        "optimize.c1_kg"
    } else {
        "optimize.engine_stop_kg"
    };
    let need = |field: &str| -> Result<&super::switching::SwitchMeasurement> {
        measured.ok_or_else(|| {
            Error::config(
                "study",
                field,
                "\"measured\" needs the switching costs measured through the configuration's dynamic model \
                 (capsimo::optimize::switching::measure_switch_costs), and none was made here (maps from \
                 elsewhere have no model to measure on): give the cost in kg of fuel",
            )
        })
    };
    let equivalent = |what: &str, c: &super::switching::MeanCost, notes: &mut Vec<String>| -> f64 {
        let kg = match kg_per_soc {
            Some(b) => super::switching::SwitchMeasurement::fuel_equivalent_kg(c, b),
            None => {
                if c.soc != 0.0 && what != "start" {
                    notes.push(format!(
                        "the measured {what} moves soc by {:+.3e}; without a charge-correction slope it is not charged",
                        c.soc
                    ));
                }
                c.fuel_kg
            }
        };
        if kg < 0.0 {
            notes.push(format!(
                "the measured {what} costs {kg:.3e} kg (fuel {:.3e} kg, soc {:+.3e}): below zero, charged as 0",
                c.fuel_kg, c.soc
            ));
            0.0
        } else {
            kg
        }
    };
    let mut costs = SwitchCosts {
        start_kg: 0.0,
        stop_kg: 0.0,
        shift_kg: 0.0,
        start_soc: o.engine_start_soc,
    };
    match start {
        SwitchCost::Kg(x) => costs.start_kg = x,
        SwitchCost::Measured => {
            let m = need(field_start)?;
            costs.start_kg = equivalent("start", &m.start, &mut notes);
            if kg_per_soc.is_none() {
                costs.start_soc += (-m.start.soc).max(0.0);
            }
        }
    }
    match stop {
        SwitchCost::Kg(x) => costs.stop_kg = x,
        SwitchCost::Measured => {
            let m = need(field_stop)?;
            costs.stop_kg = equivalent("stop", &m.stop, &mut notes);
        }
    }
    match shift {
        SwitchCost::Kg(x) => costs.shift_kg = x,
        SwitchCost::Measured => {
            let m = need("optimize.c2_kg")?;
            match &m.shift {
                Some(c) => costs.shift_kg = equivalent("gear shift", c, &mut notes),
                None => {
                    return Err(Error::config(
                        "study",
                        "optimize.c2_kg",
                        format!(
                            "\"measured\": no gear shift could be measured on model '{}' ({}); give c2 in kg",
                            m.model,
                            m.notes.join("; ")
                        ),
                    ))
                }
            }
        }
    }
    Ok((costs, notes))
}

/// As [`evaluate_multi_state`], with the costs the study gives as `"measured"` taken from
/// `measured` ([`resolve_switch_costs`]); the measurement is kept in the optimum
/// (`measured_costs`), its notes in the optimum's notes.
pub fn evaluate_multi_state_with(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    o: &crate::study::OptimizeSettings,
    map_gears: &[u32],
    measured: Option<&super::switching::SwitchMeasurement>,
    kg_per_soc: Option<f64>,
) -> Result<Option<ModalOptimum>> {
    match ModalSetup::from_settings(o, map_gears) {
        Some(mut setup) => {
            if let GearChoice::Optimize(g) = &setup.gears {
                if let Some(bad) = g.iter().find(|&&x| x != 0 && !map_gears.contains(&x)) {
                    return Err(Error::config(
                        "study",
                        "optimize.gears",
                        format!("gear {bad} is not one of f_ICE's gears {map_gears:?} (0 is neutral)"),
                    ));
                }
            }
            let (costs, notes) = resolve_switch_costs(o, measured, kg_per_soc)?;
            setup.costs = costs;
            let mut opt = optimize_modal(stages, fuel, em, &setup)?;
            if o.measures_switch_costs() {
                opt.measured_costs = measured.cloned();
            }
            opt.notes.extend(notes);
            Ok(Some(opt))
        }
        None => Ok(None),
    }
}

/// Runs a plan (mode during each stage, EM force) on the quasi-static model from `soc0`:
/// switching soc shifts applied, fuel from the maps at the actual forces. Errors name the step.
pub fn simulate_modal(p: &ModalProblem<'_>, soc0: f64, modes: &[usize], f_em_n: &[f64]) -> Result<Run> {
    let n = p.stages.len();
    if modes.len() != n || f_em_n.len() != n {
        return Err(Error::LengthMismatch(format!(
            "a plan of {} modes and {} forces for {n} stages",
            modes.len(),
            f_em_n.len()
        )));
    }
    let mut time_s = Vec::with_capacity(n + 1);
    let mut soc = Vec::with_capacity(n + 1);
    let mut split = Vec::with_capacity(n);
    let mut fuel_kg_s = Vec::with_capacity(n);
    let (mut total, mut dist) = (0.0, 0.0);
    let mut x = soc0;
    let mut prev = p.initial_mode();
    soc.push(x);
    for k in 0..n {
        let s = p.stages[k];
        time_s.push(s.t_s);
        let m = modes[k];
        x += p.switch(prev, m).1;
        let (c, next, sp) = p.step(k, m, x, f_em_n[k]);
        if !(c.is_finite() && next.is_finite()) {
            return Err(Error::Infeasible {
                step: k,
                time_s: s.t_s,
                constraint: "the plan's mode and EM force inside f_ICE and f_EM".to_string(),
                message: format!(
                    "engine {}, gear {}, F_EM = {:.1} N at soc {x:.4}: outside the maps",
                    if ModalProblem::engine_on(m) { "on" } else { "off" },
                    p.gear(k, m),
                    f_em_n[k]
                ),
            });
        }
        x = next;
        soc.push(x);
        split.push(sp);
        fuel_kg_s.push(c / s.dt_s);
        total += c;
        dist += s.v_mps * s.dt_s;
        prev = m;
    }
    time_s.push(p.stages.last().map_or(0.0, |s| s.t_s + s.dt_s));
    Ok(Run {
        time_s,
        soc,
        split,
        fuel_kg_s,
        fuel_kg: total,
        distance_m: dist,
    })
}

/// Moves the final soc of a plan exactly onto `soc_f` (the multi-state analogue of
/// [`super::land_exactly`]): the DP's run ends within one grid step of it (the boundary-line
/// window soc_f ± h); walking back from the last stage, the EM force of a stage with a force
/// range in its planned mode is re-solved by bisection within that range so that the run ends
/// at soc_f. The modes stay as planned (an engine-off traction stage has the single control
/// F_w and is skipped: moving it would start the engine).
fn land_modal(p: &ModalProblem<'_>, soc0: f64, soc_f: f64, modes: &[usize], f_em_n: &mut [f64]) -> Result<()> {
    // soc at the start of each stage of the plan: stages before the one being re-solved keep
    // their forces, so each trial simulates only from that stage on.
    let n = modes.len();
    let mut prefix = Vec::with_capacity(n + 1);
    {
        let mut x = soc0;
        let mut prev = p.initial_mode();
        for (k, (&m, &u)) in modes.iter().zip(f_em_n.iter()).enumerate() {
            prefix.push(x);
            x += p.switch(prev, m).1;
            let (c, next, _) = p.step(k, m, x, u);
            x = if c.is_finite() { next } else { f64::NAN };
            prev = m;
        }
        prefix.push(x);
    }
    let end_from = |from: usize, f: &[f64]| -> f64 {
        let mut x = prefix[from];
        let mut prev = if from == 0 { p.initial_mode() } else { modes[from - 1] };
        for k in from..n {
            let m = modes[k];
            x += p.switch(prev, m).1;
            let (c, next, _) = p.step(k, m, x, f[k]);
            if !c.is_finite() {
                return f64::NAN;
            }
            x = next;
            prev = m;
        }
        x
    };
    let end = |f: &[f64]| end_from(0, f);
    let start = end(f_em_n);
    if !start.is_finite() || (start - soc_f).abs() <= 1e-12 {
        return Ok(());
    }
    // More EM force discharges more: the end soc falls as F_EM rises.
    let want_more = start > soc_f;
    let mut trial = f_em_n.to_vec();
    for k in (0..p.stages.len()).rev() {
        let u = p.controls_n(k, modes[k]);
        if u.len() < 2 {
            continue;
        }
        let keep = trial[k];
        let limit = if want_more { u[u.len() - 1] } else { u[0] };
        trial[k] = limit;
        let el = end_from(k, &trial);
        let reached = el.is_finite() && if want_more { el <= soc_f } else { el >= soc_f };
        if !reached {
            trial[k] = keep;
            continue;
        }
        let (mut a, mut b) = (keep, limit);
        for _ in 0..100 {
            let mid = 0.5 * (a + b);
            trial[k] = mid;
            let e = end_from(k, &trial);
            let short = e.is_finite() && if want_more { e > soc_f } else { e < soc_f };
            if short {
                a = mid;
            } else {
                b = mid;
            }
        }
        trial[k] = b;
        if end_from(k, &trial).is_finite() {
            f_em_n.copy_from_slice(&trial);
            return Ok(());
        }
        trial[k] = keep;
    }
    // Nothing could move it: the DP's window of one grid step stands (documented).
    Ok(())
}
