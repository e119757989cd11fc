//! Tests of the multi-mode DP that know the answer: exhaustive search on lattice problems with
//! engine on/off and gear modes, the 1-D kernel for a single effective mode, admissibility and
//! convergence on continuous dynamics, thread-count independence, storage, errors.

use std::collections::HashMap;

use crate::tests::{Lattice, MiniHev, Rng, Smooth};
use crate::*;

// ---------------------------------------------------------------------------------------------
// A hybrid on a lattice: gear 0 (neutral) .. 3 times engine off/on, 8 modes. Engine-on modes have
// four controls (dx = -1, 0, +1, +2), engine-off modes one (drive: dx = -1; neutral: dx = 0),
// neutral with the engine on two (0, +1: charging at standstill). Upshifts by at most two gears,
// downshifts free; a start costs `c_start` and shifts the state by `start_dx` (a node), a stop
// `c_stop`, a gear change `c_shift`. Random integer stage costs with infeasible entries, random
// modes infeasible at some stages, and a state bound at one stage.

const GEARS: usize = 4;
const NM: usize = 2 * GEARS;
const LX: usize = 9;

fn mode(g: usize, e: usize) -> usize {
    g * 2 + e
}

struct HybridLattice {
    /// cost[k][m][x][u]
    cost: Vec<Vec<Vec<Vec<f64>>>>,
    dead: Vec<Vec<bool>>,
    c_start: f64,
    c_stop: f64,
    c_shift: f64,
    start_dx: f64,
    bounds: Vec<(f64, f64)>,
}

impl HybridLattice {
    fn random(seed: u64, n: usize) -> Self {
        let mut r = Rng(seed);
        let cost = (0..n)
            .map(|_| {
                (0..NM)
                    .map(|m| {
                        (0..LX)
                            .map(|_| {
                                (0..Self::steps(m).len())
                                    .map(|_| {
                                        if r.below(100) < 15 {
                                            f64::INFINITY
                                        } else {
                                            r.below(12) as f64
                                        }
                                    })
                                    .collect()
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect();
        let dead = (0..n)
            .map(|_| (0..NM).map(|m| m != 0 && r.below(100) < 12).collect())
            .collect();
        let bounds = (0..n)
            .map(|k| {
                if k == 2 {
                    (1.0, 7.0)
                } else {
                    (f64::NEG_INFINITY, f64::INFINITY)
                }
            })
            .collect();
        HybridLattice {
            cost,
            dead,
            c_start: 2.5,
            c_stop: 0.75,
            c_shift: 1.25,
            start_dx: -1.0,
            bounds,
        }
    }
    fn free_switching(mut self) -> Self {
        self.c_start = 0.0;
        self.c_stop = 0.0;
        self.c_shift = 0.0;
        self.start_dx = 0.0;
        self
    }
    fn steps(m: usize) -> &'static [f64] {
        match (m / 2, m % 2) {
            (0, 0) => &[0.0],
            (0, _) => &[0.0, 1.0],
            (_, 0) => &[-1.0],
            _ => &[-1.0, 0.0, 1.0, 2.0],
        }
    }
    /// The switches from `from`: (to, cost, dx).
    fn switch_list(&self, from: usize) -> Vec<(usize, f64, f64)> {
        let (g, e) = (from / 2, from % 2);
        let mut out = Vec::new();
        for g2 in 0..GEARS {
            if g2 > g + 2 {
                continue;
            }
            for e2 in 0..2 {
                let mut c = 0.0;
                let mut dx = 0.0;
                if e2 > e {
                    c += self.c_start;
                    dx = self.start_dx;
                }
                if e2 < e {
                    c += self.c_stop;
                }
                if g2 != g {
                    c += self.c_shift;
                }
                out.push((mode(g2, e2), c, dx));
            }
        }
        // A scrambled order: the engine's tie-breaking must not depend on it.
        out.reverse();
        out
    }
    fn grid() -> RegularGrid {
        RegularGrid::new(0.0, (LX - 1) as f64, LX).unwrap()
    }
}

impl ModeProblem for HybridLattice {
    fn stages(&self) -> usize {
        self.cost.len()
    }
    fn modes(&self) -> usize {
        NM
    }
    fn controls(&self, m: usize) -> usize {
        Self::steps(m).len()
    }
    fn cost_layout(&self, _m: usize) -> CostLayout {
        CostLayout::PerStateControl
    }
    fn next_bounds(&self, k: usize) -> (f64, f64) {
        self.bounds[k]
    }
    fn mode_feasible(&self, k: usize, m: usize) -> bool {
        !self.dead[k][m]
    }
    fn switches(&self, _k: usize, from: usize, out: &mut Vec<Switch>) {
        out.extend(
            self.switch_list(from)
                .into_iter()
                .map(|(to, c, dx)| Switch::with_shift(to, c, dx)),
        );
    }
    fn fill(&self, k: usize, m: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let nu = t.nu();
        let (c, d) = t.tables_mut();
        for i in 0..grid.len() {
            self.fill_at(
                k,
                m,
                grid.value(i),
                &mut c[i * nu..(i + 1) * nu],
                &mut d[i * nu..(i + 1) * nu],
            )?;
        }
        Ok(())
    }
    fn fill_at(&self, k: usize, m: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        let i = x.round();
        if (x - i).abs() > 1e-9 || i < 0.0 || i as usize >= LX {
            // Off the lattice nothing is admissible (the boundary search probes between nodes).
            cost.fill(f64::INFINITY);
            dx.fill(f64::NAN);
            return Ok(());
        }
        cost.copy_from_slice(&self.cost[k][m][i as usize]);
        dx.copy_from_slice(Self::steps(m));
        Ok(())
    }
}

type Memo = HashMap<(usize, usize, i64), f64>;

/// Exhaustive search over every switch and control sequence from `(k, m, x)` on the exact lattice;
/// with `memo` the recursion is memoised (same values, polynomial time).
fn brute(
    p: &HybridLattice,
    k: usize,
    m: usize,
    x: i64,
    fin: &dyn Fn(usize, i64) -> f64,
    memo: Option<&mut Memo>,
) -> f64 {
    if k == p.cost.len() {
        return fin(m, x);
    }
    let mut memo = memo;
    if let Some(v) = memo.as_ref().and_then(|mm| mm.get(&(k, m, x))) {
        return *v;
    }
    let mut best = f64::INFINITY;
    for (m2, c, dx) in p.switch_list(m) {
        if p.dead[k][m2] {
            continue;
        }
        let y = x + dx as i64;
        if !(0..LX as i64).contains(&y) {
            continue;
        }
        for (u, s) in HybridLattice::steps(m2).iter().enumerate() {
            let g = p.cost[k][m2][y as usize][u];
            let z = y + *s as i64;
            let (lo, hi) = p.bounds[k];
            if g.is_infinite() || !(0..LX as i64).contains(&z) || (z as f64) < lo || (z as f64) > hi {
                continue;
            }
            let rest = brute(p, k + 1, m2, z, fin, memo.as_deref_mut());
            best = best.min(c + g + rest);
        }
    }
    if let Some(mm) = memo {
        mm.insert((k, m, x), best);
    }
    best
}

/// The true cost of a trajectory, recomputed from the problem's definition.
fn replay(p: &HybridLattice, t: &ModeTrajectory, fin: &dyn Fn(usize, i64) -> f64) -> f64 {
    let mut total = 0.0;
    for k in 0..p.cost.len() {
        let (m, m2) = (t.mode[k], t.mode[k + 1]);
        let (_, c, dx) = p
            .switch_list(m)
            .into_iter()
            .find(|s| s.0 == m2)
            .expect("the switch is allowed");
        let y = t.x[k] + dx;
        assert_eq!(t.x_switched[k], y);
        assert_eq!(t.switch_cost[k], c);
        let g = p.cost[k][m2][y as usize][t.u[k]];
        assert_eq!(t.stage_cost[k], g);
        assert!(!p.dead[k][m2], "stage {k} uses a dead mode");
        assert_eq!(t.x[k + 1], y + HybridLattice::steps(m2)[t.u[k]]);
        total += c + g;
    }
    total + fin(t.mode[p.cost.len()], t.x[p.cost.len()] as i64)
}

/// Every stored `J_k(m, x_i)` equals the exhaustive search, every feasible start gives a
/// trajectory whose recomputed cost is that optimum, and every infeasible one says so.
fn check_against_brute(p: &HybridLattice, term: &ModeTerminal, fin: &dyn Fn(usize, i64) -> f64, label: &str) -> usize {
    let grid = HybridLattice::grid();
    let sol = backward_modes(p, &grid, term, CostStorage::F64).unwrap();
    let mut memo = Memo::new();
    let mut j = vec![0.0; LX];
    let mut finite = 0;
    for k in 0..=p.cost.len() {
        for m in 0..NM {
            sol.cost_to_go(k, m, &mut j);
            for x in 0..LX {
                let bf = brute(p, k, m, x as i64, fin, Some(&mut memo));
                assert!(
                    j[x] == bf || (j[x] - bf).abs() <= 1e-12,
                    "{label}: J_{k}(mode {m}, x {x}) = {} vs exhaustive {bf}",
                    j[x]
                );
            }
        }
    }
    for m0 in 0..NM {
        for x0 in 0..LX {
            let bf = brute(p, 0, m0, x0 as i64, fin, Some(&mut memo));
            match sol.forward(p, m0, x0 as f64) {
                Ok(t) => {
                    finite += 1;
                    assert!(
                        (t.total_cost - bf).abs() <= 1e-12,
                        "{label}: ({m0}, {x0}) {} vs {bf}",
                        t.total_cost
                    );
                    assert!((replay(p, &t, fin) - bf).abs() <= 1e-12, "{label}: replay");
                }
                Err(e) => {
                    assert!(
                        bf.is_infinite(),
                        "{label}: ({m0}, {x0}) failed with {e} but the optimum is {bf}"
                    );
                    assert!(matches!(e, DpError::InfeasibleFrom { mode, .. } if mode == m0), "{e}");
                }
            }
        }
    }
    // The policy reproduces the stored cost-to-go at the nodes.
    for k in 0..p.cost.len() {
        let mut jn = vec![0.0; LX];
        for m in 0..NM {
            sol.cost_to_go(k, m, &mut j);
            let pm = sol.policy_mode(k, m);
            for x in 0..LX {
                if !j[x].is_finite() {
                    assert_eq!(pm[x], NO_MODE);
                    continue;
                }
                let m2 = pm[x] as usize;
                let (_, c, dx) = p.switch_list(m).into_iter().find(|s| s.0 == m2).unwrap();
                let y = (x as f64 + dx) as usize;
                let u = sol.policy_control(k, m2)[y] as usize;
                sol.cost_to_go(k + 1, m2, &mut jn);
                let z = (y as f64 + HybridLattice::steps(m2)[u]) as usize;
                assert_eq!(
                    c + p.cost[k][m2][y][u] + jn[z],
                    j[x],
                    "{label}: policy at ({k}, {m}, {x})"
                );
            }
        }
    }
    finite
}

#[test]
fn hybrid_lattice_penalty_equals_exhaustive_search() {
    for seed in [1u64, 2, 3] {
        let p = HybridLattice::random(seed, 6);
        let term = ModeTerminal::new(Terminal::penalty(vec![4.0], vec![0.5]));
        let fin = |_m: usize, x: i64| 0.5 * (x as f64 - 4.0).powi(2);
        let n = check_against_brute(&p, &term, &fin, &format!("penalty seed {seed}"));
        assert!(n > 30, "too constrained: {n} feasible starts");
    }
}

#[test]
fn hybrid_lattice_exact_final_state_and_mode_equal_exhaustive_search() {
    for seed in [4u64, 5, 6] {
        let p = HybridLattice::random(seed, 6);
        // Final soc exactly 6 with the engine off (any gear).
        let off: Vec<usize> = (0..GEARS).map(|g| mode(g, 0)).collect();
        let term = ModeTerminal::new(Terminal::exact(6.0)).in_modes(&off);
        let fin = |m: usize, x: i64| {
            if x == 6 && m.is_multiple_of(2) {
                0.0
            } else {
                f64::INFINITY
            }
        };
        let n = check_against_brute(&p, &term, &fin, &format!("exact seed {seed}"));
        assert!(n > 10, "too constrained: {n} feasible starts");
        let t = backward_modes(&p, &HybridLattice::grid(), &term, CostStorage::F64)
            .unwrap()
            .forward(&p, mode(0, 0), 3.0)
            .unwrap();
        assert_eq!(*t.x.last().unwrap(), 6.0);
        assert_eq!(t.mode.last().unwrap() % 2, 0, "ends with the engine off");
    }
}

#[test]
fn hybrid_lattice_window_equals_exhaustive_search() {
    for seed in [7u64, 8, 9] {
        let p = HybridLattice::random(seed, 5);
        let term = ModeTerminal::new(Terminal::window(3.0, 5.0));
        let fin = |_m: usize, x: i64| if (3..=5).contains(&x) { 0.0 } else { f64::INFINITY };
        let n = check_against_brute(&p, &term, &fin, &format!("window seed {seed}"));
        assert!(n > 20, "too constrained: {n} feasible starts");
    }
}

#[test]
fn memoised_search_equals_plain_enumeration() {
    // The memoised recursion above is the plain enumeration of all sequences, made fast.
    let p = HybridLattice::random(11, 4);
    let fin = |_m: usize, x: i64| 0.5 * (x as f64 - 4.0).powi(2);
    let mut memo = Memo::new();
    for (m0, x0) in [(0, 4), (mode(1, 1), 2), (mode(3, 0), 8)] {
        assert_eq!(
            brute(&p, 0, m0, x0, &fin, None),
            brute(&p, 0, m0, x0, &fin, Some(&mut memo))
        );
    }
}

#[test]
fn switching_costs_change_the_optimum_as_expected() {
    // Free switching is never worse, and with costs the trajectory pays exactly what it reports.
    let p = HybridLattice::random(3, 6);
    let free = HybridLattice::random(3, 6).free_switching();
    let term = ModeTerminal::new(Terminal::penalty(vec![4.0], vec![0.5]));
    let g = HybridLattice::grid();
    let a = backward_modes(&p, &g, &term, CostStorage::F64)
        .unwrap()
        .forward(&p, 0, 4.0)
        .unwrap();
    let b = backward_modes(&free, &g, &term, CostStorage::F64)
        .unwrap()
        .forward(&free, 0, 4.0)
        .unwrap();
    assert!(b.total_cost <= a.total_cost);
    let switches = a.mode.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(a.switch_cost.iter().sum::<f64>() >= 0.75 * switches as f64);
    assert!(b.switch_cost.iter().all(|c| *c == 0.0));
}

// ---------------------------------------------------------------------------------------------
// A single effective mode is the 1-D kernel, exactly.

/// `n` copies of a 1-D problem as modes, free switching among them (listed in reverse order);
/// with `dead_copies` every copy but mode 0 is infeasible at every stage.
struct Copies<'a, P> {
    p: &'a P,
    n: usize,
    dead_copies: bool,
}

impl<P: Problem1d> ModeProblem for Copies<'_, P> {
    fn stages(&self) -> usize {
        self.p.stages()
    }
    fn modes(&self) -> usize {
        self.n
    }
    fn controls(&self, _m: usize) -> usize {
        self.p.controls()
    }
    fn cost_layout(&self, _m: usize) -> CostLayout {
        self.p.cost_layout()
    }
    fn next_bounds(&self, k: usize) -> (f64, f64) {
        self.p.next_bounds(k)
    }
    fn mode_feasible(&self, _k: usize, m: usize) -> bool {
        !(self.dead_copies && m > 0)
    }
    fn switches(&self, _k: usize, _from: usize, out: &mut Vec<Switch>) {
        out.extend((0..self.n).rev().map(|m| Switch::new(m, 0.0)));
    }
    fn fill(&self, k: usize, _m: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        self.p.fill(k, grid, t)
    }
    fn fill_at(&self, k: usize, _m: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        self.p.fill_at(k, x, cost, dx)
    }
}

fn assert_same_as_1d<P: Problem1d>(p: &P, grid: &RegularGrid, term: &Terminal, x0: f64, label: &str) {
    let one = backward_1d(p, grid, term).unwrap();
    let t1 = one.forward(p, x0).unwrap();
    for (n, dead) in [(1, false), (3, false), (2, true)] {
        let mp = Copies {
            p,
            n,
            dead_copies: dead,
        };
        let sol = backward_modes(&mp, grid, &ModeTerminal::new(term.clone()), CostStorage::F64).unwrap();
        let mut j = vec![0.0; grid.len()];
        for k in 0..=p.stages() {
            for m in 0..n {
                sol.cost_to_go(k, m, &mut j);
                assert_eq!(j, one.cost_to_go(k), "{label}: {n} modes, stage {k}, mode {m}");
                assert_eq!(sol.feasible(k, m), Some(one.feasible(k)), "{label}: stage {k}");
            }
            if k < p.stages() {
                let pu: Vec<u32> = sol
                    .policy_control(k, 0)
                    .iter()
                    .map(|&u| if u == NO_CONTROL { u32::MAX } else { u as u32 })
                    .collect();
                assert_eq!(pu, one.policy(k), "{label}: policy at stage {k}");
            }
        }
        let t = sol.forward(&mp, 0, x0).unwrap();
        assert_eq!(t.x, t1.x, "{label}: {n} modes");
        assert_eq!(t.u, t1.u);
        assert_eq!(t.stage_cost, t1.stage_cost);
        assert_eq!(t.total_cost, t1.total_cost);
        assert!(t.mode.iter().all(|&m| m == 0), "ties go to the lowest mode");
        assert!(t.switch_cost.iter().all(|&c| c == 0.0));
    }
}

#[test]
fn single_effective_mode_equals_backward_1d_exactly() {
    let lat = Lattice::random(12, 9, 5);
    assert_same_as_1d(&lat, &lat.grid(), &Terminal::exact(6.0), 2.0, "lattice exact");
    assert_same_as_1d(
        &lat,
        &lat.grid(),
        &Terminal::penalty(vec![4.0], vec![1.0]),
        2.0,
        "lattice penalty",
    );
    let sm = Smooth::with_controls(3, 8, 21);
    let rg = RegularGrid::new(0.0, 1.0, 101).unwrap();
    assert_same_as_1d(&sm, &rg, &Terminal::window(0.55, 0.62), 0.2, "smooth window");
    assert_same_as_1d(
        &sm,
        &rg,
        &Terminal::penalty(vec![0.6], vec![4.0]),
        0.2,
        "smooth penalty",
    );
    let hev = MiniHev::new(21, 30, 41);
    let rg = RegularGrid::new(0.4, 0.7, 61).unwrap();
    assert_same_as_1d(&hev, &rg, &Terminal::window(0.545, 0.555), 0.55, "mini HEV window");
    assert_same_as_1d(
        &hev,
        &rg,
        &Terminal::penalty(vec![0.55], vec![50.0]),
        0.55,
        "mini HEV penalty",
    );
}

// ---------------------------------------------------------------------------------------------
// Continuous dynamics with modes and an off-grid start shift.

/// Modes: 0 engine off (one control: electric drive drains the state), 1 engine on and 2 engine on
/// with boost (controls evenly in [-0.3, 0.3]). A start (0 → 1 or 2) costs `c_start` and shifts
/// the state by `start_dx` (off the grid); a stop costs 0.05, on ↔ boost 0.03.
struct SmoothModes {
    n: usize,
    us: Vec<f64>,
    w: Vec<f64>,
    c_start: f64,
    start_dx: f64,
}

impl SmoothModes {
    fn new(seed: u64, n: usize, nu: usize) -> Self {
        let mut r = Rng(seed);
        SmoothModes {
            n,
            us: (0..nu).map(|i| -0.3 + 0.6 * i as f64 / (nu - 1) as f64).collect(),
            w: (0..n).map(|_| 0.5 + r.unit()).collect(),
            c_start: 0.04,
            start_dx: -0.013,
        }
    }
    fn f(&self, m: usize, x: f64, u: usize) -> f64 {
        match m {
            0 => x - 0.04 * (1.0 + 0.3 * x),
            1 => x + self.us[u] * (1.0 + 0.3 * x),
            _ => x + self.us[u] * (1.0 + 0.2 * x) + 0.02,
        }
    }
    fn g(&self, k: usize, m: usize, x: f64, u: usize) -> f64 {
        match m {
            0 => 0.2 * (x - 0.4).powi(2),
            1 => self.w[k] * self.us[u].powi(2) + 0.2 * (x - 0.4).powi(2) + 0.1 * self.us[u] + 0.01,
            _ => 1.3 * self.w[k] * self.us[u].powi(2) + 0.15 * (x - 0.45).powi(2) + 0.02,
        }
    }
    fn switch_list(&self, from: usize) -> [(usize, f64, f64); 3] {
        match from {
            0 => [
                (0, 0.0, 0.0),
                (1, self.c_start, self.start_dx),
                (2, self.c_start, self.start_dx),
            ],
            1 => [(0, 0.05, 0.0), (1, 0.0, 0.0), (2, 0.03, 0.0)],
            _ => [(0, 0.05, 0.0), (1, 0.03, 0.0), (2, 0.0, 0.0)],
        }
    }
}

impl ModeProblem for SmoothModes {
    fn stages(&self) -> usize {
        self.n
    }
    fn modes(&self) -> usize {
        3
    }
    fn controls(&self, m: usize) -> usize {
        if m == 0 {
            1
        } else {
            self.us.len()
        }
    }
    fn cost_layout(&self, _m: usize) -> CostLayout {
        CostLayout::PerStateControl
    }
    fn switches(&self, _k: usize, from: usize, out: &mut Vec<Switch>) {
        out.extend(
            self.switch_list(from)
                .iter()
                .map(|&(to, c, dx)| Switch::with_shift(to, c, dx)),
        );
    }
    fn fill(&self, k: usize, m: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let nu = t.nu();
        let (c, d) = t.tables_mut();
        for i in 0..grid.len() {
            self.fill_at(
                k,
                m,
                grid.value(i),
                &mut c[i * nu..(i + 1) * nu],
                &mut d[i * nu..(i + 1) * nu],
            )?;
        }
        Ok(())
    }
    fn fill_at(&self, k: usize, m: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        for u in 0..cost.len() {
            cost[u] = self.g(k, m, x, u);
            dx[u] = self.f(m, x, u) - x;
        }
        Ok(())
    }
}

/// Exhaustive search in continuous state (states must stay in [0, 1], also after a shift).
fn brute_smooth(p: &SmoothModes, k: usize, m: usize, x: f64, fin: &dyn Fn(f64) -> f64) -> f64 {
    if !(0.0..=1.0).contains(&x) {
        return f64::INFINITY;
    }
    if k == p.n {
        return fin(x);
    }
    let mut best = f64::INFINITY;
    for (m2, c, dx) in p.switch_list(m) {
        let y = x + dx;
        if !(0.0..=1.0).contains(&y) {
            continue;
        }
        for u in 0..p.controls(m2) {
            best = best.min(c + p.g(k, m2, y, u) + brute_smooth(p, k + 1, m2, p.f(m2, y, u), fin));
        }
    }
    best
}

fn replay_smooth(p: &SmoothModes, t: &ModeTrajectory, fin: &dyn Fn(f64) -> f64) -> f64 {
    let mut x = t.x[0];
    let mut total = 0.0;
    for k in 0..p.n {
        let (m, m2) = (t.mode[k], t.mode[k + 1]);
        let (_, c, dx) = p.switch_list(m).into_iter().find(|s| s.0 == m2).unwrap();
        let y = x + dx;
        total += c + p.g(k, m2, y, t.u[k]);
        x = p.f(m2, y, t.u[k]);
        assert!((x - t.x[k + 1]).abs() < 1e-12, "stage {k}: {x} vs {}", t.x[k + 1]);
    }
    total + fin(x)
}

#[test]
fn continuous_modes_forward_is_admissible_and_converges() {
    let p = SmoothModes::new(5, 5, 9);
    let fin = |x: f64| 4.0 * (x - 0.6).powi(2);
    let term = ModeTerminal::new(Terminal::penalty(vec![0.6], vec![4.0]));
    let x0 = 0.3;
    let bf = brute_smooth(&p, 0, 0, x0, &fin);
    let mut gaps = Vec::new();
    for n in [26, 101, 401] {
        let rg = RegularGrid::new(0.0, 1.0, n).unwrap();
        for storage in [CostStorage::F64, CostStorage::F32] {
            let sol = backward_modes(&p, &rg, &term, storage).unwrap();
            let t = sol.forward(&p, 0, x0).unwrap();
            let true_cost = replay_smooth(&p, &t, &fin);
            assert!((true_cost - t.total_cost).abs() < 1e-12, "the reported split adds up");
            assert!(
                true_cost >= bf - 1e-12,
                "cannot beat exhaustive search: {true_cost} < {bf}"
            );
            if storage == CostStorage::F64 {
                gaps.push(true_cost - bf);
            }
        }
    }
    assert!(gaps[2] < 0.25 * gaps[0].max(1e-9) || gaps[2] < 1e-6, "gaps {gaps:?}");
    assert!(gaps[2] < 2e-3, "gaps {gaps:?}");
}

#[test]
fn continuous_modes_window_lands_inside() {
    let p = SmoothModes::new(6, 8, 21);
    let rg = RegularGrid::new(0.0, 1.0, 201).unwrap();
    let term = ModeTerminal::new(Terminal::window(0.58, 0.62)).in_modes(&[0]);
    let sol = backward_modes(&p, &rg, &term, CostStorage::F32).unwrap();
    for x0 in [0.1, 0.35, 0.9] {
        let t = sol.forward(&p, 0, x0).unwrap();
        let xf = *t.x.last().unwrap();
        assert!((0.58..=0.62).contains(&xf), "x0 {x0}: final state {xf}");
        assert_eq!(*t.mode.last().unwrap(), 0);
        let fin = |x: f64| {
            if (0.58 - 1e-12..=0.62 + 1e-12).contains(&x) {
                0.0
            } else {
                f64::INFINITY
            }
        };
        assert!((replay_smooth(&p, &t, &fin) - t.total_cost).abs() < 1e-12);
    }
}

#[test]
fn results_independent_of_thread_count() {
    let p = SmoothModes::new(4, 12, 31);
    let rg = RegularGrid::new(0.0, 1.0, 301).unwrap();
    for term in [
        ModeTerminal::new(Terminal::window(0.5, 0.7)).in_modes(&[0, 1]),
        ModeTerminal::new(Terminal::penalty(vec![0.6], vec![3.0])),
    ] {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let s = backward_modes(&p, &rg, &term, CostStorage::F32).unwrap();
                let t = s.forward(&p, 0, 0.2).unwrap();
                (s, t)
            })
        };
        let (a, ta) = run(1);
        for threads in [2, 3] {
            let (b, tb) = run(threads);
            let (mut ja, mut jb) = (vec![0.0; 301], vec![0.0; 301]);
            for k in 0..=12 {
                for m in 0..3 {
                    a.cost_to_go(k, m, &mut ja);
                    b.cost_to_go(k, m, &mut jb);
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&ja), bits(&jb), "stage {k} mode {m}, {threads} threads");
                    assert_eq!(a.feasible(k, m), b.feasible(k, m));
                    if k < 12 {
                        assert_eq!(a.policy_mode(k, m), b.policy_mode(k, m));
                        assert_eq!(a.policy_control(k, m), b.policy_control(k, m));
                    }
                }
            }
            assert_eq!(ta, tb);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Storage and memory.

#[test]
fn memory_estimate_equals_what_the_solution_holds() {
    let p = SmoothModes::new(4, 7, 11);
    let rg = RegularGrid::new(0.0, 1.0, 51).unwrap();
    let term = ModeTerminal::new(Terminal::penalty(vec![0.6], vec![3.0]));
    for storage in [CostStorage::F32, CostStorage::F64] {
        let sol = backward_modes(&p, &rg, &term, storage).unwrap();
        let est = mode_memory(7, 3, 51, 11, storage).unwrap();
        let got = sol.memory();
        assert_eq!(
            (est.cost_to_go, est.policy),
            (got.cost_to_go, got.policy),
            "{storage:?}"
        );
        assert_eq!(est.policy, 7 * 3 * 51 * 3);
    }
    // NEDC-size figures for the record: 14 modes, 401 soc points, 1180 stages, 201 controls.
    let m = mode_memory(1180, 14, 401, 201, CostStorage::F32).unwrap();
    assert_eq!(m.policy, 1180 * 14 * 401 * 3);
    assert!(m.cost_to_go > 1181 * 14 * 401 * 4 && m.cost_to_go < 1181 * 14 * 401 * 4 + 2_000_000);
    assert!(matches!(
        mode_memory(usize::MAX, 14, 401, 201, CostStorage::F32),
        Err(DpError::Memory(_))
    ));
}

#[test]
fn f32_storage_rejects_what_it_cannot_hold() {
    let p = SmoothModes::new(4, 3, 5);
    let rg = RegularGrid::new(0.0, 1.0, 11).unwrap();
    let mut v = vec![0.0; 11];
    v[10] = 1e45;
    let term = ModeTerminal::new(Terminal::Values(v));
    let e = backward_modes(&p, &rg, &term, CostStorage::F32).unwrap_err();
    assert!(
        matches!(&e, DpError::Memory(s) if s.contains("stage 3") && s.contains("F64")),
        "{e}"
    );
    assert!(backward_modes(&p, &rg, &term, CostStorage::F64).is_ok());
}

// ---------------------------------------------------------------------------------------------
// Errors name the stage and the mode.

/// Two modes; stage `kill` makes mode 0 infeasible (and mode 1 too when `kill_all`); a NaN cost
/// at (`nan` = stage, mode, state, control); `bad_switch` lists a switch to mode 7 at stage 1.
struct Faulty {
    kill: Option<usize>,
    kill_all: bool,
    nan: Option<(usize, usize, usize, usize)>,
    bad_switch: bool,
    duplicate: bool,
}

impl Faulty {
    fn ok() -> Self {
        Faulty {
            kill: None,
            kill_all: false,
            nan: None,
            bad_switch: false,
            duplicate: false,
        }
    }
}

impl ModeProblem for Faulty {
    fn stages(&self) -> usize {
        5
    }
    fn modes(&self) -> usize {
        2
    }
    fn controls(&self, m: usize) -> usize {
        if m == 0 {
            3
        } else {
            2
        }
    }
    fn cost_layout(&self, _m: usize) -> CostLayout {
        CostLayout::PerStateControl
    }
    fn mode_feasible(&self, k: usize, m: usize) -> bool {
        !(self.kill == Some(k) && (m == 0 || self.kill_all))
    }
    fn switches(&self, k: usize, from: usize, out: &mut Vec<Switch>) {
        // Mode 0 may only stay; mode 1 may go anywhere.
        out.push(Switch::new(from, 0.0));
        if from == 1 {
            out.push(Switch::new(0, 1.0));
        }
        if self.bad_switch && k == 1 {
            out.push(Switch::new(7, 0.0));
        }
        if self.duplicate && k == 3 && from == 1 {
            out.push(Switch::new(0, 2.0));
        }
    }
    fn fill(&self, k: usize, m: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let nu = t.nu();
        let (c, d) = t.tables_mut();
        for i in 0..grid.len() {
            self.fill_at(
                k,
                m,
                grid.value(i),
                &mut c[i * nu..(i + 1) * nu],
                &mut d[i * nu..(i + 1) * nu],
            )?;
            if let Some((kk, mm, ii, uu)) = self.nan {
                if (kk, mm, ii) == (k, m, i) {
                    c[i * nu + uu] = f64::NAN;
                }
            }
        }
        Ok(())
    }
    fn fill_at(&self, _k: usize, m: usize, _x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        for u in 0..cost.len() {
            cost[u] = 1.0 + m as f64;
            dx[u] = u as f64 - 1.0;
        }
        Ok(())
    }
}

#[test]
fn errors_name_stage_and_mode() {
    let rg = RegularGrid::new(0.0, 10.0, 11).unwrap();
    let term = ModeTerminal::new(Terminal::penalty(vec![5.0], vec![1.0]));
    let solve = |p: &Faulty| backward_modes(p, &rg, &term, CostStorage::F32);
    assert!(solve(&Faulty::ok()).is_ok());
    let e = solve(&Faulty {
        nan: Some((2, 1, 7, 1)),
        ..Faulty::ok()
    })
    .unwrap_err();
    assert_eq!(
        e,
        DpError::NaN {
            what: "stage cost of mode 1".into(),
            stage: 2,
            state: 7,
            control: 1
        }
    );
    let e = solve(&Faulty {
        bad_switch: true,
        ..Faulty::ok()
    })
    .unwrap_err();
    assert!(
        matches!(&e, DpError::Mode { stage: 1, mode: 0, message } if message.contains("mode 7")),
        "{e}"
    );
    let e = solve(&Faulty {
        duplicate: true,
        ..Faulty::ok()
    })
    .unwrap_err();
    assert!(matches!(&e, DpError::Mode { stage: 3, mode: 1, .. }), "{e}");
    // Every mode dead at stage 3: the backward pass names it.
    let e = solve(&Faulty {
        kill: Some(3),
        kill_all: true,
        ..Faulty::ok()
    })
    .unwrap_err();
    assert_eq!(e, DpError::Infeasible { stage: 3, stages: 5 });
    // Mode 0 dead at stage 2: the start in mode 0 cannot go on (it may only stay), mode 1 can.
    let p = Faulty {
        kill: Some(2),
        ..Faulty::ok()
    };
    let sol = solve(&p).unwrap();
    assert_eq!(
        sol.forward(&p, 0, 5.0).unwrap_err(),
        DpError::InfeasibleFrom {
            stage: 2,
            stages: 5,
            mode: 0
        }
    );
    let t = sol.forward(&p, 1, 5.0).unwrap();
    assert_eq!(t.mode[3], 1, "mode 1 avoids the dead mode at stage 2");
    assert!(matches!(
        sol.forward(&p, 2, 5.0),
        Err(DpError::Mode { stage: 0, mode: 2, .. })
    ));
    assert!(matches!(sol.forward(&p, 0, 10.5), Err(DpError::OutOfGrid { .. })));
    // A final mode that does not exist, and none at all.
    let e = backward_modes(
        &Faulty::ok(),
        &rg,
        &ModeTerminal::new(Terminal::penalty(vec![5.0], vec![1.0])).in_modes(&[0, 4]),
        CostStorage::F32,
    )
    .unwrap_err();
    assert!(matches!(e, DpError::Mode { stage: 5, mode: 4, .. }), "{e}");
    assert!(matches!(
        backward_modes(
            &Faulty::ok(),
            &rg,
            &ModeTerminal::new(Terminal::exact(5.0)).in_modes(&[]),
            CostStorage::F32
        ),
        Err(DpError::EmptyProblem { .. })
    ));
    // Exact final state 10 from 0 in 5 unit steps: reachable stage by stage, the end is not.
    let sol = backward_modes(
        &Faulty::ok(),
        &rg,
        &ModeTerminal::new(Terminal::exact(10.0)),
        CostStorage::F32,
    )
    .unwrap();
    assert_eq!(
        sol.forward(&Faulty::ok(), 0, 0.0).unwrap_err(),
        DpError::InfeasibleFrom {
            stage: 5,
            stages: 5,
            mode: 0
        }
    );
    let level = ModeTerminal::new(Terminal::level_set(vec![4.0], vec![6.0]));
    assert!(matches!(
        backward_modes(&Faulty::ok(), &rg, &level, CostStorage::F32),
        Err(DpError::Unsupported(_))
    ));
}

#[test]
fn per_mode_terminal_values_equal_exhaustive_search() {
    // J_N given per mode (mode-major): the engine must be off, a gear costs its index.
    let p = HybridLattice::random(13, 5);
    let fin = |m: usize, x: i64| {
        if m % 2 == 1 {
            f64::INFINITY
        } else {
            0.5 * (x as f64 - 4.0).powi(2) + (m / 2) as f64
        }
    };
    let values: Vec<f64> = (0..NM).flat_map(|m| (0..LX as i64).map(move |x| fin(m, x))).collect();
    let term = ModeTerminal::new(Terminal::Values(values));
    let n = check_against_brute(&p, &term, &fin, "per-mode values");
    assert!(n > 20, "too constrained: {n} feasible starts");
    // A free initial mode: the best one is the lowest J_0 at the start.
    let sol = backward_modes(&p, &HybridLattice::grid(), &term, CostStorage::F64).unwrap();
    let all: Vec<usize> = (0..NM).collect();
    let best = sol.best_initial_mode(&all, 4.0).unwrap();
    let mut memo = Memo::new();
    let bf: Vec<f64> = all.iter().map(|&m| brute(&p, 0, m, 4, &fin, Some(&mut memo))).collect();
    let min = bf.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(bf[best], min);
    assert_eq!(
        best,
        bf.iter().position(|v| *v == min).unwrap(),
        "ties go to the first listed"
    );
}

#[test]
fn a_mode_without_controls_is_named() {
    struct NoControls;
    impl ModeProblem for NoControls {
        fn stages(&self) -> usize {
            2
        }
        fn modes(&self) -> usize {
            3
        }
        fn controls(&self, m: usize) -> usize {
            usize::from(m != 2)
        }
        fn cost_layout(&self, _m: usize) -> CostLayout {
            CostLayout::PerControl
        }
        fn switches(&self, _k: usize, from: usize, out: &mut Vec<Switch>) {
            out.push(Switch::new(from, 0.0));
        }
        fn fill(&self, _k: usize, _m: usize, _g: &RegularGrid, _t: &mut StageTables) -> Result<(), DpError> {
            Ok(())
        }
        fn fill_at(&self, _k: usize, _m: usize, _x: f64, _c: &mut [f64], _d: &mut [f64]) -> Result<(), DpError> {
            Ok(())
        }
    }
    let rg = RegularGrid::new(0.0, 1.0, 3).unwrap();
    let e = backward_modes(
        &NoControls,
        &rg,
        &ModeTerminal::new(Terminal::penalty(vec![0.0], vec![0.0])),
        CostStorage::F32,
    )
    .unwrap_err();
    assert!(
        matches!(&e, DpError::Mode { mode: 2, message, .. } if message.contains("0 controls")),
        "{e}"
    );
}
