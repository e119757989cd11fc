//! Quasi-static (backward) models of the parallel powertrain and of the
//! conventional car (paper Section 3.2, eq. 4–6): the power balance on the
//! dynamic model's true v_w, F_w and gear, the maps f_ICE and f_EM behind two
//! small traits, the per-stage control sets of the optimizer and the fuel and
//! soc bookkeeping that the optimizer, the replay and the report share.
//!
//! Modelling decisions (documented in GUIDE.md as well):
//! * The single control is the EM force F_EM; for a given F_EM the engine
//!   supplies F_ICE = max(F_w − F_EM, 0) and the friction brakes take the rest
//!   (F_brk = F_w − F_EM − F_ICE ≤ 0). Burning fuel to brake it away again, or
//!   driving the EM beyond F_w into the brakes, is never better, so no other
//!   split is searched. F_EM = F_w (pure electric) and F_EM = 0 (engine alone,
//!   machine idle) are exact members of every stage's control set.
//! * Parallel HEV: F_ICE = 0 means the engine is off and burns nothing
//!   (ṁ_f = 0): the paper's criterion lets the ICE switch on and off
//!   instantly and for free. An engine force the map cannot resolve (below
//!   [`ENGINE_OFF_FRACTION`] of f_ICE's force step) is no force: round-off of
//!   F_w − F_EM never runs the engine.
//! * Conventional car: its engine cannot stop, so its replay burns what its
//!   own f_ICE says everywhere — at F_w ≤ 0 the map's value at (γ, v, F_w)
//!   (fuel cut-off ≈ 0 or idling, as the map knows; the brakes take what lies
//!   beyond F_ICE,min), at standstill and in neutral the idle flow
//!   ([`FuelMap::idle_fuel_kg_s`], the map's no-load point at v_w = 0). The
//!   improvement thus includes what stop-start saves, as it does on the
//!   real cars (see [`simulate_conventional`]).
//! * Standstill (v_w below [`STANDSTILL_MPS`] averaged over a stage): no power
//!   flows; the HEV burns nothing (the conventional car idles) and the machine
//!   gives no force: d soc/dt = f_EM(γ, v, 0, soc).
//! * The machine at zero force: f_EM(γ, v, 0, soc) where f_EM has that point;
//!   where it has not (above the speeds the machine alone can hold, or a soc
//!   level that cannot hold this speed), the no-traction drain f_aux(γ, v, soc)
//!   (auxiliaries and the idle machine, measured through the model); in neutral
//!   the drain at rest ([`SocMap::no_traction_drain_per_s`]). Only a map set
//!   without a drain map leaves d soc/dt = 0 there (reported). Any other point
//!   outside a map's region is infeasible, and so is a soc level's hole.
//! * Launch: per gear, below the lowest speed line f_ICE defines, the engine
//!   runs as on that line (the clutch slipping at idle, see [`IceMap::with_launch`]).

mod maps;
mod soc_table;
mod trace;

pub use maps::{EmMap, IceMap};
#[cfg(test)]
pub(crate) use soc_table::tests as soc_table_tests;
pub use soc_table::SocGridRates;
pub use trace::{trapz, Trace, TRACE_COLUMNS};

use crate::{Error, Result};

/// Fuel density [kg/l] used to convert kg to litres (gasoline, ADVISOR's value).
pub const FUEL_DENSITY_KG_PER_L: f64 = 0.749;

/// Lower heating value of the fuel [J/kg] (gasoline, ADVISOR's value), for efficiencies.
pub const FUEL_LHV_J_PER_KG: f64 = 42.6e6;

/// Below this stage-average wheel speed [m/s] the vehicle is at standstill.
pub const STANDSTILL_MPS: f64 = 0.05;

/// f_ICE (eq. 6): fuel flow of the powertrain driven by the engine alone.
pub trait FuelMap: Send + Sync {
    /// ṁ_f [kg/s] at gear γ, wheel speed v [m/s] and engine force at the wheels
    /// F_ICE [N]; NaN outside the operating region.
    fn fuel_kg_s(&self, gear: u32, v_mps: f64, f_ice_n: f64) -> f64;
    /// [F_ICE,min, F_ICE,max] [N] at (γ, v), or None where the engine cannot run.
    fn ice_force_limits_n(&self, gear: u32, v_mps: f64) -> Option<(f64, f64)>;
    /// ṁ_f [kg/s] of the engine idling with no load on the wheels (standstill,
    /// neutral), or None where the map does not tell. The default reads
    /// f_ICE(1, 0, 0).
    fn idle_fuel_kg_s(&self) -> Option<f64> {
        let m = self.fuel_kg_s(1, 0.0, 0.0);
        (m.is_finite() && m >= 0.0).then_some(m)
    }
    /// The force resolution of the map [N] (its force step): an engine force
    /// below [`ENGINE_OFF_FRACTION`] of it is no force. The default, 1 N, suits
    /// analytic maps.
    fn force_step_n(&self) -> f64 {
        1.0
    }
}

/// An engine force below this fraction of f_ICE's force step is no force (the
/// engine is off): the landing tolerance of map generation, so a force the map
/// itself cannot resolve does not run the engine.
pub const ENGINE_OFF_FRACTION: f64 = 0.01;

/// f_EM (eq. 6): d soc/dt of the powertrain driven by the EM alone.
pub trait SocMap: Send + Sync {
    /// d soc/dt [1/s] at gear γ, v [m/s], EM force at the wheels F_EM [N] and
    /// soc [1]; NaN outside the operating region.
    fn soc_dot_per_s(&self, gear: u32, v_mps: f64, f_em_n: f64, soc: f64) -> f64;
    /// [F_EM,min, F_EM,max] [N] at (γ, v, soc), or None where the EM cannot act.
    fn em_force_limits_n(&self, gear: u32, v_mps: f64, soc: f64) -> Option<(f64, f64)>;
    /// The soc breakpoints b (ascending) between which d soc/dt is linear in
    /// soc at every fixed (γ, v, F_EM) — true of a multilinear map, whose soc
    /// axis they are. None (the default) when that is not known; then every
    /// soc is evaluated on its own. With Some, [`SocMap::locate_soc`] must
    /// describe [`SocMap::soc_dot_per_s`] exactly (up to rounding).
    fn soc_breakpoints(&self) -> Option<&[f64]> {
        None
    }
    /// Where `soc` lies among [`SocMap::soc_breakpoints`]: `(i, t)` with
    /// f(soc) = (1 − t)·f(b_i) + t·f(b_{i+1}), 0 ≤ t < 1, where t = 0 means
    /// f(b_i) alone (b_{i+1} is not read, so a NaN there does not matter);
    /// None where f_EM has no value at this soc. The default searches the
    /// breakpoints with no tolerance.
    fn locate_soc(&self, soc: f64) -> Option<(usize, f64)> {
        self.soc_breakpoints().and_then(|b| locate_in(b, soc))
    }
    /// d soc/dt [1/s] with the machine giving no force and no traction (the
    /// auxiliaries and the idle machine) at (γ, v, soc); γ = 0 (neutral) means
    /// at rest. None where not known (the default).
    fn no_traction_drain_per_s(&self, _gear: u32, _v_mps: f64, _soc: f64) -> Option<f64> {
        None
    }
}

/// `(i, t)` with x = (1 − t)·b_i + t·b_{i+1}, 0 ≤ t < 1 (t = 0 exactly on a
/// breakpoint), for ascending `b`; None outside [b_0, b_last] or for NaN.
pub fn locate_in(b: &[f64], x: f64) -> Option<(usize, f64)> {
    let n = b.len();
    if n == 0 || x.is_nan() || x < b[0] || x > b[n - 1] {
        return None;
    }
    let i = b.partition_point(|&v| v <= x) - 1;
    if i == n - 1 || b[i] == x {
        return Some((i, 0.0));
    }
    let t = (x - b[i]) / (b[i + 1] - b[i]);
    Some(if t >= 1.0 { (i + 1, 0.0) } else { (i, t) })
}

/// One stage of the time grid T: the trace averaged over [t_s, t_s + dt_s].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stage {
    /// Start of the stage [s].
    pub t_s: f64,
    /// Length of the stage [s].
    pub dt_s: f64,
    /// Mean wheel speed [m/s].
    pub v_mps: f64,
    /// Mean wheel force [N].
    pub f_w_n: f64,
    /// The gear engaged for most of the stage (0 = neutral).
    pub gear: u32,
}

impl Stage {
    /// Whether the vehicle stands still in this stage.
    pub fn standstill(&self) -> bool {
        self.v_mps < STANDSTILL_MPS
    }
}

/// Resamples a trace onto the DP time grid: stages of `dt_s` from the first
/// sample (the last one may be shorter), each with the time-mean of the
/// piecewise-linear v_w and F_w and the gear held (zero-order) longest.
pub fn stages_from_trace(trace: &Trace, dt_s: f64) -> Result<Vec<Stage>> {
    trace.validate()?;
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return Err(Error::config(
            "study",
            "optimize.dt_s",
            format!("must be > 0 (got {dt_s})"),
        ));
    }
    let t0 = trace.time_s[0];
    let t_end = trace.time_s[trace.len() - 1];
    // The stage count in f64 first, so an absurd trace or step is an error, not an abort.
    let n_f = ((t_end - t0) / dt_s - 1e-9).ceil().max(1.0);
    let too_many = || {
        Error::config(
            "study",
            "optimize.dt_s",
            format!(
                "{dt_s} s steps over the {} s of trace '{}' make {n_f:e} stages, which cannot be allocated",
                t_end - t0,
                trace.name
            ),
        )
    };
    let bytes = n_f * std::mem::size_of::<Stage>() as f64;
    if bytes.is_nan() || bytes > isize::MAX as f64 {
        return Err(too_many());
    }
    let n = n_f as usize;
    let mut out = Vec::new();
    out.try_reserve_exact(n).map_err(|_| too_many())?;
    for k in 0..n {
        let a = t0 + k as f64 * dt_s;
        let b = (a + dt_s).min(t_end);
        if b - a <= 1e-12 {
            break;
        }
        let v = mean_linear(&trace.time_s, &trace.v_w_mps, a, b);
        let f = mean_linear(&trace.time_s, &trace.f_w_n, a, b);
        let gear = dominant_gear(&trace.time_s, &trace.gear, a, b);
        out.push(Stage {
            t_s: a,
            dt_s: b - a,
            v_mps: v,
            f_w_n: f,
            gear,
        });
    }
    Ok(out)
}

/// Value of the piecewise-linear interpolant of (t, y) at x (held outside).
fn interp(t: &[f64], y: &[f64], x: f64) -> f64 {
    let n = t.len();
    if x <= t[0] {
        return y[0];
    }
    if x >= t[n - 1] {
        return y[n - 1];
    }
    let i = t.partition_point(|&ti| ti <= x) - 1;
    let w = (x - t[i]) / (t[i + 1] - t[i]);
    y[i] + w * (y[i + 1] - y[i])
}

/// Time-mean of the piecewise-linear interpolant of (t, y) over [a, b] (exact).
pub(crate) fn mean_linear(t: &[f64], y: &[f64], a: f64, b: f64) -> f64 {
    let mut xs = vec![a];
    let lo = t.partition_point(|&ti| ti <= a);
    let hi = t.partition_point(|&ti| ti < b);
    xs.extend_from_slice(&t[lo..hi]);
    xs.push(b);
    let mut s = 0.0;
    for w in xs.windows(2) {
        s += 0.5 * (interp(t, y, w[0]) + interp(t, y, w[1])) * (w[1] - w[0]);
    }
    s / (b - a)
}

/// The gear held longest over [a, b] with the trace's gear as zero-order hold;
/// a non-zero gear wins over neutral whenever one is engaged at all, because a
/// stage that moves with traction needs a connected driveline.
fn dominant_gear(t: &[f64], g: &[u32], a: f64, b: f64) -> u32 {
    let mut time_in: Vec<(u32, f64)> = Vec::new();
    let i0 = t.partition_point(|&ti| ti <= a).saturating_sub(1);
    let mut i = i0;
    while i < t.len() {
        let s = t[i].max(a);
        let e = if i + 1 < t.len() { t[i + 1].min(b) } else { b };
        if e > s {
            match time_in.iter_mut().find(|x| x.0 == g[i]) {
                Some(x) => x.1 += e - s,
                None => time_in.push((g[i], e - s)),
            }
        }
        if i + 1 >= t.len() || t[i + 1] >= b {
            break;
        }
        i += 1;
    }
    let best = |only_engaged: bool| {
        time_in
            .iter()
            .filter(|x| !only_engaged || x.0 != 0)
            .fold(None::<(u32, f64)>, |acc, &x| match acc {
                Some(a) if a.1 >= x.1 => Some(a),
                _ => Some(x),
            })
            .map(|x| x.0)
    };
    best(true).or(best(false)).unwrap_or(g[i0])
}

/// How the wheel force of one stage is split (paper eq. 4).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Split {
    /// Engine force at the wheels [N] (0 = off).
    pub f_ice_n: f64,
    /// EM force at the wheels [N] (negative = regenerating).
    pub f_em_n: f64,
    /// Friction-brake force [N] (≤ 0).
    pub f_brk_n: f64,
}

/// The tolerance below which an engine force is no force for `fuel` [N]
/// ([`ENGINE_OFF_FRACTION`] of its force step).
pub fn engine_off_tol_n(fuel: &dyn FuelMap) -> f64 {
    ENGINE_OFF_FRACTION * fuel.force_step_n()
}

/// The split for a chosen EM force: the engine supplies what the EM does not,
/// the brakes take any surplus (F_brk ≤ 0). An engine force of at most
/// `off_tol_n` is none: the machine takes it (F_EM = F_w, engine off), so that
/// round-off in F_w − F_EM never starts the engine. The conventional car, whose
/// engine never stops, passes 0.
pub fn split_for_em(stage: &Stage, f_em_n: f64, off_tol_n: f64) -> Split {
    if stage.standstill() {
        return Split {
            f_ice_n: 0.0,
            f_em_n: 0.0,
            f_brk_n: stage.f_w_n.min(0.0),
        };
    }
    let mut f_em = f_em_n;
    let mut f_ice = (stage.f_w_n - f_em).max(0.0);
    if f_ice > 0.0 && f_ice <= off_tol_n {
        f_em = stage.f_w_n;
        f_ice = 0.0;
    }
    Split {
        f_ice_n: f_ice,
        f_em_n: f_em,
        f_brk_n: (stage.f_w_n - f_em - f_ice).min(0.0),
    }
}

/// Fuel flow [kg/s] of the engine at a split: 0 when off, NaN when the point
/// is outside f_ICE.
pub fn fuel_flow_kg_s(fuel: &dyn FuelMap, stage: &Stage, f_ice_n: f64) -> f64 {
    if f_ice_n <= 0.0 || stage.standstill() {
        0.0
    } else {
        fuel.fuel_kg_s(stage.gear, stage.v_mps, f_ice_n)
    }
}

/// d soc/dt [1/s] at a split and soc, with the zero-force, neutral and
/// standstill rules of the module docs; NaN when the point is outside f_EM.
pub fn soc_rate_per_s(em: &dyn SocMap, stage: &Stage, f_em_n: f64, soc: f64) -> f64 {
    if stage.gear == 0 {
        return neutral_rate(em, stage, soc);
    }
    let f = effective_em_force_n(stage, f_em_n);
    idle_rule(em, stage, f, soc, em.soc_dot_per_s(stage.gear, stage.v_mps, f, soc))
}

/// In neutral the machine gives no force: the drain at rest (0 where unknown).
fn neutral_rate(em: &dyn SocMap, stage: &Stage, soc: f64) -> f64 {
    em.no_traction_drain_per_s(0, stage.v_mps, soc).unwrap_or(0.0)
}

/// The EM force f_EM is read at: none flows at standstill.
fn effective_em_force_n(stage: &Stage, f_em_n: f64) -> f64 {
    if stage.standstill() {
        0.0
    } else {
        f_em_n
    }
}

/// A machine at zero force where f_EM (with its drain) has no value: the map's
/// no-traction drain if it knows one, else no drain at all (only a map set
/// without a drain map); any other point outside f_EM stays NaN.
fn idle_rule(em: &dyn SocMap, stage: &Stage, f_em_n: f64, soc: f64, r: f64) -> f64 {
    if !r.is_finite() && f_em_n == 0.0 {
        em.no_traction_drain_per_s(stage.gear, stage.v_mps, soc).unwrap_or(0.0)
    } else {
        r
    }
}

/// Whether the d soc/dt of the machine at zero force is unknown at (stage, soc):
/// neither f_EM nor a drain map has a value, so [`soc_rate_per_s`] reads 0 there.
pub fn drain_unknown(em: &dyn SocMap, stage: &Stage, soc: f64) -> bool {
    if stage.gear == 0 {
        return em.no_traction_drain_per_s(0, stage.v_mps, soc).is_none();
    }
    !em.soc_dot_per_s(stage.gear, stage.v_mps, 0.0, soc).is_finite()
        && em.no_traction_drain_per_s(stage.gear, stage.v_mps, soc).is_none()
}

/// Error for a stage the powertrain cannot drive; names the time step and the constraint.
fn infeasible(k: usize, s: &Stage, constraint: &str, detail: String) -> Error {
    Error::Infeasible {
        step: k,
        time_s: s.t_s,
        constraint: constraint.to_string(),
        message: format!(
            "v_w = {:.3} m/s, F_w = {:.1} N, gear {}: {detail}",
            s.v_mps, s.f_w_n, s.gear
        ),
    }
}

/// Number of soc samples used to take the envelope of the EM limits over the
/// soc window of a map that does not declare its soc breakpoints.
const ENVELOPE_SOC_SAMPLES: usize = 5;

/// The EM force range over a soc window: the widest limits found at the
/// window's edges and at every soc breakpoint of f_EM inside it (between two
/// breakpoints the limits lie within both levels'), or at
/// [`ENVELOPE_SOC_SAMPLES`] soc values of a map without breakpoints.
/// Individual (soc, F_EM) points outside f_EM are then infeasible one by one.
pub(crate) fn em_envelope(em: &dyn SocMap, s: &Stage, soc_min: f64, soc_max: f64) -> Option<(f64, f64)> {
    let mut env: Option<(f64, f64)> = None;
    let mut take = |soc: f64| {
        if let Some((lo, hi)) = em.em_force_limits_n(s.gear, s.v_mps, soc) {
            if lo.is_finite() && hi.is_finite() && lo <= hi {
                env = Some(match env {
                    Some((a, b)) => (if lo < a { lo } else { a }, if hi > b { hi } else { b }),
                    None => (lo, hi),
                });
            }
        }
    };
    match em.soc_breakpoints() {
        Some(b) => {
            take(soc_min);
            for &x in b.iter().filter(|&&x| x > soc_min && x < soc_max) {
                take(x);
            }
            take(soc_max);
        }
        None => {
            for i in 0..ENVELOPE_SOC_SAMPLES {
                take(soc_min + (soc_max - soc_min) * i as f64 / (ENVELOPE_SOC_SAMPLES - 1) as f64);
            }
        }
    }
    env
}

/// The control set of one stage: `n` EM forces evenly over [lo, hi] (both
/// ends exact), with F_EM = 0 and F_EM = F_w made exact members where they lie
/// inside: a grid force within `tol` of one of them is moved onto it,
/// otherwise it is inserted (ascending order kept).
pub(crate) fn control_set(out: &mut Vec<f64>, lo: f64, hi: f64, n: usize, f_w_n: f64) {
    let start = out.len();
    if hi - lo <= 1e-9 * hi.abs().max(1.0) {
        out.push(lo);
        return;
    }
    let step = (hi - lo) / (n - 1) as f64;
    for i in 0..n {
        out.push(if i == n - 1 { hi } else { lo + step * i as f64 });
    }
    let tol = 1e-6 * step;
    for exact in [0.0, f_w_n] {
        if !(exact > lo && exact < hi) {
            continue;
        }
        let set = &mut out[start..];
        let at = set.partition_point(|&u| u < exact);
        let near = [at.checked_sub(1), Some(at)]
            .into_iter()
            .flatten()
            .find(|&i| i < set.len() && (set[i] - exact).abs() <= tol);
        match near {
            Some(i) => set[i] = exact,
            None => out.insert(start + at, exact),
        }
    }
}

/// The parallel HEV as a DP problem (paper eq. 19): per stage a set of EM
/// forces (the set U), the fuel each one costs and the soc dynamics.
///
/// Invariants: `offsets.len() == stages.len() + 1`; every stage has at least one
/// control; `fuel_kg` is finite or +∞ (infeasible), never NaN.
pub struct ParallelProblem<'a> {
    /// The time grid T.
    pub stages: Vec<Stage>,
    fuel: &'a dyn FuelMap,
    em: &'a dyn SocMap,
    controls_n: Vec<f64>,
    fuel_kg: Vec<f64>,
    offsets: Vec<usize>,
    /// The soc window [soc_min, soc_max].
    pub soc_min: f64,
    pub soc_max: f64,
}

impl<'a> ParallelProblem<'a> {
    /// Builds the control sets: `control_points` EM forces evenly over the
    /// feasible range of each stage (F_EM = 0 added when inside), where the
    /// range is the EM envelope over the soc window intersected with what the
    /// power balance allows (the engine makes up the rest up to F_ICE,max).
    /// A stage that no split can drive is an error naming it.
    pub fn new(
        stages: Vec<Stage>,
        fuel: &'a dyn FuelMap,
        em: &'a dyn SocMap,
        control_points: usize,
        soc_min: f64,
        soc_max: f64,
    ) -> Result<Self> {
        Self::with_rules(stages, fuel, em, control_points, soc_min, soc_max, true)
    }

    /// As [`ParallelProblem::new`]; with `electric_driving = false` the engine
    /// must run whenever the wheels need traction (F_w > 0 while moving): the
    /// EM force stops short of F_w by twice the engine-off tolerance, so the
    /// engine gives at least a force it burns its zero-load fuel for. Standstill
    /// and braking keep the engine off (stop-start and regeneration stay).
    pub fn with_rules(
        stages: Vec<Stage>,
        fuel: &'a dyn FuelMap,
        em: &'a dyn SocMap,
        control_points: usize,
        soc_min: f64,
        soc_max: f64,
        electric_driving: bool,
    ) -> Result<Self> {
        if control_points < 2 {
            return Err(Error::config(
                "study",
                "optimize.control_points",
                "needs at least 2 points",
            ));
        }
        if soc_min.partial_cmp(&soc_max) != Some(std::cmp::Ordering::Less) {
            return Err(Error::config(
                "study",
                "optimize.soc_min",
                format!("the soc window [{soc_min}, {soc_max}] is empty"),
            ));
        }
        let off_tol = engine_off_tol_n(fuel);
        let mut controls_n = Vec::with_capacity(stages.len() * (control_points + 2));
        let mut fuel_kg = Vec::with_capacity(controls_n.capacity());
        let mut offsets = Vec::with_capacity(stages.len() + 1);
        offsets.push(0);
        for (k, s) in stages.iter().enumerate() {
            let (lo, mut hi) = Self::em_range(k, s, fuel, em, soc_min, soc_max)?;
            if !electric_driving && s.f_w_n > 0.0 && !s.standstill() && s.gear > 0 {
                hi = hi.min(s.f_w_n - 2.0 * off_tol).max(lo);
            }
            let start = controls_n.len();
            control_set(&mut controls_n, lo, hi, control_points, s.f_w_n);
            let mut any = false;
            for &u in &controls_n[start..] {
                let sp = split_for_em(s, u, off_tol);
                let m = fuel_flow_kg_s(fuel, s, sp.f_ice_n);
                let c = if m.is_finite() {
                    m.max(0.0) * s.dt_s
                } else {
                    f64::INFINITY
                };
                any |= c.is_finite();
                fuel_kg.push(c);
            }
            if !any {
                return Err(infeasible(
                    k,
                    s,
                    "F_ICE in [F_ICE,min, F_ICE,max] (19a)",
                    "no EM force in the feasible range leaves the engine a force inside f_ICE".to_string(),
                ));
            }
            offsets.push(controls_n.len());
        }
        Ok(ParallelProblem {
            stages,
            fuel,
            em,
            controls_n,
            fuel_kg,
            offsets,
            soc_min,
            soc_max,
        })
    }

    fn em_range(
        k: usize,
        s: &Stage,
        fuel: &dyn FuelMap,
        em: &dyn SocMap,
        soc_min: f64,
        soc_max: f64,
    ) -> Result<(f64, f64)> {
        if s.standstill() {
            return Ok((0.0, 0.0));
        }
        if s.gear == 0 {
            if s.f_w_n > 1e-6 {
                return Err(infeasible(
                    k,
                    s,
                    "power balance (4)",
                    "traction is demanded with no gear engaged".to_string(),
                ));
            }
            return Ok((0.0, 0.0));
        }
        let env = em_envelope(em, s, soc_min, soc_max);
        if s.f_w_n <= 0.0 {
            // Braking: regenerate up to the EM's limit, brakes do the rest.
            return Ok(match env {
                Some((lo, hi)) if lo < 0.0 => (lo.max(s.f_w_n), hi.min(0.0).max(lo.max(s.f_w_n))),
                _ => (0.0, 0.0),
            });
        }
        let ice_max = fuel
            .ice_force_limits_n(s.gear, s.v_mps)
            .map(|(_, hi)| hi)
            .filter(|h| h.is_finite() && *h > 0.0)
            .unwrap_or(0.0);
        let (em_lo, em_hi) = env.unwrap_or((0.0, 0.0));
        let lo = em_lo.max(s.f_w_n - ice_max);
        let hi = em_hi.min(s.f_w_n);
        if lo > hi + 1e-9 * s.f_w_n.abs().max(1.0) {
            return Err(infeasible(
                k,
                s,
                "F_ICE + F_EM ≥ F_w with (19a), (19b)",
                format!(
                    "the engine gives at most {ice_max:.1} N and the EM at most {em_hi:.1} N: the cycle cannot be driven here"
                ),
            ));
        }
        Ok((lo, hi.max(lo)))
    }

    /// Number of stages.
    pub fn len(&self) -> usize {
        self.stages.len()
    }

    /// Whether there are no stages.
    pub fn is_empty(&self) -> bool {
        self.stages.is_empty()
    }

    /// The EM forces [N] of stage k (the set U at t_k), ascending.
    pub fn controls_n(&self, k: usize) -> &[f64] {
        &self.controls_n[self.offsets[k]..self.offsets[k + 1]]
    }

    /// Fuel [kg] over stage k for each control (+∞ = infeasible).
    pub fn fuel_kg(&self, k: usize) -> &[f64] {
        &self.fuel_kg[self.offsets[k]..self.offsets[k + 1]]
    }

    /// Largest number of controls of any stage.
    pub fn max_controls(&self) -> usize {
        self.offsets.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0)
    }

    /// soc at the end of stage k from `soc` with EM force `f_em_n` (explicit
    /// Euler over the stage, as the DP uses it); NaN when infeasible.
    pub fn soc_next(&self, k: usize, soc: f64, f_em_n: f64) -> f64 {
        let s = &self.stages[k];
        soc + s.dt_s * soc_rate_per_s(self.em, s, f_em_n, soc)
    }

    /// The fuel map.
    pub fn fuel_map(&self) -> &dyn FuelMap {
        self.fuel
    }

    /// The EM map.
    pub fn em_map(&self) -> &dyn SocMap {
        self.em
    }

    /// Runs a policy (one EM force per stage) forward from `soc0` on the
    /// quasi-static model and records everything; errors on an infeasible step.
    pub fn simulate(&self, soc0: f64, f_em_n: &[f64]) -> Result<Run> {
        simulate_parallel(&self.stages, self.fuel, self.em, soc0, f_em_n)
    }
}

/// A run of the quasi-static model over the stages (the optimal one, a replay, or the conventional car).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Run {
    /// Stage start times [s]; one more entry than stages (the end time) for `soc`.
    pub time_s: Vec<f64>,
    /// soc at each stage boundary (len = stages + 1); empty for a conventional car.
    pub soc: Vec<f64>,
    /// Per stage: the split.
    pub split: Vec<Split>,
    /// Per stage: fuel flow [kg/s].
    pub fuel_kg_s: Vec<f64>,
    /// Total fuel [kg].
    pub fuel_kg: f64,
    /// Distance [m] (Σ v·dt over the stages).
    pub distance_m: f64,
}

impl Run {
    /// Fuel consumption in l/100 km.
    pub fn l_per_100km(&self) -> f64 {
        l_per_100km(self.fuel_kg, self.distance_m)
    }

    /// Final soc (NaN for a conventional car).
    pub fn soc_final(&self) -> f64 {
        self.soc.last().copied().unwrap_or(f64::NAN)
    }
}

/// Litres per 100 km from kg of fuel and metres driven (0 when nothing was driven).
pub fn l_per_100km(fuel_kg: f64, distance_m: f64) -> f64 {
    if distance_m <= 0.0 {
        0.0
    } else {
        fuel_kg / FUEL_DENSITY_KG_PER_L / (distance_m / 100_000.0)
    }
}

/// Forward run of the parallel HEV with a given EM force per stage.
pub fn simulate_parallel(
    stages: &[Stage],
    fuel: &dyn FuelMap,
    em: &dyn SocMap,
    soc0: f64,
    f_em_n: &[f64],
) -> Result<Run> {
    if f_em_n.len() != stages.len() {
        return Err(Error::LengthMismatch(format!(
            "policy has {} EM forces for {} stages",
            f_em_n.len(),
            stages.len()
        )));
    }
    let mut run = Run {
        time_s: Vec::with_capacity(stages.len() + 1),
        soc: Vec::with_capacity(stages.len() + 1),
        split: Vec::with_capacity(stages.len()),
        fuel_kg_s: Vec::with_capacity(stages.len()),
        fuel_kg: 0.0,
        distance_m: 0.0,
    };
    let mut soc = soc0;
    let off_tol = engine_off_tol_n(fuel);
    for (k, (s, &u)) in stages.iter().zip(f_em_n).enumerate() {
        run.time_s.push(s.t_s);
        run.soc.push(soc);
        let sp = split_for_em(s, u, off_tol);
        let m = fuel_flow_kg_s(fuel, s, sp.f_ice_n);
        if !m.is_finite() {
            return Err(infeasible(
                k,
                s,
                "F_ICE in [F_ICE,min, F_ICE,max] (19a)",
                format!("the engine force {:.1} N is outside f_ICE", sp.f_ice_n),
            ));
        }
        let r = soc_rate_per_s(em, s, sp.f_em_n, soc);
        if !r.is_finite() {
            return Err(infeasible(
                k,
                s,
                "F_EM in [F_EM,min, F_EM,max] (19b)",
                format!("the EM force {:.1} N at soc {soc:.4} is outside f_EM", sp.f_em_n),
            ));
        }
        run.split.push(sp);
        run.fuel_kg_s.push(m);
        run.fuel_kg += m * s.dt_s;
        run.distance_m += s.v_mps * s.dt_s;
        soc += r * s.dt_s;
    }
    if let Some(s) = stages.last() {
        run.time_s.push(s.t_s + s.dt_s);
    }
    run.soc.push(soc);
    Ok(run)
}

/// The conventional car on the same footing (f_ICE replayed on its own
/// trace). Its engine cannot stop, so it always burns what f_ICE says:
/// * moving in gear with F_w > 0: the engine supplies all of it. A wheel force
///   just above F_ICE,max, within `clamp_tol` (relative), is clamped to the
///   limit, since the trace came from the same car and the excess is grid
///   resolution; more than that is an error naming the step;
/// * moving in gear with F_w ≤ 0: the engine takes F_w itself where f_ICE has
///   a value there (the map knows fuel cut-off, ≈ 0, from idling); beyond its
///   closed-throttle force F_ICE,min it stays at F_ICE,min and the brakes take
///   the rest; where f_ICE has nothing at this speed the engine idles
///   declutched;
/// * standstill or neutral: the engine idles, [`FuelMap::idle_fuel_kg_s`]
///   (an error naming the step when the map does not tell).
///
/// Returns the run and the number of clamped stages.
pub fn simulate_conventional(stages: &[Stage], fuel: &dyn FuelMap, clamp_tol: f64) -> Result<(Run, usize)> {
    let mut run = Run {
        time_s: Vec::with_capacity(stages.len() + 1),
        soc: Vec::new(),
        split: Vec::with_capacity(stages.len()),
        fuel_kg_s: Vec::with_capacity(stages.len()),
        fuel_kg: 0.0,
        distance_m: 0.0,
    };
    let idle = fuel.idle_fuel_kg_s();
    let idle_at = |k: usize, s: &Stage| {
        idle.ok_or_else(|| {
            infeasible(
                k,
                s,
                "idle fuel flow",
                "f_ICE has no value at standstill (gear 1, v_w = 0, F_w = 0) to idle the engine with".to_string(),
            )
        })
    };
    let mut clamped = 0;
    for (k, s) in stages.iter().enumerate() {
        run.time_s.push(s.t_s);
        // The conventional engine never stops: no engine-off tolerance.
        let mut sp = split_for_em(s, 0.0, 0.0);
        if sp.f_ice_n > 0.0 && s.gear == 0 {
            return Err(infeasible(
                k,
                s,
                "power balance (4)",
                "traction is demanded with no gear engaged".to_string(),
            ));
        }
        let m = if s.standstill() || s.gear == 0 {
            idle_at(k, s)?
        } else if s.f_w_n <= 0.0 {
            let at_f = fuel.fuel_kg_s(s.gear, s.v_mps, s.f_w_n);
            let lo = fuel.ice_force_limits_n(s.gear, s.v_mps).map(|(lo, _)| lo);
            match lo {
                _ if at_f.is_finite() => {
                    sp = Split {
                        f_ice_n: s.f_w_n,
                        f_em_n: 0.0,
                        f_brk_n: 0.0,
                    };
                    at_f
                }
                Some(lo)
                    if lo.is_finite()
                        && lo <= 0.0
                        && s.f_w_n < lo
                        && fuel.fuel_kg_s(s.gear, s.v_mps, lo).is_finite() =>
                {
                    sp = Split {
                        f_ice_n: lo,
                        f_em_n: 0.0,
                        f_brk_n: s.f_w_n - lo,
                    };
                    fuel.fuel_kg_s(s.gear, s.v_mps, lo)
                }
                _ => idle_at(k, s)?,
            }
        } else {
            let mut m = fuel_flow_kg_s(fuel, s, sp.f_ice_n);
            if !m.is_finite() {
                if let Some((lo, hi)) = fuel.ice_force_limits_n(s.gear, s.v_mps) {
                    let f = sp.f_ice_n.clamp(lo.max(0.0), hi);
                    if (f - sp.f_ice_n).abs() <= clamp_tol * hi.abs().max(1.0) {
                        m = fuel_flow_kg_s(fuel, s, f);
                        sp.f_ice_n = f;
                        clamped += 1;
                    }
                }
            }
            m
        };
        if !m.is_finite() {
            let lim = fuel
                .ice_force_limits_n(s.gear, s.v_mps)
                .map_or("none".to_string(), |(lo, hi)| format!("[{lo:.1}, {hi:.1}] N"));
            return Err(infeasible(
                k,
                s,
                "F_ICE in [F_ICE,min, F_ICE,max] (19a)",
                format!("f_ICE has no value for F_ICE = {:.1} N (limits {lim})", sp.f_ice_n),
            ));
        }
        run.split.push(sp);
        run.fuel_kg_s.push(m);
        run.fuel_kg += m * s.dt_s;
        run.distance_m += s.v_mps * s.dt_s;
    }
    if let Some(s) = stages.last() {
        run.time_s.push(s.t_s + s.dt_s);
    }
    Ok((run, clamped))
}

/// Analytic maps with known optima, for tests and examples.
pub mod analytic {
    use super::{FuelMap, SocMap};

    /// ṁ_f = idle + a·P + b·P² with P = F_ICE·v [W] for 0 < F_ICE ≤ f_max_n
    /// (idle = 0 makes it convex and zero at zero power); NaN elsewhere.
    #[derive(Debug, Clone, Copy)]
    pub struct QuadraticFuel {
        pub a_kg_per_j: f64,
        pub b_kg_s_per_w2: f64,
        pub f_max_n: f64,
        pub idle_kg_s: f64,
    }

    impl FuelMap for QuadraticFuel {
        fn fuel_kg_s(&self, gear: u32, v_mps: f64, f_ice_n: f64) -> f64 {
            if gear == 0 || !(-1e-9..=self.f_max_n * (1.0 + 1e-12)).contains(&f_ice_n) {
                return f64::NAN;
            }
            let p = f_ice_n * v_mps;
            self.idle_kg_s + self.a_kg_per_j * p + self.b_kg_s_per_w2 * p * p
        }
        fn ice_force_limits_n(&self, gear: u32, _v_mps: f64) -> Option<(f64, f64)> {
            (gear > 0).then_some((0.0, self.f_max_n))
        }
    }

    /// A lossless battery: d soc/dt = −F_EM·v / E for |F_EM| ≤ f_max_n; NaN elsewhere.
    #[derive(Debug, Clone, Copy)]
    pub struct LosslessBattery {
        pub energy_j: f64,
        pub f_max_n: f64,
    }

    impl SocMap for LosslessBattery {
        fn soc_dot_per_s(&self, gear: u32, v_mps: f64, f_em_n: f64, _soc: f64) -> f64 {
            if gear == 0 || f_em_n.abs() > self.f_max_n * (1.0 + 1e-12) {
                return f64::NAN;
            }
            -f_em_n * v_mps / self.energy_j
        }
        fn em_force_limits_n(&self, gear: u32, _v_mps: f64, _soc: f64) -> Option<(f64, f64)> {
            (gear > 0).then_some((-self.f_max_n, self.f_max_n))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::analytic::*;
    use super::*;

    fn trace(v: &[f64], f: &[f64]) -> Trace {
        Trace {
            name: "t".into(),
            time_s: (0..v.len()).map(|i| i as f64).collect(),
            v_w_mps: v.to_vec(),
            f_w_n: f.to_vec(),
            gear: vec![1; v.len()],
            fuel_kg_s: None,
            soc: None,
        }
    }

    #[test]
    fn stages_average_the_linear_trace() {
        let t = trace(&[0.0, 2.0, 4.0, 4.0, 4.0], &[0.0, 100.0, 100.0, -100.0, -100.0]);
        let s = stages_from_trace(&t, 2.0).unwrap();
        assert_eq!(s.len(), 2);
        assert!((s[0].v_mps - 2.0).abs() < 1e-12);
        assert!((s[0].f_w_n - 75.0).abs() < 1e-12);
        assert!((s[1].v_mps - 4.0).abs() < 1e-12);
        assert!((s[1].f_w_n - (-50.0)).abs() < 1e-12);
        let s = stages_from_trace(&t, 3.0).unwrap();
        assert_eq!(s.len(), 2);
        assert!((s[1].dt_s - 1.0).abs() < 1e-12);
    }

    #[test]
    fn dominant_gear_prefers_engaged() {
        let t = [0.0, 0.4, 1.0];
        assert_eq!(dominant_gear(&t, &[0, 2, 2], 0.0, 1.0), 2);
        assert_eq!(dominant_gear(&t, &[3, 0, 0], 0.0, 1.0), 3);
        assert_eq!(dominant_gear(&t, &[0, 0, 0], 0.0, 1.0), 0);
    }

    #[test]
    fn control_sets_respect_limits_and_balance() {
        let fuel = QuadraticFuel {
            a_kg_per_j: 7e-8,
            b_kg_s_per_w2: 1e-12,
            f_max_n: 1000.0,
            idle_kg_s: 0.0,
        };
        let em = LosslessBattery {
            energy_j: 1e6,
            f_max_n: 400.0,
        };
        let st: Vec<Stage> = [1200.0, 200.0, -600.0, -600.0]
            .iter()
            .enumerate()
            .map(|(k, &f)| Stage {
                t_s: k as f64,
                dt_s: 1.0,
                v_mps: 10.0,
                f_w_n: f,
                gear: 1,
            })
            .collect();
        let p = ParallelProblem::new(st, &fuel, &em, 11, 0.4, 0.6).unwrap();
        // Stage 0: F_w = 1200 -> F_EM in [200, 400].
        let u0 = p.controls_n(0);
        assert!((u0[0] - 200.0).abs() < 1e-9 && (u0[u0.len() - 1] - 400.0).abs() < 1e-9);
        // Stage 1: F_w = 200 -> F_EM in [-400, 200] and 0 included.
        assert!(p.controls_n(1).contains(&0.0));
        // Braking stage: F_EM in [-400, 0], no fuel.
        let u2 = p.controls_n(2);
        assert!((u2[0] + 400.0).abs() < 1e-9 && u2[u2.len() - 1] == 0.0);
        assert!(p.fuel_kg(2).iter().all(|&c| c == 0.0));
        // Fuel of pure-ICE in stage 1: P = 2 kW.
        let i0 = p.controls_n(1).iter().position(|&u| u == 0.0).unwrap();
        let expect = 7e-8 * 2000.0 + 1e-12 * 4e6;
        assert!((p.fuel_kg(1)[i0] - expect).abs() < 1e-15);
        // Soc dynamics: −F v / E.
        assert!((p.soc_next(1, 0.5, 100.0) - (0.5 - 1e-3)).abs() < 1e-15);
    }

    #[test]
    fn undrivable_stage_names_step_and_constraint() {
        let fuel = QuadraticFuel {
            a_kg_per_j: 7e-8,
            b_kg_s_per_w2: 0.0,
            f_max_n: 1000.0,
            idle_kg_s: 0.0,
        };
        let em = LosslessBattery {
            energy_j: 1e6,
            f_max_n: 400.0,
        };
        let t = trace(&[10.0, 10.0, 10.0, 10.0], &[100.0, 100.0, 1500.0, 1500.0]);
        let st = stages_from_trace(&t, 1.0).unwrap();
        let e = ParallelProblem::new(st.clone(), &fuel, &em, 11, 0.4, 0.6)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("step 2") && e.contains("t = 2") && e.contains("F_w"), "{e}");
        let e = simulate_conventional(&st, &fuel, 0.01).unwrap_err().to_string();
        assert!(e.contains("step 2") && e.contains("19a"), "{e}");
    }

    #[test]
    fn conventional_and_forward_runs_account_fuel() {
        let fuel = QuadraticFuel {
            a_kg_per_j: 7e-8,
            b_kg_s_per_w2: 0.0,
            f_max_n: 1000.0,
            idle_kg_s: 0.0,
        };
        let em = LosslessBattery {
            energy_j: 1e6,
            f_max_n: 400.0,
        };
        let t = trace(&[0.0, 10.0, 10.0, 10.0], &[0.0, 500.0, 500.0, -500.0]);
        let st = stages_from_trace(&t, 1.0).unwrap();
        let (c, clamped) = simulate_conventional(&st, &fuel, 0.01).unwrap();
        assert_eq!(clamped, 0);
        let e: f64 = st.iter().map(|s| 7e-8 * s.f_w_n.max(0.0) * s.v_mps * s.dt_s).sum();
        assert!((c.fuel_kg - e).abs() < 1e-15);
        let zero = vec![0.0; st.len()];
        let r = simulate_parallel(&st, &fuel, &em, 0.5, &zero).unwrap();
        assert!((r.fuel_kg - c.fuel_kg).abs() < 1e-15);
        assert_eq!(r.soc_final(), 0.5);
        assert!(r.l_per_100km() > 0.0 && c.l_per_100km().is_finite());
    }

    /// The conventional car cannot stop its engine: it idles at standstill and
    /// in neutral and burns f_ICE at F_w ≤ 0 (here f_ICE ends at F = 0, so the
    /// engine holds F_ICE,min = 0 and the brakes take the rest); the HEV's
    /// engine is off there and burns nothing.
    #[test]
    fn conventional_idles_where_the_hybrid_is_off() {
        let idle = 2e-4;
        let fuel = QuadraticFuel {
            a_kg_per_j: 7e-8,
            b_kg_s_per_w2: 0.0,
            f_max_n: 1000.0,
            idle_kg_s: idle,
        };
        let em = LosslessBattery {
            energy_j: 1e6,
            f_max_n: 400.0,
        };
        let st = |v_mps: f64, f_w_n: f64, gear: u32| Stage {
            t_s: 0.0,
            dt_s: 1.0,
            v_mps,
            f_w_n,
            gear,
        };
        let st = [
            st(0.0, 0.0, 1),
            st(10.0, -300.0, 2),
            st(8.0, 0.0, 0),
            st(10.0, 500.0, 1),
        ];
        let (c, _) = simulate_conventional(&st, &fuel, 0.0).unwrap();
        assert_eq!(c.fuel_kg_s[..3], [idle, idle, idle]);
        assert_eq!(c.fuel_kg_s[3], idle + 7e-8 * 5000.0);
        assert_eq!(c.split[1].f_ice_n, 0.0);
        assert_eq!(c.split[1].f_brk_n, -300.0);
        let r = simulate_parallel(&st, &fuel, &em, 0.5, &[0.0; 4]).unwrap();
        assert_eq!(r.fuel_kg_s[..3], [0.0, 0.0, 0.0]);
        assert!((c.fuel_kg - r.fuel_kg - 3.0 * idle).abs() < 1e-15);
    }

    /// Where f_ICE is defined at negative force the engine takes F_w itself
    /// (its own drag, fuel cut-off or idle as the map says), down to F_ICE,min.
    #[test]
    fn conventional_engine_brakes_down_to_its_closed_throttle_force() {
        struct Drag;
        impl FuelMap for Drag {
            fn fuel_kg_s(&self, gear: u32, _v: f64, f: f64) -> f64 {
                if gear == 0 || !(-400.0..=1000.0).contains(&f) {
                    f64::NAN
                } else if f < -100.0 {
                    0.0
                } else {
                    1e-4 + 1e-7 * f
                }
            }
            fn ice_force_limits_n(&self, gear: u32, _v: f64) -> Option<(f64, f64)> {
                (gear > 0).then_some((-400.0, 1000.0))
            }
        }
        let st = |f_w_n: f64| Stage {
            t_s: 0.0,
            dt_s: 1.0,
            v_mps: 10.0,
            f_w_n,
            gear: 3,
        };
        let (c, _) = simulate_conventional(&[st(-50.0), st(-200.0), st(-900.0), st(0.0)], &Drag, 0.0).unwrap();
        let want = [1e-4 - 5e-6, 0.0, 0.0, 1e-4];
        assert!(
            c.fuel_kg_s.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-18),
            "{:?}",
            c.fuel_kg_s
        );
        assert_eq!(c.split[0].f_ice_n, -50.0);
        assert_eq!((c.split[2].f_ice_n, c.split[2].f_brk_n), (-400.0, -500.0));
        // Idle at standstill is the map's F = 0 point at v = 0 in gear 1.
        assert_eq!(Drag.idle_fuel_kg_s(), Some(1e-4));
    }

    /// Pure electric driving must not be lost to rounding: with an f_ICE whose
    /// F = 0 value is large (the drag fuel of a running engine, the natural way to
    /// tabulate an engine made elsewhere), a traction stage the machine can drive
    /// alone costs no fuel at F_EM = F_w, whatever round-off lo + (hi − lo)·i/(n − 1)
    /// makes of the grid's last point (for these F_w it lands 1e-13 N short of F_w).
    #[test]
    fn pure_electric_driving_is_an_exact_control_even_with_a_large_zero_force_fuel() {
        let fuel = QuadraticFuel {
            a_kg_per_j: 7e-8,
            b_kg_s_per_w2: 0.0,
            f_max_n: 2000.0,
            idle_kg_s: 5e-4,
        };
        let em = LosslessBattery {
            energy_j: 1e7,
            f_max_n: 1000.0,
        };
        // F_w for which −1000 + (F_w + 1000)·40/40 < F_w in floating point.
        let traction = [207.491, 496.348, 621.274, 175.088, 122.678, 446.214, 101.685, 456.31];
        let e_ev: f64 = traction.iter().map(|f| f * 10.0).sum();
        let mut st: Vec<Stage> = traction
            .iter()
            .map(|&f| Stage {
                t_s: 0.0,
                dt_s: 1.0,
                v_mps: 10.0,
                f_w_n: f,
                gear: 1,
            })
            .collect();
        // braking that can regenerate what the electric stages used, and more
        for _ in 0..4 {
            st.push(Stage {
                t_s: 0.0,
                dt_s: 1.0,
                v_mps: 10.0,
                f_w_n: -(e_ev / 10.0 / 4.0) * 1.5,
                gear: 1,
            });
        }
        for (k, s) in st.iter_mut().enumerate() {
            s.t_s = k as f64;
        }
        let p = ParallelProblem::new(st.clone(), &fuel, &em, 41, 0.4, 0.6).unwrap();
        for (k, s) in st.iter().enumerate() {
            let u = p.controls_n(k);
            assert!(u.contains(&0.0), "stage {k}: F_EM = 0 is not a control: {u:?}");
            if s.f_w_n > 0.0 {
                let i = u.iter().position(|&x| x == s.f_w_n);
                let i = i.unwrap_or_else(|| panic!("stage {k}: F_EM = F_w = {} is not a control", s.f_w_n));
                assert_eq!(p.fuel_kg(k)[i], 0.0, "stage {k}: pure electric burns fuel");
            }
        }
        // The optimum drives every traction stage electrically and burns nothing.
        let setup = crate::optimize::DpSetup {
            soc_initial: 0.5,
            soc_min: 0.4,
            soc_max: 0.6,
            soc_points: 2001,
            control_points: 41,
            final_soc: crate::optimize::FinalSoc::Exact { soc_f: 0.5 },
            electric_driving: true,
        };
        let o = crate::optimize::optimize_parallel(&st, &fuel, &em, &setup).unwrap();
        assert_eq!(o.run.fuel_kg, 0.0, "{:?}", o.run.fuel_kg_s);
        assert!((o.run.soc_final() - 0.5).abs() < 1e-9);
        // A policy that misses F_w by round-off only is pure electric too.
        let nearly: Vec<f64> = o
            .f_em_n
            .iter()
            .zip(&st)
            .map(|(&u, s)| if s.f_w_n > 0.0 { s.f_w_n - 1e-13 } else { u })
            .collect();
        assert_eq!(simulate_parallel(&st, &fuel, &em, 0.5, &nearly).unwrap().fuel_kg, 0.0);
    }
}
