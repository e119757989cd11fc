//! The generated (or user-given) quasi-static maps seen through the
//! [`FuelMap`] / [`SocMap`] traits: f_ICE(gear, v_w, f_w) → mdot_f and
//! f_EM(gear, v_w, f_w, soc) → dsoc_dt, axes found by name, limits from the
//! stored region (conservative interpolation) or derived from the map's NaNs.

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

/// f_ICE as a [`FuelMap`].
pub struct IceMap<'a> {
    q: &'a QuasiStaticMap,
    out: usize,
    /// Positions of gear, v_w, f_w in the grid.
    at: [usize; 3],
    limits: ForceLimits,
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
        let limits = limits_of(q, 2, out)?;
        Ok(IceMap { q, out, at, limits })
    }
}

impl FuelMap for IceMap<'_> {
    fn fuel_kg_s(&self, gear: u32, v_mps: f64, f_ice_n: f64) -> f64 {
        let mut x = [0.0; 3];
        x[self.at[0]] = gear as f64;
        x[self.at[1]] = v_mps;
        x[self.at[2]] = f_ice_n;
        self.q.map.interp(self.out, &x).unwrap_or(f64::NAN)
    }
    fn ice_force_limits_n(&self, gear: u32, v_mps: f64) -> Option<(f64, f64)> {
        self.limits.limits_at_conservative(&[gear as f64, v_mps])
    }
}

/// f_EM as a [`SocMap`].
pub struct EmMap<'a> {
    q: &'a QuasiStaticMap,
    out: usize,
    limits: ForceLimits,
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
        let limits = limits_of(q, 2, out)?;
        let soc_axis = &q.map.axes()[3];
        Ok(EmMap {
            q,
            out,
            limits,
            soc_lo: soc_axis.min(),
            soc_hi: soc_axis.max(),
        })
    }

    /// The soc range the map covers.
    pub fn soc_range(&self) -> (f64, f64) {
        (self.soc_lo, self.soc_hi)
    }
}

impl SocMap for EmMap<'_> {
    fn soc_dot_per_s(&self, gear: u32, v_mps: f64, f_em_n: f64, soc: f64) -> f64 {
        self.q
            .map
            .interp(self.out, &[gear as f64, v_mps, f_em_n, soc])
            .unwrap_or(f64::NAN)
    }
    fn em_force_limits_n(&self, gear: u32, v_mps: f64, _soc: f64) -> Option<(f64, f64)> {
        // The limits are stored per (gear, v_w); soc-dependent holes are the map's own NaN.
        self.limits.limits_at_conservative(&[gear as f64, v_mps])
    }
}
