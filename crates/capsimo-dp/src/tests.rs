//! Tests that know the answer: brute force on tiny problems, the discrete Riccati solution, the
//! fast kernel against the generic engine, and independence of the rayon thread count.

use crate::*;

/// Small deterministic generator (xorshift64*), so tests are reproducible without a dependency.
pub(crate) struct Rng(pub(crate) u64);
impl Rng {
    pub(crate) fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    pub(crate) fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    pub(crate) fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

// ---------------------------------------------------------------------------------------------
// 1-D problem whose transitions land on grid nodes (integer states, integer costs: exact sums).

pub(crate) struct Lattice {
    n_x: usize,
    steps: Vec<f64>,
    /// cost[k][x][u], +inf = infeasible
    cost: Vec<Vec<Vec<f64>>>,
}

impl Lattice {
    pub(crate) fn random(seed: u64, n_x: usize, n_stages: usize) -> Self {
        let mut r = Rng(seed);
        let steps = vec![-2.0, -1.0, 0.0, 1.0, 2.0];
        let cost = (0..n_stages)
            .map(|_| {
                (0..n_x)
                    .map(|_| {
                        (0..steps.len())
                            .map(|_| {
                                if r.below(100) < 15 {
                                    f64::INFINITY
                                } else {
                                    r.below(20) as f64
                                }
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect();
        Lattice { n_x, steps, cost }
    }
    pub(crate) fn grid(&self) -> RegularGrid {
        RegularGrid::new(0.0, (self.n_x - 1) as f64, self.n_x).unwrap()
    }
}

impl Problem for Lattice {
    fn stages(&self) -> usize {
        self.cost.len()
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn controls(&self, _k: usize, _x: &[f64], out: &mut Vec<f64>) {
        out.extend_from_slice(&self.steps);
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64> {
        next[0] = x[0] + u[0];
        let i = x[0].round() as usize;
        let ui = self.steps.iter().position(|s| *s == u[0])?;
        Some(self.cost[k][i][ui])
    }
}

impl Problem1d for Lattice {
    fn stages(&self) -> usize {
        self.cost.len()
    }
    fn controls(&self) -> usize {
        self.steps.len()
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerStateControl
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let nu = t.nu();
        let (cost, dx) = t.tables_mut();
        for i in 0..grid.len() {
            for u in 0..nu {
                cost[i * nu + u] = self.cost[k][i][u];
                dx[i * nu + u] = self.steps[u];
            }
        }
        Ok(())
    }
    fn fill_at(&self, k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        let i = x.round() as usize;
        if (x - i as f64).abs() > 1e-9 {
            // Off the lattice nothing is admissible (the boundary search probes between nodes).
            cost.fill(f64::INFINITY);
            dx.fill(f64::NAN);
            return Ok(());
        }
        cost.copy_from_slice(&self.cost[k][i]);
        dx.copy_from_slice(&self.steps);
        Ok(())
    }
}

/// Minimum over all control sequences from `x0` of the backward-ordered sum (exact for integers).
fn brute_lattice(p: &Lattice, k: usize, x: usize, terminal: &dyn Fn(usize) -> f64) -> f64 {
    if k == p.cost.len() {
        return terminal(x);
    }
    let mut best = f64::INFINITY;
    for (u, s) in p.steps.iter().enumerate() {
        let y = x as f64 + s;
        if y < 0.0 || y > (p.n_x - 1) as f64 {
            continue;
        }
        let c = p.cost[k][x][u];
        if c.is_infinite() {
            continue;
        }
        best = best.min(c + brute_lattice(p, k + 1, y as usize, terminal));
    }
    best
}

#[test]
fn lattice_penalty_equals_brute_force_generic_and_kernel() {
    for seed in 1..6u64 {
        let p = Lattice::random(seed, 9, 4);
        let rg = p.grid();
        let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
        let term = Terminal::penalty(vec![4.0], vec![1.0]);
        let tf = |x: usize| (x as f64 - 4.0).powi(2);
        let g = backward(&p, &grid, &term).unwrap();
        let kk = backward_1d(&p, &rg, &term).unwrap();
        for x0 in 0..p.n_x {
            let bf = brute_lattice(&p, 0, x0, &tf);
            assert_eq!(g.cost_to_go(0)[x0], bf, "generic, seed {seed}, x0 {x0}");
            assert_eq!(kk.cost_to_go(0)[x0], bf, "kernel, seed {seed}, x0 {x0}");
            if bf.is_finite() {
                let tg = g.forward(&p, &[x0 as f64]).unwrap();
                let tk = kk.forward(&p, x0 as f64).unwrap();
                assert_eq!(tg.total_cost, bf);
                assert_eq!(tk.total_cost, bf);
                assert_eq!(tk.x, tg.x.iter().map(|v| v[0]).collect::<Vec<_>>());
            }
        }
    }
}

#[test]
fn lattice_exact_final_state_equals_brute_force() {
    for seed in 10..16u64 {
        let p = Lattice::random(seed, 9, 5);
        let rg = p.grid();
        let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
        let term = Terminal::exact(6.0);
        let tf = |x: usize| if x == 6 { 0.0 } else { f64::INFINITY };
        let g = backward(&p, &grid, &term).unwrap();
        let kk = backward_1d(&p, &rg, &term).unwrap();
        for x0 in 0..p.n_x {
            let bf = brute_lattice(&p, 0, x0, &tf);
            assert_eq!(g.cost_to_go(0)[x0], bf, "generic, seed {seed}, x0 {x0}");
            assert_eq!(kk.cost_to_go(0)[x0], bf, "kernel, seed {seed}, x0 {x0}");
            if bf.is_finite() {
                let tk = kk.forward(&p, x0 as f64).unwrap();
                assert_eq!(tk.total_cost, bf);
                assert_eq!(*tk.x.last().unwrap(), 6.0, "final state reached exactly");
                let tg = g.forward(&p, &[x0 as f64]).unwrap();
                assert_eq!(tg.total_cost, bf);
                assert_eq!(tg.x.last().unwrap()[0], 6.0);
            } else {
                assert!(matches!(kk.forward(&p, x0 as f64), Err(DpError::Infeasible { .. })));
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Mixed discrete (gear) + continuous (position) state with infeasible regions.

struct Mixed {
    /// cost[k][g][x][control index]
    cost: Vec<Vec<Vec<Vec<f64>>>>,
    controls: ControlGrid,
}

const NG: usize = 3;
const NXM: usize = 7;

impl Mixed {
    fn new(seed: u64, n: usize) -> Self {
        let mut r = Rng(seed);
        let controls = ControlGrid::new(vec![vec![-1.0, 0.0, 1.0], vec![-1.0, 0.0, 1.0]]).unwrap();
        let cost = (0..n)
            .map(|_| {
                (0..NG)
                    .map(|_| {
                        (0..NXM)
                            .map(|_| {
                                (0..9)
                                    .map(|_| {
                                        if r.below(10) == 0 {
                                            f64::INFINITY
                                        } else {
                                            r.below(9) as f64
                                        }
                                    })
                                    .collect()
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect();
        Mixed { cost, controls }
    }
    /// The transition as the brute force sees it: None when infeasible.
    fn apply(&self, k: usize, g: usize, x: usize, c: usize) -> Option<(usize, usize, f64)> {
        let mut u = [0.0; 2];
        self.controls.get(c, &mut u);
        let g2 = g as i64 + u[0] as i64;
        let x2 = x as i64 + u[1] as i64;
        if !(0..NG as i64).contains(&g2) || !(0..NXM as i64).contains(&x2) {
            return None;
        }
        // Forbidden region: position 3 in gear 0 after stage 1.
        if k == 1 && g2 == 0 && x2 == 3 {
            return None;
        }
        let cost = self.cost[k][g][x][c] + 3.0 * u[0].abs();
        cost.is_finite().then_some((g2 as usize, x2 as usize, cost))
    }
}

impl Problem for Mixed {
    fn stages(&self) -> usize {
        self.cost.len()
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn controls(&self, _k: usize, _x: &[f64], out: &mut Vec<f64>) {
        self.controls.fill(out);
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64> {
        // Out-of-range gears are left to the engine (it must reject them itself).
        next[0] = x[0] + u[0];
        next[1] = x[1] + u[1];
        if k == 1 && next[0] == 0.0 && next[1] == 3.0 {
            return None;
        }
        let c = ((u[0] + 1.0) * 3.0 + (u[1] + 1.0)) as usize;
        let (g, p) = (x[0] as usize, x[1] as usize);
        Some(self.cost[k][g][p][c] + 3.0 * u[0].abs())
    }
}

fn brute_mixed(p: &Mixed, k: usize, g: usize, x: usize) -> f64 {
    if k == p.cost.len() {
        return if g == 1 {
            0.5 * (x as f64 - 2.0).powi(2)
        } else {
            f64::INFINITY
        };
    }
    (0..9)
        .filter_map(|c| p.apply(k, g, x, c))
        .map(|(g2, x2, c)| c + brute_mixed(p, k + 1, g2, x2))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn mixed_discrete_continuous_equals_brute_force() {
    let grid = StateGrid::new(vec![
        Dim::Discrete(NG),
        Dim::regular(0.0, (NXM - 1) as f64, NXM).unwrap(),
    ])
    .unwrap();
    let term = Terminal::Penalty {
        target: vec![1.0, 2.0],
        weight: vec![0.0, 0.5],
        lower: vec![1.0, f64::NEG_INFINITY],
        upper: vec![1.0, f64::INFINITY],
    };
    for seed in [3u64, 7, 11] {
        let p = Mixed::new(seed, 4);
        let sol = backward(&p, &grid, &term).unwrap();
        let mut finite = 0;
        for g in 0..NG {
            for x in 0..NXM {
                let bf = brute_mixed(&p, 0, g, x);
                let s = grid.linear(&[g, x]);
                assert_eq!(sol.cost_to_go(0)[s], bf, "seed {seed}, state ({g}, {x})");
                if bf.is_finite() {
                    finite += 1;
                    let t = sol.forward(&p, &[g as f64, x as f64]).unwrap();
                    assert_eq!(t.total_cost, bf);
                    assert_eq!(t.x.last().unwrap()[0], 1.0);
                    assert!(t
                        .x
                        .iter()
                        .enumerate()
                        .all(|(k, s)| !(k == 2 && s[0] == 0.0 && s[1] == 3.0)));
                }
            }
        }
        assert!(finite > 5, "test problem too constrained");
    }
}

// ---------------------------------------------------------------------------------------------
// Continuous dynamics (transitions between nodes): the forward pass is an admissible sequence,
// so its true cost is >= the brute-force optimum, and it must approach it as the grid refines.

pub(crate) struct Smooth {
    n: usize,
    us: Vec<f64>,
    w: Vec<f64>,
}

impl Smooth {
    pub(crate) fn new(seed: u64, n: usize) -> Self {
        let mut r = Rng(seed);
        Smooth {
            n,
            us: vec![-0.3, -0.15, 0.0, 0.15, 0.3],
            w: (0..n).map(|_| 0.5 + r.unit()).collect(),
        }
    }
    /// `n_u` controls evenly in [-0.3, 0.3].
    pub(crate) fn with_controls(seed: u64, n: usize, n_u: usize) -> Self {
        let us = (0..n_u).map(|i| -0.3 + 0.6 * i as f64 / (n_u - 1) as f64).collect();
        Smooth {
            us,
            ..Smooth::new(seed, n)
        }
    }
    fn f(&self, x: f64, u: f64) -> f64 {
        x + u * (1.0 + 0.3 * x)
    }
    fn g(&self, k: usize, x: f64, u: f64) -> f64 {
        self.w[k] * u * u + 0.2 * (x - 0.4).powi(2) + 0.1 * u
    }
}

impl Problem for Smooth {
    fn stages(&self) -> usize {
        self.n
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn controls(&self, _k: usize, _x: &[f64], out: &mut Vec<f64>) {
        out.extend_from_slice(&self.us);
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64> {
        next[0] = self.f(x[0], u[0]);
        Some(self.g(k, x[0], u[0]))
    }
}

impl Problem1d for Smooth {
    fn stages(&self) -> usize {
        self.n
    }
    fn controls(&self) -> usize {
        self.us.len()
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerStateControl
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let nu = t.nu();
        let (c, d) = t.tables_mut();
        for i in 0..grid.len() {
            self.fill_at(
                k,
                grid.value(i),
                &mut c[i * nu..(i + 1) * nu],
                &mut d[i * nu..(i + 1) * nu],
            )?;
        }
        Ok(())
    }
    fn fill_at(&self, k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        for (u, &uv) in self.us.iter().enumerate() {
            cost[u] = self.g(k, x, uv);
            dx[u] = self.f(x, uv) - x;
        }
        Ok(())
    }
}

/// Brute force with an optional final window; states must stay in [0, 1].
fn brute_smooth(p: &Smooth, k: usize, x: f64, fin: &dyn Fn(f64) -> f64) -> f64 {
    if !(0.0..=1.0).contains(&x) {
        return f64::INFINITY;
    }
    if k == p.n {
        return fin(x);
    }
    p.us.iter()
        .map(|&u| p.g(k, x, u) + brute_smooth(p, k + 1, p.f(x, u), fin))
        .fold(f64::INFINITY, f64::min)
}

/// True cost of a control sequence (index form).
fn replay(p: &Smooth, x0: f64, us: &[usize], fin: &dyn Fn(f64) -> f64) -> f64 {
    let mut x = x0;
    let mut c = 0.0;
    for (k, &u) in us.iter().enumerate() {
        c += p.g(k, x, p.us[u]);
        x = p.f(x, p.us[u]);
        if !(0.0..=1.0 + 1e-12).contains(&x) {
            return f64::INFINITY;
        }
    }
    c + fin(x)
}

#[test]
fn smooth_penalty_forward_is_admissible_and_converges() {
    let p = Smooth::new(5, 6);
    let fin = |x: f64| 4.0 * (x - 0.6).powi(2);
    let term = Terminal::penalty(vec![0.6], vec![4.0]);
    let x0 = 0.2;
    let bf = brute_smooth(&p, 0, x0, &fin);
    let mut gaps = Vec::new();
    for n in [21, 81, 321] {
        let rg = RegularGrid::new(0.0, 1.0, n).unwrap();
        let sol = backward_1d(&p, &rg, &term).unwrap();
        let t = sol.forward(&p, x0).unwrap();
        let true_cost = replay(&p, x0, &t.u, &fin);
        assert!(
            (true_cost - t.total_cost).abs() < 1e-12,
            "forward pass reports the cost of what it did"
        );
        assert!(true_cost >= bf - 1e-12, "cannot beat brute force");
        // Interpolation error of J: h^2/8 |J''| per stage, |J''| <= ~10 here.
        let h = rg.step();
        assert!(
            (sol.value(0, x0) - bf).abs() <= 6.0 * 10.0 * h * h / 8.0 + 1e-12,
            "n = {n}"
        );
        gaps.push(true_cost - bf);
    }
    assert!(
        gaps[2] <= gaps[0] + 1e-12,
        "refining the grid must not worsen the policy: {gaps:?}"
    );
    assert!(gaps[2] < 1e-3, "fine grid close to brute force: {gaps:?}");
}

#[test]
fn kernel_equals_generic_on_smooth_problem() {
    let p = Smooth::new(9, 8);
    let rg = RegularGrid::new(0.0, 1.0, 41).unwrap();
    let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
    for term in [Terminal::penalty(vec![0.6], vec![4.0]), Terminal::window(0.55, 0.65)] {
        let a = backward_1d(&p, &rg, &term).unwrap();
        let b = backward(&p, &grid, &term).unwrap();
        for k in 0..=8 {
            for (i, (x, y)) in a.cost_to_go(k).iter().zip(b.cost_to_go(k)).enumerate() {
                assert!(
                    x == y || (x - y).abs() <= 1e-12 * x.abs().max(1.0),
                    "stage {k} node {i}: {x} vs {y}"
                );
            }
            if k < 8 {
                assert_eq!(a.policy(k), b.policy(k), "stage {k}");
            }
        }
        let ta = a.forward(&p, 0.3).unwrap();
        let tb = b.forward(&p, &[0.3]).unwrap();
        assert_eq!(
            ta.u,
            tb.u.iter()
                .map(|u| p.us.iter().position(|v| *v == u[0]).unwrap())
                .collect::<Vec<_>>()
        );
        assert!((ta.total_cost - tb.total_cost).abs() < 1e-12);
    }
}

#[test]
fn window_final_state_reached_with_continuous_dynamics() {
    // 21 controls: landings 0.03 (1 + 0.3 x) apart, finer than the window, so the feasible set
    // of every stage is an interval (the boundary-line method's premise).
    let p = Smooth::with_controls(2, 5, 21);
    let fin = |x: f64| if (0.58..=0.62).contains(&x) { 0.0 } else { f64::INFINITY };
    let bf = brute_smooth(&p, 0, 0.1, &fin);
    assert!(bf.is_finite());
    let rg = RegularGrid::new(0.0, 1.0, 201).unwrap();
    let sol = backward_1d(&p, &rg, &Terminal::window(0.58, 0.62)).unwrap();
    let t = sol.forward(&p, 0.1).unwrap();
    let xf = *t.x.last().unwrap();
    assert!((0.58..=0.62).contains(&xf), "final state {xf} inside the window");
    let true_cost = replay(&p, 0.1, &t.u, &fin);
    assert!(
        true_cost >= bf - 1e-12 && true_cost - bf < 0.02,
        "{true_cost} vs brute force {bf}"
    );
    // The boundary lines bracket the feasible region: every feasible node lies inside them.
    for k in 0..=5 {
        let b = sol.feasible(k);
        for (i, v) in sol.cost_to_go(k).iter().enumerate() {
            if v.is_finite() {
                assert!(rg.value(i) >= b.lo - 1e-9 && rg.value(i) <= b.hi + 1e-9);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Linear-quadratic problem against the discrete Riccati recursion.

struct Lq {
    a: f64,
    b: f64,
    q: f64,
    r: f64,
    n: usize,
    us: Vec<f64>,
}

impl Problem1d for Lq {
    fn stages(&self) -> usize {
        self.n
    }
    fn controls(&self) -> usize {
        self.us.len()
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerStateControl
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let nu = t.nu();
        let (c, d) = t.tables_mut();
        for i in 0..grid.len() {
            self.fill_at(
                k,
                grid.value(i),
                &mut c[i * nu..(i + 1) * nu],
                &mut d[i * nu..(i + 1) * nu],
            )?;
        }
        Ok(())
    }
    fn fill_at(&self, _k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        for (j, &u) in self.us.iter().enumerate() {
            cost[j] = self.q * x * x + self.r * u * u;
            dx[j] = self.a * x + self.b * u - x;
        }
        Ok(())
    }
}

impl Problem for Lq {
    fn stages(&self) -> usize {
        self.n
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn controls(&self, _k: usize, _x: &[f64], out: &mut Vec<f64>) {
        out.extend_from_slice(&self.us);
    }
    fn step(&self, _k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64> {
        next[0] = self.a * x[0] + self.b * u[0];
        Some(self.q * x[0] * x[0] + self.r * u[0] * u[0])
    }
}

#[test]
fn linear_quadratic_matches_riccati() {
    let (n_x, n_u) = (401, 601);
    let us: Vec<f64> = (0..n_u).map(|i| -3.0 + 6.0 * i as f64 / (n_u - 1) as f64).collect();
    let p = Lq {
        a: 0.95,
        b: 0.5,
        q: 1.0,
        r: 0.5,
        n: 10,
        us,
    };
    let p_n = 2.0;
    // Riccati: P_k = q + a² P - (a b P)² / (r + b² P).
    let mut pk = vec![0.0; p.n + 1];
    pk[p.n] = p_n;
    for k in (0..p.n).rev() {
        let pp = pk[k + 1];
        pk[k] = p.q + p.a * p.a * pp - (p.a * p.b * pp).powi(2) / (p.r + p.b * p.b * pp);
    }
    let rg = RegularGrid::new(-2.0, 2.0, n_x).unwrap();
    let term = Terminal::penalty(vec![0.0], vec![p_n]);
    let sol = backward_1d(&p, &rg, &term).unwrap();
    let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
    let gen = backward(&p, &grid, &term).unwrap();
    let (h, du) = (rg.step(), 6.0 / (n_u - 1) as f64);
    let p_max = pk.iter().cloned().fold(0.0, f64::max);
    // Per stage: interpolation error P h²/4 plus control quantisation (r + b² P) (du/2)².
    let tol = p.n as f64 * (p_max * h * h / 4.0 + (p.r + p.b * p.b * p_max) * du * du / 4.0);
    for x0 in [-1.0, -0.37, 0.0, 0.5, 1.2] {
        let exact = pk[0] * x0 * x0;
        let v = sol.value(0, x0);
        assert!(
            (v - exact).abs() <= tol + 1e-12,
            "x0 {x0}: DP {v} vs Riccati {exact}, tol {tol}"
        );
        assert!((gen.value(0, &[x0]) - v).abs() <= 1e-10);
        let t = sol.forward(&p, x0).unwrap();
        assert!(
            t.total_cost >= exact - 1e-12,
            "an admissible sequence cannot beat the LQ optimum"
        );
        assert!(t.total_cost - exact <= tol + 1e-12);
    }
}

// ---------------------------------------------------------------------------------------------
// Thread-count independence, errors.

#[test]
fn results_independent_of_thread_count() {
    let p = Smooth::new(4, 10);
    let rg = RegularGrid::new(0.0, 1.0, 301).unwrap();
    let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
    let term = Terminal::window(0.5, 0.7);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            (
                backward_1d(&p, &rg, &term).unwrap(),
                backward(&p, &grid, &term).unwrap(),
            )
        })
    };
    let (k1, g1) = run(1);
    let (k2, g2) = run(2);
    for k in 0..=10 {
        let bits = |s: &[f64]| s.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(k1.cost_to_go(k)), bits(k2.cost_to_go(k)));
        assert_eq!(bits(g1.cost_to_go(k)), bits(g2.cost_to_go(k)));
        assert_eq!(k1.feasible(k), k2.feasible(k));
    }
    assert_eq!(k1.forward(&p, 0.2).unwrap(), k2.forward(&p, 0.2).unwrap());
}

struct Faulty {
    nan_at: Option<(usize, usize, usize)>,
    dead_stage: Option<usize>,
}

impl Problem1d for Faulty {
    fn stages(&self) -> usize {
        5
    }
    fn controls(&self) -> usize {
        3
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerStateControl
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let (c, d) = t.tables_mut();
        for i in 0..grid.len() {
            self.fill_at(k, grid.value(i), &mut c[i * 3..i * 3 + 3], &mut d[i * 3..i * 3 + 3])?;
            if let Some((kk, ii, uu)) = self.nan_at {
                if kk == k && ii == i {
                    c[i * 3 + uu] = f64::NAN;
                }
            }
        }
        Ok(())
    }
    fn fill_at(&self, k: usize, _x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        for u in 0..3 {
            cost[u] = 1.0;
            dx[u] = if self.dead_stage == Some(k) {
                f64::NAN
            } else {
                u as f64 - 1.0
            };
        }
        Ok(())
    }
}

#[test]
fn errors_name_their_context() {
    let rg = RegularGrid::new(0.0, 10.0, 11).unwrap();
    let term = Terminal::penalty(vec![5.0], vec![1.0]);
    let e = backward_1d(
        &Faulty {
            nan_at: Some((2, 7, 1)),
            dead_stage: None,
        },
        &rg,
        &term,
    )
    .unwrap_err();
    assert_eq!(
        e,
        DpError::NaN {
            what: "stage cost".into(),
            stage: 2,
            state: 7,
            control: 1
        }
    );
    let e = backward_1d(
        &Faulty {
            nan_at: None,
            dead_stage: Some(3),
        },
        &rg,
        &term,
    )
    .unwrap_err();
    assert_eq!(e, DpError::Infeasible { stage: 3, stages: 5 });
    // Target 10 from 0 in 5 unit steps: every stage reachable, the final state is not.
    let p = Faulty {
        nan_at: None,
        dead_stage: None,
    };
    let sol = backward_1d(&p, &rg, &Terminal::exact(10.0)).unwrap();
    assert_eq!(
        sol.forward(&p, 0.0).unwrap_err(),
        DpError::Infeasible { stage: 5, stages: 5 }
    );
    assert!(matches!(RegularGrid::new(0.0, 1.0, 0), Err(DpError::EmptyGrid { .. })));
    assert!(matches!(
        StateGrid::new(vec![Dim::Continuous(vec![])]),
        Err(DpError::EmptyGrid { .. })
    ));
    assert!(matches!(
        StateGrid::new(vec![Dim::Continuous(vec![0.0, 0.0])]),
        Err(DpError::InvalidGrid { .. })
    ));
    assert!(matches!(sol.forward(&p, 11.0), Err(DpError::OutOfGrid { .. })));
}

/// A state whose reachable set dies out midway reports that stage.
struct Shrinking;
impl Problem for Shrinking {
    fn stages(&self) -> usize {
        4
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn controls(&self, _k: usize, _x: &[f64], out: &mut Vec<f64>) {
        out.extend_from_slice(&[0.0, 1.0]);
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64> {
        next[0] = x[0] + u[0];
        // From stage 2 on, only states >= 3 may move.
        (k < 2 || x[0] >= 3.0).then_some(1.0)
    }
}

#[test]
fn infeasible_names_stage_where_reachability_is_lost() {
    let grid = StateGrid::new(vec![Dim::regular(0.0, 8.0, 9).unwrap()]).unwrap();
    let sol = backward(&Shrinking, &grid, &Terminal::penalty(vec![0.0], vec![0.0])).unwrap();
    // From 0, states after two stages are <= 2 and cannot move at stage 2.
    assert_eq!(
        sol.forward(&Shrinking, &[0.0]).unwrap_err(),
        DpError::Infeasible { stage: 2, stages: 4 }
    );
    assert!(sol.forward(&Shrinking, &[1.0]).is_ok());
}

// ---------------------------------------------------------------------------------------------
// Level-set method (Elbert et al. 2013) for final windows in several dimensions.

fn brute_mixed_window(p: &Mixed, k: usize, g: usize, x: usize) -> f64 {
    if k == p.cost.len() {
        return if g == 1 && (2..=3).contains(&x) {
            0.5 * (x as f64 - 2.0).powi(2)
        } else {
            f64::INFINITY
        };
    }
    (0..9)
        .filter_map(|c| p.apply(k, g, x, c))
        .map(|(g2, x2, c)| c + brute_mixed_window(p, k + 1, g2, x2))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn level_set_window_in_two_dimensions_equals_brute_force() {
    let grid = StateGrid::new(vec![
        Dim::Discrete(NG),
        Dim::regular(0.0, (NXM - 1) as f64, NXM).unwrap(),
    ])
    .unwrap();
    let term = Terminal::LevelSet {
        lower: vec![1.0, 2.0],
        upper: vec![1.0, 3.0],
        target: vec![0.0, 2.0],
        weight: vec![0.0, 0.5],
    };
    for seed in [3u64, 5, 13] {
        let p = Mixed::new(seed, 4);
        let sol = backward(&p, &grid, &term).unwrap();
        let mut finite = 0;
        for g in 0..NG {
            for x in 0..NXM {
                let bf = brute_mixed_window(&p, 0, g, x);
                let st = [g as f64, x as f64];
                assert_eq!(sol.value(0, &st), bf, "seed {seed}, state ({g}, {x})");
                if bf.is_finite() {
                    finite += 1;
                    let t = sol.forward(&p, &st).unwrap();
                    assert_eq!(t.total_cost, bf);
                    let xf = t.x.last().unwrap();
                    assert!(xf[0] == 1.0 && (2.0..=3.0).contains(&xf[1]), "final state {xf:?}");
                } else {
                    assert!(matches!(sol.forward(&p, &st), Err(DpError::Infeasible { .. })));
                }
            }
        }
        assert!(finite > 5, "test problem too constrained");
    }
}

#[test]
fn level_set_and_boundary_line_agree_on_smooth_window() {
    let p = Smooth::with_controls(2, 5, 21);
    let fin = |x: f64| if (0.58..=0.62).contains(&x) { 0.0 } else { f64::INFINITY };
    let bf = brute_smooth(&p, 0, 0.1, &fin);
    let rg = RegularGrid::new(0.0, 1.0, 201).unwrap();
    let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
    let ls = backward(&p, &grid, &Terminal::level_set(vec![0.58], vec![0.62])).unwrap();
    let t = ls.forward(&p, &[0.1]).unwrap();
    let xf = t.x.last().unwrap()[0];
    assert!((0.58..=0.62).contains(&xf), "final state {xf}");
    let us: Vec<usize> =
        t.u.iter()
            .map(|u| p.us.iter().position(|v| *v == u[0]).unwrap())
            .collect();
    let true_cost = replay(&p, 0.1, &us, &fin);
    assert!(
        true_cost >= bf - 1e-12 && true_cost - bf < 0.02,
        "{true_cost} vs brute force {bf}"
    );
    let bl = backward_1d(&p, &rg, &Terminal::window(0.58, 0.62))
        .unwrap()
        .forward(&p, 0.1)
        .unwrap();
    assert!(
        (bl.total_cost - t.total_cost).abs() < 0.02,
        "{} vs {}",
        bl.total_cost,
        t.total_cost
    );
    // Thread-count independence of the level-set mode.
    let run = |n: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        pool.install(|| backward(&p, &grid, &Terminal::level_set(vec![0.58], vec![0.62])).unwrap())
    };
    let (a, b) = (run(1), run(2));
    for k in 0..=5 {
        assert_eq!(a.cost_to_go(k), b.cost_to_go(k));
        assert_eq!(a.level_set(k), b.level_set(k));
    }
}

// ---------------------------------------------------------------------------------------------
// A miniature parallel HEV: per-control fuel, SOC increments from a per-stage EM table, EM and
// ICE limits as NaN/inf entries, a SOC window per stage. Kernel (PerControl layout) vs generic.

pub(crate) struct MiniHev {
    /// a[k][u]: SOC increment at unit voltage factor, NaN beyond the EM limit.
    a: Vec<Vec<f64>>,
    fuel: Vec<Vec<f64>>,
    /// Bounds on x_{k+1}.
    bounds: Vec<(f64, f64)>,
}

impl MiniHev {
    pub(crate) fn new(seed: u64, n: usize, nu: usize) -> Self {
        let mut r = Rng(seed);
        let mut a = Vec::new();
        let mut fuel = Vec::new();
        let mut bounds = Vec::new();
        for k in 0..n {
            let demand = 2.0 * r.unit() - 0.6;
            let em_lim = 0.7 + 0.3 * r.unit();
            let mut ak = Vec::new();
            let mut fk = Vec::new();
            for u in 0..nu {
                let f_em = -1.0 + 2.0 * u as f64 / (nu - 1) as f64;
                ak.push(if f_em.abs() > em_lim {
                    f64::NAN
                } else {
                    -0.02 * f_em * if f_em > 0.0 { 1.1 } else { 0.9 }
                });
                let f_ice = demand - f_em;
                fk.push(if f_ice > 1.0 {
                    f64::INFINITY
                } else {
                    0.1 * f_ice.max(0.0) + 0.02 * (f_ice > 0.0) as u8 as f64
                });
            }
            a.push(ak);
            fuel.push(fk);
            bounds.push(if k == n / 2 {
                (0.45, 0.62)
            } else {
                (f64::NEG_INFINITY, f64::INFINITY)
            });
        }
        MiniHev { a, fuel, bounds }
    }
    fn volt(x: f64) -> f64 {
        1.0 / (0.9 + 0.3 * x)
    }
}

impl Problem1d for MiniHev {
    fn stages(&self) -> usize {
        self.a.len()
    }
    fn controls(&self) -> usize {
        self.a[0].len()
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerControl
    }
    fn next_bounds(&self, k: usize) -> (f64, f64) {
        self.bounds[k]
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let nu = t.nu();
        let (c, d) = t.tables_mut();
        c.copy_from_slice(&self.fuel[k]);
        for i in 0..grid.len() {
            let s = Self::volt(grid.value(i));
            for u in 0..nu {
                d[i * nu + u] = self.a[k][u] * s;
            }
        }
        Ok(())
    }
    fn fill_at(&self, k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        cost.copy_from_slice(&self.fuel[k]);
        for (d, a) in dx.iter_mut().zip(&self.a[k]) {
            *d = a * Self::volt(x);
        }
        Ok(())
    }
}

impl Problem for MiniHev {
    fn stages(&self) -> usize {
        self.a.len()
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn controls(&self, _k: usize, _x: &[f64], out: &mut Vec<f64>) {
        out.extend((0..self.a[0].len()).map(|u| u as f64));
    }
    fn step(&self, k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64> {
        let u = u[0] as usize;
        let d = self.a[k][u] * Self::volt(x[0]);
        next[0] = x[0] + d;
        let (lo, hi) = self.bounds[k];
        (d.is_finite() && next[0] >= lo && next[0] <= hi).then_some(self.fuel[k][u])
    }
}

#[test]
fn per_control_kernel_with_bounds_equals_generic() {
    let p = MiniHev::new(21, 30, 41);
    let rg = RegularGrid::new(0.4, 0.7, 61).unwrap();
    let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
    for term in [
        Terminal::penalty(vec![0.55], vec![50.0]),
        Terminal::window(0.545, 0.555),
    ] {
        let mut stages_seen = Vec::new();
        let a = backward_1d_observed(&p, &rg, &term, &mut |k| stages_seen.push(k)).unwrap();
        assert_eq!(stages_seen, (0..30).rev().collect::<Vec<_>>());
        let b = backward(&p, &grid, &term).unwrap();
        for k in 0..=30 {
            for (i, (x, y)) in a.cost_to_go(k).iter().zip(b.cost_to_go(k)).enumerate() {
                assert!(
                    x == y || (x - y).abs() <= 1e-12 * x.abs().max(1.0),
                    "stage {k} node {i}: {x} vs {y}"
                );
            }
        }
        let ta = a.forward(&p, 0.55).unwrap();
        let tb = b.forward(&p, &[0.55]).unwrap();
        assert_eq!(ta.u, tb.u.iter().map(|u| u[0] as usize).collect::<Vec<_>>());
        let x_mid = ta.x[16];
        assert!(
            (0.45..=0.62).contains(&x_mid),
            "state bound at stage 15 respected: {x_mid}"
        );
        if matches!(term, Terminal::BoundaryLine { .. }) {
            let xf = *ta.x.last().unwrap();
            assert!((0.545..=0.555).contains(&xf), "final window reached: {xf}");
        }
    }
}

#[test]
fn boundary_lines_match_the_analytic_backward_reachable_set() {
    // f(x, ±0.3) = x ± 0.3 (1 + 0.3 x), so the lines are lo_k = (lo_{k+1} - 0.3) / 1.09 and
    // hi_k = (hi_{k+1} + 0.3) / 0.91, clamped to the grid [0, 1].
    let p = Smooth::with_controls(8, 6, 21);
    let rg = RegularGrid::new(0.0, 1.0, 101).unwrap();
    let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
    let a = backward_1d(&p, &rg, &Terminal::window(0.58, 0.62)).unwrap();
    let b = backward(&p, &grid, &Terminal::window(0.58, 0.62)).unwrap();
    let (mut lo, mut hi) = (0.58f64, 0.62f64);
    for k in (0..=6).rev() {
        let fa = a.feasible(k);
        let fb = b.feasible(k).unwrap();
        assert!(
            (fa.lo - lo).abs() < 1e-12 && (fa.hi - hi).abs() < 1e-12,
            "stage {k}: {fa:?} vs [{lo}, {hi}]"
        );
        assert!(
            (fb.lo - lo).abs() < 1e-12 && (fb.hi - hi).abs() < 1e-12,
            "stage {k}: {fb:?}"
        );
        lo = ((lo - 0.3) / 1.09).max(0.0);
        hi = ((hi + 0.3) / 0.91).min(1.0);
    }
}

// ---------------------------------------------------------------------------------------------
// Boundary lines where a range of states has no admissible control at all.

/// States 0..=20, controls dx ∈ {-1, 0, +1} at unit cost, none admissible below `dead_below`
/// (as a single-control engine-off mode at a low soc): the extreme landings are not monotone
/// there, which a binary search over the nodes misreads.
struct DeadPrefix {
    dead_below: f64,
}

impl Problem1d for DeadPrefix {
    fn stages(&self) -> usize {
        1
    }
    fn controls(&self) -> usize {
        3
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerStateControl
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let (c, d) = t.tables_mut();
        for i in 0..grid.len() {
            self.fill_at(k, grid.value(i), &mut c[i * 3..i * 3 + 3], &mut d[i * 3..i * 3 + 3])?;
        }
        Ok(())
    }
    fn fill_at(&self, _k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        for u in 0..3 {
            cost[u] = if x < self.dead_below { f64::INFINITY } else { 1.0 };
            dx[u] = u as f64 - 1.0;
        }
        Ok(())
    }
}

impl Problem for DeadPrefix {
    fn stages(&self) -> usize {
        1
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn controls(&self, _k: usize, _x: &[f64], out: &mut Vec<f64>) {
        out.extend_from_slice(&[-1.0, 0.0, 1.0]);
    }
    fn step(&self, _k: usize, x: &[f64], u: &[f64], next: &mut [f64]) -> Option<f64> {
        next[0] = x[0] + u[0];
        (x[0] >= self.dead_below).then_some(1.0)
    }
}

#[test]
fn boundary_lines_survive_states_without_admissible_controls() {
    // Final window [6, 8]: reachable from [7, 9] (below 7 nothing is admissible). The binary
    // search over "lowest landing <= 8" probes nodes 10, 5, 2 and finds no feasible state.
    let p = DeadPrefix { dead_below: 7.0 };
    let rg = RegularGrid::new(0.0, 20.0, 21).unwrap();
    let grid = StateGrid::new(vec![Dim::Continuous(rg.values())]).unwrap();
    let term = Terminal::window(6.0, 8.0);
    let k = backward_1d(&p, &rg, &term).unwrap();
    let g = backward(&p, &grid, &term).unwrap();
    for b in [k.feasible(0), g.feasible(0).unwrap()] {
        assert!((b.lo - 7.0).abs() < 1e-9 && (b.hi - 9.0).abs() < 1e-12, "{b:?}");
    }
    for x in 0..21 {
        let expect = if (7..=9).contains(&x) { 1.0 } else { f64::INFINITY };
        assert_eq!(k.cost_to_go(0)[x], expect, "kernel, x {x}");
        assert_eq!(g.cost_to_go(0)[x], expect, "generic, x {x}");
    }
    assert_eq!(k.forward(&p, 7.0).unwrap().total_cost, 1.0);
}
