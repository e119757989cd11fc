//! Speed of the multi-mode DP at the size of the parallel-HEV problem on the NEDC: soc on 401
//! points, 201 EM-force controls in every engine-on gear mode, 1180 stages, the final soc in a
//! window of one grid step (boundary lines), against the one-state kernel on the same trace.
//!
//! * `one_state`: [`backward_1d`] + forward, gears from a schedule, the engine switching on and
//!   off for free inside the control set (today's problem: F_EM = F_w costs no fuel);
//! * `two_modes`: engine off (one control, F_EM = F_w) / on (201 controls, idle fuel at
//!   F_ICE <= 0), gears from the schedule, start cost and start soc;
//! * `fourteen_modes`: engine off/on × neutral + 6 gears, upshift by at most two gears, downshift
//!   free, start and gear-change costs.
//!
//! The trace is the NEDC (the regulation table shipped with `capsimo`, 1 s samples, zero-order
//! hold); the vehicle is a plausible 1500 kg mild parallel HEV (Willans-line engine, 20 kW EM on
//! the engine shaft, 300 V / 6.5 Ah pack). Every per-stage, per-mode table row is computed in the
//! setup; the problems' fills copy and scale them, as a real problem fills from per-stage map
//! slices. Besides criterion's figures the bench prints wall times measured in one run, their
//! ratios, where the time goes ([`capsimo_dp::ModeStats`]), the memory, and the optimum with f32
//! against f64 storage of the cost-to-go.

use std::time::Instant;

use capsimo_dp::{
    backward_1d, backward_modes, mode_memory, CostLayout, CostStorage, DpError, ModeProblem, ModeTerminal, Problem1d,
    RegularGrid, StageTables, Switch, Terminal,
};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use rayon::prelude::*;

const NX: usize = 401;
const NU: usize = 201;
/// Charging torque levels at idle in neutral with the engine on.
const NU_NEUTRAL: usize = 21;
const SOC: (f64, f64) = (0.4, 0.6);

// Vehicle (stated, plausible for a C-segment mild parallel HEV).
const MASS_KG: f64 = 1500.0;
const CRR: f64 = 0.009;
const CDA_M2: f64 = 0.62;
const RHO: f64 = 1.2;
const R_WHEEL_M: f64 = 0.30;
const I_FINAL: f64 = 4.1;
const GEARS: [f64; 6] = [3.5, 2.0, 1.35, 1.0, 0.8, 0.66];
// Engine: Willans line, efficiency 0.38 on indicated power, friction torque 8 + 0.01 ω N·m.
const ETA_I: f64 = 0.38;
const LHV_J_PER_KG: f64 = 43.0e6;
const T_ICE_MAX_NM: f64 = 130.0;
const W_ICE_MIN: f64 = 100.0;
const W_MAX: f64 = 650.0;
const W_IDLE: f64 = 90.0;
// EM on the engine shaft: 100 N·m, 20 kW, 90 % each way. Battery: 300 V nominal, 6.5 Ah.
const T_EM_MAX_NM: f64 = 100.0;
const P_EM_MAX_W: f64 = 20.0e3;
const ETA_EM: f64 = 0.9;
const Q_AS: f64 = 6.5 * 3600.0;
// Switching: a start costs 0.5 g of fuel and 3 kJ from the battery; a gear change 0.1 g.
const C_START_KG: f64 = 5.0e-4;
const START_J: f64 = 3.0e3;
const C_SHIFT_KG: f64 = 1.0e-4;

fn v_oc(soc: f64) -> f64 {
    270.0 + 60.0 * soc
}

/// One stage of the trace: wheel speed and force (zero-order hold over 1 s).
#[derive(Clone, Copy)]
struct Stage {
    v: f64,
    f_w: f64,
}

fn nedc() -> Vec<Stage> {
    let csv = include_str!("../../capsimo/data/cycles/reference/nedc.csv");
    let v: Vec<f64> = csv
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(1)?.trim().parse().ok())
        .collect();
    // 1180 samples, t = 0..1179 s; the cycle ends at rest: 1180 stages.
    (0..v.len())
        .map(|k| {
            let next = v.get(k + 1).copied().unwrap_or(0.0);
            let a = next - v[k];
            let vm = 0.5 * (v[k] + next);
            let roll = if vm > 0.0 { CRR * MASS_KG * 9.81 } else { 0.0 };
            Stage {
                v: vm,
                f_w: MASS_KG * a + roll + 0.5 * RHO * CDA_M2 * vm * vm,
            }
        })
        .collect()
}

fn shaft_speed(s: &Stage, gear: usize) -> f64 {
    s.v / R_WHEEL_M * GEARS[gear - 1] * I_FINAL
}

/// The gear a simple schedule picks: the highest with the engine at or above 1500 rpm, else first.
fn scheduled_gear(s: &Stage) -> usize {
    (1..=6).rev().find(|&g| shaft_speed(s, g) >= 157.0).unwrap_or(1)
}

/// Fuel [kg] over 1 s at shaft speed `w` and engine torque `t` (>= 0).
fn fuel_kg(w: f64, t: f64) -> f64 {
    (w * t + w * (8.0 + 0.01 * w)) / ETA_I / LHV_J_PER_KG
}

/// Battery power [W] for EM torque `t` at shaft speed `w` (positive: discharge).
fn p_batt(w: f64, t: f64) -> f64 {
    let p = w * t;
    if p > 0.0 {
        p / ETA_EM
    } else {
        p * ETA_EM
    }
}

/// EM torque limit at shaft speed `w`.
fn t_em_max(w: f64) -> f64 {
    if w > 0.0 {
        T_EM_MAX_NM.min(P_EM_MAX_W / w)
    } else {
        T_EM_MAX_NM
    }
}

/// One mode's rows at one stage: `cost[u]` [kg] and `p[u]` battery power [W] (NaN = infeasible).
#[derive(Clone, Default)]
struct Row {
    cost: Vec<f64>,
    p: Vec<f64>,
}

impl Row {
    fn infeasible(n: usize) -> Self {
        Row {
            cost: vec![f64::INFINITY; n],
            p: vec![f64::NAN; n],
        }
    }
}

/// Engine-on row in gear `g`: EM force over its range in `NU` steps, the engine supplies the rest.
fn on_row(s: &Stage, g: usize, free_off: bool) -> Row {
    let ratio = GEARS[g - 1] * I_FINAL / R_WHEEL_M;
    let w = shaft_speed(s, g);
    let mut r = Row::infeasible(NU);
    let ice_runs = (W_ICE_MIN..=W_MAX).contains(&w);
    if !(ice_runs || free_off) || w > W_MAX {
        return r;
    }
    let f_em_max = t_em_max(w) * ratio;
    for u in 0..NU {
        let f_em = -f_em_max + 2.0 * f_em_max * u as f64 / (NU - 1) as f64;
        let f_ice = s.f_w - f_em;
        let t_ice = f_ice.max(0.0) / ratio;
        let (cost, ok) = if free_off && f_ice <= 0.0 {
            (0.0, true) // the engine switches off for free (one-state problem)
        } else {
            (fuel_kg(w, t_ice), ice_runs && t_ice <= T_ICE_MAX_NM)
        };
        if ok {
            r.cost[u] = cost;
            r.p[u] = p_batt(w, f_em / ratio);
        }
    }
    r
}

/// Engine-off row in gear `g`: the EM alone, F_EM = F_w (brakes take what regeneration cannot).
fn off_row(s: &Stage, g: usize) -> Row {
    let mut r = Row::infeasible(1);
    let w = shaft_speed(s, g);
    if w > W_MAX {
        return r;
    }
    let ratio = GEARS[g - 1] * I_FINAL / R_WHEEL_M;
    let f_lim = t_em_max(w) * ratio;
    if s.f_w <= f_lim {
        r.cost[0] = 0.0;
        r.p[0] = p_batt(w, s.f_w.max(-f_lim) / ratio);
    }
    r
}

/// Neutral, engine on: idling, the EM may charge with up to 60 N·m; only standing or coasting
/// on the brakes (nothing drives the wheels).
fn neutral_on_row(s: &Stage) -> Row {
    let mut r = Row::infeasible(NU_NEUTRAL);
    if !(s.f_w <= 0.0 || s.v == 0.0) {
        return r;
    }
    for u in 0..NU_NEUTRAL {
        let t_em = -60.0 * u as f64 / (NU_NEUTRAL - 1) as f64;
        r.cost[u] = fuel_kg(W_IDLE, -t_em);
        r.p[u] = p_batt(W_IDLE, t_em);
    }
    r
}

/// Neutral, engine off: standing or coasting on the brakes.
fn neutral_off_row(s: &Stage) -> Row {
    let mut r = Row::infeasible(1);
    if s.f_w <= 0.0 || s.v == 0.0 {
        r.cost[0] = 0.0;
        r.p[0] = 0.0;
    }
    r
}

/// Fills the increments of a table from battery powers: dsoc = −P / (V_oc(soc) Q) over 1 s.
fn fill_dx(grid: &RegularGrid, p: &[f64], dx: &mut [f64]) {
    let nu = p.len();
    dx.par_chunks_exact_mut(nu).enumerate().for_each(|(i, row)| {
        let s = -1.0 / (v_oc(grid.value(i)) * Q_AS);
        for (d, pu) in row.iter_mut().zip(p) {
            *d = pu * s;
        }
    });
}

fn fill_dx_at(x: f64, p: &[f64], dx: &mut [f64]) {
    let s = -1.0 / (v_oc(x) * Q_AS);
    for (d, pu) in dx.iter_mut().zip(p) {
        *d = pu * s;
    }
}

/// The one-state problem: gears from the schedule, engine on/off free within the control set.
struct OneState {
    rows: Vec<Row>,
}

impl Problem1d for OneState {
    fn stages(&self) -> usize {
        self.rows.len()
    }
    fn controls(&self) -> usize {
        NU
    }
    fn cost_layout(&self) -> CostLayout {
        CostLayout::PerControl
    }
    fn fill(&self, k: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let (c, d) = t.tables_mut();
        c.copy_from_slice(&self.rows[k].cost);
        fill_dx(grid, &self.rows[k].p, d);
        Ok(())
    }
    fn fill_at(&self, k: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        cost.copy_from_slice(&self.rows[k].cost);
        fill_dx_at(x, &self.rows[k].p, dx);
        Ok(())
    }
}

/// The multi-mode problem: mode `m = 2 g + e` (g = 0 neutral, 1..=6 gears; e = engine on).
/// With `scheduled`, only two modes (off, on) in the scheduled gear.
struct Modes {
    /// rows[k][m]
    rows: Vec<Vec<Row>>,
    gears: usize,
    start_dx: f64,
}

impl Modes {
    fn new(stages: &[Stage], scheduled: bool) -> Self {
        let rows = stages
            .iter()
            .map(|s| {
                if scheduled {
                    let g = scheduled_gear(s);
                    vec![off_row(s, g), on_row(s, g, false)]
                } else {
                    let mut r = vec![neutral_off_row(s), neutral_on_row(s)];
                    for g in 1..=6 {
                        r.push(off_row(s, g));
                        r.push(on_row(s, g, false));
                    }
                    r
                }
            })
            .collect();
        Modes {
            rows,
            gears: if scheduled { 1 } else { 7 },
            start_dx: -START_J / (v_oc(0.5) * Q_AS),
        }
    }
}

impl ModeProblem for Modes {
    fn stages(&self) -> usize {
        self.rows.len()
    }
    fn modes(&self) -> usize {
        2 * self.gears
    }
    fn controls(&self, m: usize) -> usize {
        self.rows[0][m].cost.len()
    }
    fn cost_layout(&self, _m: usize) -> CostLayout {
        CostLayout::PerControl
    }
    fn mode_feasible(&self, k: usize, m: usize) -> bool {
        self.rows[k][m].cost.iter().any(|c| c.is_finite())
    }
    fn switches(&self, _k: usize, from: usize, out: &mut Vec<Switch>) {
        let (g, e) = (from / 2, from % 2);
        for g2 in 0..self.gears.min(g + 3) {
            for e2 in 0..2 {
                let start = e2 > e;
                let mut c = if start { C_START_KG } else { 0.0 };
                if g2 != g {
                    c += C_SHIFT_KG;
                }
                out.push(Switch::with_shift(
                    g2 * 2 + e2,
                    c,
                    if start { self.start_dx } else { 0.0 },
                ));
            }
        }
    }
    fn fill(&self, k: usize, m: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let r = &self.rows[k][m];
        let (c, d) = t.tables_mut();
        c.copy_from_slice(&r.cost);
        fill_dx(grid, &r.p, d);
        Ok(())
    }
    fn fill_at(&self, k: usize, m: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        let r = &self.rows[k][m];
        cost.copy_from_slice(&r.cost);
        fill_dx_at(x, &r.p, dx);
        Ok(())
    }
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

/// CPU time of all threads of this process in ns (Linux `/proc/self/task/*/schedstat`), so that
/// figures stay comparable on a machine shared with other jobs.
fn process_cpu_ns() -> Option<u64> {
    let mut total = 0;
    for t in std::fs::read_dir("/proc/self/task").ok()? {
        let s = std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok()?;
        total += s.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}

/// Best of `reps` (wall, CPU) times of `f` [s]; CPU is NaN where it cannot be read.
fn best_of(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut best = (f64::INFINITY, f64::INFINITY);
    for _ in 0..reps {
        let c0 = process_cpu_ns();
        let t = Instant::now();
        f();
        let wall = t.elapsed().as_secs_f64();
        let cpu = match (c0, process_cpu_ns()) {
            (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
            _ => f64::NAN,
        };
        best = (best.0.min(wall), best.1.min(cpu));
    }
    best
}

fn bench(c: &mut Criterion) {
    let stages = nedc();
    let n = stages.len();
    let grid = RegularGrid::new(SOC.0, SOC.1, NX).expect("grid");
    let h = grid.step();
    let window = Terminal::window(0.5 - h, 0.5 + h);
    let one = OneState {
        rows: stages.iter().map(|s| on_row(s, scheduled_gear(s), true)).collect(),
    };
    let two = Modes::new(&stages, true);
    let all = Modes::new(&stages, false);
    let t_two = ModeTerminal::new(window.clone());
    let t_all = ModeTerminal::new(window.clone());

    let run_one = || {
        let s = backward_1d(&one, &grid, &window).expect("one-state backward");
        s.forward(&one, 0.5).expect("one-state forward").total_cost
    };
    let run_modes = |p: &Modes, t: &ModeTerminal, st: CostStorage| {
        let s = backward_modes(p, &grid, t, st).expect("backward");
        let tr = s.forward(p, 0, 0.5).expect("forward");
        (tr, *s.stats())
    };

    println!("multi-mode DP on the NEDC: {n} stages, soc {NX} points, {NU} EM forces per engine-on gear mode");
    // The kernel skips the infeasible controls at both ends of a per-control cost row.
    let span = |c: &[f64]| {
        let f = c.iter().position(|v| v.is_finite()).unwrap_or(c.len());
        let l = c.iter().rposition(|v| v.is_finite()).map_or(0, |l| l + 1);
        l.saturating_sub(f)
    };
    let one_kept: usize = one.rows.iter().map(|r| span(&r.cost)).sum();
    let (mut all_kept, mut all_total) = (0, 0);
    for (k, rows) in all.rows.iter().enumerate() {
        for (m, r) in rows.iter().enumerate() {
            if all.mode_feasible(k, m) {
                all_kept += span(&r.cost);
                all_total += r.cost.len();
            }
        }
    }
    println!(
        "  controls evaluated after skipping infeasible row ends: one state {:.1} %, 14 modes {:.1} % (of feasible modes' controls)",
        100.0 * one_kept as f64 / (n * NU) as f64,
        100.0 * all_kept as f64 / all_total as f64
    );
    for threads in [1, 2] {
        let p = pool(threads);
        p.install(|| {
            let w1 = best_of(3, || {
                run_one();
            });
            let w2 = best_of(3, || {
                run_modes(&two, &t_two, CostStorage::F32);
            });
            let w14 = best_of(2, || {
                run_modes(&all, &t_all, CostStorage::F32);
            });
            println!(
                "  {threads} thread(s), backward + forward, best of 3 (2 for 14 modes), wall / CPU of all threads:"
            );
            println!("    one state             {:.3} s / {:.3} s", w1.0, w1.1);
            println!(
                "    soc × engine          {:.3} s / {:.3} s  ({:.2}× / {:.2}× one state)",
                w2.0,
                w2.1,
                w2.0 / w1.0,
                w2.1 / w1.1
            );
            println!(
                "    soc × engine × gear   {:.3} s / {:.3} s  ({:.2}× / {:.2}× one state)",
                w14.0,
                w14.1,
                w14.0 / w1.0,
                w14.1 / w1.1
            );
        });
    }
    let p2 = pool(2);
    p2.install(|| {
        let f_one = run_one();
        for (label, p, t) in [("soc × engine", &two, &t_two), ("soc × engine × gear", &all, &t_all)] {
            let (tr32, st) = run_modes(p, t, CostStorage::F32);
            let (tr64, _) = run_modes(p, t, CostStorage::F64);
            let wall = st.wall.as_secs_f64();
            let mem = mode_memory(n, p.modes(), NX, NU, CostStorage::F32).expect("memory");
            let starts = tr32.mode.windows(2).filter(|w| w[1] % 2 == 1 && w[0] % 2 == 0).count();
            let shifts = tr32.mode.windows(2).filter(|w| w[1] / 2 != w[0] / 2).count();
            println!("  {label} (2 threads):");
            println!(
                "    backward {wall:.3} s wall: fill {:.3} s, kernel {:.3} s, boundary lines {:.3} s (per-mode sums over threads), switching + storage {:.3} s; {:.3e} evaluations",
                st.fill.as_secs_f64(),
                st.kernel.as_secs_f64(),
                st.lines.as_secs_f64(),
                st.switching.as_secs_f64(),
                st.evaluations as f64
            );
            println!(
                "    memory: cost-to-go {:.1} MB (f32), policy {:.1} MB, working ≤ {:.1} MB",
                mem.cost_to_go as f64 / 1e6,
                mem.policy as f64 / 1e6,
                mem.working as f64 / 1e6
            );
            println!(
                "    optimum {:.6} g with f32 storage, {:.6} g with f64 (difference {:.2e} g, {:.2e} relative); one state {:.6} g; {starts} starts, {shifts} gear changes, final soc {:.5}",
                tr32.total_cost * 1e3,
                tr64.total_cost * 1e3,
                (tr32.total_cost - tr64.total_cost) * 1e3,
                (tr32.total_cost - tr64.total_cost) / tr64.total_cost,
                f_one * 1e3,
                tr32.x[n]
            );
        }
    });

    let mut g = c.benchmark_group("modes_nedc");
    g.sample_size(10);
    for threads in [1, 2] {
        let p = pool(threads);
        g.bench_function(BenchmarkId::new("one_state_401x201", format!("{threads}t")), |b| {
            b.iter(|| p.install(run_one))
        });
        g.bench_function(BenchmarkId::new("two_modes_401x201", format!("{threads}t")), |b| {
            b.iter(|| p.install(|| run_modes(&two, &t_two, CostStorage::F32)))
        });
        g.bench_function(BenchmarkId::new("fourteen_modes_401x201", format!("{threads}t")), |b| {
            b.iter(|| p.install(|| run_modes(&all, &t_all, CostStorage::F32)))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
