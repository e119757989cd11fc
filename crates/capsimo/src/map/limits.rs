//! Limits of a map's load axis (wheel force F, or shaft torque τ) as a function
//! of the other axes: the paper's constraints (19a)–(19b), "functions of the
//! corresponding map inputs", computed from a map's operating region or stored
//! as found by the region tests.

use serde::{Deserialize, Serialize};

use super::grid::{Grid, GridMap};
use crate::{Error, Result};

/// Minimum and maximum of the load axis (e.g. `f_w` in N) per point of the
/// *leading* grid (the axes before the load axis, e.g. `gear × v_w`) and, when
/// the map has axes after the load axis (the soc of f_EM), per point of the
/// *trailing* grid too: f_EM's limits are functions of (gear, v_w, soc), each
/// soc level with the range its own region tests found.
///
/// NaN in both `min` and `max` at a point means no load is feasible there
/// (e.g. a speed above the top speed in that gear, or one the machine cannot
/// hold at a low soc). Where defined, `min ≤ max`. Only the hull of the
/// feasible loads is kept: a hole inside the region (a point that never
/// settled) is not represented here, the map's own NaN is, and it is an
/// infeasible point of its own.
///
/// Without trailing axes (`trailing = None`) the limits hold at every trailing
/// point (e.g. at every soc): the form of maps written before the limits
/// depended on soc.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "LimitsRepr", into = "LimitsRepr")]
pub struct ForceLimits {
    leading: Grid,
    trailing: Option<Grid>,
    /// `leading × trailing` (the grid the limits are stored on), for interpolation.
    all: Grid,
    load_name: String,
    load_unit: String,
    min: Vec<f64>,
    max: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LimitsRepr {
    leading: Grid,
    /// Axes after the load axis the limits vary over (absent: the same limits at every trailing point).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    trailing: Option<Grid>,
    load_name: String,
    load_unit: String,
    /// NaN as null; row-major over leading × trailing.
    min: Vec<Option<f64>>,
    max: Vec<Option<f64>>,
}

impl TryFrom<LimitsRepr> for ForceLimits {
    type Error = Error;
    fn try_from(r: LimitsRepr) -> Result<Self> {
        let un = |v: Vec<Option<f64>>| v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect();
        ForceLimits::build(r.leading, r.trailing, r.load_name, r.load_unit, un(r.min), un(r.max))
    }
}

impl From<ForceLimits> for LimitsRepr {
    fn from(l: ForceLimits) -> Self {
        let op = |v: Vec<f64>| v.into_iter().map(|x| if x.is_nan() { None } else { Some(x) }).collect();
        LimitsRepr {
            leading: l.leading,
            trailing: l.trailing,
            load_name: l.load_name,
            load_unit: l.load_unit,
            min: op(l.min),
            max: op(l.max),
        }
    }
}

impl ForceLimits {
    /// Limits given per leading point (row-major over `leading`), e.g. as found
    /// by the region tests of Section 3.6.1. Both NaN = infeasible point.
    pub fn new(
        leading: Grid,
        load_name: impl Into<String>,
        load_unit: impl Into<String>,
        min: Vec<f64>,
        max: Vec<f64>,
    ) -> Result<Self> {
        Self::build(leading, None, load_name.into(), load_unit.into(), min, max)
    }

    /// Limits given per (leading, trailing) point, row-major over `leading × trailing`
    /// (e.g. f_EM's limits per gear, speed and soc level, as each soc level's chain found them).
    pub fn with_trailing(
        leading: Grid,
        trailing: Grid,
        load_name: impl Into<String>,
        load_unit: impl Into<String>,
        min: Vec<f64>,
        max: Vec<f64>,
    ) -> Result<Self> {
        Self::build(leading, Some(trailing), load_name.into(), load_unit.into(), min, max)
    }

    fn build(
        leading: Grid,
        trailing: Option<Grid>,
        load_name: String,
        load_unit: String,
        min: Vec<f64>,
        max: Vec<f64>,
    ) -> Result<Self> {
        let field = format!("limits of '{load_name}'");
        let mut axes = leading.axes().to_vec();
        if let Some(t) = &trailing {
            axes.extend(t.axes().iter().cloned());
        }
        let all = Grid::new(axes).map_err(|e| Error::config("map", field.clone(), e.to_string()))?;
        if min.len() != all.len() || max.len() != all.len() {
            return Err(Error::config(
                "map",
                field,
                format!(
                    "expected {} min and max values (one per point of the limits' grid), got {} and {}",
                    all.len(),
                    min.len(),
                    max.len()
                ),
            ));
        }
        for (p, (&lo, &hi)) in min.iter().zip(&max).enumerate() {
            let ok = (lo.is_nan() && hi.is_nan()) || (lo.is_finite() && hi.is_finite() && lo <= hi);
            if !ok {
                return Err(Error::config(
                    "map",
                    field,
                    format!("grid point {p}: min {lo} and max {hi} must both be NaN or finite with min ≤ max"),
                ));
            }
        }
        Ok(ForceLimits {
            leading,
            trailing,
            all,
            load_name,
            load_unit,
            min,
            max,
        })
    }

    /// Limits read off a map's region: for each point of the leading axes
    /// (`axes[..load_axis]`) and of the trailing axes (`axes[load_axis+1..]`,
    /// e.g. soc), the smallest and largest load breakpoint at which the
    /// output(s) are defined. A hole between them stays the map's own NaN (an
    /// infeasible point); a trailing point with nothing defined is infeasible
    /// (NaN limits) and does not shrink the limits of the others.
    ///
    /// `output = None` requires all outputs to be defined, `Some(k)` only output `k`.
    /// `load_axis` must be ≥ 1 and must not be discrete.
    pub fn from_map(map: &GridMap, load_axis: usize, output: Option<usize>) -> Result<Self> {
        let axes = map.axes();
        if load_axis == 0 || load_axis >= axes.len() || axes[load_axis].is_discrete() {
            return Err(Error::config(
                "map",
                "limits.load_axis",
                format!(
                    "load axis #{load_axis} must be a continuous axis after at least one leading axis (map has {} axes)",
                    axes.len()
                ),
            ));
        }
        if let Some(k) = output {
            if k >= map.n_outputs() {
                return Err(Error::config("map", "limits.output", format!("no output #{k}")));
            }
        }
        let leading = Grid::new(axes[..load_axis].to_vec())?;
        let trailing = if load_axis + 1 < axes.len() {
            Some(Grid::new(axes[load_axis + 1..].to_vec())?)
        } else {
            None
        };
        let load = &axes[load_axis];
        let n_load = load.len();
        let load_stride = map.grid().strides()[load_axis];
        let n_trailing = load_stride; // points per (leading, load) combination
        let n_out = map.n_outputs();
        let data = map.data();
        let defined = |p: usize| match output {
            Some(k) => !data[p * n_out + k].is_nan(),
            None => data[p * n_out..(p + 1) * n_out].iter().all(|v| !v.is_nan()),
        };
        let mut min = vec![f64::NAN; leading.len() * n_trailing];
        let mut max = vec![f64::NAN; leading.len() * n_trailing];
        for lp in 0..leading.len() {
            // Row-major: the leading point number times (n_load · n_trailing) is the first map point.
            let base = lp * n_load * n_trailing;
            for tp in 0..n_trailing {
                let k = lp * n_trailing + tp;
                for j in 0..n_load {
                    if defined(base + j * load_stride + tp) {
                        let f = load.values()[j];
                        if min[k].is_nan() {
                            min[k] = f;
                        }
                        max[k] = f;
                    }
                }
            }
        }
        Self::build(
            leading,
            trailing,
            load.name().to_string(),
            load.unit().to_string(),
            min,
            max,
        )
    }

    /// The leading grid (e.g. `gear × v_w`).
    pub fn leading(&self) -> &Grid {
        &self.leading
    }

    /// The trailing grid (e.g. `soc`), when the limits vary over it.
    pub fn trailing(&self) -> Option<&Grid> {
        self.trailing.as_ref()
    }

    /// Number of trailing points per leading point (1 without trailing axes).
    pub fn trailing_len(&self) -> usize {
        self.trailing.as_ref().map_or(1, Grid::len)
    }

    /// Name of the load axis (e.g. `f_w`).
    pub fn load_name(&self) -> &str {
        &self.load_name
    }

    /// Unit of the load axis (e.g. `N`).
    pub fn load_unit(&self) -> &str {
        &self.load_unit
    }

    /// Minimum load per point, row-major over leading × trailing (NaN = infeasible).
    pub fn min(&self) -> &[f64] {
        &self.min
    }

    /// Maximum load per point, row-major over leading × trailing (NaN = infeasible).
    pub fn max(&self) -> &[f64] {
        &self.max
    }

    /// Limits at point number `point` of leading × trailing; `None` if infeasible or out of range.
    pub fn at_point(&self, point: usize) -> Option<(f64, f64)> {
        let lo = *self.min.get(point)?;
        let hi = *self.max.get(point)?;
        if lo.is_nan() {
            None
        } else {
            Some((lo, hi))
        }
    }

    /// Limits at leading point `lead` and trailing point `trail` (ignored
    /// without trailing axes: the limits then hold at every trailing point).
    #[inline]
    pub fn at(&self, lead: usize, trail: usize) -> Option<(f64, f64)> {
        match &self.trailing {
            Some(t) => self.at_point(lead * t.len() + trail),
            None => self.at_point(lead),
        }
    }

    /// `(min, max)` load at a coordinate `x` of the limits' grid (leading
    /// coordinates, e.g. `[gear, v_w]`, then trailing ones, e.g. soc, when the
    /// limits have them), linearly interpolated over the continuous axes
    /// (discrete ones matched exactly). `None` if `x` is outside, or a needed
    /// corner is infeasible.
    #[inline]
    pub fn limits_at(&self, x: &[f64]) -> Option<(f64, f64)> {
        let s = self.all.stencil(x, false)?;
        let (mut lo, mut hi) = (0.0, 0.0);
        for c in 0..s.n_corners() {
            let (p, w) = s.corner(c);
            let (a, b) = (self.min[p], self.max[p]);
            if a.is_nan() {
                return None;
            }
            lo += w * a;
            hi += w * b;
        }
        Some((lo, hi))
    }

    /// Conservative `(min, max)` at `x` (as for [`ForceLimits::limits_at`]):
    /// the largest minimum and the smallest maximum over the needed corners.
    /// For a map whose region is, per point, a full interval of load
    /// breakpoints, every load in this interval has all interpolation corners
    /// defined, so [`GridMap::interp`] succeeds there. `None` as for
    /// [`ForceLimits::limits_at`], or if the corner intervals do not overlap.
    #[inline]
    pub fn limits_at_conservative(&self, x: &[f64]) -> Option<(f64, f64)> {
        let s = self.all.stencil(x, false)?;
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for c in 0..s.n_corners() {
            let (p, _) = s.corner(c);
            let (a, b) = (self.min[p], self.max[p]);
            // Both NaN or both finite (checked at construction): a NaN corner is infeasible.
            if a.is_nan() || b.is_nan() {
                return None;
            }
            if a > lo {
                lo = a;
            }
            if b < hi {
                hi = b;
            }
        }
        if lo <= hi {
            Some((lo, hi))
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{Axis, OutputInfo};

    /// f_EM-like map: gear × v × F × soc; feasible |F| ≤ Fmax(g, v) with
    /// Fmax = 300 − 100·v/… chosen on breakpoints, and at soc = 0.3 the top
    /// force is missing at one (g, v) and the whole speed line v = 1 of gear 2
    /// is missing (a speed that soc level cannot hold).
    fn em_map() -> GridMap {
        let g = crate::map::Grid::new(vec![
            Axis::discrete("gear", "-", vec![1.0, 2.0]).unwrap(),
            Axis::regular("v_w", "m/s", 0.0, 1.0, 3).unwrap(),
            Axis::regular("f_w", "N", -300.0, 100.0, 7).unwrap(),
            Axis::regular("soc", "-", 0.3, 0.2, 3).unwrap(),
        ])
        .unwrap();
        let mut m = GridMap::new(g, vec![OutputInfo::new("dsoc_dt", "1/s")]).unwrap();
        let mut x = [0.0; 4];
        for p in 0..m.grid().len() {
            m.grid().coords(p, &mut x);
            let (gear, v, f, soc) = (x[0], x[1], x[2], x[3]);
            // gear 1: |F| ≤ 300 − 100 v; gear 2: |F| ≤ 200 − 100 v (v = 2 infeasible in gear 2).
            let fmax = if gear == 1.0 {
                300.0 - 100.0 * v
            } else {
                200.0 - 100.0 * v
            };
            let mut ok = f.abs() <= fmax && fmax > 0.0;
            if (gear == 1.0 && v == 0.0 && f == 300.0 && soc == 0.3) || (gear == 2.0 && v == 1.0 && soc == 0.3) {
                ok = false;
            }
            if ok {
                m.set_at(p, 0, -1e-5 * f).unwrap();
            }
        }
        m
    }

    #[test]
    fn from_map_keeps_each_trailing_point_as_measured() {
        let m = em_map();
        let l = ForceLimits::from_map(&m, 2, None).unwrap();
        assert_eq!(l.leading().shape(), vec![2, 3]);
        assert_eq!(l.trailing().map(|t| t.shape()), Some(vec![3]));
        assert_eq!(l.load_name(), "f_w");
        // (g1, v0): 300 N missing at soc 0.3 only — the other soc levels keep it.
        assert_eq!(l.at(0, 0), Some((-300.0, 200.0)));
        assert_eq!(l.at(0, 1), Some((-300.0, 300.0)));
        assert_eq!(l.at(0, 2), Some((-300.0, 300.0)));
        assert_eq!(l.at(1, 0), Some((-200.0, 200.0)));
        assert_eq!(l.at(2, 2), Some((-100.0, 100.0)));
        // (g2, v1): nothing at soc 0.3 is infeasible there, not a range borrowed from the other levels,
        // and the other levels keep their own range.
        assert_eq!(l.at(4, 0), None);
        assert_eq!(l.at(4, 1), Some((-100.0, 100.0)));
        assert_eq!(l.at(4, 2), Some((-100.0, 100.0)));
        assert_eq!(l.at(5, 1), None);
        // Limits without trailing axes hold at every trailing point.
        let flat = ForceLimits::new(l.leading().clone(), "f_w", "N", vec![-1.0; 6], vec![1.0; 6]).unwrap();
        assert_eq!(flat.at(3, 2), Some((-1.0, 1.0)));
        assert_eq!(flat.trailing_len(), 1);
    }

    #[test]
    fn limits_interpolate_and_conservative_limits_keep_interp_defined() {
        let m = em_map();
        let l = ForceLimits::from_map(&m, 2, Some(0)).unwrap();
        assert_eq!(l.limits_at(&[1.0, 1.0, 0.5]), Some((-200.0, 200.0)));
        assert_eq!(l.limits_at(&[1.0, 1.5, 0.5]), Some((-150.0, 150.0)));
        assert_eq!(l.limits_at(&[1.5, 1.0, 0.5]), None);
        assert_eq!(l.limits_at(&[1.0, 2.5, 0.5]), None);
        assert_eq!(l.limits_at(&[2.0, 1.5, 0.5]), None); // v = 2 infeasible in gear 2
        assert_eq!(l.limits_at(&[2.0, 1.0, 0.5]), Some((-100.0, 100.0)));
        assert_eq!(l.limits_at(&[2.0, 1.0, 0.4]), None); // soc 0.3 has no v = 1 in gear 2
        assert_eq!(l.limits_at_conservative(&[1.0, 1.5, 0.5]), Some((-100.0, 100.0)));
        // Linear limits exceed what the map covers (150 N needs the 200 N corner at v = 2) …
        assert_eq!(m.interp(0, &[1.0, 1.5, 150.0, 0.5]), None);
        // … the conservative ones never do.
        for soc in [0.3, 0.42, 0.7] {
            let (lo, hi) = l.limits_at_conservative(&[1.0, 1.5, soc]).unwrap();
            for i in 0..=20 {
                let f = lo + (hi - lo) * i as f64 / 20.0;
                assert!(m.interp(0, &[1.0, 1.5, f, soc]).is_some(), "F = {f}, soc = {soc}");
            }
        }
    }

    #[test]
    fn new_validates_and_serde_round_trips() {
        let lead = crate::map::Grid::new(vec![Axis::regular("v_w", "m/s", 0.0, 1.0, 2).unwrap()]).unwrap();
        assert!(ForceLimits::new(lead.clone(), "f_w", "N", vec![0.0], vec![1.0]).is_err());
        assert!(ForceLimits::new(lead.clone(), "f_w", "N", vec![2.0, 0.0], vec![1.0, 1.0]).is_err());
        assert!(ForceLimits::new(lead.clone(), "f_w", "N", vec![f64::NAN, 0.0], vec![1.0, 1.0]).is_err());
        let l = ForceLimits::new(lead, "f_w", "N", vec![f64::NAN, -5.0], vec![f64::NAN, 7.25]).unwrap();
        let s = serde_json::to_string(&l).unwrap();
        assert!(!s.contains("trailing"), "{s}");
        let back: ForceLimits = serde_json::from_str(&s).unwrap();
        assert_eq!(back.min()[1], -5.0);
        assert!(back.min()[0].is_nan());
        assert_eq!(back.at_point(1), Some((-5.0, 7.25)));
        let m = em_map();
        let t = ForceLimits::from_map(&m, 2, None).unwrap();
        let back: ForceLimits = serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
        let bits = |l: &ForceLimits| l.min().iter().chain(l.max()).map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&t));
        assert_eq!(back.trailing(), t.trailing());
        assert_eq!(back.at(4, 0), None);
        assert_eq!(back.at(4, 1), Some((-100.0, 100.0)));
        assert!(ForceLimits::from_map(&m, 0, None).is_err());
        assert!(ForceLimits::from_map(&m, 4, None).is_err());
        assert!(ForceLimits::from_map(&m, 2, Some(3)).is_err());
    }
}
