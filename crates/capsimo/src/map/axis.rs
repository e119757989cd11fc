//! One axis of a regular grid: a named, unit-carrying, strictly increasing set
//! of breakpoints, continuous (interpolated) or discrete (matched exactly).

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Relative tolerance with which a query value matches a breakpoint of a
/// discrete axis (or of a continuous axis with a single breakpoint). It only
/// absorbs round-off such as `2.0000000000000004` for gear 2; a query that is
/// further away from every breakpoint does not match.
pub const DISCRETE_MATCH_RTOL: f64 = 1e-9;

/// One axis of a [`super::Grid`].
///
/// Invariants (checked by every constructor and on deserialization):
/// * `values` is non-empty, finite and strictly increasing;
/// * `name` is non-empty, has no leading/trailing whitespace and no control
///   characters (so that every file format can carry it).
///
/// A *continuous* axis is interpolated linearly between breakpoints; queries
/// outside `[min, max]` are out of range. A *discrete* axis (gear, on/off
/// state) is never interpolated: a query must match a breakpoint (within
/// [`DISCRETE_MATCH_RTOL`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "AxisRepr", into = "AxisRepr")]
pub struct Axis {
    name: String,
    unit: String,
    values: Vec<f64>,
    discrete: bool,
    /// `(first value, 1/step)` when the breakpoints are (nearly) uniform: a
    /// first guess of the cell by arithmetic, corrected against `values`, so
    /// it only changes speed, never the answer.
    uniform: Option<(f64, f64)>,
}

/// Serialized form of an [`Axis`]; conversion validates.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisRepr {
    name: String,
    unit: String,
    values: Vec<f64>,
    #[serde(default)]
    discrete: bool,
}

impl TryFrom<AxisRepr> for Axis {
    type Error = Error;
    fn try_from(r: AxisRepr) -> Result<Self> {
        Axis::new(r.name, r.unit, r.values, r.discrete)
    }
}

impl From<Axis> for AxisRepr {
    fn from(a: Axis) -> Self {
        AxisRepr {
            name: a.name,
            unit: a.unit,
            values: a.values,
            discrete: a.discrete,
        }
    }
}

/// Checks that a name can be carried by every map format.
pub(crate) fn check_name(what: &str, name: &str) -> Result<()> {
    if name.is_empty() {
        return Err(Error::config("map", what, "name is empty"));
    }
    if name.trim() != name {
        return Err(Error::config(
            "map",
            what,
            format!("name '{name}' has leading or trailing whitespace"),
        ));
    }
    if name.chars().any(char::is_control) {
        return Err(Error::config(
            "map",
            what,
            format!("name {name:?} contains control characters"),
        ));
    }
    Ok(())
}

/// Checks that a unit can be carried by every map format.
pub(crate) fn check_unit(what: &str, unit: &str) -> Result<()> {
    if unit.trim() != unit || unit.chars().any(char::is_control) {
        return Err(Error::config(
            "map",
            what,
            format!("unit {unit:?} has surrounding whitespace or control characters"),
        ));
    }
    Ok(())
}

/// `(v0, 1/step)` if `values` are uniformly spaced to within round-off.
fn uniform_hint(values: &[f64]) -> Option<(f64, f64)> {
    let n = values.len();
    if n < 3 {
        return None;
    }
    let v0 = values[0];
    let step = (values[n - 1] - v0) / (n - 1) as f64;
    let tol = 1e-9 * step;
    let uniform = values
        .iter()
        .enumerate()
        .all(|(i, &v)| (v - (v0 + i as f64 * step)).abs() <= tol);
    if uniform && step > 0.0 {
        Some((v0, 1.0 / step))
    } else {
        None
    }
}

impl Axis {
    /// An axis with the given breakpoints (see the type's invariants).
    pub fn new(name: impl Into<String>, unit: impl Into<String>, values: Vec<f64>, discrete: bool) -> Result<Self> {
        let name = name.into();
        let unit = unit.into();
        check_name("axis.name", &name)?;
        check_unit(&format!("axis '{name}'.unit"), &unit)?;
        let field = format!("axis '{name}'.values");
        if values.is_empty() {
            return Err(Error::config("map", field, "an axis needs at least one value"));
        }
        for (i, v) in values.iter().enumerate() {
            if !v.is_finite() {
                return Err(Error::config("map", field, format!("value #{i} is not finite ({v})")));
            }
        }
        for (i, w) in values.windows(2).enumerate() {
            if w[1] <= w[0] {
                return Err(Error::config(
                    "map",
                    field,
                    format!(
                        "values must be strictly increasing, but #{} = {} follows #{} = {}",
                        i + 1,
                        w[1],
                        i,
                        w[0]
                    ),
                ));
            }
        }
        let uniform = uniform_hint(&values);
        Ok(Axis {
            name,
            unit,
            values,
            discrete,
            uniform,
        })
    }

    /// A continuous axis `start, start + step, …, start + (n−1)·step`.
    /// Breakpoints are computed as `start + i·step` (no accumulated round-off).
    pub fn regular(name: impl Into<String>, unit: impl Into<String>, start: f64, step: f64, n: usize) -> Result<Self> {
        let name = name.into();
        if step.is_nan() || step <= 0.0 || step.is_infinite() {
            return Err(Error::config(
                "map",
                format!("axis '{name}'.step"),
                format!("step must be > 0, got {step}"),
            ));
        }
        let values = (0..n).map(|i| start + i as f64 * step).collect();
        Axis::new(name, unit, values, false)
    }

    /// A discrete axis (e.g. gear 1..=5): queries must match a breakpoint.
    pub fn discrete(name: impl Into<String>, unit: impl Into<String>, values: Vec<f64>) -> Result<Self> {
        Axis::new(name, unit, values, true)
    }

    /// Axis name, e.g. `v_w`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Unit of the axis values, e.g. `m/s` (`-` for dimensionless by convention).
    pub fn unit(&self) -> &str {
        &self.unit
    }

    /// The breakpoints (strictly increasing).
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Whether the axis is discrete (matched exactly, never interpolated).
    pub fn is_discrete(&self) -> bool {
        self.discrete
    }

    /// Number of breakpoints (≥ 1).
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// Always false: an axis has at least one breakpoint. Present for clippy's `len_without_is_empty`.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Smallest breakpoint.
    pub fn min(&self) -> f64 {
        self.values.first().copied().unwrap_or(f64::NAN)
    }

    /// Largest breakpoint.
    pub fn max(&self) -> f64 {
        self.values.last().copied().unwrap_or(f64::NAN)
    }

    /// Index of the breakpoint that `x` matches within [`DISCRETE_MATCH_RTOL`], if any.
    pub fn position(&self, x: f64) -> Option<usize> {
        if !x.is_finite() {
            return None;
        }
        // First breakpoint ≥ x − tol, then check it is within tol.
        let tol = DISCRETE_MATCH_RTOL * x.abs().max(1.0);
        let i = self.values.partition_point(|&v| v < x - tol);
        match self.values.get(i) {
            Some(&v) if (v - x).abs() <= tol => Some(i),
            _ => None,
        }
    }

    /// Locates `x` for interpolation: `Some((i, t))` with `x = (1−t)·v[i] + t·v[i+1]`,
    /// `0 ≤ t < 1`; `t == 0` exactly when `x` is a breakpoint (then `i` may be the
    /// last index). Discrete axes and single-breakpoint axes return `(position, 0)`
    /// or `None`; continuous axes return `None` outside `[min, max]` (or for NaN).
    #[inline]
    pub fn locate(&self, x: f64) -> Option<(usize, f64)> {
        let v = &self.values;
        if self.discrete || v.len() == 1 {
            return self.position(x).map(|i| (i, 0.0));
        }
        let n = v.len();
        if x.is_nan() || x < v[0] || x > v[n - 1] {
            return None;
        }
        // The cell's lower index: number of breakpoints ≤ x, minus one.
        let i = match self.uniform {
            Some((v0, inv_step)) => {
                // Guess by arithmetic, then correct against the breakpoints.
                let mut i = (((x - v0) * inv_step) as usize).min(n - 1);
                while i > 0 && v[i] > x {
                    i -= 1;
                }
                while i + 1 < n && v[i + 1] <= x {
                    i += 1;
                }
                i
            }
            None => v.partition_point(|&b| b <= x) - 1,
        };
        if i == n - 1 || v[i] == x {
            return Some((i, 0.0));
        }
        let t = (x - v[i]) / (v[i + 1] - v[i]);
        // Round-off could push t to 1.0 for x just below v[i+1]; keep t < 1.
        if t >= 1.0 {
            Some((i + 1, 0.0))
        } else {
            Some((i, t))
        }
    }

    /// Like [`Axis::locate`], but a continuous axis clamps `x` to `[min, max]`
    /// first. Discrete axes still need a match; NaN is never located.
    #[inline]
    pub fn locate_clamped(&self, x: f64) -> Option<(usize, f64)> {
        if self.discrete || x.is_nan() {
            return self.locate(x);
        }
        self.locate(x.clamp(self.min(), self.max()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regular_axis_values_are_exact_multiples() {
        let a = Axis::regular("v_w", "m/s", 0.0, 0.1, 11).unwrap();
        assert_eq!(a.len(), 11);
        assert_eq!(a.values()[3], 3.0 * 0.1);
        assert_eq!(a.max(), 10.0 * 0.1);
        assert!(!a.is_discrete());
    }

    #[test]
    fn rejects_bad_values() {
        assert!(Axis::new("x", "-", vec![], false).is_err());
        assert!(Axis::new("x", "-", vec![0.0, 0.0], false).is_err());
        assert!(Axis::new("x", "-", vec![1.0, 0.0], false).is_err());
        assert!(Axis::new("x", "-", vec![0.0, f64::NAN], false).is_err());
        assert!(Axis::new("", "-", vec![0.0], false).is_err());
        assert!(Axis::new(" x", "-", vec![0.0], false).is_err());
        assert!(Axis::regular("x", "-", 0.0, 0.0, 3).is_err());
        assert!(Axis::regular("x", "-", 0.0, -1.0, 3).is_err());
        let e = Axis::new("speed", "-", vec![0.0, 2.0, 1.0], false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("speed") && e.contains("strictly increasing"), "{e}");
    }

    #[test]
    fn locate_continuous() {
        let a = Axis::new("x", "-", vec![0.0, 1.0, 3.0], false).unwrap();
        assert_eq!(a.locate(0.0), Some((0, 0.0)));
        assert_eq!(a.locate(0.5), Some((0, 0.5)));
        assert_eq!(a.locate(1.0), Some((1, 0.0)));
        assert_eq!(a.locate(2.5), Some((1, 0.75)));
        assert_eq!(a.locate(3.0), Some((2, 0.0)));
        assert_eq!(a.locate(3.0000001), None);
        assert_eq!(a.locate(-1e-12), None);
        assert_eq!(a.locate(f64::NAN), None);
        assert_eq!(a.locate_clamped(7.0), Some((2, 0.0)));
        assert_eq!(a.locate_clamped(-7.0), Some((0, 0.0)));
        assert_eq!(a.locate_clamped(f64::NAN), None);
    }

    /// The arithmetic first guess on uniform axes gives exactly the answer of
    /// the binary search, including at and next to every breakpoint.
    #[test]
    fn uniform_fast_path_agrees_with_binary_search() {
        let a = Axis::regular("f_w", "N", -5000.0, 0.1, 1001).unwrap();
        assert!(a.uniform.is_some());
        let reference = |x: f64| {
            let v = a.values();
            let i = v.partition_point(|&b| b <= x) - 1;
            if i == v.len() - 1 || v[i] == x {
                (i, 0.0)
            } else {
                (i, (x - v[i]) / (v[i + 1] - v[i]))
            }
        };
        for (i, &b) in a.values().iter().enumerate() {
            for x in [
                b,
                f64::from_bits(b.to_bits() + 1),
                f64::from_bits(b.to_bits() - 1),
                b + 0.05,
            ] {
                if x < a.min() || x > a.max() {
                    continue;
                }
                assert_eq!(a.locate(x), Some(reference(x)), "x = {x:e} near breakpoint {i}");
            }
        }
        let irregular = Axis::new("x", "-", vec![0.0, 1.0, 1.5, 4.0], false).unwrap();
        assert!(irregular.uniform.is_none());
        assert_eq!(irregular.locate(1.25), Some((1, 0.5)));
    }

    #[test]
    fn locate_discrete_matches_exactly() {
        let g = Axis::discrete("gear", "-", vec![1.0, 2.0, 3.0]).unwrap();
        assert_eq!(g.locate(2.0), Some((1, 0.0)));
        assert_eq!(g.locate(2.0 + 4e-16), Some((1, 0.0)));
        assert_eq!(g.locate(2.5), None);
        assert_eq!(g.locate(1.9), None);
        assert_eq!(g.locate_clamped(4.0), None);
        assert_eq!(g.locate(0.0), None);
        let single = Axis::new("soc", "-", vec![0.5], false).unwrap();
        assert_eq!(single.locate(0.5), Some((0, 0.0)));
        assert_eq!(single.locate(0.6), None);
    }

    #[test]
    fn serde_validates() {
        let a = Axis::discrete("gear", "-", vec![1.0, 2.0]).unwrap();
        let s = serde_json::to_string(&a).unwrap();
        let b: Axis = serde_json::from_str(&s).unwrap();
        assert_eq!(a, b);
        let bad = r#"{"name":"x","unit":"-","values":[2.0,1.0]}"#;
        assert!(serde_json::from_str::<Axis>(bad).is_err());
    }
}
