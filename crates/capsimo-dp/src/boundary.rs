//! Root bracketing for the boundary-line method: locating, between two grid nodes, the state from
//! which the extreme control lands exactly on the next stage's boundary.

use crate::DpError;

/// Which end of the bracket is kept as the answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Side {
    /// `g(a) < 0 <= g(b)`: return a point with `g >= 0` (the lower boundary line: still feasible).
    High,
    /// `g(a) <= 0 < g(b)`: return a point with `g <= 0` (the upper boundary line).
    Low,
}

/// Illinois (modified regula falsi) on `[a, b]`, falling back to bisection where `g` is not finite.
/// Stops when the bracket is narrower than `1e-12 h` or `|g|` at the kept end is below `1e-12 h`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn bracket_root(
    mut a: f64,
    mut ga: f64,
    mut b: f64,
    mut gb: f64,
    h: f64,
    side: Side,
    stage: usize,
    g: &mut dyn FnMut(f64) -> Result<f64, DpError>,
) -> Result<f64, DpError> {
    let tol = 1e-12 * h;
    let on_a_side = |v: f64| match side {
        Side::High => v < 0.0,
        Side::Low => v <= 0.0,
    };
    // Scaled copies of ga/gb for the Illinois step; the true signs stay in ga/gb.
    let (mut sa, mut sb) = (ga, gb);
    let mut last = 0i8;
    for _ in 0..200 {
        let kept_g = match side {
            Side::High => gb,
            Side::Low => ga,
        };
        if b - a <= tol || (kept_g.is_finite() && kept_g.abs() <= tol) {
            break;
        }
        let mut c = if sa.is_finite() && sb.is_finite() && sb != sa {
            b - sb * (b - a) / (sb - sa)
        } else {
            f64::NAN
        };
        if !(c > a && c < b) {
            c = 0.5 * (a + b);
        }
        let gc = g(c)?;
        if gc.is_nan() {
            return Err(DpError::NaN {
                what: format!("boundary-line search (landing from state {c})"),
                stage,
                state: 0,
                control: 0,
            });
        }
        if on_a_side(gc) {
            a = c;
            ga = gc;
            sa = gc;
            if last == -1 {
                sb *= 0.5;
            }
            last = -1;
        } else {
            b = c;
            gb = gc;
            sb = gc;
            if last == 1 {
                sa *= 0.5;
            }
            last = 1;
        }
    }
    let _ = (ga, gb);
    Ok(match side {
        Side::High => b,
        Side::Low => a,
    })
}

/// The feasible interval of stage `k` from the extreme landings `ext(i) = (lowest, highest)` next
/// state over the feasible controls at grid node `i`, the feasible interval `nb` of stage `k + 1`,
/// `extreme(x)` (the same at an arbitrary state) and `value_at(x)` (the stage-`k` cost-to-go there).
///
/// `finite` is the first and last grid node where the stage-`k` cost-to-go is finite, when there
/// is one: the search then walks outwards from them (usually one row scan each), which stays
/// right where a state range has no admissible control at all (a single-control mode at a low
/// soc), which breaks the monotone premise of the binary search used when no node is finite.
#[allow(clippy::too_many_arguments)]
pub(crate) fn propagate(
    k: usize,
    stages: usize,
    grid: &crate::RegularGrid,
    ext: &dyn Fn(usize) -> (f64, f64),
    nb: crate::Boundary,
    finite: Option<(usize, usize)>,
    extreme: &mut dyn FnMut(f64) -> Result<(f64, f64), DpError>,
    value_at: &mut dyn FnMut(f64) -> Result<f64, DpError>,
) -> Result<crate::Boundary, DpError> {
    let n = grid.len();
    let tol = crate::grid::SNAP * grid.step();
    let infeasible = DpError::Infeasible { stage: k, stages };
    let below = |i: usize| ext(i).1 < nb.lo - tol;
    let within = |i: usize| ext(i).0 <= nb.hi + tol;
    // Lower boundary: the smallest state whose highest landing reaches nb.lo.
    // Without a finite node, the extreme landings are assumed to grow with the state (the
    // method's premise), so binary searches find the bracketing nodes with O(log n) row scans.
    let first = match finite {
        Some((f, _)) => {
            let mut i = f;
            while i > 0 && !below(i - 1) {
                i -= 1;
            }
            i
        }
        None => partition(n, below),
    };
    if first == n {
        return Err(infeasible);
    }
    let lo = if first == 0 {
        grid.min()
    } else {
        let mut g = |x: f64| -> Result<f64, DpError> { Ok(extreme(x)?.1 - nb.lo) };
        let (a, b) = (grid.value(first - 1), grid.value(first));
        bracket_root(
            a,
            ext(first - 1).1 - nb.lo,
            b,
            ext(first).1 - nb.lo,
            grid.step(),
            Side::High,
            k,
            &mut g,
        )?
    };
    // Upper boundary: the largest state whose lowest landing stays at or below nb.hi.
    let after = match finite {
        Some((_, l)) => {
            let mut i = l;
            while i + 1 < n && within(i + 1) {
                i += 1;
            }
            i + 1
        }
        None => partition(n, within),
    };
    if after == 0 {
        return Err(infeasible);
    }
    let last = after - 1;
    let hi = if last == n - 1 {
        grid.max()
    } else {
        let mut g = |x: f64| -> Result<f64, DpError> { Ok(extreme(x)?.0 - nb.hi) };
        let (a, b) = (grid.value(last), grid.value(last + 1));
        bracket_root(
            a,
            ext(last).0 - nb.hi,
            b,
            ext(last + 1).0 - nb.hi,
            grid.step(),
            Side::Low,
            k,
            &mut g,
        )?
    };
    if lo > hi + tol {
        return Err(infeasible);
    }
    let j_lo = value_at(lo)?;
    let j_hi = value_at(hi)?;
    Ok(crate::Boundary { lo, j_lo, hi, j_hi })
}

/// First index in `0..n` where `pred` is false (`pred` true on a prefix).
fn partition(n: usize, pred: impl Fn(usize) -> bool) -> usize {
    let (mut lo, mut hi) = (0, n);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if pred(mid) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}
