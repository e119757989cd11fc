//! The generated (or user-given) quasi-static maps seen through the
//! [`FuelMap`] / [`SocMap`] traits: f_ICE(gear, v_w, f_w) → mdot_f and
//! f_EM(gear, v_w, f_w, soc) → dsoc_dt (with the no-traction drain f_aux(gear,
//! v_w, soc) where the machine gives no force), axes found by name, limits from
//! the stored region (or derived from the map's NaNs), evaluated speed line by
//! speed line ([`SpeedLines`]) so that the whole region between two speeds is
//! usable, and soc level by soc level so that each level keeps its own limits.

use super::{FuelMap, SocMap};
use crate::map::{names, ForceLimits, QuasiStaticMap};
use crate::{Error, Result};

fn axis(q: &QuasiStaticMap, name: &str, what: &str) -> Result<usize> {
    q.map.grid().axis_index(name).ok_or_else(|| Error::MapShape {
        map: q.meta.kind.clone(),
        message: format!(
            "has no '{name}' axis (the {what}); its axes are {:?}",
            q.map.axes().iter().map(|a| a.name()).collect::<Vec<_>>()
        ),
    })
}

fn limits_of(q: &QuasiStaticMap, load_axis: usize, out: usize) -> Result<ForceLimits> {
    match &q.limits {
        Some(l) => Ok(l.clone()),
        None => ForceLimits::from_map(&q.map, load_axis, Some(out)),
    }
}

/// Tolerance on the force limits when a load is checked against them [N]:
/// round-off of a limit interpolated between speed breakpoints.
const LIMIT_TOL_N: f64 = 1e-6;

/// A map output evaluated speed line by speed line. Plain multilinear
/// interpolation needs all corners of a cell, so between two speed breakpoints
/// it could only use the smaller of their force limits: where the limit falls
/// steeply with speed (an engine or machine at full power, F_max ∝ 1/v) that cut
/// up to one speed step's worth of force (2,300 → 2,050 N at 9 m/s for the HEV's
/// machine in 2nd gear). Here the value at (gear, v, F[, soc level]) is the linear
/// blend in v of the two neighbouring speed lines at the same F, each line taken
/// inside its own limits (those of its soc level, for f_EM) and continued linearly
/// from its last force step beyond them, and the limits are the linear
/// interpolation of the two lines' limits. At the breakpoints, and wherever all
/// corners exist, this is the multilinear value.
struct SpeedLines<'a> {
    q: &'a QuasiStaticMap,
    out: usize,
    limits: ForceLimits,
}

impl<'a> SpeedLines<'a> {
    fn n_speeds(&self) -> usize {
        self.q.map.axes()[1].len()
    }

    /// The stored limits of line `vi` of gear index `gi` on soc level `si` (0 for f_ICE).
    #[inline]
    fn line_limits(&self, gi: usize, vi: usize, si: usize) -> Option<(f64, f64)> {
        self.limits.at(gi * self.n_speeds() + vi, si)
    }

    /// Value of line `vi` (gear index `gi`) at load `f` on soc level `si` (f_EM; None for f_ICE).
    fn line(&self, gi: usize, vi: usize, f: f64, si: Option<usize>) -> Option<f64> {
        let axes = self.q.map.axes();
        let (lo, hi) = self.line_limits(gi, vi, si.unwrap_or(0))?;
        let x = |ff: f64| {
            let mut x = [axes[0].values()[gi], axes[1].values()[vi], ff, 0.0];
            let n = if let Some(s) = si {
                // exactly on the level: the interpolation reads this level only
                x[3] = axes[3].values()[s];
                4
            } else {
                3
            };
            self.q.map.interp(self.out, &x[..n])
        };
        let fb = axes[2].values();
        let (edge, inner) = if f > hi {
            (hi, fb.iter().rev().copied().find(|&b| b < hi))
        } else if f < lo {
            (lo, fb.iter().copied().find(|&b| b > lo))
        } else {
            return x(f);
        };
        let y_edge = x(edge)?;
        match inner {
            Some(b) => {
                let y_in = x(b)?;
                Some(y_edge + (f - edge) * (y_edge - y_in) / (edge - b))
            }
            None => Some(y_edge),
        }
    }

    /// The limits between lines `vi` and `vi + 1` at weight `t` (linear), on soc level `si`.
    #[inline]
    fn limits_between(&self, gi: usize, vi: usize, t: f64, si: usize) -> Option<(f64, f64)> {
        let a = if t < 1.0 {
            self.line_limits(gi, vi, si)?
        } else {
            (0.0, 0.0)
        };
        let b = if t > 0.0 {
            self.line_limits(gi, vi + 1, si)?
        } else {
            (0.0, 0.0)
        };
        Some(((1.0 - t) * a.0 + t * b.0, (1.0 - t) * a.1 + t * b.1))
    }

    /// Where (gear, v) lies: the gear index and the speed cell `(vi, t)`.
    #[inline]
    fn locate(&self, gear: u32, v_mps: f64) -> Option<(usize, usize, f64)> {
        let axes = self.q.map.axes();
        let gi = axes[0].position(gear as f64)?;
        let (vi, t) = axes[1].locate(v_mps)?;
        Some((gi, vi, t))
    }

    /// The value in speed cell (vi, t) of gear index gi at load f on soc level `si`:
    /// the blend of the two speed lines inside the (linear) limits, NaN outside them
    /// or where a line has a hole.
    fn value_in(&self, gi: usize, vi: usize, t: f64, f: f64, si: Option<usize>) -> f64 {
        match self.limits_between(gi, vi, t, si.unwrap_or(0)) {
            Some((lo, hi)) if f >= lo - LIMIT_TOL_N && f <= hi + LIMIT_TOL_N => {}
            _ => return f64::NAN,
        }
        let a = if t < 1.0 { self.line(gi, vi, f, si) } else { Some(0.0) };
        let b = if t > 0.0 {
            self.line(gi, vi + 1, f, si)
        } else {
            Some(0.0)
        };
        match (a, b) {
            (Some(a), Some(b)) => (1.0 - t) * a + t * b,
            _ => f64::NAN,
        }
    }
}

/// f_ICE as a [`FuelMap`], with the launch rule of [`IceMap::with_launch`].
pub struct IceMap<'a> {
    q: &'a QuasiStaticMap,
    lines: SpeedLines<'a>,
    /// Per gear index, the lowest speed line the map defines (any force), when
    /// the launch rule is on; None = no line at all, or the rule off.
    launch_line: Vec<Option<usize>>,
}

impl<'a> IceMap<'a> {
    /// f_ICE with the launch rule on (see [`IceMap::with_launch`]).
    pub fn new(q: &'a QuasiStaticMap) -> Result<Self> {
        Self::with_launch(q, true)
    }

    /// Checks the axes (`gear`, `v_w`, `f_w`, the last one the load axis) and the
    /// `mdot_f` output.
    ///
    /// The launch rule (`launch = true`): per gear, the lowest speed line the map
    /// defines stands for the clutch slipping at idle. Below that speed the
    /// engine cannot turn with the clutch locked, yet every start from rest needs
    /// engine torque there; with the clutch slipping it turns as on that line and
    /// gives the same torque, so its fuel flow and force limits are that line's,
    /// unblended (a blend with the undefined speeds below could only invent
    /// values). A map capsimo made has its 0 m/s line in every gear (the launch
    /// limit v → 0+, the clutch slipping), so the rule changes nothing there; for
    /// a map from elsewhere it is the study's switch `optimize.launch_clutch_slip`.
    /// With it off, a point below a gear's lowest line is outside f_ICE.
    pub fn with_launch(q: &'a QuasiStaticMap, launch: bool) -> Result<Self> {
        let at = [
            axis(q, names::GEAR, "gear")?,
            axis(q, names::SPEED, "wheel speed")?,
            axis(q, names::FORCE, "wheel force")?,
        ];
        if q.map.axes().len() != 3 || at != [0, 1, 2] {
            return Err(Error::MapShape {
                map: q.meta.kind.clone(),
                message: "must have exactly the axes gear, v_w, f_w in this order".into(),
            });
        }
        let out = q.map.output_index(names::MDOT_F).ok_or_else(|| Error::MapShape {
            map: q.meta.kind.clone(),
            message: format!("has no output '{}'", names::MDOT_F),
        })?;
        let lines = SpeedLines {
            q,
            out,
            limits: limits_of(q, 2, out)?,
        };
        let (ng, nv) = (q.map.axes()[0].len(), q.map.axes()[1].len());
        let launch_line = (0..ng)
            .map(|gi| {
                if launch {
                    (0..nv).find(|&vi| lines.line_limits(gi, vi, 0).is_some())
                } else {
                    None
                }
            })
            .collect();
        Ok(IceMap { q, lines, launch_line })
    }

    /// The launch line of `gear` and its speed, when `v_mps` lies below it.
    #[inline]
    fn launching(&self, gear: u32, v_mps: f64) -> Option<(usize, usize)> {
        let gi = self.q.map.axes()[0].position(gear as f64)?;
        let vl = self.launch_line.get(gi).copied().flatten()?;
        (v_mps >= 0.0 && v_mps < self.q.map.axes()[1].values()[vl]).then_some((gi, vl))
    }

    /// The speed [m/s] below which `gear` launches on its lowest defined line (None:
    /// the rule is off, or the gear has no line).
    pub fn launch_speed_mps(&self, gear: u32) -> Option<f64> {
        let gi = self.q.map.axes()[0].position(gear as f64)?;
        let vl = self.launch_line.get(gi).copied().flatten()?;
        Some(self.q.map.axes()[1].values()[vl])
    }

    fn at_speed(&self, gear: u32, v_mps: f64, f_ice_n: f64) -> f64 {
        if let Some((gi, vl)) = self.launching(gear, v_mps) {
            return self.lines.value_in(gi, vl, 0.0, f_ice_n, None);
        }
        match self.lines.locate(gear, v_mps) {
            Some((gi, vi, t)) => self.lines.value_in(gi, vi, t, f_ice_n, None),
            None => f64::NAN,
        }
    }
}

impl FuelMap for IceMap<'_> {
    fn fuel_kg_s(&self, gear: u32, v_mps: f64, f_ice_n: f64) -> f64 {
        self.at_speed(gear, v_mps, f_ice_n)
    }
    /// The map's own no-load point: f_ICE at F_w = 0 in the lowest gear at the
    /// lowest speed breakpoint that has it. A generated map holds the engine
    /// idling with the clutch open at v_w = 0 (the same flow in every gear);
    /// a map without that point gives the slowest running point instead.
    fn idle_fuel_kg_s(&self) -> Option<f64> {
        let gear = self.q.map.axes()[0].values().first().copied()?;
        self.q.map.axes()[1]
            .values()
            .iter()
            .map(|&v| self.at_speed(gear as u32, v, 0.0))
            .find(|m| m.is_finite() && *m >= 0.0)
    }
    /// The smallest spacing of the map's force axis.
    fn force_step_n(&self) -> f64 {
        let b = self.q.map.axes()[2].values();
        b.windows(2)
            .map(|w| w[1] - w[0])
            .fold(f64::INFINITY, |a, d| if d < a { d } else { a })
    }
    fn ice_force_limits_n(&self, gear: u32, v_mps: f64) -> Option<(f64, f64)> {
        if let Some((gi, vl)) = self.launching(gear, v_mps) {
            return self.lines.line_limits(gi, vl, 0);
        }
        let (gi, vi, t) = self.lines.locate(gear, v_mps)?;
        self.lines.limits_between(gi, vi, t, 0)
    }
}

/// Relative distance (of the soc axis span) within which a soc outside the
/// axis counts as on its edge.
const SOC_EDGE_TOL: f64 = 1e-9;

/// The no-traction drain f_aux(gear, v_w, soc) → dsoc_dt.
struct Drain<'a> {
    q: &'a QuasiStaticMap,
    out: usize,
}

impl Drain<'_> {
    fn new(q: &QuasiStaticMap) -> Result<Drain<'_>> {
        let at = [
            axis(q, names::GEAR, "gear")?,
            axis(q, names::SPEED, "wheel speed")?,
            axis(q, names::SOC, "state of charge")?,
        ];
        if q.map.axes().len() != 3 || at != [0, 1, 2] {
            return Err(Error::MapShape {
                map: q.meta.kind.clone(),
                message: "must have exactly the axes gear, v_w, soc in this order".into(),
            });
        }
        let out = q.map.output_index(names::DSOC_DT).ok_or_else(|| Error::MapShape {
            map: q.meta.kind.clone(),
            message: format!("has no output '{}'", names::DSOC_DT),
        })?;
        Ok(Drain { q, out })
    }

    /// d soc/dt [1/s] at (gear, v, soc) (soc clamped to the axis: the drain is
    /// read at f_EM's soc levels, which the drain map was made at); NaN where
    /// the map has no value.
    #[inline]
    fn at(&self, gear: u32, v_mps: f64, soc: f64) -> f64 {
        let s = &self.q.map.axes()[2];
        self.q
            .map
            .interp(self.out, &[gear as f64, v_mps, soc.clamp(s.min(), s.max())])
            .unwrap_or(f64::NAN)
    }

    /// At rest (neutral, or standstill): the lowest gear at 0 m/s.
    fn at_rest(&self, soc: f64) -> f64 {
        match self.q.map.axes()[0].values().first() {
            Some(&g) => self.at(g as u32, 0.0, soc),
            None => f64::NAN,
        }
    }
}

/// f_EM as a [`SocMap`], with the no-traction drain where the machine gives no force.
pub struct EmMap<'a> {
    q: &'a QuasiStaticMap,
    lines: SpeedLines<'a>,
    drain: Option<Drain<'a>>,
    soc_lo: f64,
    soc_hi: f64,
}

impl<'a> EmMap<'a> {
    /// Checks the axes (`gear`, `v_w`, `f_w`, `soc`) and the `dsoc_dt` output.
    /// Without a drain map, a zero machine force where f_EM has no value reads
    /// as no drain at all (see [`EmMap::with_drain`]).
    pub fn new(q: &'a QuasiStaticMap) -> Result<Self> {
        Self::with_drain(q, None)
    }

    /// f_EM with the no-traction drain f_aux (axes `gear`, `v_w`, `soc`, output
    /// `dsoc_dt`): at F_EM = 0 on a soc level where f_EM has no value (above the
    /// speeds the machine alone could hold, say) d soc/dt is the drain there, not 0.
    pub fn with_drain(q: &'a QuasiStaticMap, drain: Option<&'a QuasiStaticMap>) -> Result<Self> {
        let at = [
            axis(q, names::GEAR, "gear")?,
            axis(q, names::SPEED, "wheel speed")?,
            axis(q, names::FORCE, "wheel force")?,
            axis(q, names::SOC, "state of charge")?,
        ];
        if q.map.axes().len() != 4 || at != [0, 1, 2, 3] {
            return Err(Error::MapShape {
                map: q.meta.kind.clone(),
                message: "must have exactly the axes gear, v_w, f_w, soc in this order".into(),
            });
        }
        let out = q.map.output_index(names::DSOC_DT).ok_or_else(|| Error::MapShape {
            map: q.meta.kind.clone(),
            message: format!("has no output '{}'", names::DSOC_DT),
        })?;
        let lines = SpeedLines {
            q,
            out,
            limits: limits_of(q, 2, out)?,
        };
        let soc_axis = &q.map.axes()[3];
        Ok(EmMap {
            q,
            lines,
            drain: drain.map(Drain::new).transpose()?,
            soc_lo: soc_axis.min(),
            soc_hi: soc_axis.max(),
        })
    }

    /// The soc range the map covers.
    pub fn soc_range(&self) -> (f64, f64) {
        (self.soc_lo, self.soc_hi)
    }

    /// Whether a no-traction drain map is attached.
    pub fn has_drain(&self) -> bool {
        self.drain.is_some()
    }
}

impl EmMap<'_> {
    /// A soc that left the axis by round-off only (the DP lands on the
    /// window's edges exactly, a re-simulation a few ulps beyond) is on it.
    fn snap_soc(&self, soc: f64) -> f64 {
        let tol = SOC_EDGE_TOL * (self.soc_hi - self.soc_lo);
        if (self.soc_lo - tol..self.soc_lo).contains(&soc) {
            self.soc_lo
        } else if (self.soc_hi..self.soc_hi + tol).contains(&soc) {
            self.soc_hi
        } else {
            soc
        }
    }

    /// d soc/dt on soc level `si` in speed cell (vi, t): f_EM, or at zero force
    /// where f_EM has none the drain of that level.
    #[inline]
    fn level_rate(&self, gear: u32, v_mps: f64, cell: (usize, usize, f64), f: f64, si: usize) -> f64 {
        let (gi, vi, t) = cell;
        let r = self.lines.value_in(gi, vi, t, f, Some(si));
        if r.is_nan() && f == 0.0 {
            if let Some(d) = &self.drain {
                return d.at(gear, v_mps, self.q.map.axes()[3].values()[si]);
            }
        }
        r
    }
}

impl SocMap for EmMap<'_> {
    fn soc_dot_per_s(&self, gear: u32, v_mps: f64, f_em_n: f64, soc: f64) -> f64 {
        let Some((si, ts)) = self.q.map.axes()[3].locate(self.snap_soc(soc)) else {
            return f64::NAN;
        };
        let Some(cell) = self.lines.locate(gear, v_mps) else {
            return f64::NAN;
        };
        let a = self.level_rate(gear, v_mps, cell, f_em_n, si);
        if ts == 0.0 {
            return a;
        }
        (1.0 - ts) * a + ts * self.level_rate(gear, v_mps, cell, f_em_n, si + 1)
    }
    fn soc_breakpoints(&self) -> Option<&[f64]> {
        // Level by level, linear in soc between the axis's breakpoints.
        Some(self.q.map.axes()[3].values())
    }
    fn locate_soc(&self, soc: f64) -> Option<(usize, f64)> {
        // The same snapping and cell search as the evaluation itself.
        self.q.map.axes()[3].locate(self.snap_soc(soc))
    }
    /// The limits at (gear, v, soc): those of soc's level, or between two levels
    /// the range both levels' limits allow (the value blends both levels).
    fn em_force_limits_n(&self, gear: u32, v_mps: f64, soc: f64) -> Option<(f64, f64)> {
        let (si, ts) = self.q.map.axes()[3].locate(self.snap_soc(soc))?;
        let (gi, vi, t) = self.lines.locate(gear, v_mps)?;
        let a = self.lines.limits_between(gi, vi, t, si)?;
        if ts == 0.0 {
            return Some(a);
        }
        let b = self.lines.limits_between(gi, vi, t, si + 1)?;
        let (lo, hi) = (if a.0 > b.0 { a.0 } else { b.0 }, if a.1 < b.1 { a.1 } else { b.1 });
        (lo <= hi).then_some((lo, hi))
    }
    fn no_traction_drain_per_s(&self, gear: u32, v_mps: f64, soc: f64) -> Option<f64> {
        let d = self.drain.as_ref()?;
        let r = if gear == 0 {
            d.at_rest(soc)
        } else {
            d.at(gear, v_mps, soc)
        };
        r.is_finite().then_some(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{Axis, Grid, GridMap, MapMeta, OutputInfo};

    /// f_ICE with no point at v = 0 and 1 m/s (below idle in gear 1) and ṁ = 1e-4·(1 + F/1000)·v' elsewhere.
    fn map() -> QuasiStaticMap {
        let g = Grid::new(vec![
            Axis::discrete("gear", "-", vec![1.0]).unwrap(),
            Axis::regular("v_w", "m/s", 0.0, 1.0, 5).unwrap(),
            Axis::regular("f_w", "N", 0.0, 500.0, 3).unwrap(),
        ])
        .unwrap();
        let mut m = GridMap::new(g, vec![OutputInfo::new("mdot_f", "kg/s")]).unwrap();
        for iv in 0..5 {
            for jf in 0..3 {
                let v = if iv < 2 {
                    f64::NAN
                } else {
                    1e-4 * (1.0 + 0.5 * jf as f64) * iv as f64
                };
                m.set(0, &[0, iv, jf], v).unwrap();
            }
        }
        QuasiStaticMap::with_region_limits(MapMeta::new("f_ice", None, "test"), m, 2).unwrap()
    }

    #[test]
    fn the_region_between_two_speeds_is_usable_up_to_the_interpolated_limit() {
        // ṁ = 1e-4 + 2e-7·F + 3e-5·v, defined for F ≤ F_max(v) = 1000 N at v ≤ 5, 500 N at v = 6:
        // a limit that falls with speed, as at full power.
        let g = Grid::new(vec![
            Axis::discrete("gear", "-", vec![1.0]).unwrap(),
            Axis::regular("v_w", "m/s", 4.0, 1.0, 3).unwrap(),
            Axis::regular("f_w", "N", 0.0, 250.0, 5).unwrap(),
        ])
        .unwrap();
        let truth = |v: f64, f: f64| 1e-4 + 2e-7 * f + 3e-5 * v;
        let mut m = GridMap::new(g, vec![OutputInfo::new("mdot_f", "kg/s")]).unwrap();
        for iv in 0..3 {
            for jf in 0..5 {
                let (v, f) = (4.0 + iv as f64, 250.0 * jf as f64);
                let max = if iv == 2 { 500.0 } else { 1000.0 };
                m.set(0, &[0, iv, jf], if f <= max { truth(v, f) } else { f64::NAN })
                    .unwrap();
            }
        }
        let q = QuasiStaticMap::with_region_limits(MapMeta::new("f_ice", None, "test"), m, 2).unwrap();
        let ice = IceMap::new(&q).unwrap();
        // the limit is interpolated, not the smaller of the two speeds' limits
        assert_eq!(ice.ice_force_limits_n(1, 5.5), Some((0.0, 750.0)));
        assert_eq!(ice.ice_force_limits_n(1, 5.0), Some((0.0, 1000.0)));
        // a linear map is reproduced exactly in the band multilinear interpolation cannot reach
        for (v, f) in [
            (5.5, 700.0),
            (5.5, 750.0),
            (5.2, 900.0),
            (5.9, 520.0),
            (5.5, 300.0),
            (4.3, 1000.0),
        ] {
            let y = ice.fuel_kg_s(1, v, f);
            assert!((y - truth(v, f)).abs() < 1e-15, "v {v} F {f}: {y} vs {}", truth(v, f));
        }
        assert!(
            q.map.interp(0, &[1.0, 5.5, 700.0]).is_none(),
            "plain interpolation has a NaN corner here"
        );
        // beyond the interpolated limit: outside
        assert!(ice.fuel_kg_s(1, 5.5, 760.0).is_nan());
        assert!(ice.fuel_kg_s(1, 6.0, 750.0).is_nan());
    }

    #[test]
    fn launch_borrows_the_next_speed_with_points() {
        let q = map();
        let ice = IceMap::new(&q).unwrap();
        // v = 0.5: nothing at 0 or 1 m/s, so the 2 m/s breakpoint is used.
        assert!((ice.fuel_kg_s(1, 0.5, 500.0) - 1e-4 * 1.5 * 2.0).abs() < 1e-15);
        assert_eq!(ice.ice_force_limits_n(1, 0.5), Some((0.0, 1000.0)));
        // Inside the map nothing is borrowed.
        assert!((ice.fuel_kg_s(1, 2.5, 500.0) - 1e-4 * 1.5 * 2.5).abs() < 1e-15);
        // Beyond the launch line a hole stays a hole, and so does a force beyond the map.
        assert!(ice.fuel_kg_s(1, 0.5, 1500.0).is_nan());
        assert!(ice.fuel_kg_s(2, 2.5, 500.0).is_nan());
        // Idle: the slowest speed with a point at F = 0 (2 m/s here: 0 and 1 m/s are holes).
        assert_eq!(ice.idle_fuel_kg_s(), Some(1e-4 * 2.0));
    }

    /// The launch rule is tied to the map: per gear, below the lowest speed line the
    /// map defines, the engine runs as on that line (the clutch slipping at idle), at
    /// any speed that line lies at (no 3 m/s constant), never blended with the
    /// undefined speeds below it; with the rule off such points are outside f_ICE.
    #[test]
    fn launch_is_per_gear_at_the_lowest_defined_line_and_can_be_switched_off() {
        // Gear 1 defined from 2 m/s, gear 3 only from 5 m/s (its engine idles at 5 m/s);
        // ṁ = 1e-4·(1 + F/1000)·v + 2e-5·g.
        let g = Grid::new(vec![
            Axis::discrete("gear", "-", vec![1.0, 3.0]).unwrap(),
            Axis::regular("v_w", "m/s", 0.0, 1.0, 8).unwrap(),
            Axis::regular("f_w", "N", 0.0, 500.0, 3).unwrap(),
        ])
        .unwrap();
        let truth = |gear: f64, v: f64, f: f64| 1e-4 * (1.0 + f / 1000.0) * v + 2e-5 * gear;
        let mut m = GridMap::new(g, vec![OutputInfo::new("mdot_f", "kg/s")]).unwrap();
        for (gi, gear) in [(0usize, 1.0), (1, 3.0)] {
            let first = if gear == 1.0 { 2 } else { 5 };
            for iv in first..8 {
                for jf in 0..3 {
                    m.set(0, &[gi, iv, jf], truth(gear, iv as f64, 500.0 * jf as f64))
                        .unwrap();
                }
            }
        }
        let q = QuasiStaticMap::with_region_limits(MapMeta::new("f_ice", None, "test"), m, 2).unwrap();
        let ice = IceMap::new(&q).unwrap();
        assert_eq!(ice.launch_speed_mps(1), Some(2.0));
        assert_eq!(ice.launch_speed_mps(3), Some(5.0));
        for v in [0.0, 0.3, 1.0, 1.99] {
            assert_eq!(ice.fuel_kg_s(1, v, 700.0), truth(1.0, 2.0, 700.0), "gear 1 at {v} m/s");
        }
        // gear 3 launches below 5 m/s, above the old 3 m/s constant too
        for v in [0.5, 2.9, 3.5, 4.0, 4.99] {
            let y = ice.fuel_kg_s(3, v, 300.0);
            assert!((y - truth(3.0, 5.0, 300.0)).abs() < 1e-18, "gear 3 at {v} m/s: {y}");
            assert_eq!(ice.ice_force_limits_n(3, v), Some((0.0, 1000.0)));
        }
        // above the launch line the map is read as it is
        assert!((ice.fuel_kg_s(3, 5.5, 300.0) - truth(3.0, 5.5, 300.0)).abs() < 1e-18);
        // off (a map from elsewhere, optimize.launch_clutch_slip = false): outside below the line
        let off = IceMap::with_launch(&q, false).unwrap();
        assert!(off.fuel_kg_s(3, 4.0, 300.0).is_nan());
        assert_eq!(off.ice_force_limits_n(3, 4.0), None);
        assert_eq!(off.launch_speed_mps(3), None);
        assert!((off.fuel_kg_s(3, 5.5, 300.0) - truth(3.0, 5.5, 300.0)).abs() < 1e-18);
    }
}
