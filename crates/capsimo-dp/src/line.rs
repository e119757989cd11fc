//! The 1-D cost-to-go on a regular grid with optional boundary points (the boundary-line method),
//! stored per cell as `a + b f` so that the fast kernel interpolates with one fused multiply-add.

use crate::grid::{RegularGrid, SNAP};

/// Finite stand-in for `+inf` inside the kernel: interpolating towards it from a finite node gives
/// at least `BIG * 2^-52 >> INF_THRESHOLD` for any non-zero weight, while `0 * BIG` stays 0.
pub(crate) const BIG: f64 = 1e300;
/// Values at or above this are infeasible. Finite costs must stay below it.
pub const INF_THRESHOLD: f64 = 1e250;

/// The feasible interval `[lo, hi]` of the state at one stage and the cost-to-go at its ends.
///
/// Without boundary lines it is the whole grid (`lo = min`, `hi = max`) with the node values.
/// With boundary lines `lo`/`hi` may lie between grid nodes; interpolation inside a cell cut by a
/// boundary then uses the boundary point instead of the (infeasible) node beyond it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Boundary {
    /// Lowest feasible state.
    pub lo: f64,
    /// Cost-to-go at `lo`.
    pub j_lo: f64,
    /// Highest feasible state.
    pub hi: f64,
    /// Cost-to-go at `hi`.
    pub j_hi: f64,
}

impl Boundary {
    /// The whole grid with the end-node values of `values`.
    pub fn whole(grid: &RegularGrid, values: &[f64]) -> Self {
        Boundary {
            lo: grid.min(),
            j_lo: values[0],
            hi: grid.max(),
            j_hi: values[grid.len() - 1],
        }
    }
}

/// A cost-to-go function of one regular continuous state, ready for fast evaluation.
///
/// Build it once (allocates `n` cells) and [`CostToGo1d::rebuild`] it every stage (no allocation).
#[derive(Debug, Clone)]
pub struct CostToGo1d {
    grid: RegularGrid,
    /// Per cell `j` (the last one is the node `n-1` alone): value = `a + b f`, `f` in cell units.
    pub(crate) cells: Vec<[f64; 2]>,
    /// Feasible range in cell units, widened by the snapping tolerance.
    pub(crate) t_lo: f64,
    pub(crate) t_hi: f64,
    boundary: Boundary,
}

#[inline]
fn sentinel(v: f64) -> f64 {
    if v < INF_THRESHOLD {
        v
    } else {
        BIG
    }
}

impl CostToGo1d {
    /// An all-infeasible function on `grid`.
    pub fn new(grid: &RegularGrid) -> Self {
        CostToGo1d {
            grid: *grid,
            cells: vec![[BIG, 0.0]; grid.len()],
            t_lo: 0.0,
            t_hi: -1.0,
            boundary: Boundary {
                lo: grid.min(),
                j_lo: f64::INFINITY,
                hi: grid.max(),
                j_hi: f64::INFINITY,
            },
        }
    }

    /// The grid.
    pub fn grid(&self) -> &RegularGrid {
        &self.grid
    }

    /// The feasible interval in use.
    pub fn boundary(&self) -> Boundary {
        self.boundary
    }

    /// Rebuilds from node values (`values.len() == grid.len()`, `+inf` = infeasible) and the feasible
    /// interval `b` (clamped to the grid). Nodes outside `b` are treated as infeasible.
    pub fn rebuild(&mut self, values: &[f64], b: Boundary) {
        let g = self.grid;
        let n = g.len();
        let h = g.step();
        let inv_h = g.inv_step();
        let lo = b.lo.max(g.min());
        let hi = b.hi.min(g.max());
        self.boundary = Boundary { lo, hi, ..b };
        self.t_lo = g.position(lo) - SNAP;
        self.t_hi = g.position(hi) + SNAP;
        if !(lo <= hi) {
            self.t_hi = self.t_lo - 1.0;
        }
        let node = |i: usize| -> f64 {
            let x = g.value(i);
            if x < lo - SNAP * h || x > hi + SNAP * h {
                BIG
            } else {
                sentinel(values[i])
            }
        };
        for j in 0..n {
            let xl = g.value(j);
            if j + 1 == n {
                // Reached only at the last node exactly (f = 0).
                let v = if hi >= xl - SNAP * h { sentinel(values[j]) } else { BIG };
                self.cells[j] = [v, 0.0];
                continue;
            }
            let xr = g.value(j + 1);
            let sl = node(j);
            let sr = node(j + 1);
            let cut_l = lo > xl + SNAP * h && lo < xr - SNAP * h;
            let cut_r = hi < xr - SNAP * h && hi > xl + SNAP * h;
            if !cut_l && !cut_r {
                self.cells[j] = [sl, sr - sl];
                continue;
            }
            let (pl, vl) = if cut_l { (lo, sentinel(b.j_lo)) } else { (xl, sl) };
            let (pr, vr) = if cut_r { (hi, sentinel(b.j_hi)) } else { (xr, sr) };
            if vl >= INF_THRESHOLD || vr >= INF_THRESHOLD || pl > pr {
                self.cells[j] = [sl, sr - sl];
                continue;
            }
            let fl = (pl - xl) * inv_h;
            let fr = (pr - xl) * inv_h;
            if fr - fl <= SNAP {
                self.cells[j] = [vl.min(vr), 0.0];
            } else {
                let slope = (vr - vl) / (fr - fl);
                self.cells[j] = [vl - slope * fl, slope];
            }
        }
    }

    /// Value at `y` in the kernel's sentinel form (`>= INF_THRESHOLD` = infeasible).
    #[inline]
    pub(crate) fn eval_raw(&self, y: f64) -> f64 {
        let t = self.grid.position(y);
        self.eval_t(t)
    }

    #[inline(always)]
    pub(crate) fn eval_t(&self, t: f64) -> f64 {
        self.view().eval(t)
    }

    /// The cell table with its bounds hoisted into locals, for the kernel's inner loop.
    #[inline(always)]
    pub(crate) fn view(&self) -> LineView<'_> {
        LineView {
            cells: &self.cells,
            t_lo: self.t_lo,
            t_hi: self.t_hi,
            last: self.cells.len() - 1,
        }
    }

    /// Cost-to-go at `y` (`+inf` when infeasible or outside the grid).
    pub fn value(&self, y: f64) -> f64 {
        let v = self.eval_raw(y);
        if v < INF_THRESHOLD {
            v
        } else {
            f64::INFINITY
        }
    }

    /// `y` moved onto the feasible interval when it lies within the snapping tolerance outside it.
    pub fn snap(&self, y: f64) -> f64 {
        y.max(self.boundary.lo).min(self.boundary.hi)
    }
}

/// `1.5 * 2^52`: adding it to a float of magnitude below `2^51` rounds to an integer held in the
/// low mantissa bits, which gives the cell index without a (saturating, NaN-checked) float cast.
const MAGIC: f64 = 6_755_399_441_055_744.0;

/// Borrowed cell table of a [`CostToGo1d`].
#[derive(Clone, Copy)]
pub(crate) struct LineView<'a> {
    cells: &'a [[f64; 2]],
    t_lo: f64,
    t_hi: f64,
    last: usize,
}

impl LineView<'_> {
    /// Value at position `t` (cell units) in sentinel form; `>= INF_THRESHOLD` = infeasible.
    /// Positions within `SNAP` of a node are evaluated at the node.
    #[inline(always)]
    pub(crate) fn eval(&self, t: f64) -> f64 {
        let ok = t >= self.t_lo && t <= self.t_hi;
        // round(t + SNAP - 1/2) = floor(t + SNAP); garbage (but in range) when !ok.
        let s = (t + (SNAP - 0.5)) + MAGIC;
        let j = (s.to_bits().wrapping_sub(MAGIC.to_bits()) as usize).min(self.last);
        let f0 = t - (s - MAGIC);
        let f = if f0 < SNAP { 0.0 } else { f0 };
        let c = self.cells[j];
        let v = c[1] * f + c[0];
        if ok {
            v
        } else {
            BIG
        }
    }
}
