//! The generic DP engine: N-dimensional mixed continuous/discrete state grids, controls enumerated
//! per stage and state, backward recursion in parallel over states, and the forward pass.

use rayon::prelude::*;

use crate::boundary::propagate;
use crate::grid::{RegularGrid, SNAP};
use crate::line::{Boundary, CostToGo1d, INF_THRESHOLD};
use crate::{Dim, DpError, StateGrid, Terminal};

/// A DP problem for the generic engine.
///
/// States are `&[f64]` of length `grid.ndim()` (discrete coordinates hold their index as `f64`);
/// controls are `&[f64]` of length [`Problem::control_dim`].
pub trait Problem: Sync {
    /// Number of stages `N`; states exist at `k = 0..=N`.
    fn stages(&self) -> usize;
    /// Length of one control vector (at least 1).
    fn control_dim(&self) -> usize;
    /// Appends the candidate controls at stage `k`, state `x` to `out` (flattened, `control_dim`
    /// values each). `out` is empty on entry and reused across calls, so filling it does not
    /// allocate once it has grown. [`ControlGrid::fill`] enumerates a fixed grid.
    fn controls(&self, k: usize, x: &[f64], out: &mut Vec<f64>);
    /// Writes `x_{k+1} = f_k(x, u)` into `next` and returns the stage cost `g_k(x, u)`;
    /// `None` or `+inf` = infeasible; NaN is reported as [`DpError::NaN`].
    fn step(&self, k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64>;
}

/// A fixed control grid: the Cartesian product of per-dimension value lists (last varies fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct ControlGrid {
    axes: Vec<Vec<f64>>,
    len: usize,
}

impl ControlGrid {
    /// A grid from non-empty axes of finite values.
    pub fn new(axes: Vec<Vec<f64>>) -> Result<Self, DpError> {
        if axes.is_empty() {
            return Err(DpError::EmptyGrid {
                what: "control grid with no dimensions".into(),
            });
        }
        for (d, a) in axes.iter().enumerate() {
            if a.is_empty() {
                return Err(DpError::EmptyGrid {
                    what: format!("control dimension {d}"),
                });
            }
            if a.iter().any(|v| !v.is_finite()) {
                return Err(DpError::InvalidGrid {
                    what: format!("control dimension {d}"),
                    reason: "non-finite".into(),
                });
            }
        }
        let len = axes.iter().map(Vec::len).product();
        Ok(Self { axes, len })
    }
    /// Number of control vectors.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Always false (empty axes are rejected).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Length of one control vector.
    pub fn dim(&self) -> usize {
        self.axes.len()
    }
    /// Writes control vector `i` into `u`.
    pub fn get(&self, mut i: usize, u: &mut [f64]) {
        for d in (0..self.axes.len()).rev() {
            let n = self.axes[d].len();
            u[d] = self.axes[d][i % n];
            i /= n;
        }
    }
    /// Appends all control vectors to `out` (flattened).
    pub fn fill(&self, out: &mut Vec<f64>) {
        let m = self.axes.len();
        let start = out.len();
        out.resize(start + self.len * m, 0.0);
        for i in 0..self.len {
            let s = start + i * m;
            self.get(i, &mut out[s..s + m]);
        }
    }
}

/// The 1-D boundary-line data of a solution.
#[derive(Debug, Clone)]
struct Lines {
    grid: RegularGrid,
    feasible: Vec<Boundary>,
}

/// The result of [`backward`]: cost-to-go and policy at every grid state and stage.
#[derive(Debug, Clone)]
pub struct Solution {
    grid: StateGrid,
    stages: usize,
    control_dim: usize,
    j: Vec<f64>,
    policy: Vec<u32>,
    lines: Option<Lines>,
    level: Option<Vec<f64>>,
    terminal: Terminal,
}

/// One optimal trajectory of the generic engine.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// States `x_0..=x_N`.
    pub x: Vec<Vec<f64>>,
    /// Controls `u_0..u_{N-1}`.
    pub u: Vec<Vec<f64>>,
    /// Stage costs `g_k(x_k, u_k)`.
    pub stage_cost: Vec<f64>,
    /// Terminal cost at `x_N`.
    pub terminal_cost: f64,
    /// Sum of the stage costs and the terminal cost.
    pub total_cost: f64,
}

/// States per parallel work item; fixed so that results never depend on the thread count.
const CHUNK: usize = 64;

/// Values of `J_N` at the grid states.
fn terminal_values(grid: &StateGrid, terminal: &Terminal) -> Result<Vec<f64>, DpError> {
    let nd = grid.ndim();
    let mut x = vec![0.0; nd];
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
                if v.len() != nd {
                    return Err(DpError::Dimension {
                        what: format!("terminal penalty {what}"),
                        expected: nd,
                        got: v.len(),
                    });
                }
            }
            Ok((0..grid.len())
                .map(|s| {
                    grid.state(s, &mut x);
                    let mut c = 0.0;
                    for d in 0..nd {
                        if x[d] < lower[d] || x[d] > upper[d] {
                            return f64::INFINITY;
                        }
                        if weight[d] != 0.0 {
                            c += weight[d] * (x[d] - target[d]).powi(2);
                        }
                    }
                    c
                })
                .collect())
        }
        Terminal::BoundaryLine {
            lower,
            upper,
            target,
            weight,
        } => {
            let (lo, hi) = (*lower, *upper);
            Ok((0..grid.len())
                .map(|s| {
                    grid.state(s, &mut x);
                    if x[0] < lo || x[0] > hi {
                        f64::INFINITY
                    } else {
                        weight * (x[0] - target).powi(2)
                    }
                })
                .collect())
        }
        Terminal::LevelSet {
            lower,
            upper,
            target,
            weight,
        } => {
            for (what, v) in [
                ("lower", lower),
                ("upper", upper),
                ("target", target),
                ("weight", weight),
            ] {
                if v.len() != nd {
                    return Err(DpError::Dimension {
                        what: format!("level-set terminal {what}"),
                        expected: nd,
                        got: v.len(),
                    });
                }
            }
            Ok((0..grid.len())
                .map(|s| {
                    grid.state(s, &mut x);
                    (0..nd)
                        .filter(|&d| weight[d] != 0.0)
                        .map(|d| weight[d] * (x[d] - target[d]).powi(2))
                        .sum()
                })
                .collect())
        }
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
            Ok(v.clone())
        }
    }
}

/// A regular 1-D grid when `grid` is one regular continuous dimension.
fn line_grid(grid: &StateGrid) -> Option<RegularGrid> {
    match grid.dims() {
        [Dim::Continuous(v)] if v.len() >= 2 && grid.cont[0].as_ref().is_some_and(|c| c.regular.is_some()) => {
            RegularGrid::new(v[0], v[v.len() - 1], v.len()).ok()
        }
        _ => None,
    }
}

/// Level-set function of the final window at the grid states: the largest violation of a bound,
/// in cells of each dimension (`<= 0` inside the window).
fn level_set_terminal(grid: &StateGrid, lower: &[f64], upper: &[f64]) -> Vec<f64> {
    let nd = grid.ndim();
    let scale: Vec<f64> = grid
        .dims()
        .iter()
        .map(|d| match d {
            Dim::Continuous(v) if v.len() >= 2 => (v.len() - 1) as f64 / (v[v.len() - 1] - v[0]),
            _ => 1.0,
        })
        .collect();
    let mut x = vec![0.0; nd];
    (0..grid.len())
        .map(|s| {
            grid.state(s, &mut x);
            (0..nd)
                .map(|d| ((lower[d] - x[d]).max(x[d] - upper[d]) * scale[d]).max(-1.0))
                .fold(-1.0, f64::max)
        })
        .collect()
}

/// Cost-to-go (and level set) of stage `k + 1` as seen from stage `k`.
enum Next<'a> {
    Grid(&'a StateGrid, &'a [f64]),
    Line(&'a CostToGo1d),
    LevelSet(&'a StateGrid, &'a [f64], &'a [f64]),
}

impl Next<'_> {
    /// (cost-to-go, level set) at `y`; the level set is `-inf` outside the level-set mode.
    #[inline]
    fn value(&self, y: &[f64]) -> (f64, f64) {
        match self {
            Next::Grid(g, j) => (g.interpolate(j, y), f64::NEG_INFINITY),
            Next::Line(c) => (c.value(y[0]), f64::NEG_INFINITY),
            Next::LevelSet(g, j, v) => (g.interpolate(j, y), g.interpolate(v, y)),
        }
    }
}

/// Per-work-item buffers, allocated once per backward pass.
struct Scratch {
    x: Vec<f64>,
    nxt: Vec<f64>,
    best_next: Vec<f64>,
    ubuf: Vec<f64>,
    err: Option<DpError>,
}

impl Scratch {
    fn new(nd: usize) -> Self {
        Scratch {
            x: vec![0.0; nd],
            nxt: vec![0.0; nd],
            best_next: vec![0.0; nd],
            ubuf: Vec::new(),
            err: None,
        }
    }
}

/// The outcome of minimising over the candidates at one state.
#[derive(Debug, Clone, Copy)]
struct Choice {
    /// Cost-to-go (`+inf` when no candidate qualifies).
    value: f64,
    /// Candidate index (`u32::MAX` when none).
    arg: u32,
    /// Stage cost of the chosen candidate.
    cost: f64,
    /// Level set at the state (min over candidates of the next level set); `-inf` outside that mode.
    level: f64,
    /// Lowest and highest first coordinate of the admissible landings (for boundary lines).
    lo: f64,
    hi: f64,
}

/// Minimises over the candidate controls at `sc.x`; the chosen next state is left in `sc.best_next`.
/// In the level-set mode, candidates that land inside the next level set (`<= SNAP`) compete on
/// cost; when there is none, the candidate with the lowest level set is chosen (Elbert et al. 2013).
fn minimise<P: Problem>(p: &P, k: usize, s: usize, sc: &mut Scratch, next: &Next<'_>) -> Result<Choice, DpError> {
    let m = p.control_dim();
    sc.ubuf.clear();
    p.controls(k, &sc.x, &mut sc.ubuf);
    if !sc.ubuf.len().is_multiple_of(m) {
        return Err(DpError::Dimension {
            what: format!("controls at stage {k}, state {s}"),
            expected: m,
            got: sc.ubuf.len() % m,
        });
    }
    let mut best = Choice {
        value: f64::INFINITY,
        arg: u32::MAX,
        cost: f64::INFINITY,
        level: f64::INFINITY,
        lo: f64::INFINITY,
        hi: f64::NEG_INFINITY,
    };
    let level_mode = matches!(next, Next::LevelSet(..));
    // Best by level set when nothing is feasible: (level, value, arg, cost).
    let mut fallback = (f64::INFINITY, f64::INFINITY, u32::MAX, f64::INFINITY);
    let mut min_level = f64::INFINITY;
    for (ui, u) in sc.ubuf.chunks_exact(m).enumerate() {
        let c = match p.step(k, &sc.x, u, &mut sc.nxt) {
            None => continue,
            Some(c) if c.is_nan() => {
                return Err(DpError::NaN {
                    what: "stage cost".into(),
                    stage: k,
                    state: s,
                    control: ui,
                })
            }
            Some(c) if c >= INF_THRESHOLD => continue,
            Some(c) => c,
        };
        if let Some(d) = sc.nxt.iter().position(|v| v.is_nan()) {
            return Err(DpError::NaN {
                what: format!("next state coordinate {d}"),
                stage: k,
                state: s,
                control: ui,
            });
        }
        best.lo = best.lo.min(sc.nxt[0]);
        best.hi = best.hi.max(sc.nxt[0]);
        let (jv, lv) = next.value(&sc.nxt);
        let total = c + jv;
        if !(total < INF_THRESHOLD) || !(lv < INF_THRESHOLD) {
            continue;
        }
        min_level = min_level.min(lv);
        if !level_mode || lv <= SNAP {
            if total < best.value {
                best.value = total;
                best.arg = ui as u32;
                best.cost = c;
                sc.best_next.copy_from_slice(&sc.nxt);
            }
        } else if best.arg == u32::MAX && (lv < fallback.0 || (lv == fallback.0 && total < fallback.1)) {
            fallback = (lv, total, ui as u32, c);
            sc.best_next.copy_from_slice(&sc.nxt);
        }
    }
    if level_mode {
        best.level = min_level;
        if best.arg == u32::MAX && fallback.2 != u32::MAX {
            best.value = fallback.1;
            best.arg = fallback.2;
            best.cost = fallback.3;
        }
    } else {
        best.level = f64::NEG_INFINITY;
    }
    Ok(best)
}

/// Backward recursion of the generic engine in the current rayon pool.
///
/// Memory: `(N + 1) * grid.len()` `f64` values (twice that with [`Terminal::LevelSet`]) and
/// `N * grid.len()` `u32` policy entries. [`Terminal::BoundaryLine`] needs a grid of exactly one
/// regular continuous dimension.
pub fn backward<P: Problem>(p: &P, grid: &StateGrid, terminal: &Terminal) -> Result<Solution, DpError> {
    backward_observed(p, grid, terminal, &mut |_| {})
}

/// [`backward`], calling `observer(k)` after stage `k` is done (for progress reporting).
pub fn backward_observed<P: Problem>(
    p: &P,
    grid: &StateGrid,
    terminal: &Terminal,
    observer: &mut dyn FnMut(usize),
) -> Result<Solution, DpError> {
    let n_stages = p.stages();
    if n_stages == 0 {
        return Err(DpError::EmptyProblem {
            what: "zero stages".into(),
        });
    }
    if p.control_dim() == 0 {
        return Err(DpError::EmptyProblem {
            what: "control dimension 0".into(),
        });
    }
    let nx = grid.len();
    let nd = grid.ndim();
    let mut lines = match terminal {
        Terminal::BoundaryLine {
            lower,
            upper,
            target,
            weight,
        } => {
            let lg = line_grid(grid).ok_or_else(|| {
                DpError::Unsupported("the boundary-line method needs exactly one regular continuous state".into())
            })?;
            let lo = lower.max(lg.min());
            let hi = upper.min(lg.max());
            if !(lo <= hi) {
                return Err(DpError::Infeasible {
                    stage: n_stages,
                    stages: n_stages,
                });
            }
            let b = Boundary {
                lo,
                j_lo: weight * (lo - target).powi(2),
                hi,
                j_hi: weight * (hi - target).powi(2),
            };
            Some(Lines {
                grid: lg,
                feasible: vec![b; n_stages + 1],
            })
        }
        _ => None,
    };
    let jn = terminal_values(grid, terminal)?;
    let mut level = match terminal {
        Terminal::LevelSet { lower, upper, .. } => {
            let mut v = vec![f64::INFINITY; (n_stages + 1) * nx];
            v[n_stages * nx..].copy_from_slice(&level_set_terminal(grid, lower, upper));
            Some(v)
        }
        _ => None,
    };
    let mut j = vec![f64::INFINITY; (n_stages + 1) * nx];
    let mut policy = vec![u32::MAX; n_stages * nx];
    j[n_stages * nx..].copy_from_slice(&jn);
    let mut line_next = lines.as_ref().map(|l| CostToGo1d::new(&l.grid));
    let mut ext = vec![(0.0, 0.0); nx];
    let mut lv_stage = vec![0.0; nx];
    let n_chunks = nx.div_ceil(CHUNK);
    let mut scratch: Vec<Scratch> = (0..n_chunks).map(|_| Scratch::new(nd)).collect();
    for k in (0..n_stages).rev() {
        let (jk, jn) = j.split_at_mut((k + 1) * nx);
        let jk = &mut jk[k * nx..];
        let jn = &jn[..nx];
        if let (Some(l), Some(c)) = (lines.as_ref(), line_next.as_mut()) {
            c.rebuild(jn, l.feasible[k + 1]);
        }
        let vn = level.as_ref().map(|v| &v[(k + 1) * nx..(k + 2) * nx]);
        let next = match (line_next.as_ref(), vn) {
            (Some(c), _) => Next::Line(c),
            (None, Some(v)) => Next::LevelSet(grid, jn, v),
            (None, None) => Next::Grid(grid, jn),
        };
        let pk = &mut policy[k * nx..(k + 1) * nx];
        jk.par_chunks_mut(CHUNK)
            .zip(pk.par_chunks_mut(CHUNK))
            .zip(ext.par_chunks_mut(CHUNK))
            .zip(lv_stage.par_chunks_mut(CHUNK))
            .zip(scratch.par_iter_mut())
            .enumerate()
            .for_each(|(c, ((((jc, pc), ec), lc), sc))| {
                sc.err = None;
                for o in 0..jc.len() {
                    let s = c * CHUNK + o;
                    grid.state(s, &mut sc.x);
                    match minimise(p, k, s, sc, &next) {
                        Ok(ch) => {
                            jc[o] = ch.value;
                            pc[o] = ch.arg;
                            ec[o] = (ch.lo, ch.hi);
                            lc[o] = ch.level;
                        }
                        Err(e) => {
                            sc.err = Some(e);
                            return;
                        }
                    }
                }
            });
        if let Some(e) = scratch.iter_mut().find_map(|sc| sc.err.take()) {
            return Err(e);
        }
        if let Some(v) = level.as_mut() {
            v[k * nx..(k + 1) * nx].copy_from_slice(&lv_stage);
        }
        if let (Some(l), Some(c)) = (lines.as_mut(), line_next.as_ref()) {
            let cell = std::cell::RefCell::new(Scratch::new(1));
            let eval = |x0: f64| -> Result<Choice, DpError> {
                let mut sc = cell.borrow_mut();
                sc.x[0] = x0;
                minimise(p, k, 0, &mut sc, &Next::Line(c))
            };
            let mut extreme = |x: f64| eval(x).map(|ch| (ch.lo, ch.hi));
            let mut value_at = |x: f64| eval(x).map(|ch| ch.value);
            let b = propagate(
                k,
                n_stages,
                &l.grid,
                &|i: usize| ext[i],
                l.feasible[k + 1],
                crate::kernel::finite_span(jk),
                &mut extreme,
                &mut value_at,
            )?;
            let tol = SNAP * l.grid.step();
            for (i, v) in jk.iter_mut().enumerate() {
                let x = l.grid.value(i);
                if x < b.lo - tol || x > b.hi + tol {
                    *v = f64::INFINITY;
                }
            }
            l.feasible[k] = b;
        }
        let any = match level.as_ref() {
            Some(v) => jk
                .iter()
                .zip(&v[k * nx..(k + 1) * nx])
                .any(|(j, l)| j.is_finite() && *l <= SNAP),
            None => {
                jk.iter().any(|v| v.is_finite())
                    || lines
                        .as_ref()
                        .is_some_and(|l| l.feasible[k].j_lo.is_finite() || l.feasible[k].j_hi.is_finite())
            }
        };
        if !any {
            return Err(DpError::Infeasible {
                stage: k,
                stages: n_stages,
            });
        }
        observer(k);
    }
    Ok(Solution {
        grid: grid.clone(),
        stages: n_stages,
        control_dim: p.control_dim(),
        j,
        policy,
        lines,
        level,
        terminal: terminal.clone(),
    })
}

impl Solution {
    /// The state grid.
    pub fn grid(&self) -> &StateGrid {
        &self.grid
    }
    /// Number of stages `N`.
    pub fn stages(&self) -> usize {
        self.stages
    }
    /// Cost-to-go `J_k` at the grid states (`k = 0..=N`, `+inf` = infeasible). With
    /// [`Terminal::LevelSet`] it is finite also where the final window is unreachable (it is then
    /// the cost of approaching it best); [`Solution::level_set`] tells which.
    pub fn cost_to_go(&self, k: usize) -> &[f64] {
        let nx = self.grid.len();
        &self.j[k * nx..(k + 1) * nx]
    }
    /// Level-set function at the grid states of stage `k` (`<= SNAP`: the final window is
    /// reachable), with [`Terminal::LevelSet`] only.
    pub fn level_set(&self, k: usize) -> Option<&[f64]> {
        let nx = self.grid.len();
        self.level.as_ref().map(|v| &v[k * nx..(k + 1) * nx])
    }
    /// Optimal candidate index (into the list [`Problem::controls`] returns) at the grid states of
    /// stage `k < N` (`u32::MAX` = infeasible).
    pub fn policy(&self, k: usize) -> &[u32] {
        let nx = self.grid.len();
        &self.policy[k * nx..(k + 1) * nx]
    }
    /// The boundary lines at stage `k`, when the terminal was [`Terminal::BoundaryLine`].
    pub fn feasible(&self, k: usize) -> Option<Boundary> {
        self.lines.as_ref().map(|l| l.feasible[k])
    }

    fn line_at(&self, k: usize) -> Option<CostToGo1d> {
        self.lines.as_ref().map(|l| {
            let mut c = CostToGo1d::new(&l.grid);
            c.rebuild(self.cost_to_go(k), l.feasible[k]);
            c
        })
    }

    /// Interpolated cost-to-go `J_k(x)` (`+inf` when infeasible, including outside the level set).
    pub fn value(&self, k: usize, x: &[f64]) -> f64 {
        if let Some(c) = self.line_at(k) {
            return c.value(x[0]);
        }
        if let Some(v) = self.level_set(k) {
            if !(self.grid.interpolate(v, x) <= SNAP) {
                return f64::INFINITY;
            }
        }
        self.grid.interpolate(self.cost_to_go(k), x)
    }

    /// Forward pass from `x0`: the candidate controls at the actual state are re-minimised against
    /// the stored cost-to-go (and level set) at every stage.
    pub fn forward<P: Problem>(&self, p: &P, x0: &[f64]) -> Result<Trajectory, DpError> {
        let nd = self.grid.ndim();
        if x0.len() != nd {
            return Err(DpError::Dimension {
                what: "initial state".into(),
                expected: nd,
                got: x0.len(),
            });
        }
        if p.stages() != self.stages || p.control_dim() != self.control_dim {
            return Err(DpError::Dimension {
                what: "problem stages".into(),
                expected: self.stages,
                got: p.stages(),
            });
        }
        for (d, dim) in self.grid.dims().iter().enumerate() {
            let (min, max) = match dim {
                Dim::Continuous(v) => (v[0], v[v.len() - 1]),
                Dim::Discrete(n) => (0.0, (*n - 1) as f64),
            };
            let ok = match &self.grid.cont[d] {
                Some(c) => c.locate(x0[d]).is_some(),
                None => x0[d].fract() == 0.0 && x0[d] >= min && x0[d] <= max,
            };
            if !ok {
                return Err(DpError::OutOfGrid {
                    dim: d,
                    value: x0[d],
                    min,
                    max,
                });
            }
        }
        if !self.value(0, x0).is_finite() {
            return Err(DpError::Infeasible {
                stage: self.reach_failure(p, x0),
                stages: self.stages,
            });
        }
        let m = self.control_dim;
        let mut sc = Scratch::new(nd);
        sc.x.copy_from_slice(x0);
        let mut traj = Trajectory {
            x: vec![x0.to_vec()],
            u: Vec::with_capacity(self.stages),
            stage_cost: Vec::with_capacity(self.stages),
            terminal_cost: 0.0,
            total_cost: 0.0,
        };
        for k in 0..self.stages {
            let line = self.line_at(k + 1);
            let next = match (line.as_ref(), self.level_set(k + 1)) {
                (Some(c), _) => Next::Line(c),
                (None, Some(v)) => Next::LevelSet(&self.grid, self.cost_to_go(k + 1), v),
                (None, None) => Next::Grid(&self.grid, self.cost_to_go(k + 1)),
            };
            let ch = minimise(p, k, 0, &mut sc, &next)?;
            if ch.arg == u32::MAX {
                return Err(DpError::Infeasible {
                    stage: k,
                    stages: self.stages,
                });
            }
            let ui = ch.arg as usize;
            if let Some(l) = line.as_ref() {
                sc.best_next[0] = l.snap(sc.best_next[0]);
            }
            for (d, v) in sc.best_next.iter_mut().enumerate() {
                if self.grid.cont[d].is_none() {
                    *v = v.round();
                }
            }
            let Scratch { x, best_next, ubuf, .. } = &mut sc;
            x.copy_from_slice(best_next);
            traj.u.push(ubuf[ui * m..(ui + 1) * m].to_vec());
            traj.stage_cost.push(ch.cost);
            traj.x.push(x.clone());
        }
        let x = &sc.x;
        if let Terminal::LevelSet { lower, upper, .. } = &self.terminal {
            let inside = (0..nd).all(|d| {
                x[d] >= lower[d] - 1e-9 * lower[d].abs().max(1.0) && x[d] <= upper[d] + 1e-9 * upper[d].abs().max(1.0)
            });
            if !inside {
                return Err(DpError::Infeasible {
                    stage: self.stages,
                    stages: self.stages,
                });
            }
        }
        let interp = self.grid.interpolate(self.cost_to_go(self.stages), x);
        let interp = match self.line_at(self.stages) {
            Some(c) => c.value(x[0]),
            None => interp,
        };
        traj.terminal_cost = if interp.is_finite() {
            self.terminal.formula(x).unwrap_or(interp)
        } else {
            interp
        };
        traj.total_cost = traj.stage_cost.iter().sum::<f64>() + traj.terminal_cost;
        Ok(traj)
    }

    /// First stage whose grid-snapped forward-reachable set from `x0` is empty, or `N`.
    fn reach_failure<P: Problem>(&self, p: &P, x0: &[f64]) -> usize {
        let nd = self.grid.ndim();
        let m = self.control_dim;
        let mut set = std::collections::BTreeMap::new();
        set.insert(self.grid.nearest(x0), x0.to_vec());
        let mut nxt = vec![0.0; nd];
        let mut ubuf = Vec::new();
        let zero = vec![0.0; self.grid.len()];
        for k in 0..self.stages {
            let mut out = std::collections::BTreeMap::new();
            for x in set.values() {
                ubuf.clear();
                p.controls(k, x, &mut ubuf);
                for u in ubuf.chunks_exact(m) {
                    if let Some(c) = p.step(k, x, u, &mut nxt) {
                        if c < INF_THRESHOLD && self.grid.interpolate(&zero, &nxt).is_finite() {
                            out.entry(self.grid.nearest(&nxt)).or_insert_with(|| nxt.clone());
                        }
                    }
                }
            }
            if out.is_empty() {
                return k;
            }
            set = out;
        }
        self.stages
    }
}
