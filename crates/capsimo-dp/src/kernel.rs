//! The fast kernel for one continuous state on a regular grid: per stage the problem fills
//! tables of stage costs and state increments for every (grid state, control) pair, and the kernel
//! minimises `cost + J_{k+1}(x + dx)` over the controls without allocating.

use rayon::prelude::*;

use crate::boundary::propagate;
use crate::grid::{RegularGrid, SNAP};
use crate::line::{Boundary, CostToGo1d, LineView, BIG, INF_THRESHOLD};
use crate::{DpError, Terminal};

/// How a stage's cost table is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CostLayout {
    /// `cost[u]`: the stage cost depends on the control only (e.g. fuel of the parallel HEV, where
    /// the ICE force is the wheel force minus the EM force whatever the SOC).
    PerControl,
    /// `cost[i * nu + u]`: the stage cost depends on grid state `i` and control `u`.
    PerStateControl,
}

/// Caller-owned scratch tables of one stage, reused from stage to stage.
///
/// * `dx[i * nu + u]`: increment of the state from grid point `i` under control `u`, so that
///   `x_{k+1} = x_i + dx`. A non-finite value (`±inf`, NaN) marks the control infeasible.
/// * `cost[u]` ([`CostLayout::PerControl`]) or `cost[i * nu + u]` ([`CostLayout::PerStateControl`]):
///   the stage cost, `+inf` = infeasible. NaN where `dx` is finite is an error ([`DpError::NaN`]).
///   Finite costs must stay below [`INF_THRESHOLD`] in magnitude.
#[derive(Debug, Clone)]
pub struct StageTables {
    nx: usize,
    nu: usize,
    layout: CostLayout,
    cost: Vec<f64>,
    dx: Vec<f64>,
}

impl StageTables {
    /// Tables for `nx` grid states and `nu` controls.
    pub fn new(nx: usize, nu: usize, layout: CostLayout) -> Self {
        let nc = match layout {
            CostLayout::PerControl => nu,
            CostLayout::PerStateControl => nx * nu,
        };
        StageTables {
            nx,
            nu,
            layout,
            cost: vec![f64::INFINITY; nc],
            dx: vec![f64::NAN; nx * nu],
        }
    }
    /// Number of grid states.
    pub fn nx(&self) -> usize {
        self.nx
    }
    /// Number of controls.
    pub fn nu(&self) -> usize {
        self.nu
    }
    /// The cost layout.
    pub fn layout(&self) -> CostLayout {
        self.layout
    }
    /// The cost table (length `nu` or `nx * nu`).
    pub fn cost(&self) -> &[f64] {
        &self.cost
    }
    /// The increment table (length `nx * nu`, row `i` = grid state `i`).
    pub fn dx(&self) -> &[f64] {
        &self.dx
    }
    /// Both tables, mutably, so a problem can fill them in parallel (`par_chunks_mut(nu)`).
    pub fn tables_mut(&mut self) -> (&mut [f64], &mut [f64]) {
        (&mut self.cost, &mut self.dx)
    }
    /// The cost row of grid state `i` (the shared row for [`CostLayout::PerControl`]).
    #[inline]
    pub fn cost_row(&self, i: usize) -> &[f64] {
        match self.layout {
            CostLayout::PerControl => &self.cost,
            CostLayout::PerStateControl => &self.cost[i * self.nu..(i + 1) * self.nu],
        }
    }
    /// The increment row of grid state `i`.
    #[inline]
    pub fn dx_row(&self, i: usize) -> &[f64] {
        &self.dx[i * self.nu..(i + 1) * self.nu]
    }
}

/// A DP problem with one continuous state on a regular grid, for [`backward_1d`].
///
/// Stages are `k = 0..stages()`; controls are indices `0..controls()` (the caller maps them to
/// physical values, e.g. an EM force grid).
pub trait Problem1d: Sync {
    /// Number of stages `N` (time steps); states exist at `k = 0..=N`.
    fn stages(&self) -> usize;
    /// Number of controls `nu` (the same at every stage; mark unavailable ones infeasible).
    fn controls(&self) -> usize;
    /// Layout of the cost table.
    fn cost_layout(&self) -> CostLayout;
    /// Bounds on `x_{k+1}` imposed at stage `k` (e.g. a SOC window); intersected with the grid.
    fn next_bounds(&self, _k: usize) -> (f64, f64) {
        (f64::NEG_INFINITY, f64::INFINITY)
    }
    /// Fills the tables of stage `k` for every grid state `grid.value(i)`.
    fn fill(&self, k: usize, grid: &RegularGrid, tables: &mut StageTables) -> Result<(), DpError>;
    /// Fills one row (`cost[u]`, `dx[u]`, both of length `nu`) at an arbitrary state `x`; used by the
    /// forward pass (re-minimisation at the actual state) and by the boundary-line search. It must
    /// agree with [`Problem1d::fill`] at grid points.
    fn fill_at(&self, k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError>;
}

/// Minimum over controls of one state row; ties go to the lowest control index.
/// Returns `(value or +inf, control or u32::MAX)`. Costs are NaN-free here (checked beforehand).
#[inline(always)]
fn row_min(ti: f64, dx: &[f64], cost: &[f64], inv_h: f64, next: LineView<'_>) -> (f64, u32) {
    const L: usize = 8;
    let mut best = [BIG; L];
    let mut arg = [u32::MAX; L];
    let nu = dx.len().min(cost.len());
    let (dx, cost) = (&dx[..nu], &cost[..nu]);
    let chunks = nu / L;
    for (c, (dq, cq)) in dx.chunks_exact(L).zip(cost.chunks_exact(L)).enumerate() {
        for l in 0..L {
            let v = cq[l] + next.eval(dq[l] * inv_h + ti);
            if v < best[l] {
                best[l] = v;
                arg[l] = (c * L + l) as u32;
            }
        }
    }
    for u in chunks * L..nu {
        let v = cost[u] + next.eval(dx[u] * inv_h + ti);
        if v < best[0] {
            best[0] = v;
            arg[0] = u as u32;
        }
    }
    let mut b = best[0];
    let mut a = arg[0];
    for l in 1..L {
        if best[l] < b || (best[l] == b && arg[l] < a) {
            b = best[l];
            a = arg[l];
        }
    }
    if b >= INF_THRESHOLD {
        (f64::INFINITY, u32::MAX)
    } else {
        (b, a)
    }
}

/// The first (state, control) whose cost is NaN while its increment is finite.
fn first_nan_cost(tables: &StageTables) -> Option<(usize, usize)> {
    if !tables.cost.iter().any(|c| c.is_nan()) {
        return None;
    }
    (0..tables.nx).find_map(|i| {
        let (c, d) = (tables.cost_row(i), tables.dx_row(i));
        (0..tables.nu)
            .find(|&u| c[u].is_nan() && d[u].is_finite())
            .map(|u| (i, u))
    })
}

/// States per parallel work item of the kernel; fixed so results never depend on the thread count.
const CHUNK: usize = 32;

/// One backward stage on the grid: `j_out[i] = min_u cost[i][u] + next(x_i + dx[i][u])` and the
/// argmin in `arg_out[i]` (`u32::MAX` where infeasible, `j_out = +inf`). Parallel over states
/// (rayon, current pool), deterministic. `stage` only labels errors.
pub fn kernel_stage(
    stage: usize,
    tables: &StageTables,
    next: &CostToGo1d,
    j_out: &mut [f64],
    arg_out: &mut [u32],
) -> Result<(), DpError> {
    let nx = tables.nx;
    if next.grid().len() != nx || j_out.len() != nx || arg_out.len() != nx {
        return Err(DpError::Dimension {
            what: "kernel_stage output".into(),
            expected: nx,
            got: j_out.len(),
        });
    }
    if let Some((i, u)) = first_nan_cost(tables) {
        return Err(DpError::NaN {
            what: "stage cost".into(),
            stage,
            state: i,
            control: u,
        });
    }
    let inv_h = next.grid().inv_step();
    let view = next.view();
    // With one cost row for all states, the infeasible controls at its ends (the padding of a
    // stage with fewer controls) are skipped: they can never win, so the result is unchanged.
    let (u0, u1) = match tables.layout {
        CostLayout::PerControl => feasible_span(&tables.cost),
        CostLayout::PerStateControl => (0, tables.nu),
    };
    if u0 >= u1 {
        j_out.fill(f64::INFINITY);
        arg_out.fill(u32::MAX);
        return Ok(());
    }
    j_out
        .par_chunks_mut(CHUNK)
        .zip(arg_out.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(c, (jc, ac))| {
            for (o, (jo, ao)) in jc.iter_mut().zip(ac.iter_mut()).enumerate() {
                let i = c * CHUNK + o;
                let (v, a) = row_min(
                    i as f64,
                    &tables.dx_row(i)[u0..u1],
                    &tables.cost_row(i)[u0..u1],
                    inv_h,
                    view,
                );
                *jo = v;
                *ao = if a == u32::MAX { a } else { a + u0 as u32 };
            }
        });
    Ok(())
}

/// `[first, last + 1)` of the controls with a feasible (below [`INF_THRESHOLD`]) cost; empty
/// (`first >= end`) when there is none.
fn feasible_span(cost: &[f64]) -> (usize, usize) {
    let first = cost.iter().position(|c| *c < INF_THRESHOLD).unwrap_or(cost.len());
    let end = cost.iter().rposition(|c| *c < INF_THRESHOLD).map_or(0, |l| l + 1);
    (first, end)
}

/// The result of [`backward_1d`]: cost-to-go and policy on the grid for every stage, and the
/// feasible intervals.
#[derive(Debug, Clone)]
pub struct Solution1d {
    grid: RegularGrid,
    stages: usize,
    nu: usize,
    j: Vec<f64>,
    arg: Vec<u32>,
    feasible: Vec<Boundary>,
    seen_from_prev: Vec<Boundary>,
    terminal: Terminal,
}

/// One optimal trajectory of a 1-D problem.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory1d {
    /// States `x_0..=x_N` (length `N + 1`).
    pub x: Vec<f64>,
    /// Control indices `u_0..u_{N-1}`.
    pub u: Vec<usize>,
    /// Stage costs `g_k(x_k, u_k)`.
    pub stage_cost: Vec<f64>,
    /// Terminal cost at `x_N`.
    pub terminal_cost: f64,
    /// Sum of the stage costs and the terminal cost.
    pub total_cost: f64,
}

pub(crate) fn terminal_1d(grid: &RegularGrid, terminal: &Terminal) -> Result<(Vec<f64>, Boundary, bool), DpError> {
    let xs = grid.values();
    match terminal {
        Terminal::Penalty {
            target,
            weight,
            lower,
            upper,
        } => {
            for (what, v) in [
                ("target", target),
                ("weight", weight),
                ("lower", lower),
                ("upper", upper),
            ] {
                if v.len() != 1 {
                    return Err(DpError::Dimension {
                        what: format!("terminal penalty {what}"),
                        expected: 1,
                        got: v.len(),
                    });
                }
            }
            let j: Vec<f64> = xs
                .iter()
                .map(|&x| {
                    if x < lower[0] || x > upper[0] {
                        f64::INFINITY
                    } else {
                        weight[0] * (x - target[0]).powi(2)
                    }
                })
                .collect();
            let b = Boundary::whole(grid, &j);
            Ok((j, b, false))
        }
        Terminal::BoundaryLine {
            lower,
            upper,
            target,
            weight,
        } => {
            let lo = lower.max(grid.min());
            let hi = upper.min(grid.max());
            if !(lo <= hi) {
                return Err(DpError::Infeasible { stage: 0, stages: 0 });
            }
            let tol = SNAP * grid.step();
            let j: Vec<f64> = xs
                .iter()
                .map(|&x| {
                    if x < lo - tol || x > hi + tol {
                        f64::INFINITY
                    } else {
                        weight * (x - target).powi(2)
                    }
                })
                .collect();
            let b = Boundary {
                lo,
                j_lo: weight * (lo - target).powi(2),
                hi,
                j_hi: weight * (hi - target).powi(2),
            };
            Ok((j, b, true))
        }
        Terminal::LevelSet { .. } => Err(DpError::Unsupported(
            "the level-set terminal is implemented in the generic engine; use BoundaryLine with the 1-D kernel".into(),
        )),
        Terminal::Values(v) => {
            if v.len() != grid.len() {
                return Err(DpError::Dimension {
                    what: "terminal values".into(),
                    expected: grid.len(),
                    got: v.len(),
                });
            }
            if let Some(i) = v.iter().position(|x| x.is_nan()) {
                return Err(DpError::NaN {
                    what: "terminal value".into(),
                    stage: 0,
                    state: i,
                    control: 0,
                });
            }
            Ok((v.clone(), Boundary::whole(grid, v), false))
        }
    }
}

/// Clips the feasible interval of stage `k+1` to the bounds imposed at stage `k`.
pub(crate) fn clip(b: Boundary, bounds: (f64, f64), next: &CostToGo1d) -> Boundary {
    let mut c = b;
    if bounds.0 > b.lo {
        c.lo = bounds.0;
        c.j_lo = next.value(bounds.0);
    }
    if bounds.1 < b.hi {
        c.hi = bounds.1;
        c.j_hi = next.value(bounds.1);
    }
    c
}

/// Max / min landing state over the feasible controls of a row (`-inf` / `+inf` when none).
fn extreme_landing(x: f64, cost: &[f64], dx: &[f64]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for (c, d) in cost.iter().zip(dx) {
        if d.is_finite() && *c < INF_THRESHOLD {
            let y = x + d;
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    (lo, hi)
}

/// First and last index of a finite value (`None` when there is none).
pub(crate) fn finite_span(values: &[f64]) -> Option<(usize, usize)> {
    let f = values.iter().position(|v| v.is_finite())?;
    let l = values.iter().rposition(|v| v.is_finite())?;
    Some((f, l))
}

/// Backward-reachable boundaries of stage `k` from the tables (grid rows) and `fill_at` (between
/// nodes); `values` is the stage's cost-to-go at the nodes from the kernel.
#[allow(clippy::too_many_arguments)]
pub(crate) fn boundaries_1d<P: Problem1d>(
    p: &P,
    k: usize,
    grid: &RegularGrid,
    tables: &StageTables,
    next: &CostToGo1d,
    values: &[f64],
    row_c: &mut [f64],
    row_d: &mut [f64],
) -> Result<Boundary, DpError> {
    let ext = |i: usize| extreme_landing(grid.value(i), tables.cost_row(i), tables.dx_row(i));
    let row = std::cell::RefCell::new((row_c, row_d));
    let mut extreme = |x: f64| -> Result<(f64, f64), DpError> {
        let mut r = row.borrow_mut();
        let (c, d) = &mut *r;
        p.fill_at(k, x, c, d)?;
        Ok(extreme_landing(x, c, d))
    };
    let mut value_at = |x: f64| -> Result<f64, DpError> {
        let mut r = row.borrow_mut();
        let (c, d) = &mut *r;
        p.fill_at(k, x, c, d)?;
        Ok(min_at(x, c, d, next).0)
    };
    propagate(
        k,
        p.stages(),
        grid,
        &ext,
        next.boundary(),
        finite_span(values),
        &mut extreme,
        &mut value_at,
    )
}

/// Minimum of `cost + next(x + dx)` over a row at an arbitrary state: (value or +inf, control).
pub(crate) fn min_at(x: f64, cost: &[f64], dx: &[f64], next: &CostToGo1d) -> (f64, Option<usize>) {
    let mut best = f64::INFINITY;
    let mut arg = None;
    for (u, (c, d)) in cost.iter().zip(dx).enumerate() {
        let v = c + next.value(x + d);
        if v < best {
            best = v;
            arg = Some(u);
        }
    }
    (best, arg)
}

/// A vector of `n` copies of `v`, or [`DpError::TooLarge`] when the allocator refuses it.
fn filled<T: Clone>(n: usize, v: T, what: &str) -> Result<Vec<T>, DpError> {
    let mut out = Vec::new();
    out.try_reserve_exact(n).map_err(|_| DpError::TooLarge {
        what: format!(
            "{what} of {n} elements ({} bytes)",
            n as f64 * std::mem::size_of::<T>() as f64
        ),
    })?;
    out.resize(n, v);
    Ok(out)
}

/// Backward recursion of a 1-D problem with the fast kernel, in the current rayon pool.
///
/// Memory: `(N + 1) * nx` `f64` cost-to-go values and `N * nx` `u32` argmins.
/// [`Terminal::BoundaryLine`] enables the boundary-line method (Sundström, Ambühl & Guzzella 2009):
/// per stage the lowest and highest states from which the final window is reachable are found
/// (assuming the highest/lowest reachable next state grows with the state, as for a SOC), and
/// interpolation next to them uses the boundary point rather than an infeasible node.
pub fn backward_1d<P: Problem1d>(p: &P, grid: &RegularGrid, terminal: &Terminal) -> Result<Solution1d, DpError> {
    backward_1d_observed(p, grid, terminal, &mut |_| {})
}

/// [`backward_1d`], calling `observer(k)` after stage `k` is done (for progress reporting).
pub fn backward_1d_observed<P: Problem1d>(
    p: &P,
    grid: &RegularGrid,
    terminal: &Terminal,
    observer: &mut dyn FnMut(usize),
) -> Result<Solution1d, DpError> {
    let n_stages = p.stages();
    let nu = p.controls();
    if n_stages == 0 {
        return Err(DpError::EmptyProblem {
            what: "zero stages".into(),
        });
    }
    if nu == 0 || nu >= u32::MAX as usize {
        return Err(DpError::EmptyProblem {
            what: format!("{nu} controls"),
        });
    }
    let nx = grid.len();
    let (j_n, b_n, propagate) = terminal_1d(grid, terminal).map_err(|e| match e {
        DpError::Infeasible { .. } => DpError::Infeasible {
            stage: n_stages,
            stages: n_stages,
        },
        other => other,
    })?;
    // Sizes checked before anything is allocated: an absurd grid is an error, not an abort.
    let n_j = (n_stages + 1).checked_mul(nx);
    let n_arg = n_stages.checked_mul(nx);
    let n_tab = nx.checked_mul(nu);
    let (Some(n_j), Some(n_arg), Some(_)) = (n_j, n_arg, n_tab) else {
        return Err(DpError::TooLarge {
            what: format!(
                "{} stages × {nx} states × {nu} controls, whose element count overflows",
                n_stages
            ),
        });
    };
    let mut j = filled(n_j, f64::INFINITY, "the cost-to-go table")?;
    let mut arg = filled(n_arg, u32::MAX, "the policy table")?;
    j[n_stages * nx..].copy_from_slice(&j_n);
    let mut feasible = vec![b_n; n_stages + 1];
    let mut seen = vec![b_n; n_stages];
    let mut tables = StageTables::new(nx, nu, p.cost_layout());
    let mut next = CostToGo1d::new(grid);
    let mut row_c = vec![0.0; nu];
    let mut row_d = vec![0.0; nu];
    for k in (0..n_stages).rev() {
        let (jk, jn) = j.split_at_mut((k + 1) * nx);
        let jk = &mut jk[k * nx..];
        let jn = &jn[..nx];
        next.rebuild(jn, feasible[k + 1]);
        let bounds = p.next_bounds(k);
        let nb = clip(feasible[k + 1], bounds, &next);
        if !(nb.lo <= nb.hi) {
            return Err(DpError::Infeasible {
                stage: k,
                stages: n_stages,
            });
        }
        next.rebuild(jn, nb);
        seen[k] = nb;
        p.fill(k, grid, &mut tables)?;
        kernel_stage(k, &tables, &next, jk, &mut arg[k * nx..(k + 1) * nx])?;
        feasible[k] = if propagate {
            let b = boundaries_1d(p, k, grid, &tables, &next, jk, &mut row_c, &mut row_d)?;
            let tol = SNAP * grid.step();
            for (i, v) in jk.iter_mut().enumerate() {
                let x = grid.value(i);
                if x < b.lo - tol || x > b.hi + tol {
                    *v = f64::INFINITY;
                }
            }
            b
        } else {
            Boundary::whole(grid, jk)
        };
        let any = jk.iter().any(|v| v.is_finite())
            || (propagate && (feasible[k].j_lo.is_finite() || feasible[k].j_hi.is_finite()));
        if !any {
            return Err(DpError::Infeasible {
                stage: k,
                stages: n_stages,
            });
        }
        observer(k);
    }
    Ok(Solution1d {
        grid: *grid,
        stages: n_stages,
        nu,
        j,
        arg,
        feasible,
        seen_from_prev: seen,
        terminal: terminal.clone(),
    })
}

impl Solution1d {
    /// The state grid.
    pub fn grid(&self) -> &RegularGrid {
        &self.grid
    }
    /// Number of stages `N`.
    pub fn stages(&self) -> usize {
        self.stages
    }
    /// Number of controls.
    pub fn controls(&self) -> usize {
        self.nu
    }
    /// Cost-to-go `J_k` at the grid points (`k = 0..=N`, `+inf` = infeasible).
    pub fn cost_to_go(&self, k: usize) -> &[f64] {
        let nx = self.grid.len();
        &self.j[k * nx..(k + 1) * nx]
    }
    /// Optimal control index at the grid points of stage `k < N` (`u32::MAX` = infeasible).
    pub fn policy(&self, k: usize) -> &[u32] {
        let nx = self.grid.len();
        &self.arg[k * nx..(k + 1) * nx]
    }
    /// The feasible interval of stage `k` (the boundary lines when enabled).
    pub fn feasible(&self, k: usize) -> Boundary {
        self.feasible[k]
    }
    /// Interpolated cost-to-go `J_k(x)` (`+inf` when infeasible). Allocates a cell table.
    pub fn value(&self, k: usize, x: f64) -> f64 {
        let mut c = CostToGo1d::new(&self.grid);
        c.rebuild(self.cost_to_go(k), self.feasible[k]);
        c.value(x)
    }

    /// Forward pass from `x0`: at each stage the row at the actual state is re-minimised against
    /// the stored cost-to-go (as DPM does), and the state advances by the chosen increment
    /// (snapped onto a boundary line when within the tolerance `SNAP * h`).
    pub fn forward<P: Problem1d>(&self, p: &P, x0: f64) -> Result<Trajectory1d, DpError> {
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
        if p.stages() != self.stages || p.controls() != self.nu {
            return Err(DpError::Dimension {
                what: "problem stages".into(),
                expected: self.stages,
                got: p.stages(),
            });
        }
        let mut x = x0.max(g.min()).min(g.max());
        if !self.value(0, x).is_finite() {
            return Err(DpError::Infeasible {
                stage: self.reach_failure(p, x)?,
                stages: self.stages,
            });
        }
        let mut next = CostToGo1d::new(g);
        let mut row_c = vec![0.0; self.nu];
        let mut row_d = vec![0.0; self.nu];
        let mut traj = Trajectory1d {
            x: Vec::with_capacity(self.stages + 1),
            u: Vec::with_capacity(self.stages),
            stage_cost: Vec::with_capacity(self.stages),
            terminal_cost: 0.0,
            total_cost: 0.0,
        };
        traj.x.push(x);
        for k in 0..self.stages {
            next.rebuild(self.cost_to_go(k + 1), self.seen_from_prev[k]);
            p.fill_at(k, x, &mut row_c, &mut row_d)?;
            if let Some(u) = (0..self.nu).find(|&u| row_c[u].is_nan() && row_d[u].is_finite()) {
                return Err(DpError::NaN {
                    what: "stage cost (forward pass)".into(),
                    stage: k,
                    state: 0,
                    control: u,
                });
            }
            let (_, best) = min_at(x, &row_c, &row_d, &next);
            let u = best.ok_or(DpError::Infeasible {
                stage: k,
                stages: self.stages,
            })?;
            x = next.snap(x + row_d[u]);
            traj.u.push(u);
            traj.stage_cost.push(row_c[u]);
            traj.x.push(x);
        }
        let mut fin = CostToGo1d::new(g);
        fin.rebuild(self.cost_to_go(self.stages), self.feasible[self.stages]);
        let interp = fin.value(x);
        traj.terminal_cost = if interp.is_finite() {
            self.terminal.formula(&[x]).unwrap_or(interp)
        } else {
            interp
        };
        traj.total_cost = traj.stage_cost.iter().sum::<f64>() + traj.terminal_cost;
        Ok(traj)
    }

    /// First stage whose grid-snapped forward-reachable set from `x0` is empty, or `N`.
    fn reach_failure<P: Problem1d>(&self, p: &P, x0: f64) -> Result<usize, DpError> {
        let g = &self.grid;
        let tol = SNAP * g.step();
        let mut row_c = vec![0.0; self.nu];
        let mut row_d = vec![0.0; self.nu];
        let mut set: std::collections::BTreeMap<usize, f64> = std::collections::BTreeMap::new();
        set.insert(g.nearest(x0), x0);
        for k in 0..self.stages {
            let (bmin, bmax) = p.next_bounds(k);
            let lo = bmin.max(g.min()) - tol;
            let hi = bmax.min(g.max()) + tol;
            let mut nxt = std::collections::BTreeMap::new();
            for &x in set.values() {
                p.fill_at(k, x, &mut row_c, &mut row_d)?;
                for (c, d) in row_c.iter().zip(&row_d) {
                    let y = x + d;
                    if d.is_finite() && *c < INF_THRESHOLD && y >= lo && y <= hi {
                        nxt.entry(g.nearest(y)).or_insert(y);
                    }
                }
            }
            if nxt.is_empty() {
                return Ok(k);
            }
            set = nxt;
        }
        Ok(self.stages)
    }
}
