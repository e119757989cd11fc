//! State grids: a regular 1-D grid for the fast kernel and N-dimensional mixed grids for the generic engine.

use crate::DpError;

/// Landing within this fraction of a cell of a grid node (or of a feasibility boundary) counts as
/// landing on it. It keeps exact transitions exact in the presence of round-off (e.g. `0.1 * 10`).
pub const SNAP: f64 = 1e-9;

/// A regular grid `min, min + h, ..., max` with `n >= 2` points, `h = (max - min) / (n - 1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegularGrid {
    min: f64,
    max: f64,
    n: usize,
    h: f64,
    inv_h: f64,
}

impl RegularGrid {
    /// A regular grid of `n` points from `min` to `max` (both finite, `min < max`, `n >= 2`).
    pub fn new(min: f64, max: f64, n: usize) -> Result<Self, DpError> {
        if n == 0 {
            return Err(DpError::EmptyGrid {
                what: "regular grid with n = 0".into(),
            });
        }
        if n < 2 {
            return Err(DpError::InvalidGrid {
                what: "regular grid".into(),
                reason: "needs at least 2 points".into(),
            });
        }
        if !(min.is_finite() && max.is_finite() && min < max) {
            return Err(DpError::InvalidGrid {
                what: "regular grid".into(),
                reason: format!("needs finite min < max, got [{min}, {max}]"),
            });
        }
        let h = (max - min) / (n - 1) as f64;
        Ok(Self {
            min,
            max,
            n,
            h,
            inv_h: 1.0 / h,
        })
    }
    /// First grid point.
    pub fn min(&self) -> f64 {
        self.min
    }
    /// Last grid point.
    pub fn max(&self) -> f64 {
        self.max
    }
    /// Number of points.
    pub fn len(&self) -> usize {
        self.n
    }
    /// Always false (a grid has at least two points); present for clippy's `len_without_is_empty`.
    pub fn is_empty(&self) -> bool {
        false
    }
    /// Spacing `h`.
    pub fn step(&self) -> f64 {
        self.h
    }
    /// `1 / h`.
    pub fn inv_step(&self) -> f64 {
        self.inv_h
    }
    /// Grid point `i` (`min + i h`; exactly `max` for the last one).
    pub fn value(&self, i: usize) -> f64 {
        if i + 1 == self.n {
            self.max
        } else {
            self.min + i as f64 * self.h
        }
    }
    /// All grid points.
    pub fn values(&self) -> Vec<f64> {
        (0..self.n).map(|i| self.value(i)).collect()
    }
    /// Position of `x` in cell units, `(x - min) / h`.
    pub fn position(&self, x: f64) -> f64 {
        (x - self.min) * self.inv_h
    }
    /// Index of the grid point nearest to `x` (clamped to the grid).
    pub fn nearest(&self, x: f64) -> usize {
        let t = self.position(x).round();
        if t.is_nan() || t <= 0.0 {
            0
        } else {
            (t as usize).min(self.n - 1)
        }
    }
}

/// One dimension of an N-dimensional state grid.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Dim {
    /// A continuous coordinate on strictly increasing grid values; the cost-to-go is interpolated
    /// linearly between them and is infeasible (never extrapolated) outside `[first, last]`.
    Continuous(Vec<f64>),
    /// A discrete coordinate with values `0, 1, ..., n-1` (gear, engine on/off); it is passed to the
    /// problem as an `f64` holding the index and must land exactly on an index.
    Discrete(usize),
}

impl Dim {
    /// A continuous dimension on a regular grid of `n` points from `min` to `max`.
    pub fn regular(min: f64, max: f64, n: usize) -> Result<Self, DpError> {
        Ok(Dim::Continuous(RegularGrid::new(min, max, n)?.values()))
    }
    /// Number of grid values.
    pub fn len(&self) -> usize {
        match self {
            Dim::Continuous(v) => v.len(),
            Dim::Discrete(n) => *n,
        }
    }
    /// True when the dimension has no values (rejected by [`StateGrid::new`]).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A continuous dimension prepared for fast location of cells.
#[derive(Debug, Clone)]
pub(crate) struct ContDim {
    pub values: Vec<f64>,
    /// `Some((min, 1/h))` when the values are regular to round-off (location without search).
    pub regular: Option<(f64, f64)>,
}

impl ContDim {
    /// Cell `j` and fraction `f` in `[0, 1)` for `y` (the last node gives `j = n-1, f = 0`), or `None`
    /// outside the grid (beyond the snapping tolerance) or for NaN.
    #[inline]
    pub fn locate(&self, y: f64) -> Option<(usize, f64)> {
        let n = self.values.len();
        if n == 1 {
            return if (y - self.values[0]).abs() <= SNAP * self.values[0].abs().max(1.0) {
                Some((0, 0.0))
            } else {
                None
            };
        }
        let (j, f) = match self.regular {
            Some((min, inv_h)) => {
                let t = (y - min) * inv_h;
                if !(t >= -SNAP && t <= (n - 1) as f64 + SNAP) {
                    return None;
                }
                let j = ((t + SNAP).max(0.0) as usize).min(n - 1);
                (j, t - j as f64)
            }
            None => {
                let first = self.values[0];
                let last = self.values[n - 1];
                let tol_lo = SNAP * (self.values[1] - first);
                let tol_hi = SNAP * (last - self.values[n - 2]);
                if !(y >= first - tol_lo && y <= last + tol_hi) {
                    return None;
                }
                // Last node whose value is <= y (with snapping towards the right node).
                let mut j = self.values.partition_point(|&v| v <= y).saturating_sub(1);
                if j + 1 < n {
                    let h = self.values[j + 1] - self.values[j];
                    if y >= self.values[j + 1] - SNAP * h {
                        j += 1;
                    }
                }
                let f = if j + 1 < n {
                    (y - self.values[j]) / (self.values[j + 1] - self.values[j])
                } else {
                    0.0
                };
                (j, f)
            }
        };
        let f = if f < SNAP || j + 1 == n { 0.0 } else { f };
        Some((j, f))
    }
}

/// An N-dimensional state grid (row-major: the last dimension varies fastest in linear indices).
#[derive(Debug, Clone)]
pub struct StateGrid {
    dims: Vec<Dim>,
    pub(crate) cont: Vec<Option<ContDim>>,
    strides: Vec<usize>,
    len: usize,
}

/// Most continuous dimensions the generic engine interpolates over (2^8 corners).
pub const MAX_CONTINUOUS_DIMS: usize = 8;

impl StateGrid {
    /// A grid from its dimensions (at least one, none empty, continuous values finite and strictly increasing).
    pub fn new(dims: Vec<Dim>) -> Result<Self, DpError> {
        if dims.is_empty() {
            return Err(DpError::EmptyGrid {
                what: "state grid with no dimensions".into(),
            });
        }
        let mut cont = Vec::with_capacity(dims.len());
        let mut n_cont = 0;
        for (d, dim) in dims.iter().enumerate() {
            if dim.is_empty() {
                return Err(DpError::EmptyGrid {
                    what: format!("state dimension {d}"),
                });
            }
            match dim {
                Dim::Continuous(v) => {
                    n_cont += 1;
                    if v.iter().any(|x| !x.is_finite()) {
                        return Err(DpError::InvalidGrid {
                            what: format!("state dimension {d}"),
                            reason: "non-finite value".into(),
                        });
                    }
                    if let Some(i) = v.windows(2).position(|w| w[1] <= w[0]) {
                        return Err(DpError::InvalidGrid {
                            what: format!("state dimension {d}"),
                            reason: format!("values not strictly increasing at index {}", i + 1),
                        });
                    }
                    let regular = if v.len() >= 2 {
                        let h = (v[v.len() - 1] - v[0]) / (v.len() - 1) as f64;
                        let ok = v
                            .iter()
                            .enumerate()
                            .all(|(i, &x)| (x - (v[0] + i as f64 * h)).abs() <= 1e-12 * h.max(x.abs() * 1e-3));
                        ok.then(|| (v[0], 1.0 / h))
                    } else {
                        None
                    };
                    cont.push(Some(ContDim {
                        values: v.clone(),
                        regular,
                    }));
                }
                Dim::Discrete(_) => cont.push(None),
            }
        }
        if n_cont > MAX_CONTINUOUS_DIMS {
            return Err(DpError::Unsupported(format!(
                "{n_cont} continuous state dimensions (at most {MAX_CONTINUOUS_DIMS})"
            )));
        }
        let mut strides = vec![1usize; dims.len()];
        for d in (0..dims.len().saturating_sub(1)).rev() {
            strides[d] = strides[d + 1] * dims[d + 1].len();
        }
        let len = strides[0] * dims[0].len();
        Ok(Self {
            dims,
            cont,
            strides,
            len,
        })
    }
    /// The dimensions.
    pub fn dims(&self) -> &[Dim] {
        &self.dims
    }
    /// Number of state dimensions.
    pub fn ndim(&self) -> usize {
        self.dims.len()
    }
    /// Number of grid states (product of the dimension sizes).
    pub fn len(&self) -> usize {
        self.len
    }
    /// Always false (empty grids are rejected).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Linear index of the multi-index `idx` (row-major).
    pub fn linear(&self, idx: &[usize]) -> usize {
        idx.iter().zip(&self.strides).map(|(i, s)| i * s).sum()
    }
    /// Writes the coordinates of grid state `s` into `x` (discrete coordinates as index values).
    pub fn state(&self, s: usize, x: &mut [f64]) {
        let mut rem = s;
        for d in 0..self.dims.len() {
            let i = rem / self.strides[d];
            rem %= self.strides[d];
            x[d] = match &self.cont[d] {
                Some(c) => c.values[i],
                None => i as f64,
            };
        }
    }
    /// Linear index of the grid state nearest to `x` (clamped), used to deduplicate reachable sets.
    pub fn nearest(&self, x: &[f64]) -> usize {
        let mut s = 0;
        for d in 0..self.dims.len() {
            let n = self.dims[d].len();
            let i = match &self.cont[d] {
                Some(c) => {
                    let p = c.values.partition_point(|&v| v < x[d]);
                    if p == 0 {
                        0
                    } else if p >= n {
                        n - 1
                    } else if x[d] - c.values[p - 1] <= c.values[p] - x[d] {
                        p - 1
                    } else {
                        p
                    }
                }
                None => (x[d].round().max(0.0) as usize).min(n - 1),
            };
            s += i * self.strides[d];
        }
        s
    }

    /// Multilinear interpolation of `values` (one per grid state, `+inf` = infeasible) at `x`.
    /// Corners with zero weight are skipped, so landing on a node next to an infeasible one is exact.
    /// Returns `+inf` outside the grid, for a non-integral discrete coordinate, or for NaN.
    pub fn interpolate(&self, values: &[f64], x: &[f64]) -> f64 {
        let mut base = 0usize;
        let mut cells = [(0usize, 0.0f64); MAX_CONTINUOUS_DIMS];
        let mut nc = 0;
        for d in 0..self.dims.len() {
            match &self.cont[d] {
                Some(c) => match c.locate(x[d]) {
                    Some((j, f)) => {
                        base += j * self.strides[d];
                        cells[nc] = (if f > 0.0 { self.strides[d] } else { 0 }, f);
                        nc += 1;
                    }
                    None => return f64::INFINITY,
                },
                None => {
                    let v = x[d];
                    let r = v.round();
                    if !((v - r).abs() <= SNAP && r >= 0.0 && (r as usize) < self.dims[d].len()) {
                        return f64::INFINITY;
                    }
                    base += r as usize * self.strides[d];
                }
            }
        }
        let mut acc = 0.0;
        for mask in 0..(1usize << nc) {
            let mut w = 1.0;
            let mut idx = base;
            for (b, &(stride, f)) in cells[..nc].iter().enumerate() {
                if mask & (1 << b) != 0 {
                    if stride == 0 {
                        w = 0.0;
                        break;
                    }
                    w *= f;
                    idx += stride;
                } else {
                    w *= 1.0 - f;
                }
            }
            if w == 0.0 {
                continue;
            }
            let v = values[idx];
            if v == f64::INFINITY {
                return f64::INFINITY;
            }
            acc += w * v;
        }
        acc
    }
}
