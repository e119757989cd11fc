//! The multi-mode DP: a discrete mode `m` (engine state × gear, ...) times one continuous state on
//! a regular grid. At every stage the control first picks a mode switch `m → m'` from the switches
//! the problem allows (with a switching cost and optionally a state shift), then a control of the
//! destination mode's own control set.
//!
//! The recursion exploits the structure (Nüesch et al. 2014 in spirit: the continuous problem is
//! solved once per destination mode, the discrete choice on top):
//!
//! ```text
//! V_k(m', x) = min_u  cost_k(m', x, u) + J_{k+1}(m', x + dx_k(m', x, u))      (1-D kernel per mode)
//! J_k(m, x)  = min_{(m', c, Δx) ∈ A_k(m)}  c + V_k(m', x + Δx)                 (switching step)
//! ```
//!
//! so a stage costs `Σ_m' nx · nu(m')` kernel evaluations plus `Σ_m |A_k(m)| · nx` for the switches.

use std::time::{Duration, Instant};

use rayon::prelude::*;

use crate::grid::{RegularGrid, SNAP};
use crate::kernel::{boundaries_1d, clip, kernel_stage, min_at, terminal_1d, CostLayout, Problem1d, StageTables};
use crate::line::{Boundary, CostToGo1d, INF_THRESHOLD};
use crate::{DpError, Terminal};

/// Most modes a [`ModeProblem`] may have (mode indices are stored as `u8`, `255` = none).
pub const MAX_MODES: usize = 255;
/// Most controls one mode may have (control indices are stored as `u16`, `65535` = none).
pub const MAX_MODE_CONTROLS: usize = 65_535;
/// Policy entry of [`ModeSolution::policy_mode`] where no switch is feasible.
pub const NO_MODE: u8 = u8::MAX;
/// Policy entry of [`ModeSolution::policy_control`] where no control is feasible.
pub const NO_CONTROL: u16 = u16::MAX;

/// One allowed mode switch at a stage: from the source mode (the mode at time `k`) to mode `to`
/// (the mode during stage `k`, and so at time `k + 1`), at `cost` (cost units, added to the
/// objective), shifting the continuous state by `dx` before the stage's own dynamics start
/// (e.g. the soc an engine start costs; `0` for none). Staying in the same mode is a switch too
/// (`Switch::new(m, 0.0)`): a mode the problem does not list is not reachable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Switch {
    /// Destination mode.
    pub to: usize,
    /// Switching cost (finite; `+inf` = not allowed, the same as not listing it).
    pub cost: f64,
    /// Shift of the continuous state at the switch (finite).
    pub dx: f64,
}

impl Switch {
    /// A switch to `to` at `cost` without a state shift.
    pub fn new(to: usize, cost: f64) -> Self {
        Switch { to, cost, dx: 0.0 }
    }
    /// A switch to `to` at `cost` that shifts the continuous state by `dx`.
    pub fn with_shift(to: usize, cost: f64, dx: f64) -> Self {
        Switch { to, cost, dx }
    }
}

/// A DP problem with a discrete mode and one continuous state on a regular grid, for
/// [`backward_modes`].
///
/// Stage `k` takes `(m_k, x_k)` to `(m_{k+1}, x_{k+1})`: the control picks a [`Switch`] `m_k → m'`
/// listed by [`ModeProblem::switches`], the state becomes `y = x_k + Δx`, then a control `u` of mode
/// `m'` applies with stage cost `cost_k(m', y, u)` and `x_{k+1} = y + dx_k(m', y, u)`, `m_{k+1} = m'`.
/// The tables are filled per stage and *destination* mode (at a stage the speed and the gear are
/// fixed, so a vehicle problem fills them from per-stage slices of its maps), with the conventions
/// of [`StageTables`] (`+inf` cost or non-finite `dx` = infeasible, NaN cost = error).
pub trait ModeProblem: Sync {
    /// Number of stages `N`; states exist at `k = 0..=N`.
    fn stages(&self) -> usize;
    /// Number of modes `M` (`1..=MAX_MODES`).
    fn modes(&self) -> usize;
    /// Number of controls of mode `m` (the same at every stage, `1..=MAX_MODE_CONTROLS`; mark
    /// unavailable ones infeasible). An engine-off mode may have a single control.
    fn controls(&self, m: usize) -> usize;
    /// Layout of mode `m`'s cost table.
    fn cost_layout(&self, m: usize) -> CostLayout;
    /// Bounds on `x_{k+1}` imposed at stage `k` (e.g. a soc window); intersected with the grid.
    fn next_bounds(&self, _k: usize) -> (f64, f64) {
        (f64::NEG_INFINITY, f64::INFINITY)
    }
    /// Whether mode `m` can be the mode during stage `k` (e.g. a gear whose engine speed would be
    /// out of range). An infeasible mode is skipped at that stage: no table fill, no kernel.
    fn mode_feasible(&self, _k: usize, _m: usize) -> bool {
        true
    }
    /// Appends to `out` (empty on entry, reused) the switches allowed at stage `k` from mode `from`,
    /// at most one per destination mode, staying included where allowed.
    fn switches(&self, k: usize, from: usize, out: &mut Vec<Switch>);
    /// Fills the tables of stage `k`, destination mode `m`, for every grid state `grid.value(i)`.
    fn fill(&self, k: usize, m: usize, grid: &RegularGrid, tables: &mut StageTables) -> Result<(), DpError>;
    /// Fills one row (`cost[u]`, `dx[u]`, length `controls(m)`) of stage `k`, mode `m` at an
    /// arbitrary state `x`; used by the forward pass and the boundary-line search. It must agree
    /// with [`ModeProblem::fill`] at grid points.
    fn fill_at(&self, k: usize, m: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError>;
}

/// The final condition of [`backward_modes`]: a condition on the continuous state (the same in
/// every allowed final mode) and the modes allowed at time `N`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModeTerminal {
    state: Terminal,
    final_modes: Option<Vec<usize>>,
}

impl ModeTerminal {
    /// `state` in any final mode. Supported: [`Terminal::Penalty`] (eq. 20), [`Terminal::BoundaryLine`]
    /// (exact final state and window, [`Terminal::exact`], [`Terminal::window`]), and
    /// [`Terminal::Values`] with `nx` values (all modes) or `M · nx` (mode-major: mode `m`'s values
    /// at `m · nx ..`). [`Terminal::LevelSet`] is the generic engine's.
    pub fn new(state: Terminal) -> Self {
        ModeTerminal {
            state,
            final_modes: None,
        }
    }
    /// Only the listed final modes are allowed (e.g. the engine off at the end).
    pub fn in_modes(mut self, modes: &[usize]) -> Self {
        self.final_modes = Some(modes.to_vec());
        self
    }
    /// The condition on the continuous state.
    pub fn state(&self) -> &Terminal {
        &self.state
    }
    /// The allowed final modes (`None` = all).
    pub fn final_modes(&self) -> Option<&[usize]> {
        self.final_modes.as_deref()
    }
}

/// How the cost-to-go of every stage is stored for the forward pass.
///
/// The backward recursion itself always works in `f64`; only the stored copy that the forward
/// pass re-minimises against is rounded. `F32` stores `J_k(m, ·) − min_x J_k(m, x)` in `f32` with
/// the offset in `f64` (relative rounding `2^-24` of the spread of `J` over the grid, not of `J`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CostStorage {
    /// Half the memory; the default.
    #[default]
    F32,
    /// Exact (the forward pass sees exactly what the backward pass computed).
    F64,
}

impl CostStorage {
    fn bytes(self) -> u64 {
        match self {
            CostStorage::F32 => 4,
            CostStorage::F64 => 8,
        }
    }
}

/// Bytes a multi-mode solve needs, from [`mode_memory`] before solving or [`ModeSolution::memory`] after.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModeMemory {
    /// Stored cost-to-go `(N + 1) · M · nx` values, the per-(stage, mode) offsets of `f32` storage
    /// and the feasible intervals (kept by the solution).
    pub cost_to_go: u64,
    /// Stored policy: `N · M · nx` destination modes (`u8`) and `N · M · nx` controls (`u16`)
    /// (kept by the solution).
    pub policy: u64,
    /// Working memory of the backward pass (freed when it returns): per mode the stage tables
    /// (counted as `nx · nu` increments plus `nx · nu` costs, the [`CostLayout::PerStateControl`]
    /// upper bound), two cost-to-go lines and a few `nx` vectors.
    pub working: u64,
}

impl ModeMemory {
    /// Peak bytes of the backward pass (kept plus working).
    pub fn total(&self) -> u64 {
        self.cost_to_go + self.policy + self.working
    }
}

/// Bytes of one [`Boundary`].
const BOUNDARY_BYTES: u64 = std::mem::size_of::<Boundary>() as u64;

/// Memory of a multi-mode solve with `stages` stages, `modes` modes, `nx` grid states and at most
/// `nu` controls per mode, computed without allocating (for a study's estimate before solving).
/// `cost_to_go` and `policy` are exactly what [`ModeSolution::memory`] reports afterwards;
/// `working` is an upper bound. Errors when a size overflows 64 bits.
pub fn mode_memory(
    stages: usize,
    modes: usize,
    nx: usize,
    nu: usize,
    storage: CostStorage,
) -> Result<ModeMemory, DpError> {
    let over = || {
        DpError::Memory(format!(
            "{stages} stages × {modes} modes × {nx} states × {nu} controls overflows"
        ))
    };
    let (n, m, x, u) = (stages as u64, modes as u64, nx as u64, nu as u64);
    let mul = |a: u64, b: u64| a.checked_mul(b).ok_or_else(over);
    let add = |a: u64, b: u64| a.checked_add(b).ok_or_else(over);
    let values = mul(mul(add(n, 1)?, m)?, x)?;
    let offsets = match storage {
        CostStorage::F32 => mul(add(n, 1)?, m)?,
        CostStorage::F64 => 0,
    };
    let lines = mul(mul(add(mul(2, n)?, 1)?, m)?, BOUNDARY_BYTES)?;
    let cost_to_go = add(add(mul(values, storage.bytes())?, mul(offsets, 8)?)?, lines)?;
    let policy = mul(mul(mul(n, m)?, x)?, 3)?;
    // Per mode: tables (2 · nx · nu f64), two lines of nx cells ([f64; 2]), V and J_{k+1} (f64),
    // the kernel's argmin (u32), the new J_k (f64); plus two rows of nu f64.
    let per_mode = add(
        add(mul(mul(x, u)?, 16)?, mul(x, 32 + 32 + 8 + 8 + 4 + 8)?)?,
        mul(u, 16)?,
    )?;
    let working = mul(per_mode, m)?;
    Ok(ModeMemory {
        cost_to_go,
        policy,
        working,
    })
}

/// Where the backward pass spent its time. Phases inside a mode are summed over modes (which run
/// in parallel), so on several threads they can add up to more than `wall`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ModeStats {
    /// The problem's table fills ([`ModeProblem::fill`]).
    pub fill: Duration,
    /// The per-mode 1-D kernel `V_k = min_u cost + J_{k+1}(x + dx)`.
    pub kernel: Duration,
    /// The boundary-line search (with [`Terminal::BoundaryLine`] only).
    pub lines: Duration,
    /// The switching step `J_k = min c + V_k(x + Δx)` and the rounding into storage (wall time).
    pub switching: Duration,
    /// The whole backward pass (wall time).
    pub wall: Duration,
    /// Kernel evaluations (grid states × controls of every feasible mode and stage).
    pub evaluations: u64,
}

/// The stored cost-to-go.
#[derive(Debug, Clone)]
enum Store {
    F32 { v: Vec<f32>, offset: Vec<f64> },
    F64(Vec<f64>),
}

impl Store {
    fn new(storage: CostStorage, rows: usize, nx: usize) -> Result<Self, DpError> {
        let n = rows
            .checked_mul(nx)
            .ok_or_else(|| DpError::Memory(format!("{rows} × {nx} values")))?;
        Ok(match storage {
            CostStorage::F32 => Store::F32 {
                v: alloc_filled(n, f32::INFINITY, "the f32 cost-to-go")?,
                offset: alloc_filled(rows, 0.0, "the cost-to-go offsets")?,
            },
            CostStorage::F64 => Store::F64(alloc_filled(n, f64::INFINITY, "the f64 cost-to-go")?),
        })
    }
    /// Stores row `r` (stage-major, mode-minor). Errors when an `f32` cannot hold a finite value.
    fn write(&mut self, r: usize, values: &[f64]) -> Result<(), f64> {
        let nx = values.len();
        match self {
            Store::F64(v) => v[r * nx..(r + 1) * nx].copy_from_slice(values),
            Store::F32 { v, offset } => {
                let off = values
                    .iter()
                    .copied()
                    .filter(|x| *x < INF_THRESHOLD)
                    .fold(f64::INFINITY, f64::min);
                let off = if off.is_finite() { off } else { 0.0 };
                offset[r] = off;
                for (o, &x) in v[r * nx..(r + 1) * nx].iter_mut().zip(values) {
                    *o = if x < INF_THRESHOLD {
                        let d = (x - off) as f32;
                        if !d.is_finite() {
                            return Err(x);
                        }
                        d
                    } else {
                        f32::INFINITY
                    };
                }
            }
        }
        Ok(())
    }
    /// Reads row `r` into `out` (length `nx`).
    fn read(&self, r: usize, out: &mut [f64]) {
        let nx = out.len();
        match self {
            Store::F64(v) => out.copy_from_slice(&v[r * nx..(r + 1) * nx]),
            Store::F32 { v, offset } => {
                let off = offset[r];
                for (o, &x) in out.iter_mut().zip(&v[r * nx..(r + 1) * nx]) {
                    *o = if x.is_finite() { off + x as f64 } else { f64::INFINITY };
                }
            }
        }
    }
}

/// A vector of `n` copies of `v`, or an error instead of an abort when it cannot be allocated.
fn alloc_filled<T: Clone>(n: usize, v: T, what: &str) -> Result<Vec<T>, DpError> {
    let mut out = Vec::new();
    out.try_reserve_exact(n).map_err(|_| {
        DpError::Memory(format!(
            "cannot allocate {} bytes for {what}",
            (n as u128) * std::mem::size_of::<T>() as u128
        ))
    })?;
    out.resize(n, v);
    Ok(out)
}

/// The empty feasible interval (`lo > hi`): every node infeasible.
fn empty_boundary(g: &RegularGrid) -> Boundary {
    Boundary {
        lo: g.max(),
        j_lo: f64::INFINITY,
        hi: g.min(),
        j_hi: f64::INFINITY,
    }
}

fn is_empty(b: &Boundary) -> bool {
    !(b.lo <= b.hi)
}

/// One mode of a [`ModeProblem`] seen as a [`Problem1d`], so the 1-D kernel and its boundary-line
/// search run on it unchanged.
struct ModeSlice<'a, P> {
    p: &'a P,
    m: usize,
}

impl<P: ModeProblem> Problem1d for ModeSlice<'_, P> {
    fn stages(&self) -> usize {
        self.p.stages()
    }
    fn controls(&self) -> usize {
        self.p.controls(self.m)
    }
    fn cost_layout(&self) -> CostLayout {
        self.p.cost_layout(self.m)
    }
    fn next_bounds(&self, k: usize) -> (f64, f64) {
        self.p.next_bounds(k)
    }
    fn fill(&self, k: usize, grid: &RegularGrid, tables: &mut StageTables) -> Result<(), DpError> {
        self.p.fill(k, self.m, grid, tables)
    }
    fn fill_at(&self, k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        self.p.fill_at(k, self.m, x, cost, dx)
    }
}

/// Adds the mode to the errors the engine detects itself.
fn name_mode(e: DpError, m: usize) -> DpError {
    match e {
        DpError::NaN {
            what,
            stage,
            state,
            control,
        } => DpError::NaN {
            what: format!("{what} of mode {m}"),
            stage,
            state,
            control,
        },
        DpError::Dimension { what, expected, got } => DpError::Dimension {
            what: format!("{what} of mode {m}"),
            expected,
            got,
        },
        other => other,
    }
}

/// Per-mode working memory of the backward pass, allocated once.
struct ModeWork {
    m: usize,
    nu: usize,
    tables: StageTables,
    /// `J_{k+1}(m, ·)` as the kernel sees it.
    next: CostToGo1d,
    /// `V_k(m, ·)` for the switching step (interpolated where `Δx ≠ 0`).
    vline: CostToGo1d,
    v: Vec<f64>,
    arg: Vec<u32>,
    /// Feasible interval of `V_k(m, ·)`.
    vb: Boundary,
    /// Whether `V_k(m, ·)` is finite anywhere.
    v_alive: bool,
    /// `J_{k+1}(m, ·)` at the nodes, and its feasible interval and liveness.
    jnext: Vec<f64>,
    bnext: Boundary,
    next_alive: bool,
    /// The interval of `J_{k+1}(m, ·)` the kernel used (clipped to the stage's bounds).
    seen: Boundary,
    row_c: Vec<f64>,
    row_d: Vec<f64>,
    err: Option<DpError>,
    t_fill: Duration,
    t_kernel: Duration,
    t_lines: Duration,
    evals: u64,
}

impl ModeWork {
    fn new(m: usize, nu: usize, layout: CostLayout, grid: &RegularGrid) -> Self {
        let nx = grid.len();
        ModeWork {
            m,
            nu,
            tables: StageTables::new(nx, nu, layout),
            next: CostToGo1d::new(grid),
            vline: CostToGo1d::new(grid),
            v: vec![f64::INFINITY; nx],
            arg: vec![u32::MAX; nx],
            vb: empty_boundary(grid),
            v_alive: false,
            jnext: vec![f64::INFINITY; nx],
            bnext: empty_boundary(grid),
            next_alive: false,
            seen: empty_boundary(grid),
            row_c: vec![0.0; nu],
            row_d: vec![0.0; nu],
            err: None,
            t_fill: Duration::ZERO,
            t_kernel: Duration::ZERO,
            t_lines: Duration::ZERO,
            evals: 0,
        }
    }

    /// `V_k(m, ·)` from `J_{k+1}(m, ·)`: the 1-D kernel step of `backward_1d`, on one mode.
    fn value_stage<P: ModeProblem>(
        &mut self,
        p: &P,
        k: usize,
        grid: &RegularGrid,
        bounds: (f64, f64),
        lines: bool,
    ) -> Result<(), DpError> {
        let empty = empty_boundary(grid);
        self.seen = empty;
        self.vb = empty;
        self.v_alive = false;
        self.v.fill(f64::INFINITY);
        self.arg.fill(u32::MAX);
        let run = self.next_alive && p.mode_feasible(k, self.m);
        if run {
            self.next.rebuild(&self.jnext, self.bnext);
            let nb = clip(self.bnext, bounds, &self.next);
            if nb.lo <= nb.hi {
                self.next.rebuild(&self.jnext, nb);
                self.seen = nb;
                self.solve(p, k, grid, lines)?;
            }
        }
        self.vline.rebuild(&self.v, self.vb);
        Ok(())
    }

    fn solve<P: ModeProblem>(&mut self, p: &P, k: usize, grid: &RegularGrid, lines: bool) -> Result<(), DpError> {
        let m = self.m;
        let slice = ModeSlice { p, m };
        let t0 = Instant::now();
        slice.fill(k, grid, &mut self.tables)?;
        let t1 = Instant::now();
        kernel_stage(k, &self.tables, &self.next, &mut self.v, &mut self.arg).map_err(|e| name_mode(e, m))?;
        let t2 = Instant::now();
        self.t_fill += t1 - t0;
        self.t_kernel += t2 - t1;
        self.evals += (grid.len() * self.nu) as u64;
        if lines {
            let found = boundaries_1d(
                &slice,
                k,
                grid,
                &self.tables,
                &self.next,
                &self.v,
                &mut self.row_c,
                &mut self.row_d,
            );
            self.t_lines += t2.elapsed();
            match found {
                Ok(b) => {
                    let tol = SNAP * grid.step();
                    for (i, (v, a)) in self.v.iter_mut().zip(self.arg.iter_mut()).enumerate() {
                        let x = grid.value(i);
                        if x < b.lo - tol || x > b.hi + tol {
                            *v = f64::INFINITY;
                            *a = u32::MAX;
                        }
                    }
                    self.vb = b;
                    self.v_alive = self.v.iter().any(|v| v.is_finite()) || b.j_lo.is_finite() || b.j_hi.is_finite();
                }
                // No state of this mode reaches the next stage's interval: the mode is dead here.
                Err(DpError::Infeasible { .. }) => {
                    self.v.fill(f64::INFINITY);
                    self.arg.fill(u32::MAX);
                }
                Err(e) => return Err(name_mode(e, m)),
            }
        } else {
            self.vb = Boundary::whole(grid, &self.v);
            self.v_alive = self.v.iter().any(|v| v.is_finite());
        }
        Ok(())
    }
}

/// The switches of one stage for every source mode, validated, in one reused buffer.
struct SwitchTable {
    flat: Vec<Switch>,
    /// `flat[start[m]..start[m + 1]]` are the switches from mode `m`.
    start: Vec<usize>,
    tmp: Vec<Switch>,
    seen: [u64; 4],
}

impl SwitchTable {
    fn new(modes: usize) -> Self {
        SwitchTable {
            flat: Vec::with_capacity(modes * modes),
            start: vec![0; modes + 1],
            tmp: Vec::with_capacity(modes),
            seen: [0; 4],
        }
    }
    fn of(&self, m: usize) -> &[Switch] {
        &self.flat[self.start[m]..self.start[m + 1]]
    }
    /// Asks the problem for the switches from `from` at stage `k` into `self.tmp`, validated.
    fn ask<P: ModeProblem>(&mut self, p: &P, k: usize, from: usize, modes: usize) -> Result<(), DpError> {
        self.tmp.clear();
        p.switches(k, from, &mut self.tmp);
        self.seen = [0; 4];
        let bad = |message: String| DpError::Mode {
            stage: k,
            mode: from,
            message,
        };
        for s in &self.tmp {
            if s.to >= modes {
                return Err(bad(format!("switch to mode {} of {modes}", s.to)));
            }
            if s.cost.is_nan() || !s.dx.is_finite() {
                return Err(bad(format!(
                    "switch to mode {}: cost {} and shift {} must be numbers (the shift finite)",
                    s.to, s.cost, s.dx
                )));
            }
            let (w, b) = (s.to / 64, 1u64 << (s.to % 64));
            if self.seen[w] & b != 0 {
                return Err(bad(format!("two switches to mode {}", s.to)));
            }
            self.seen[w] |= b;
        }
        Ok(())
    }
    fn fill<P: ModeProblem>(&mut self, p: &P, k: usize, modes: usize) -> Result<(), DpError> {
        self.flat.clear();
        for m in 0..modes {
            self.start[m] = self.flat.len();
            self.ask(p, k, m, modes)?;
            self.flat.extend_from_slice(&self.tmp);
        }
        self.start[modes] = self.flat.len();
        Ok(())
    }
}

/// `J_k(m, ·)` of one source mode from the `V_k(m', ·)` of its destinations; returns its feasible
/// interval. Ties go to the lowest destination mode.
fn switch_row(
    grid: &RegularGrid,
    switches: &[Switch],
    works: &[ModeWork],
    lines: bool,
    j: &mut [f64],
    pol: &mut [u8],
) -> Boundary {
    j.fill(f64::INFINITY);
    pol.fill(NO_MODE);
    for s in switches {
        let w = &works[s.to];
        if !w.v_alive || !(s.cost < INF_THRESHOLD) {
            continue;
        }
        let to = s.to as u8;
        let mut take = |i: usize, v: f64| {
            if v < INF_THRESHOLD && (v < j[i] || (v == j[i] && to < pol[i])) {
                j[i] = v;
                pol[i] = to;
            }
        };
        if s.dx == 0.0 {
            for (i, &v) in w.v.iter().enumerate() {
                take(i, s.cost + v);
            }
        } else {
            for i in 0..grid.len() {
                take(i, s.cost + w.vline.value(grid.value(i) + s.dx));
            }
        }
    }
    if !lines {
        return Boundary::whole(grid, j);
    }
    // The feasible interval: the hull of the destinations' intervals shifted back by Δx. Inner
    // gaps of the union (rare) are left to the nodes (infeasible there, as without lines).
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in switches {
        let w = &works[s.to];
        if w.v_alive && s.cost < INF_THRESHOLD && !is_empty(&w.vb) {
            lo = lo.min(w.vb.lo - s.dx);
            hi = hi.max(w.vb.hi - s.dx);
        }
    }
    lo = lo.max(grid.min());
    hi = hi.min(grid.max());
    if !(lo <= hi) {
        return empty_boundary(grid);
    }
    let (mut j_lo, mut j_hi) = (f64::INFINITY, f64::INFINITY);
    for s in switches {
        let w = &works[s.to];
        if !w.v_alive || !(s.cost < INF_THRESHOLD) || is_empty(&w.vb) {
            continue;
        }
        // At the end of a destination's own interval its boundary value is exact.
        let v_lo = if w.vb.lo - s.dx == lo {
            w.vb.j_lo
        } else {
            w.vline.value(lo + s.dx)
        };
        let v_hi = if w.vb.hi - s.dx == hi {
            w.vb.j_hi
        } else {
            w.vline.value(hi + s.dx)
        };
        j_lo = j_lo.min(s.cost + v_lo);
        j_hi = j_hi.min(s.cost + v_hi);
    }
    Boundary { lo, j_lo, hi, j_hi }
}

/// The result of [`backward_modes`]: the stored cost-to-go of every stage and mode, the policy as
/// small indices, the feasible intervals and the timing of the backward pass.
#[derive(Debug, Clone)]
pub struct ModeSolution {
    grid: RegularGrid,
    stages: usize,
    modes: usize,
    nu: Vec<usize>,
    store: Store,
    storage: CostStorage,
    /// `(k · M + m) · nx + i`: destination mode chosen at `(k, m, x_i)`.
    pol_mode: Vec<u8>,
    /// `(k · M + m') · nx + i`: control minimising `V_k(m', x_i)`.
    pol_u: Vec<u16>,
    /// `k · M + m`, `k = 0..=N`: feasible interval of `J_k(m, ·)`.
    feasible: Vec<Boundary>,
    /// `k · M + m`, `k < N`: interval of `J_{k+1}(m, ·)` as stage `k` saw it.
    seen: Vec<Boundary>,
    terminal: ModeTerminal,
    stats: ModeStats,
}

/// One optimal trajectory of a multi-mode problem.
#[derive(Debug, Clone, PartialEq)]
pub struct ModeTrajectory {
    /// Modes `m_0..=m_N` (`m_{k+1}` is the mode during stage `k`).
    pub mode: Vec<usize>,
    /// Continuous states `x_0..=x_N`.
    pub x: Vec<f64>,
    /// States after the switch of stage `k`, `x_k + Δx` (where stage `k`'s dynamics start).
    pub x_switched: Vec<f64>,
    /// Control indices `u_0..u_{N-1}`, each into the control set of mode `m_{k+1}`.
    pub u: Vec<usize>,
    /// Stage costs `cost_k(m_{k+1}, x_k + Δx, u_k)`.
    pub stage_cost: Vec<f64>,
    /// Switching costs `c_k(m_k, m_{k+1})`.
    pub switch_cost: Vec<f64>,
    /// Terminal cost at `x_N`.
    pub terminal_cost: f64,
    /// Sum of the stage, switching and terminal costs.
    pub total_cost: f64,
}

/// Backward recursion of a multi-mode problem in the current rayon pool (parallel over modes and,
/// inside the 1-D kernel, over states; results independent of the thread count).
///
/// Memory: [`mode_memory`] (`(N + 1) · M · nx` stored values in `storage`, `3 · N · M · nx` bytes of
/// policy). [`Terminal::BoundaryLine`] enables boundary lines per mode: each `V_k(m', ·)` gets its
/// own by the search of [`crate::backward_1d`], and `J_k(m, ·)` the hull of its destinations'
/// intervals shifted back by `Δx`.
pub fn backward_modes<P: ModeProblem>(
    p: &P,
    grid: &RegularGrid,
    terminal: &ModeTerminal,
    storage: CostStorage,
) -> Result<ModeSolution, DpError> {
    backward_modes_observed(p, grid, terminal, storage, &mut |_| {})
}

/// Checks the problem's sizes; returns the control counts per mode.
fn check_problem<P: ModeProblem>(p: &P) -> Result<Vec<usize>, DpError> {
    if p.stages() == 0 {
        return Err(DpError::EmptyProblem {
            what: "zero stages".into(),
        });
    }
    let modes = p.modes();
    if modes == 0 || modes > MAX_MODES {
        return Err(DpError::EmptyProblem {
            what: format!("{modes} modes (1 to {MAX_MODES} supported)"),
        });
    }
    (0..modes)
        .map(|m| {
            let nu = p.controls(m);
            if nu == 0 || nu > MAX_MODE_CONTROLS {
                Err(DpError::Mode {
                    stage: 0,
                    mode: m,
                    message: format!("{nu} controls (1 to {MAX_MODE_CONTROLS} supported)"),
                })
            } else {
                Ok(nu)
            }
        })
        .collect()
}

/// Terminal values and intervals per mode, and whether boundary lines propagate.
fn terminal_modes(
    grid: &RegularGrid,
    terminal: &ModeTerminal,
    modes: usize,
    stages: usize,
) -> Result<(Vec<f64>, Vec<Boundary>, bool), DpError> {
    let nx = grid.len();
    let mut allowed = vec![terminal.final_modes.is_none(); modes];
    if let Some(list) = &terminal.final_modes {
        if list.is_empty() {
            return Err(DpError::EmptyProblem {
                what: "no final mode allowed".into(),
            });
        }
        for &m in list {
            if m >= modes {
                return Err(DpError::Mode {
                    stage: stages,
                    mode: m,
                    message: format!("final mode {m} of {modes}"),
                });
            }
            allowed[m] = true;
        }
    }
    let lift = |e: DpError| match e {
        DpError::Infeasible { .. } => DpError::Infeasible { stage: stages, stages },
        other => other,
    };
    let per_mode = match &terminal.state {
        Terminal::Values(v) if v.len() == modes * nx && modes > 1 => Some(v),
        _ => None,
    };
    let (shared_j, shared_b, lines) = match per_mode {
        None => terminal_1d(grid, &terminal.state).map_err(lift)?,
        Some(_) => (Vec::new(), empty_boundary(grid), false),
    };
    let mut j = vec![f64::INFINITY; modes * nx];
    let mut b = vec![empty_boundary(grid); modes];
    for m in (0..modes).filter(|&m| allowed[m]) {
        let jm = &mut j[m * nx..(m + 1) * nx];
        match per_mode {
            None => {
                jm.copy_from_slice(&shared_j);
                b[m] = shared_b;
            }
            Some(v) => {
                let (vm, bm, _) = terminal_1d(grid, &Terminal::Values(v[m * nx..(m + 1) * nx].to_vec()))?;
                jm.copy_from_slice(&vm);
                b[m] = bm;
            }
        }
    }
    Ok((j, b, lines))
}

/// [`backward_modes`], calling `observer(k)` after stage `k` is done (for progress reporting).
pub fn backward_modes_observed<P: ModeProblem>(
    p: &P,
    grid: &RegularGrid,
    terminal: &ModeTerminal,
    storage: CostStorage,
    observer: &mut dyn FnMut(usize),
) -> Result<ModeSolution, DpError> {
    let started = Instant::now();
    let nu = check_problem(p)?;
    let (n_stages, modes, nx) = (p.stages(), p.modes(), grid.len());
    let nu_max = nu.iter().copied().max().unwrap_or(1);
    mode_memory(n_stages, modes, nx, nu_max, storage)?;
    let (j_n, b_n, lines) = terminal_modes(grid, terminal, modes, n_stages)?;

    let rows = (n_stages + 1) * modes;
    let mut store = Store::new(storage, rows, nx)?;
    let mut pol_mode = alloc_filled(n_stages * modes * nx, NO_MODE, "the mode policy")?;
    let mut pol_u = alloc_filled(n_stages * modes * nx, NO_CONTROL, "the control policy")?;
    let mut feasible = vec![empty_boundary(grid); rows];
    let mut seen = vec![empty_boundary(grid); n_stages * modes];
    let mut works: Vec<ModeWork> = (0..modes)
        .map(|m| ModeWork::new(m, nu[m], p.cost_layout(m), grid))
        .collect();
    for (m, w) in works.iter_mut().enumerate() {
        w.jnext.copy_from_slice(&j_n[m * nx..(m + 1) * nx]);
        w.bnext = b_n[m];
        w.next_alive = alive(&w.jnext, &w.bnext, lines);
        feasible[n_stages * modes + m] = b_n[m];
        store
            .write(n_stages * modes + m, &w.jnext)
            .map_err(|v| f32_error(v, n_stages, m))?;
    }
    let mut jk = vec![f64::INFINITY; modes * nx];
    let mut bk = vec![empty_boundary(grid); modes];
    let mut sw = SwitchTable::new(modes);
    let mut t_switch = Duration::ZERO;
    for k in (0..n_stages).rev() {
        let bounds = p.next_bounds(k);
        let pu = &mut pol_u[k * modes * nx..(k + 1) * modes * nx];
        works.par_iter_mut().zip(pu.par_chunks_mut(nx)).for_each(|(w, pu)| {
            w.err = w.value_stage(p, k, grid, bounds, lines).err();
            for (o, &a) in pu.iter_mut().zip(&w.arg) {
                *o = if a == u32::MAX { NO_CONTROL } else { a as u16 };
            }
        });
        if let Some(e) = works.iter_mut().find_map(|w| w.err.take()) {
            return Err(e);
        }
        let t0 = Instant::now();
        sw.fill(p, k, modes)?;
        let pm = &mut pol_mode[k * modes * nx..(k + 1) * modes * nx];
        {
            let (sw, works) = (&sw, &works);
            jk.par_chunks_mut(nx)
                .zip(pm.par_chunks_mut(nx))
                .zip(bk.par_iter_mut())
                .enumerate()
                .for_each(|(m, ((j, pol), b))| {
                    *b = switch_row(grid, sw.of(m), works, lines, j, pol);
                });
        }
        let mut any = false;
        for (m, w) in works.iter_mut().enumerate() {
            seen[k * modes + m] = w.seen;
            w.jnext.copy_from_slice(&jk[m * nx..(m + 1) * nx]);
            w.bnext = bk[m];
            w.next_alive = alive(&w.jnext, &w.bnext, lines);
            any |= w.next_alive;
            feasible[k * modes + m] = bk[m];
            store.write(k * modes + m, &w.jnext).map_err(|v| f32_error(v, k, m))?;
        }
        t_switch += t0.elapsed();
        if !any {
            return Err(DpError::Infeasible {
                stage: k,
                stages: n_stages,
            });
        }
        observer(k);
    }
    let mut stats = ModeStats {
        switching: t_switch,
        ..ModeStats::default()
    };
    for w in &works {
        stats.fill += w.t_fill;
        stats.kernel += w.t_kernel;
        stats.lines += w.t_lines;
        stats.evaluations += w.evals;
    }
    stats.wall = started.elapsed();
    Ok(ModeSolution {
        grid: *grid,
        stages: n_stages,
        modes,
        nu,
        store,
        storage,
        pol_mode,
        pol_u,
        feasible,
        seen,
        terminal: terminal.clone(),
        stats,
    })
}

/// Whether a cost-to-go line is finite anywhere (nodes, or boundary points with lines).
fn alive(j: &[f64], b: &Boundary, lines: bool) -> bool {
    j.iter().any(|v| v.is_finite()) || (lines && !is_empty(b) && (b.j_lo.is_finite() || b.j_hi.is_finite()))
}

fn f32_error(v: f64, k: usize, m: usize) -> DpError {
    DpError::Memory(format!(
        "the cost-to-go {v} at stage {k}, mode {m} does not fit f32 storage (its spread over the grid exceeds f32::MAX); use CostStorage::F64"
    ))
}

/// The best switch and control at one state of the forward pass.
#[derive(Debug, Clone, Copy)]
struct Pick {
    total: f64,
    to: usize,
    u: usize,
    y: f64,
    cost: f64,
    dx: f64,
    switch_cost: f64,
}

impl ModeSolution {
    /// The state grid.
    pub fn grid(&self) -> &RegularGrid {
        &self.grid
    }
    /// Number of stages `N`.
    pub fn stages(&self) -> usize {
        self.stages
    }
    /// Number of modes `M`.
    pub fn modes(&self) -> usize {
        self.modes
    }
    /// Number of controls of mode `m`.
    pub fn controls(&self, m: usize) -> usize {
        self.nu[m]
    }
    /// How the cost-to-go is stored.
    pub fn storage(&self) -> CostStorage {
        self.storage
    }
    /// Where the backward pass spent its time.
    pub fn stats(&self) -> &ModeStats {
        &self.stats
    }
    /// Bytes held by the solution (`working` = 0): equal to [`mode_memory`]'s `cost_to_go` and
    /// `policy` for the same sizes.
    pub fn memory(&self) -> ModeMemory {
        let values = match &self.store {
            Store::F32 { v, offset } => v.len() as u64 * 4 + offset.len() as u64 * 8,
            Store::F64(v) => v.len() as u64 * 8,
        };
        ModeMemory {
            cost_to_go: values + (self.feasible.len() + self.seen.len()) as u64 * BOUNDARY_BYTES,
            policy: self.pol_mode.len() as u64 + self.pol_u.len() as u64 * 2,
            working: 0,
        }
    }
    /// Stored cost-to-go `J_k(m, ·)` at the grid points (`k = 0..=N`, `+inf` = infeasible),
    /// written into `out` (length `nx`); rounded as [`CostStorage`] says.
    pub fn cost_to_go(&self, k: usize, m: usize, out: &mut [f64]) {
        self.store.read(k * self.modes + m, out);
    }
    /// Feasible interval of `J_k(m, ·)` (`None` where the mode is infeasible throughout).
    pub fn feasible(&self, k: usize, m: usize) -> Option<Boundary> {
        let b = self.feasible[k * self.modes + m];
        (!is_empty(&b)).then_some(b)
    }
    /// Destination mode chosen at the grid points of stage `k < N` from mode `m` ([`NO_MODE`] =
    /// infeasible). With `m' = policy_mode(k, m)[i]` and that switch's shift `Δx`, the control is
    /// `policy_control(k, m')` at the node nearest to `x_i + Δx` (exactly node `i` when `Δx = 0`).
    pub fn policy_mode(&self, k: usize, m: usize) -> &[u8] {
        let nx = self.grid.len();
        let r = k * self.modes + m;
        &self.pol_mode[r * nx..(r + 1) * nx]
    }
    /// Control minimising `V_k(m', ·)` at the grid points, for destination mode `m'` at stage
    /// `k < N` ([`NO_CONTROL`] = infeasible).
    pub fn policy_control(&self, k: usize, m: usize) -> &[u16] {
        let nx = self.grid.len();
        let r = k * self.modes + m;
        &self.pol_u[r * nx..(r + 1) * nx]
    }

    fn line(&self, k: usize, m: usize, b: Boundary, buf: &mut [f64], line: &mut CostToGo1d) {
        self.store.read(k * self.modes + m, buf);
        line.rebuild(buf, b);
    }

    /// Interpolated stored cost-to-go `J_k(m, x)` (`+inf` when infeasible). Allocates.
    pub fn value(&self, k: usize, m: usize, x: f64) -> f64 {
        let mut buf = vec![0.0; self.grid.len()];
        let mut c = CostToGo1d::new(&self.grid);
        self.line(k, m, self.feasible[k * self.modes + m], &mut buf, &mut c);
        c.value(x)
    }

    /// The initial mode with the lowest `J_0(m, x0)` among `candidates` (ties: the first listed),
    /// or `None` when none is feasible (for a free initial mode).
    pub fn best_initial_mode(&self, candidates: &[usize], x0: f64) -> Option<usize> {
        let mut best: Option<(f64, usize)> = None;
        for &m in candidates.iter().filter(|&&m| m < self.modes) {
            let v = self.value(0, m, x0);
            if v.is_finite() && best.is_none_or(|(b, _)| v < b) {
                best = Some((v, m));
            }
        }
        best.map(|(_, m)| m)
    }

    fn check_forward<P: ModeProblem>(&self, p: &P, m0: usize, x0: f64) -> Result<f64, DpError> {
        if p.stages() != self.stages {
            return Err(DpError::Dimension {
                what: "problem stages".into(),
                expected: self.stages,
                got: p.stages(),
            });
        }
        if p.modes() != self.modes {
            return Err(DpError::Dimension {
                what: "problem modes".into(),
                expected: self.modes,
                got: p.modes(),
            });
        }
        for m in 0..self.modes {
            if p.controls(m) != self.nu[m] {
                return Err(DpError::Dimension {
                    what: format!("controls of mode {m}"),
                    expected: self.nu[m],
                    got: p.controls(m),
                });
            }
        }
        if m0 >= self.modes {
            return Err(DpError::Mode {
                stage: 0,
                mode: m0,
                message: format!("initial mode {m0} of {}", self.modes),
            });
        }
        let g = &self.grid;
        let tol = SNAP * g.step();
        if !(x0 >= g.min() - tol && x0 <= g.max() + tol) {
            return Err(DpError::OutOfGrid {
                dim: 0,
                value: x0,
                min: g.min(),
                max: g.max(),
            });
        }
        Ok(x0.max(g.min()).min(g.max()))
    }

    /// Forward pass from mode `m0` and state `x0`: at each stage every allowed switch is tried and
    /// the destination's control row is re-minimised at the actual (off-grid) state against the
    /// stored cost-to-go, as DPM does; ties go to the lowest destination mode, then the lowest
    /// control. Allocates its output and one line per mode, nothing per stage.
    pub fn forward<P: ModeProblem>(&self, p: &P, m0: usize, x0: f64) -> Result<ModeTrajectory, DpError> {
        let mut x = self.check_forward(p, m0, x0)?;
        let (n, modes, nx) = (self.stages, self.modes, self.grid.len());
        let infeasible = |stage: usize| DpError::InfeasibleFrom {
            stage,
            stages: n,
            mode: m0,
        };
        if !self.value(0, m0, x).is_finite() {
            return Err(infeasible(self.reach_failure(p, m0, x)?));
        }
        let g = self.grid;
        let tol = SNAP * g.step();
        let nu_max = self.nu.iter().copied().max().unwrap_or(1);
        let mut lines: Vec<CostToGo1d> = (0..modes).map(|_| CostToGo1d::new(&g)).collect();
        let mut buf = vec![0.0; nx];
        let mut row_c = vec![0.0; nu_max];
        let mut row_d = vec![0.0; nu_max];
        let mut sw = SwitchTable::new(modes);
        let mut t = ModeTrajectory {
            mode: Vec::with_capacity(n + 1),
            x: Vec::with_capacity(n + 1),
            x_switched: Vec::with_capacity(n),
            u: Vec::with_capacity(n),
            stage_cost: Vec::with_capacity(n),
            switch_cost: Vec::with_capacity(n),
            terminal_cost: 0.0,
            total_cost: 0.0,
        };
        let mut m = m0;
        t.mode.push(m);
        t.x.push(x);
        for k in 0..n {
            sw.ask(p, k, m, modes)?;
            let mut best: Option<Pick> = None;
            for s in &sw.tmp {
                let nb = self.seen[k * modes + s.to];
                if !(s.cost < INF_THRESHOLD) || is_empty(&nb) || !p.mode_feasible(k, s.to) {
                    continue;
                }
                let y = x + s.dx;
                if !(y >= g.min() - tol && y <= g.max() + tol) {
                    continue;
                }
                let y = y.max(g.min()).min(g.max());
                self.line(k + 1, s.to, nb, &mut buf, &mut lines[s.to]);
                let nu = self.nu[s.to];
                let (c, d) = (&mut row_c[..nu], &mut row_d[..nu]);
                p.fill_at(k, s.to, y, c, d)?;
                if let Some(u) = (0..nu).find(|&u| c[u].is_nan() && d[u].is_finite()) {
                    return Err(DpError::NaN {
                        what: format!("stage cost of mode {} (forward pass)", s.to),
                        stage: k,
                        state: 0,
                        control: u,
                    });
                }
                let (v, arg) = min_at(y, c, d, &lines[s.to]);
                let Some(u) = arg else { continue };
                let total = s.cost + v;
                if !(total < INF_THRESHOLD) {
                    continue;
                }
                if best.is_none_or(|b| total < b.total || (total == b.total && s.to < b.to)) {
                    best = Some(Pick {
                        total,
                        to: s.to,
                        u,
                        y,
                        cost: c[u],
                        dx: d[u],
                        switch_cost: s.cost,
                    });
                }
            }
            let b = best.ok_or_else(|| infeasible(k))?;
            x = lines[b.to].snap(b.y + b.dx);
            m = b.to;
            t.mode.push(m);
            t.x.push(x);
            t.x_switched.push(b.y);
            t.u.push(b.u);
            t.stage_cost.push(b.cost);
            t.switch_cost.push(b.switch_cost);
        }
        let interp = self.value(n, m, x);
        t.terminal_cost = if interp.is_finite() {
            self.terminal.state.formula(&[x]).unwrap_or(interp)
        } else {
            return Err(infeasible(n));
        };
        t.total_cost = t.stage_cost.iter().sum::<f64>() + t.switch_cost.iter().sum::<f64>() + t.terminal_cost;
        Ok(t)
    }

    /// First stage whose grid-snapped forward-reachable set from `(m0, x0)` is empty, or `N`:
    /// reachable (mode, node) pairs advance through the switches (shifted states snapped to the
    /// nearest node) and the stage tables of the destination modes, one fill per mode and stage.
    fn reach_failure<P: ModeProblem>(&self, p: &P, m0: usize, x0: f64) -> Result<usize, DpError> {
        let (modes, nx) = (self.modes, self.grid.len());
        let g = self.grid;
        let tol = SNAP * g.step();
        let mut reach = vec![false; modes * nx];
        let mut mid = vec![false; modes * nx];
        reach[m0 * nx + g.nearest(x0)] = true;
        let mut tables: Vec<Option<StageTables>> = (0..modes).map(|_| None).collect();
        let mut sw = SwitchTable::new(modes);
        let in_grid = |y: f64| y >= g.min() - tol && y <= g.max() + tol;
        for k in 0..self.stages {
            mid.fill(false);
            for m in 0..modes {
                if !reach[m * nx..(m + 1) * nx].iter().any(|r| *r) {
                    continue;
                }
                sw.ask(p, k, m, modes)?;
                for s in sw
                    .tmp
                    .iter()
                    .filter(|s| s.cost < INF_THRESHOLD && p.mode_feasible(k, s.to))
                {
                    for i in (0..nx).filter(|&i| reach[m * nx + i]) {
                        let y = g.value(i) + s.dx;
                        if in_grid(y) {
                            mid[s.to * nx + g.nearest(y)] = true;
                        }
                    }
                }
            }
            reach.fill(false);
            let (blo, bhi) = p.next_bounds(k);
            let (lo, hi) = (blo.max(g.min()) - tol, bhi.min(g.max()) + tol);
            let mut any = false;
            for m in 0..modes {
                if !mid[m * nx..(m + 1) * nx].iter().any(|r| *r) {
                    continue;
                }
                let t = tables[m].get_or_insert_with(|| StageTables::new(nx, self.nu[m], p.cost_layout(m)));
                p.fill(k, m, &g, t)?;
                for i in (0..nx).filter(|&i| mid[m * nx + i]) {
                    let (c, d) = (t.cost_row(i), t.dx_row(i));
                    for (c, d) in c.iter().zip(d) {
                        let y = g.value(i) + d;
                        if d.is_finite() && *c < INF_THRESHOLD && y >= lo && y <= hi {
                            reach[m * nx + g.nearest(y)] = true;
                            any = true;
                        }
                    }
                }
            }
            if !any {
                return Ok(k);
            }
        }
        Ok(self.stages)
    }
}
