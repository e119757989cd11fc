//! Deterministic dynamic programming (paper Section 3.9, eq. 20): backward recursion over stages
//! `k = N-1, ..., 0` on a gridded state, then a forward pass that rebuilds the optimal trajectory.
//!
//! Three engines share the conventions (stage cost `+inf`/`None` = infeasible, NaN = error, results
//! independent of the rayon thread count):
//!
//! * the **generic engine** ([`backward`], [`Problem`], [`StateGrid`]): N-dimensional states whose
//!   [`Dim::Continuous`] coordinates interpolate the cost-to-go multilinearly and whose
//!   [`Dim::Discrete`] coordinates are exact indices; controls are enumerated per stage and state
//!   into a buffer the engine owns (see [`ControlGrid`]); `x_{k+1} = f_k(x_k, u)`, cost `g_k(x_k, u)`;
//! * the **fast 1-D kernel** ([`backward_1d`], [`Problem1d`], [`StageTables`]): one continuous state
//!   on a [`RegularGrid`]; per stage the problem fills caller-owned tables `cost[u]` or `cost[x][u]`
//!   and `dx[x][u]`, the kernel minimises `cost + J_{k+1}(x + dx)` allocation-free;
//! * the **multi-mode DP** ([`backward_modes`], [`ModeProblem`], [`Switch`], [`ModeTerminal`]): a
//!   discrete mode (engine on/off × gear, up to [`MAX_MODES`]) times the 1-D state. Per stage the
//!   control picks a switch `m → m'` from those the problem allows (switching cost, optional state
//!   shift such as the soc of an engine start), then a control of `m'`'s own control set, from
//!   tables filled per destination mode. `V_k(m', ·)` is the 1-D kernel's step on mode `m'`
//!   (boundary lines per mode), `J_k(m, x) = min c(m, m') + V_k(m', x + Δx)`; the stored
//!   cost-to-go is `f32` by default ([`CostStorage`]), the policy `u8` modes and `u16` controls,
//!   the memory known before solving ([`mode_memory`]). See "A second continuous state" below
//!   for how the coolant temperature of the four-state problem plugs in.
//!
//! Terminal conditions ([`Terminal`]): the penalty `c (x - x_f)²` of eq. 20 (plus optional bounds);
//! an exact final state or window by the boundary-line method of Sundström, Ambühl & Guzzella (2009)
//! (one continuous state, both engines); a final box in any number of dimensions by the level-set
//! method of Elbert, Ebbesen & Guzzella (2013) (generic engine); or explicit values. Both forward
//! passes re-minimise at the actual (off-grid) state against the stored cost-to-go, as DPM does.
//!
//! Errors ([`DpError`]) name the stage, state index and control index at fault;
//! [`DpError::Infeasible`] names the stage where feasibility is lost (see its docs).
//!
//! Speed (bench `benches/kernel.rs`, 401 states × 201 controls × 1180 stages): the fast kernel
//! does about 4e8 state-control evaluations per second per core, about 11× the generic engine.
//! The multi-mode DP (bench `benches/modes.rs`, the NEDC trace, same sizes, final soc window):
//! soc × engine state costs about what the one-state problem costs (0.8–1.0×: the engine-off mode
//! has one control and the engine-on mode is infeasible below its minimum speed), soc × engine ×
//! gear about 4× (2.9e8 evaluations; the kernel takes about 80 % of it, the table fill 15 %, the
//! switching step and storage under 10 %).
//!
//! Boundary lines assume that the lowest and highest reachable next state grow with the state
//! (true of a soc); where a stage has a finite grid node the search walks outwards from the finite
//! nodes, so a range of states without any admissible control (an engine-off mode at a low soc)
//! does not mislead it.
//!
//! Conventions: stage `k` is the step from time index `k` to `k + 1`; finite costs must stay below
//! [`INF_THRESHOLD`]; ties between controls go to the lowest control index; landing within
//! `SNAP = 1e-9` cells of a node or boundary counts as landing on it.
//!
//! # Example: a 1-D problem with the fast kernel
//!
//! State `x ∈ [0, 1]` on 11 points, controls `dx ∈ {-0.1, 0, +0.1}` costing `dx²`·100, three stages,
//! from `x_0 = 0` to exactly `x_N = 0.2`:
//!
//! ```
//! use capsimo_dp::{backward_1d, CostLayout, DpError, Problem1d, RegularGrid, StageTables, Terminal};
//!
//! struct Walk;
//! const STEPS: [f64; 3] = [-0.1, 0.0, 0.1];
//! impl Problem1d for Walk {
//!     fn stages(&self) -> usize { 3 }
//!     fn controls(&self) -> usize { 3 }
//!     fn cost_layout(&self) -> CostLayout { CostLayout::PerControl }
//!     fn fill(&self, _k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
//!         let nu = t.nu();
//!         let (cost, dx) = t.tables_mut();
//!         for u in 0..nu { cost[u] = 100.0 * STEPS[u] * STEPS[u]; }
//!         for i in 0..grid.len() { dx[i * nu..(i + 1) * nu].copy_from_slice(&STEPS); }
//!         Ok(())
//!     }
//!     fn fill_at(&self, _k: usize, _x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
//!         for u in 0..3 { cost[u] = 100.0 * STEPS[u] * STEPS[u]; dx[u] = STEPS[u]; }
//!         Ok(())
//!     }
//! }
//!
//! let grid = RegularGrid::new(0.0, 1.0, 11)?;
//! let sol = backward_1d(&Walk, &grid, &Terminal::exact(0.2))?;
//! let traj = sol.forward(&Walk, 0.0)?;
//! assert!((traj.x[3] - 0.2).abs() < 1e-12);
//! assert!((traj.total_cost - 2.0).abs() < 1e-12); // two steps of +0.1, each costing 1
//! # Ok::<(), DpError>(())
//! ```
//!
//! # Example: engine on/off as a mode
//!
//! A battery `x ∈ [0, 1]` on 11 points over four stages, from `x_0 = 0.2` with the engine off to
//! exactly `x_4 = 0.2` with the engine off. Engine off (mode 0) has one control: electric drive,
//! `dx = -0.1`, no fuel. Engine on (mode 1) has three: `dx ∈ {-0.1, 0, +0.1}` for `0.5, 1, 1.5`
//! units of fuel. A start costs `0.25`, a stop nothing. The optimum drives electrically, starts
//! once and charges twice: `0.25 + 2 · 1.5 = 3.25` (the tie with starting at once goes to the
//! lower mode, engine off):
//!
//! ```
//! use capsimo_dp::{
//!     backward_modes, CostLayout, CostStorage, DpError, ModeProblem, ModeTerminal, RegularGrid,
//!     StageTables, Switch, Terminal,
//! };
//!
//! struct StartStop;
//! const ON: [(f64, f64); 3] = [(0.5, -0.1), (1.0, 0.0), (1.5, 0.1)]; // (fuel, dx)
//! impl ModeProblem for StartStop {
//!     fn stages(&self) -> usize { 4 }
//!     fn modes(&self) -> usize { 2 }
//!     fn controls(&self, m: usize) -> usize { if m == 0 { 1 } else { 3 } }
//!     fn cost_layout(&self, _m: usize) -> CostLayout { CostLayout::PerControl }
//!     fn switches(&self, _k: usize, from: usize, out: &mut Vec<Switch>) {
//!         out.push(Switch::new(from, 0.0)); // stay
//!         out.push(if from == 0 { Switch::new(1, 0.25) } else { Switch::new(0, 0.0) });
//!     }
//!     fn fill(&self, k: usize, m: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
//!         let nu = t.nu();
//!         let (cost, dx) = t.tables_mut();
//!         for i in 0..grid.len() {
//!             self.fill_at(k, m, grid.value(i), &mut cost[..nu], &mut dx[i * nu..(i + 1) * nu])?;
//!         }
//!         Ok(())
//!     }
//!     fn fill_at(&self, _k: usize, m: usize, _x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
//!         if m == 0 {
//!             (cost[0], dx[0]) = (0.0, -0.1);
//!         } else {
//!             for u in 0..3 { (cost[u], dx[u]) = ON[u]; }
//!         }
//!         Ok(())
//!     }
//! }
//!
//! let grid = RegularGrid::new(0.0, 1.0, 11)?;
//! let end = ModeTerminal::new(Terminal::exact(0.2)).in_modes(&[0]);
//! let sol = backward_modes(&StartStop, &grid, &end, CostStorage::F64)?;
//! let t = sol.forward(&StartStop, 0, 0.2)?;
//! assert_eq!(t.mode, vec![0, 0, 1, 1, 0]);
//! assert!((t.x[4] - 0.2).abs() < 1e-12);
//! assert!((t.total_cost - 3.25).abs() < 1e-12);
//! assert_eq!(t.switch_cost.iter().sum::<f64>(), 0.25);
//! # Ok::<(), DpError>(())
//! ```
//!
//! # A second continuous state (coolant temperature, the four-state DP)
//!
//! Not implemented yet; this is where it goes. The multi-mode engine has two layers: the
//! *discrete layer* (the switches, the per-stage and per-mode storage of `J` and the policy, the
//! feasibility check, the forward pass over switches) and the *continuous step on one mode*,
//! `V_k(m', ·)` from `J_{k+1}(m', ·)` and the stage tables, which today is the 1-D kernel with its
//! boundary lines. For the state `(soc, T)`:
//!
//! 1. **Grid and memory.** The continuous state is a regular 2-D grid, soc fastest,
//!    `nx = n_soc · n_T` nodes; [`mode_memory`] holds with that `nx`, plus `(N + 1) · M · nx` more
//!    `f32` for the level set below. At 14 modes, 401 × 20 nodes and 1180 stages that is
//!    `2 · 1181 · 14 · 8020 · 4 B ≈ 1.06 GB` plus 0.4 GB of policy: the reason for `f32`.
//! 2. **Tables.** At a stage and destination mode the fuel and `dT` depend on `(T, u)` but not
//!    on soc, the soc increment on `(soc, u)` but not on `T` (f_ICE and f_EM of eq. 24), so the
//!    problem fills per `T` node a cost row and a `dT` row and one shared `dsoc[i_soc][u]` table:
//!    `nu · (2 n_T + n_soc)` values, not `3 · n_soc · n_T · nu`. The trait gains a fill of that shape
//!    (a `ModeProblem2d`); the 1-D one stays.
//! 3. **The step.** `V_k(m', s_i, T_j) = min_u cost_j[u] + J_{k+1}(m', s_i + dsoc_i[u], T_j + dT_j[u])`,
//!    bilinear in the landing cell (per cell four coefficients instead of the line's `a + b f`),
//!    parallel over `T` rows. Boundary lines need a 1-D state, so the final window
//!    `soc_N ∈ [soc_f,min, soc_f,max]` (any `T`) is handled by the level-set method of Elbert,
//!    Ebbesen & Guzzella (2013) as [`backward`] does for [`Terminal::LevelSet`]: a level-set
//!    function `ℓ_k(m, ·)` (largest bound violation in cells) is propagated with `J`, a control is
//!    admissible where `ℓ_{k+1}(landing) <= SNAP`, and the lowest `ℓ` decides where none is.
//! 4. **The switching step** keeps its form with `Δx = (Δsoc, ΔT)` (an engine start costs soc,
//!    `T` unchanged) and one more minimum: `ℓ_k(m, x) = min_{m'} ℓ_V(m', x + Δx)` next to
//!    `J_k(m, x) = min_{m'} c + V_k(m', x + Δx)` (in the code: `switch_row` without the hull of
//!    boundary lines, which the level set replaces).
//! 5. **Forward pass**: unchanged apart from re-minimising against the bilinear `J` and `ℓ`.
//!
//! Work: `Σ_k Σ_{feasible m'} n_soc · n_T · nu(m')` evaluations, `n_T` times the 14-mode soc
//! problem (2.9e8 on the NEDC bench), each about twice the cost of a 1-D one.
#![forbid(unsafe_code)]
// `!(a <= b)` is deliberate throughout: it is true for NaN, which must count as infeasible.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Index loops over several parallel arrays (state dims, grid nodes) read clearer than zips.
#![allow(clippy::needless_range_loop)]

mod boundary;
mod engine;
mod error;
mod grid;
mod kernel;
mod line;
mod modes;
mod terminal;

pub use engine::{backward, backward_observed, ControlGrid, Problem, Solution, Trajectory};
pub use error::DpError;
pub use grid::{Dim, RegularGrid, StateGrid, MAX_CONTINUOUS_DIMS, SNAP};
pub use kernel::{
    backward_1d, backward_1d_observed, kernel_stage, CostLayout, Problem1d, Solution1d, StageTables, Trajectory1d,
};
pub use line::{Boundary, CostToGo1d, INF_THRESHOLD};
pub use modes::{
    backward_modes, backward_modes_observed, mode_memory, CostStorage, ModeMemory, ModeProblem, ModeSolution,
    ModeStats, ModeTerminal, ModeTrajectory, Switch, MAX_MODES, MAX_MODE_CONTROLS, NO_CONTROL, NO_MODE,
};
pub use terminal::Terminal;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_modes;
