//! The multi-mode DP allocates nothing per stage: the allocations of a backward pass and of a
//! forward pass do not grow with the number of stages (sizes are allocated once, up front).
//! Counted with the counting global allocator of `allocation-counter` (this test binary only),
//! on a one-thread rayon pool so that every allocation happens on the measured thread.

use capsimo_dp::{
    backward_modes, CostLayout, CostStorage, DpError, ModeProblem, ModeTerminal, RegularGrid, StageTables, Switch,
    Terminal,
};

/// Engine off (one control) / on (`NU` controls) × neutral + three gears, upshift ≤ 2, a start
/// costing a soc shift; smooth synthetic costs.
struct Hybrid {
    n: usize,
}

const NU: usize = 17;
const GEARS: usize = 4;

impl ModeProblem for Hybrid {
    fn stages(&self) -> usize {
        self.n
    }
    fn modes(&self) -> usize {
        2 * GEARS
    }
    fn controls(&self, m: usize) -> usize {
        if m.is_multiple_of(2) {
            1
        } else {
            NU
        }
    }
    fn cost_layout(&self, _m: usize) -> CostLayout {
        CostLayout::PerControl
    }
    fn mode_feasible(&self, k: usize, m: usize) -> bool {
        // the top gear is unavailable every third stage (too slow for it)
        !(m / 2 == GEARS - 1 && k.is_multiple_of(3))
    }
    fn switches(&self, _k: usize, from: usize, out: &mut Vec<Switch>) {
        let (g, e) = (from / 2, from % 2);
        for g2 in 0..GEARS.min(g + 3) {
            for e2 in 0..2 {
                let start = e2 > e;
                let cost = 0.3 * f64::from(u8::from(start)) + 0.1 * f64::from(u8::from(g2 != g));
                let dx = if start { -0.003 } else { 0.0 };
                out.push(Switch::with_shift(g2 * 2 + e2, cost, dx));
            }
        }
    }
    fn fill(&self, k: usize, m: usize, grid: &RegularGrid, t: &mut StageTables) -> Result<(), DpError> {
        let nu = t.nu();
        let (c, d) = t.tables_mut();
        for (u, cu) in c.iter_mut().enumerate() {
            *cu = self.cost(k, m, u);
        }
        for i in 0..grid.len() {
            let x = grid.value(i);
            for u in 0..nu {
                d[i * nu + u] = self.dx(k, m, x, u);
            }
        }
        Ok(())
    }
    fn fill_at(&self, k: usize, m: usize, x: f64, cost: &mut [f64], dx: &mut [f64]) -> Result<(), DpError> {
        for u in 0..cost.len() {
            cost[u] = self.cost(k, m, u);
            dx[u] = self.dx(k, m, x, u);
        }
        Ok(())
    }
}

impl Hybrid {
    fn split(m: usize, u: usize) -> f64 {
        if m.is_multiple_of(2) {
            1.0
        } else {
            -1.0 + 2.0 * u as f64 / (NU - 1) as f64
        }
    }
    fn cost(&self, k: usize, m: usize, u: usize) -> f64 {
        let demand = 0.6 + 0.4 * (k as f64 * 0.7).sin();
        let g = (m / 2) as f64;
        let ice = demand - Self::split(m, u) * 0.5;
        if m.is_multiple_of(2) {
            0.0
        } else {
            0.05 + ice.max(0.0) * (1.0 + 0.1 * (g - 2.0).abs())
        }
    }
    fn dx(&self, _k: usize, m: usize, x: f64, u: usize) -> f64 {
        -0.01 * Self::split(m, u) / (0.9 + 0.3 * x)
    }
}

fn counts(n: usize) -> (u64, u64) {
    let p = Hybrid { n };
    let grid = RegularGrid::new(0.3, 0.7, 81).expect("grid");
    let term = ModeTerminal::new(Terminal::window(0.49, 0.51)).in_modes(&[0, 2, 4, 6]);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    pool.install(|| {
        // warm up the pool's queues
        let sol = backward_modes(&p, &grid, &term, CostStorage::F32).expect("backward");
        sol.forward(&p, 0, 0.5).expect("forward");
        let mut sol = None;
        let b = allocation_counter::measure(|| {
            sol = Some(backward_modes(&p, &grid, &term, CostStorage::F32).expect("backward"));
        })
        .count_total;
        let sol = sol.expect("solved");
        let f = allocation_counter::measure(|| {
            std::hint::black_box(sol.forward(&p, 0, 0.5).expect("forward"));
        })
        .count_total;
        (b, f)
    })
}

#[test]
fn allocations_do_not_grow_with_the_stages() {
    let (b10, f10) = counts(10);
    let (b60, f60) = counts(60);
    assert!(b10 > 0 && f10 > 0, "the counter counts");
    assert_eq!(b10, b60, "backward pass: {b10} allocations for 10 stages, {b60} for 60");
    assert_eq!(f10, f60, "forward pass: {f10} allocations for 10 stages, {f60} for 60");
}
