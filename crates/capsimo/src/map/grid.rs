//! Regular N-d grids (row-major, precomputed strides) and [`GridMap`], a grid
//! storing several outputs at every point, with allocation-free multilinear
//! interpolation in the manner of MATLAB's `interpn`.

use serde::{Deserialize, Serialize};

use super::axis::{check_name, check_unit, Axis};
use crate::{Error, Result};

/// Most axes a grid may have. Interpolation keeps its corner bookkeeping in
/// fixed-size arrays of this length, so it allocates nothing.
pub const MAX_DIMS: usize = 8;

/// Most points a grid may have (keeps index arithmetic and memory sane).
pub const MAX_POINTS: usize = 1 << 31;

/// A regular N-d grid: the tensor product of its axes, `1 ≤ N ≤ MAX_DIMS`.
///
/// Points are numbered row-major: the last axis varies fastest, and the point
/// with multi-index `idx` has number `Σ idx[d]·strides[d]`.
/// Axis names are unique.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<Axis>", into = "Vec<Axis>")]
pub struct Grid {
    axes: Vec<Axis>,
    strides: Vec<usize>,
    len: usize,
}

impl TryFrom<Vec<Axis>> for Grid {
    type Error = Error;
    fn try_from(axes: Vec<Axis>) -> Result<Self> {
        Grid::new(axes)
    }
}

impl From<Grid> for Vec<Axis> {
    fn from(g: Grid) -> Self {
        g.axes
    }
}

/// One point of a grid as yielded by [`Grid::points`]: its number and multi-index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridPoint {
    /// Row-major point number, `0..grid.len()`.
    pub index: usize,
    multi: [usize; MAX_DIMS],
    ndim: usize,
}

impl GridPoint {
    /// The multi-index (one breakpoint index per axis).
    pub fn multi(&self) -> &[usize] {
        &self.multi[..self.ndim]
    }
}

/// Iterator over all points of a grid in row-major order; allocation-free.
#[derive(Debug, Clone)]
pub struct GridPoints<'a> {
    grid: &'a Grid,
    next: Option<GridPoint>,
}

impl Iterator for GridPoints<'_> {
    type Item = GridPoint;
    fn next(&mut self) -> Option<GridPoint> {
        let cur = self.next?;
        let mut nxt = cur;
        nxt.index += 1;
        if nxt.index >= self.grid.len {
            self.next = None;
        } else {
            // Odometer increment, last axis fastest.
            for d in (0..cur.ndim).rev() {
                nxt.multi[d] += 1;
                if nxt.multi[d] < self.grid.axes[d].len() {
                    break;
                }
                nxt.multi[d] = 0;
            }
            self.next = Some(nxt);
        }
        Some(cur)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.next.map_or(0, |p| self.grid.len - p.index);
        (n, Some(n))
    }
}

impl ExactSizeIterator for GridPoints<'_> {}

impl Grid {
    /// A grid over `axes` (1 to [`MAX_DIMS`] axes with unique names, at most [`MAX_POINTS`] points).
    pub fn new(axes: Vec<Axis>) -> Result<Self> {
        if axes.is_empty() || axes.len() > MAX_DIMS {
            return Err(Error::config(
                "map",
                "axes",
                format!("a grid needs 1 to {MAX_DIMS} axes, got {}", axes.len()),
            ));
        }
        for (i, a) in axes.iter().enumerate() {
            if axes[..i].iter().any(|b| b.name() == a.name()) {
                return Err(Error::config(
                    "map",
                    "axes",
                    format!("axis name '{}' appears twice", a.name()),
                ));
            }
        }
        let mut strides = vec![0usize; axes.len()];
        let mut len: usize = 1;
        for d in (0..axes.len()).rev() {
            strides[d] = len;
            len = len
                .checked_mul(axes[d].len())
                .filter(|&n| n <= MAX_POINTS)
                .ok_or_else(|| Error::config("map", "axes", format!("grid has more than {MAX_POINTS} points")))?;
        }
        Ok(Grid { axes, strides, len })
    }

    /// The axes, in storage order.
    pub fn axes(&self) -> &[Axis] {
        &self.axes
    }

    /// Position of the axis called `name`.
    pub fn axis_index(&self, name: &str) -> Option<usize> {
        self.axes.iter().position(|a| a.name() == name)
    }

    /// Number of axes.
    pub fn ndim(&self) -> usize {
        self.axes.len()
    }

    /// Number of grid points (product of the axis lengths).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false (every axis has at least one breakpoint).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Number of breakpoints per axis.
    pub fn shape(&self) -> Vec<usize> {
        self.axes.iter().map(Axis::len).collect()
    }

    /// Row-major strides: `strides()[d]` is the point-number step of axis `d`.
    pub fn strides(&self) -> &[usize] {
        &self.strides
    }

    /// Point number of a multi-index. The caller guarantees `idx.len() == ndim()`
    /// and each index in range (checked in debug builds); use
    /// [`Grid::try_index_of`] for untrusted input.
    #[inline]
    pub fn index_of(&self, idx: &[usize]) -> usize {
        debug_assert!(self.try_index_of(idx).is_some(), "multi-index {idx:?} out of range");
        idx.iter().zip(&self.strides).map(|(i, s)| i * s).sum()
    }

    /// Point number of a multi-index, or `None` if it has the wrong length or an index is out of range.
    pub fn try_index_of(&self, idx: &[usize]) -> Option<usize> {
        if idx.len() != self.axes.len() || idx.iter().zip(&self.axes).any(|(&i, a)| i >= a.len()) {
            return None;
        }
        Some(idx.iter().zip(&self.strides).map(|(i, s)| i * s).sum())
    }

    /// Writes the multi-index of point `point` into `out[..ndim()]`.
    /// Returns false (and writes nothing) if `point` is out of range or `out` is too short.
    pub fn multi_index(&self, point: usize, out: &mut [usize]) -> bool {
        if point >= self.len || out.len() < self.axes.len() {
            return false;
        }
        let mut rest = point;
        for (d, s) in self.strides.iter().enumerate() {
            out[d] = rest / s;
            rest %= s;
        }
        true
    }

    /// Writes the coordinates of point `point` into `out[..ndim()]`.
    /// Returns false (and writes nothing) if `point` is out of range or `out` is too short.
    pub fn coords(&self, point: usize, out: &mut [f64]) -> bool {
        if point >= self.len || out.len() < self.axes.len() {
            return false;
        }
        let mut rest = point;
        for (d, s) in self.strides.iter().enumerate() {
            out[d] = self.axes[d].values()[rest / s];
            rest %= s;
        }
        true
    }

    /// All points in row-major order (point number and multi-index), allocation-free.
    pub fn points(&self) -> GridPoints<'_> {
        GridPoints {
            grid: self,
            next: Some(GridPoint {
                index: 0,
                multi: [0; MAX_DIMS],
                ndim: self.axes.len(),
            }),
        }
    }

    /// Interpolation stencil of `x`: `None` if `x` has the wrong length or lies
    /// outside (continuous axes: outside `[min, max]` unless `clamped`; discrete
    /// axes: no matching breakpoint).
    #[inline]
    pub(crate) fn stencil(&self, x: &[f64], clamped: bool) -> Option<Stencil> {
        if x.len() != self.axes.len() {
            return None;
        }
        let mut s = Stencil {
            base: 0,
            strides: [0; MAX_DIMS],
            t: [0.0; MAX_DIMS],
            n_active: 0,
        };
        for (d, (a, &xd)) in self.axes.iter().zip(x).enumerate() {
            let (i, t) = if clamped { a.locate_clamped(xd)? } else { a.locate(xd)? };
            s.base += i * self.strides[d];
            if t > 0.0 {
                s.strides[s.n_active] = self.strides[d];
                s.t[s.n_active] = t;
                s.n_active += 1;
            }
        }
        Some(s)
    }
}

/// The corners a query depends on: the base point plus, for each axis on which
/// the query lies strictly between breakpoints, the choice lower/upper.
/// Axes on which the query sits on a breakpoint contribute no corner, so a NaN
/// neighbour with weight zero is never touched.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Stencil {
    base: usize,
    strides: [usize; MAX_DIMS],
    t: [f64; MAX_DIMS],
    n_active: usize,
}

impl Stencil {
    /// Number of corners, `2^active`.
    #[inline]
    pub(crate) fn n_corners(&self) -> usize {
        1 << self.n_active
    }

    /// Point number and weight (> 0) of corner `c`.
    #[inline]
    pub(crate) fn corner(&self, c: usize) -> (usize, f64) {
        let mut p = self.base;
        let mut w = 1.0;
        for k in 0..self.n_active {
            if c & (1 << k) != 0 {
                p += self.strides[k];
                w *= self.t[k];
            } else {
                w *= 1.0 - self.t[k];
            }
        }
        (p, w)
    }
}

/// Name and unit of one output of a [`GridMap`], e.g. `mdot_f` in `kg/s`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputInfo {
    /// Output name (same rules as axis names; unique within a map).
    pub name: String,
    /// Unit of the values.
    pub unit: String,
}

impl OutputInfo {
    /// Convenience constructor.
    pub fn new(name: impl Into<String>, unit: impl Into<String>) -> Self {
        OutputInfo {
            name: name.into(),
            unit: unit.into(),
        }
    }
}

/// A lookup table: several outputs stored at every point of a regular grid.
///
/// Storage is point-major: value of output `k` at point `p` is
/// `data()[p * n_outputs() + k]`, so all outputs of one point are adjacent and
/// [`GridMap::interp_into`] reads each corner once.
///
/// **NaN marks a point outside the operating region** (never 0, which is a
/// valid value, e.g. zero fuel flow). Infinite values are rejected.
///
/// **Interpolation rule** ([`GridMap::interp`]): multilinear over the
/// continuous axes, exact match on discrete axes. The result is `None` if the
/// query is out of range on a continuous axis, matches no breakpoint on a
/// discrete axis, or if any corner with non-zero weight is NaN. Corners of zero
/// weight are not needed: a query exactly on a breakpoint at the edge of the
/// region is defined even if the next breakpoint is outside it.
/// The `_clamped` variants clamp continuous coordinates to the axis range first.
///
/// ```
/// use capsimo::map::{names, Axis, Grid, GridMap, OutputInfo};
/// let grid = Grid::new(vec![
///     Axis::discrete(names::GEAR, "-", vec![1.0, 2.0])?,
///     Axis::regular(names::SPEED, "m/s", 0.0, 1.0, 3)?,
///     Axis::regular(names::FORCE, "N", 0.0, 50.0, 3)?,
/// ])?;
/// let mut f_ice = GridMap::new(grid, vec![OutputInfo::new(names::MDOT_F, "kg/s")])?;
/// let mut x = [0.0; 3];
/// for p in 0..f_ice.grid().len() {
///     f_ice.grid().coords(p, &mut x);
///     if x[2] < 100.0 {
///         f_ice.set_at(p, 0, 1e-4 + 1e-6 * x[1] * x[2])?; // 100 N is outside the region
///     }
/// }
/// let v = f_ice.interp(0, &[2.0, 1.5, 25.0]).unwrap();
/// assert!((v - (1e-4 + 1e-6 * 1.5 * 25.0)).abs() < 1e-15);
/// assert_eq!(f_ice.interp(0, &[2.0, 1.5, 75.0]), None); // needs the NaN at 100 N
/// assert_eq!(f_ice.interp(0, &[1.5, 1.0, 25.0]), None); // gear is never interpolated
/// # Ok::<(), capsimo::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct GridMap {
    grid: Grid,
    outputs: Vec<OutputInfo>,
    data: Vec<f64>,
}

impl GridMap {
    /// A map with every value NaN (all points outside the region until set).
    pub fn new(grid: Grid, outputs: Vec<OutputInfo>) -> Result<Self> {
        check_outputs(&outputs)?;
        let n = grid.len() * outputs.len();
        Ok(GridMap {
            grid,
            outputs,
            data: vec![f64::NAN; n],
        })
    }

    /// A map from point-major data (`data[p * outputs.len() + k]`).
    pub fn from_data(grid: Grid, outputs: Vec<OutputInfo>, data: Vec<f64>) -> Result<Self> {
        check_outputs(&outputs)?;
        if data.len() != grid.len() * outputs.len() {
            return Err(Error::config(
                "map",
                "data",
                format!(
                    "expected {} values ({} points × {} outputs), got {}",
                    grid.len() * outputs.len(),
                    grid.len(),
                    outputs.len(),
                    data.len()
                ),
            ));
        }
        if let Some(i) = data.iter().position(|v| v.is_infinite()) {
            let name = &outputs[i % outputs.len()].name;
            return Err(Error::config(
                "map",
                format!("output '{name}'"),
                format!("value at grid point {} is infinite", i / outputs.len()),
            ));
        }
        Ok(GridMap { grid, outputs, data })
    }

    /// A map from one row-major array per output (each of `grid.len()` values).
    pub fn from_output_arrays(grid: Grid, outputs: Vec<OutputInfo>, arrays: &[Vec<f64>]) -> Result<Self> {
        check_outputs(&outputs)?;
        if arrays.len() != outputs.len() {
            return Err(Error::config(
                "map",
                "data",
                format!("{} outputs but {} arrays", outputs.len(), arrays.len()),
            ));
        }
        let n_out = outputs.len();
        let mut data = vec![f64::NAN; grid.len() * n_out];
        for (k, a) in arrays.iter().enumerate() {
            if a.len() != grid.len() {
                return Err(Error::config(
                    "map",
                    format!("output '{}'", outputs[k].name),
                    format!("expected {} values (one per grid point), got {}", grid.len(), a.len()),
                ));
            }
            for (p, &v) in a.iter().enumerate() {
                data[p * n_out + k] = v;
            }
        }
        GridMap::from_data(grid, outputs, data)
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The axes (shorthand for `grid().axes()`).
    pub fn axes(&self) -> &[Axis] {
        self.grid.axes()
    }

    /// The outputs, in storage order.
    pub fn outputs(&self) -> &[OutputInfo] {
        &self.outputs
    }

    /// Number of outputs.
    pub fn n_outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Position of the output called `name`.
    pub fn output_index(&self, name: &str) -> Option<usize> {
        self.outputs.iter().position(|o| o.name == name)
    }

    /// All values, point-major (see the type's docs).
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// The row-major array of one output (allocates; for writers, not hot loops).
    pub fn output_array(&self, output: usize) -> Vec<f64> {
        let n = self.outputs.len();
        if output >= n {
            return Vec::new();
        }
        self.data.iter().skip(output).step_by(n).copied().collect()
    }

    /// All output values at point `point` (NaN where outside the region).
    pub fn point_values(&self, point: usize) -> Option<&[f64]> {
        let n = self.outputs.len();
        self.data.get(point * n..(point + 1) * n)
    }

    /// Value of `output` at point number `point`; `None` if either is out of range.
    #[inline]
    pub fn get_at(&self, point: usize, output: usize) -> Option<f64> {
        if output >= self.outputs.len() {
            return None;
        }
        self.data.get(point * self.outputs.len() + output).copied()
    }

    /// Value of `output` at multi-index `idx`; `None` if out of range.
    pub fn get(&self, output: usize, idx: &[usize]) -> Option<f64> {
        self.get_at(self.grid.try_index_of(idx)?, output)
    }

    /// Sets `output` at point number `point` (NaN = outside the region).
    pub fn set_at(&mut self, point: usize, output: usize, value: f64) -> Result<()> {
        if value.is_infinite() {
            return Err(Error::config(
                "map",
                self.output_field(output),
                format!("value at grid point {point} is infinite"),
            ));
        }
        let n = self.outputs.len();
        if output >= n || point >= self.grid.len() {
            return Err(Error::config(
                "map",
                self.output_field(output),
                format!("grid point {point} / output {output} out of range"),
            ));
        }
        self.data[point * n + output] = value;
        Ok(())
    }

    /// Sets `output` at multi-index `idx`.
    pub fn set(&mut self, output: usize, idx: &[usize], value: f64) -> Result<()> {
        let point = self.grid.try_index_of(idx).ok_or_else(|| {
            Error::config(
                "map",
                self.output_field(output),
                format!("multi-index {idx:?} out of range"),
            )
        })?;
        self.set_at(point, output, value)
    }

    /// Sets every output at point `point` (`values.len() == n_outputs()`).
    pub fn set_point(&mut self, point: usize, values: &[f64]) -> Result<()> {
        if values.len() != self.outputs.len() {
            return Err(Error::config(
                "map",
                "data",
                format!("{} values for {} outputs", values.len(), self.outputs.len()),
            ));
        }
        for (k, &v) in values.iter().enumerate() {
            self.set_at(point, k, v)?;
        }
        Ok(())
    }

    /// Number of points where `output` is defined (not NaN).
    pub fn count_defined(&self, output: usize) -> usize {
        (0..self.grid.len())
            .filter(|&p| self.get_at(p, output).is_some_and(|v| !v.is_nan()))
            .count()
    }

    fn output_field(&self, output: usize) -> String {
        match self.outputs.get(output) {
            Some(o) => format!("output '{}'", o.name),
            None => format!("output #{output}"),
        }
    }

    /// Interpolated value of `output` at `x` (one coordinate per axis, in the
    /// axes' units). See the type's docs for when the answer is `None`.
    #[inline]
    pub fn interp(&self, output: usize, x: &[f64]) -> Option<f64> {
        self.interp_with(output, x, false)
    }

    /// Like [`GridMap::interp`], with continuous coordinates clamped to the axis ranges.
    #[inline]
    pub fn interp_clamped(&self, output: usize, x: &[f64]) -> Option<f64> {
        self.interp_with(output, x, true)
    }

    #[inline]
    fn interp_with(&self, output: usize, x: &[f64], clamped: bool) -> Option<f64> {
        let n = self.outputs.len();
        if output >= n {
            return None;
        }
        let s = self.grid.stencil(x, clamped)?;
        let mut acc = 0.0;
        for c in 0..s.n_corners() {
            let (p, w) = s.corner(c);
            let v = self.data[p * n + output];
            if v.is_nan() {
                return None;
            }
            acc += w * v;
        }
        Some(acc)
    }

    /// Interpolates every output at `x` into `out[..n_outputs()]`, visiting
    /// each corner once. Returns false (and fills `out` with NaN) if `x` is out
    /// of range or `out` is too short; otherwise `out[k]` is the value of
    /// [`GridMap::interp`]`(k, x)`, with NaN standing for `None`.
    #[inline]
    pub fn interp_into(&self, x: &[f64], out: &mut [f64]) -> bool {
        self.interp_into_with(x, out, false)
    }

    /// Like [`GridMap::interp_into`], with continuous coordinates clamped to the axis ranges.
    #[inline]
    pub fn interp_into_clamped(&self, x: &[f64], out: &mut [f64]) -> bool {
        self.interp_into_with(x, out, true)
    }

    #[inline]
    fn interp_into_with(&self, x: &[f64], out: &mut [f64], clamped: bool) -> bool {
        let n = self.outputs.len();
        let Some(out) = out.get_mut(..n) else {
            out.fill(f64::NAN);
            return false;
        };
        let Some(s) = self.grid.stencil(x, clamped) else {
            out.fill(f64::NAN);
            return false;
        };
        out.fill(0.0);
        for c in 0..s.n_corners() {
            let (p, w) = s.corner(c);
            // A NaN corner makes the sum NaN, which is exactly the "None" rule.
            for (o, &v) in out.iter_mut().zip(&self.data[p * n..(p + 1) * n]) {
                *o += w * v;
            }
        }
        true
    }
}

fn check_outputs(outputs: &[OutputInfo]) -> Result<()> {
    if outputs.is_empty() {
        return Err(Error::config("map", "outputs", "a map needs at least one output"));
    }
    for (i, o) in outputs.iter().enumerate() {
        check_name("output.name", &o.name)?;
        check_unit(&format!("output '{}'.unit", o.name), &o.unit)?;
        if outputs[..i].iter().any(|p| p.name == o.name) {
            return Err(Error::config(
                "map",
                "outputs",
                format!("output name '{}' appears twice", o.name),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn grid3() -> Grid {
        Grid::new(vec![
            Axis::discrete("gear", "-", vec![1.0, 2.0, 3.0]).unwrap(),
            Axis::new("v_w", "m/s", vec![0.0, 1.0, 2.5, 4.0], false).unwrap(),
            Axis::regular("f_w", "N", -100.0, 50.0, 5).unwrap(),
        ])
        .unwrap()
    }

    /// Multilinear in (v, F) for each gear, with a gear-dependent offset that is
    /// not linear in gear (so interpolating across gears would be caught).
    fn f(g: f64, v: f64, fw: f64) -> f64 {
        g * g + 0.5 * v - 0.01 * fw + 0.003 * v * fw + 7.0
    }

    fn filled(grid: Grid) -> GridMap {
        let mut m = GridMap::new(grid, vec![OutputInfo::new("a", "kg/s"), OutputInfo::new("b", "1/s")]).unwrap();
        let mut x = [0.0; 3];
        for p in 0..m.grid().len() {
            m.grid().coords(p, &mut x);
            m.set_at(p, 0, f(x[0], x[1], x[2])).unwrap();
            m.set_at(p, 1, -2.0 * f(x[0], x[1], x[2])).unwrap();
        }
        m
    }

    #[test]
    fn strides_and_indices() {
        let g = grid3();
        assert_eq!(g.len(), 60);
        assert_eq!(g.strides(), &[20, 5, 1]);
        assert_eq!(g.index_of(&[2, 1, 3]), 48);
        assert_eq!(g.try_index_of(&[3, 0, 0]), None);
        assert_eq!(g.try_index_of(&[0, 0]), None);
        let mut idx = [0usize; 3];
        assert!(g.multi_index(48, &mut idx));
        assert_eq!(idx, [2, 1, 3]);
        assert!(!g.multi_index(60, &mut idx));
        let mut x = [0.0; 3];
        assert!(g.coords(48, &mut x));
        assert_eq!(x, [3.0, 1.0, 50.0]);
        let pts: Vec<_> = g.points().collect();
        assert_eq!(pts.len(), 60);
        for (i, p) in pts.iter().enumerate() {
            assert_eq!(p.index, i);
            assert_eq!(g.index_of(p.multi()), i);
        }
        assert_eq!(g.points().len(), 60);
    }

    #[test]
    fn grid_rejects_duplicates_and_too_many_axes() {
        let a = Axis::regular("x", "-", 0.0, 1.0, 2).unwrap();
        assert!(Grid::new(vec![a.clone(), a.clone()]).is_err());
        assert!(Grid::new(vec![]).is_err());
        let many: Vec<_> = (0..9)
            .map(|i| Axis::regular(format!("x{i}"), "-", 0.0, 1.0, 2).unwrap())
            .collect();
        assert!(Grid::new(many).is_err());
    }

    #[test]
    fn multilinear_function_is_reproduced_exactly() {
        let m = filled(grid3());
        let mut out = [0.0; 2];
        for &g in &[1.0, 2.0, 3.0] {
            for i in 0..=40 {
                let v = 4.0 * i as f64 / 40.0;
                for j in 0..=23 {
                    let fw = -100.0 + 200.0 * j as f64 / 23.0;
                    let want = f(g, v, fw);
                    assert_relative_eq!(m.interp(0, &[g, v, fw]).unwrap(), want, max_relative = 1e-13);
                    assert!(m.interp_into(&[g, v, fw], &mut out));
                    assert_relative_eq!(out[0], want, max_relative = 1e-13);
                    assert_relative_eq!(out[1], -2.0 * want, max_relative = 1e-13);
                }
            }
        }
        // On grid points the stored value is returned bit-exactly.
        assert_eq!(m.interp(0, &[2.0, 2.5, 50.0]), Some(f(2.0, 2.5, 50.0)));
    }

    #[test]
    fn discrete_axis_is_not_interpolated() {
        let m = filled(grid3());
        assert_eq!(m.interp(0, &[1.5, 1.0, 0.0]), None);
        assert_eq!(m.interp_clamped(0, &[1.5, 1.0, 0.0]), None);
        assert_eq!(m.interp(0, &[4.0, 1.0, 0.0]), None);
        assert_eq!(m.interp_clamped(0, &[0.0, 1.0, 0.0]), None);
    }

    #[test]
    fn out_of_range_and_clamping() {
        let m = filled(grid3());
        assert_eq!(m.interp(0, &[1.0, 4.1, 0.0]), None);
        assert_eq!(m.interp(0, &[1.0, 1.0, -100.5]), None);
        assert_eq!(m.interp(0, &[1.0, 1.0]), None);
        assert_eq!(m.interp(2, &[1.0, 1.0, 0.0]), None);
        assert_eq!(m.interp(0, &[1.0, f64::NAN, 0.0]), None);
        assert_eq!(m.interp_clamped(0, &[1.0, 9.0, -1e6]), Some(f(1.0, 4.0, -100.0)));
        let mut out = [0.0; 2];
        assert!(!m.interp_into(&[1.0, 9.0, 0.0], &mut out));
        assert!(out.iter().all(|v| v.is_nan()));
        assert!(m.interp_into_clamped(&[1.0, 9.0, 0.0], &mut out));
        assert_eq!(out[0], f(1.0, 4.0, 0.0));
        let mut short = [0.0; 1];
        assert!(!m.interp_into(&[1.0, 1.0, 0.0], &mut short));
    }

    #[test]
    fn nan_corners_make_the_answer_none_only_when_needed() {
        let mut m = filled(grid3());
        // Gear 1, v index 1 (1 m/s), F index 4 (100 N) is outside the region.
        m.set(0, &[0, 1, 4], f64::NAN).unwrap();
        // Needed corner with weight > 0 -> None.
        assert_eq!(m.interp(0, &[1.0, 1.0, 75.0]), None);
        assert_eq!(m.interp(0, &[1.0, 0.5, 75.0]), None);
        assert_eq!(m.interp(0, &[1.0, 1.7, 99.0]), None);
        // The NaN point itself.
        assert_eq!(m.interp(0, &[1.0, 1.0, 100.0]), None);
        // On the edge breakpoint the NaN neighbour has weight 0 -> defined.
        assert_eq!(m.interp(0, &[1.0, 1.0, 50.0]), Some(f(1.0, 1.0, 50.0)));
        // Away from the NaN (other gear, other cell) -> defined.
        assert!(m.interp(0, &[2.0, 1.0, 75.0]).is_some());
        assert!(m.interp(0, &[1.0, 3.0, 75.0]).is_some());
        // Output b untouched: interp_into gives NaN only for a.
        let mut out = [0.0; 2];
        assert!(m.interp_into(&[1.0, 1.0, 75.0], &mut out));
        assert!(out[0].is_nan());
        assert_relative_eq!(out[1], -2.0 * f(1.0, 1.0, 75.0), max_relative = 1e-13);
        assert_eq!(m.count_defined(0), 59);
        assert_eq!(m.count_defined(1), 60);
    }

    #[test]
    fn construction_checks() {
        let g = grid3();
        assert!(GridMap::new(g.clone(), vec![]).is_err());
        assert!(GridMap::new(g.clone(), vec![OutputInfo::new("a", "-"), OutputInfo::new("a", "-")]).is_err());
        assert!(GridMap::from_data(g.clone(), vec![OutputInfo::new("a", "-")], vec![0.0; 59]).is_err());
        let mut d = vec![0.0; 60];
        d[7] = f64::INFINITY;
        let e = GridMap::from_data(g.clone(), vec![OutputInfo::new("a", "-")], d)
            .unwrap_err()
            .to_string();
        assert!(e.contains("'a'") && e.contains("grid point 7"), "{e}");
        let mut m = GridMap::new(g.clone(), vec![OutputInfo::new("a", "-")]).unwrap();
        assert!(m.set(0, &[0, 0, 0], f64::NEG_INFINITY).is_err());
        assert!(m.set(0, &[0, 0, 5], 1.0).is_err());
        assert!(m.set(1, &[0, 0, 0], 1.0).is_err());
        assert!(m.get(0, &[0, 0, 0]).unwrap().is_nan());
        let arrays = vec![(0..60).map(f64::from).collect::<Vec<_>>()];
        let m = GridMap::from_output_arrays(g, vec![OutputInfo::new("a", "-")], &arrays).unwrap();
        assert_eq!(m.get(0, &[2, 1, 3]), Some(48.0));
        assert_eq!(m.output_array(0), arrays[0]);
    }

    #[test]
    fn four_d_with_soc_axis() {
        let g = Grid::new(vec![
            Axis::discrete("gear", "-", vec![1.0, 2.0]).unwrap(),
            Axis::regular("v_w", "m/s", 0.0, 2.0, 4).unwrap(),
            Axis::regular("f_w", "N", -200.0, 100.0, 5).unwrap(),
            Axis::regular("soc", "-", 0.3, 0.1, 5).unwrap(),
        ])
        .unwrap();
        let h = |x: &[f64]| x[0] * 3.0 + x[1] * x[2] * 1e-3 - x[3] * x[2] * 1e-2 + x[1] * x[2] * x[3] * 1e-4 + 1.0;
        let mut m = GridMap::new(g, vec![OutputInfo::new("dsoc_dt", "1/s")]).unwrap();
        let mut x = [0.0; 4];
        for p in 0..m.grid().len() {
            m.grid().coords(p, &mut x);
            m.set_at(p, 0, h(&x)).unwrap();
        }
        for q in [
            [1.0, 0.3, -150.0, 0.33],
            [2.0, 5.9, 199.0, 0.69],
            [2.0, 6.0, 200.0, 0.7],
        ] {
            assert_relative_eq!(m.interp(0, &q).unwrap(), h(&q), max_relative = 1e-12);
        }
    }
}
