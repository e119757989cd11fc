//! The generated (or user-given) quasi-static maps seen through the
//! [`FuelMap`] / [`SocMap`] traits: f_ICE(gear, v_w, f_w) → mdot_f and
//! f_EM(gear, v_w, f_w, soc) → dsoc_dt, axes found by name, limits from the
//! stored region (or derived from the map's NaNs), evaluated speed line by speed
//! line ([`SpeedLines`]) so that the whole region between two speeds is usable.

use super::{FuelMap, SocMap};
use crate::map::{names, ForceLimits, QuasiStaticMap};
use crate::{Error, Result};

fn axis(q: &QuasiStaticMap, name: &str, what: &str) -> Result<usize> {
    q.map.grid().axis_index(name).ok_or_else(|| {
        Error::Other(format!(
            "map '{}' has no '{name}' axis (the {what}); its axes are {:?}",
            q.meta.kind,
            q.map.axes().iter().map(|a| a.name()).collect::<Vec<_>>()
        ))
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
/// machine in 2nd gear). Here the value at (gear, v, F[, soc]) is the linear blend
/// in v of the two neighbouring speed lines at the same F, each line taken inside
/// its own limits and continued linearly from its last force step beyond them,
/// and the limits are the linear interpolation of the two lines' limits. At the
/// breakpoints, and wherever all corners exist, this is the multilinear value.
struct SpeedLines<'a> {
    q: &'a QuasiStaticMap,
    out: usize,
    limits: ForceLimits,
}

impl<'a> SpeedLines<'a> {
    /// Value of line `vi` (gear index `gi`) at load `f` and, for f_EM, `soc`.
    fn line(&self, gi: usize, vi: usize, f: f64, soc: Option<f64>) -> Option<f64> {
        let axes = self.q.map.axes();
        let nv = axes[1].len();
        let (lo, hi) = self.limits.at_point(gi * nv + vi)?;
        let x = |ff: f64| {
            let mut x = [axes[0].values()[gi], axes[1].values()[vi], ff, 0.0];
            let n = if let Some(s) = soc {
                x[3] = s;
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

    /// The limits at (gear, v): linear between the speed lines.
    fn limits_at(&self, gear: u32, v_mps: f64) -> Option<(f64, f64)> {
        self.limits.limits_at(&[gear as f64, v_mps])
    }

    /// The value at (gear, v, f[, soc]): the blend of the speed lines inside the (linear)
    /// limits, NaN outside them or where a line has a hole. Where a cell has all its
    /// corners this is the multilinear value (interpolating each line, then in v, is
    /// multilinear interpolation); the path taken depends on (gear, v, f) only, so the
    /// value stays linear in soc between soc breakpoints, as [`SocMap`] promises.
    fn value(&self, gear: u32, v_mps: f64, f: f64, soc: Option<f64>) -> f64 {
        let axes = self.q.map.axes();
        let (Some(gi), Some((vi, t))) = (axes[0].position(gear as f64), axes[1].locate(v_mps)) else {
            return f64::NAN;
        };
        match self.limits_at(gear, v_mps) {
            Some((lo, hi)) if f >= lo - LIMIT_TOL_N && f <= hi + LIMIT_TOL_N => {}
            _ => return f64::NAN,
        }
        let a = if t < 1.0 { self.line(gi, vi, f, soc) } else { Some(0.0) };
        let b = if t > 0.0 {
            self.line(gi, vi + 1, f, soc)
        } else {
            Some(0.0)
        };
        match (a, b) {
            (Some(a), Some(b)) => (1.0 - t) * a + t * b,
            _ => f64::NAN,
        }
    }
}

/// Below this wheel speed [m/s] a vehicle is launching: f_ICE and its limits
/// are taken at the next speed breakpoint (up to this speed) where the map has
/// them, when the map has nothing at the speed itself.
///
/// Why: a map made at steady states has no points where the engine would run
/// below idle speed with the clutch locked, yet every start from rest needs
/// engine torque there (the real car slips its clutch). With the clutch
/// slipping the engine turns at least as fast as at that breakpoint while
/// giving the same torque, so its fuel flow is that of the breakpoint.
pub const LAUNCH_SPEED_MPS: f64 = 3.0;

/// f_ICE as a [`FuelMap`], with the launch rule of [`LAUNCH_SPEED_MPS`].
pub struct IceMap<'a> {
    q: &'a QuasiStaticMap,
    lines: SpeedLines<'a>,
    /// Speed breakpoints up to the launch speed, ascending.
    launch_speeds: Vec<f64>,
}

impl<'a> IceMap<'a> {
    /// Checks the axes (`gear`, `v_w`, `f_w`, the last one the load axis) and the `mdot_f` output.
    pub fn new(q: &'a QuasiStaticMap) -> Result<Self> {
        let at = [
            axis(q, names::GEAR, "gear")?,
            axis(q, names::SPEED, "wheel speed")?,
            axis(q, names::FORCE, "wheel force")?,
        ];
        if q.map.axes().len() != 3 || at != [0, 1, 2] {
            return Err(Error::Other(format!(
                "map '{}' must have exactly the axes gear, v_w, f_w in this order",
                q.meta.kind
            )));
        }
        let out = q
            .map
            .output_index(names::MDOT_F)
            .ok_or_else(|| Error::Other(format!("map '{}' has no output '{}'", q.meta.kind, names::MDOT_F)))?;
        let lines = SpeedLines {
            q,
            out,
            limits: limits_of(q, 2, out)?,
        };
        let launch_speeds = q.map.axes()[1]
            .values()
            .iter()
            .copied()
            .filter(|&v| v <= LAUNCH_SPEED_MPS + 1e-9)
            .collect();
        Ok(IceMap {
            q,
            lines,
            launch_speeds,
        })
    }

    fn at_speed(&self, gear: u32, v_mps: f64, f_ice_n: f64) -> f64 {
        self.lines.value(gear, v_mps, f_ice_n, None)
    }

    /// The speeds a launch at `v_mps` may borrow from: breakpoints above it up to the launch speed.
    fn launch_from(&self, v_mps: f64) -> impl Iterator<Item = f64> + '_ {
        let launching = v_mps < LAUNCH_SPEED_MPS;
        self.launch_speeds
            .iter()
            .copied()
            .filter(move |&b| launching && b > v_mps)
    }
}

impl FuelMap for IceMap<'_> {
    fn fuel_kg_s(&self, gear: u32, v_mps: f64, f_ice_n: f64) -> f64 {
        let m = self.at_speed(gear, v_mps, f_ice_n);
        if m.is_finite() {
            return m;
        }
        self.launch_from(v_mps)
            .map(|b| self.at_speed(gear, b, f_ice_n))
            .find(|m| m.is_finite())
            .unwrap_or(f64::NAN)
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
    fn ice_force_limits_n(&self, gear: u32, v_mps: f64) -> Option<(f64, f64)> {
        self.lines
            .limits_at(gear, v_mps)
            .or_else(|| self.launch_from(v_mps).find_map(|b| self.lines.limits_at(gear, b)))
    }
}

/// Relative distance (of the soc axis span) within which a soc outside the
/// axis counts as on its edge.
const SOC_EDGE_TOL: f64 = 1e-9;

/// f_EM as a [`SocMap`].
pub struct EmMap<'a> {
    q: &'a QuasiStaticMap,
    lines: SpeedLines<'a>,
    soc_lo: f64,
    soc_hi: f64,
}

impl<'a> EmMap<'a> {
    /// Checks the axes (`gear`, `v_w`, `f_w`, `soc`) and the `dsoc_dt` output.
    pub fn new(q: &'a QuasiStaticMap) -> Result<Self> {
        let at = [
            axis(q, names::GEAR, "gear")?,
            axis(q, names::SPEED, "wheel speed")?,
            axis(q, names::FORCE, "wheel force")?,
            axis(q, names::SOC, "state of charge")?,
        ];
        if q.map.axes().len() != 4 || at != [0, 1, 2, 3] {
            return Err(Error::Other(format!(
                "map '{}' must have exactly the axes gear, v_w, f_w, soc in this order",
                q.meta.kind
            )));
        }
        let out = q
            .map
            .output_index(names::DSOC_DT)
            .ok_or_else(|| Error::Other(format!("map '{}' has no output '{}'", q.meta.kind, names::DSOC_DT)))?;
        let lines = SpeedLines {
            q,
            out,
            limits: limits_of(q, 2, out)?,
        };
        let soc_axis = &q.map.axes()[3];
        Ok(EmMap {
            q,
            lines,
            soc_lo: soc_axis.min(),
            soc_hi: soc_axis.max(),
        })
    }

    /// The soc range the map covers.
    pub fn soc_range(&self) -> (f64, f64) {
        (self.soc_lo, self.soc_hi)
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
}

impl SocMap for EmMap<'_> {
    fn soc_dot_per_s(&self, gear: u32, v_mps: f64, f_em_n: f64, soc: f64) -> f64 {
        self.lines.value(gear, v_mps, f_em_n, Some(self.snap_soc(soc)))
    }
    fn soc_breakpoints(&self) -> Option<&[f64]> {
        // Multilinear in (gear, v_w, f_w, soc): linear in soc between the axis's breakpoints.
        Some(self.q.map.axes()[3].values())
    }
    fn locate_soc(&self, soc: f64) -> Option<(usize, f64)> {
        // The same snapping and cell search as the 4-D interpolation itself.
        self.q.map.axes()[3].locate(self.snap_soc(soc))
    }
    fn em_force_limits_n(&self, gear: u32, v_mps: f64, _soc: f64) -> Option<(f64, f64)> {
        // The limits are stored per (gear, v_w); soc-dependent holes are the map's own NaN.
        self.lines.limits_at(gear, v_mps)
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
        // Beyond the launch speed a hole stays a hole, and so does a force beyond the map.
        assert!(ice.fuel_kg_s(1, 0.5, 1500.0).is_nan());
        assert!(ice.fuel_kg_s(2, 2.5, 500.0).is_nan());
        // Idle: the slowest speed with a point at F = 0 (2 m/s here: 0 and 1 m/s are holes).
        assert_eq!(ice.idle_fuel_kg_s(), Some(1e-4 * 2.0));
    }
}
