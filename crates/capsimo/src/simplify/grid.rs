//! The regular grid a map is generated on (gear × speed × force [× soc]), built
//! from the study's settings, halved for refinement, and split into the
//! independent chains that the workers simulate.

use crate::study::SimplifySettings;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// Which map is generated (paper eq. 6, 8, 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MapKind {
    /// f_ICE(γ, v_w, F_ICE) → ṁ_f, engine alone, brakes available (eq. 8).
    Ice,
    /// f_EM(γ, v_w, F_EM, soc) → d soc/dt, machine alone, brakes off for negative loads (eq. 9).
    Em,
    /// f_aux(γ, v_w, soc) → d soc/dt with no traction from the machine: the
    /// machine disabled, the engine holding the speed at F_w = 0, soc held at each
    /// level: the auxiliaries and the idle machine's drain (the soc_a of eq. 24–25).
    /// Its grid has the single force 0 N.
    Aux,
}

impl MapKind {
    /// The file stem used for this map (`f_ice`, `f_em`).
    pub fn name(self) -> &'static str {
        match self {
            MapKind::Ice => "f_ice",
            MapKind::Em => "f_em",
            MapKind::Aux => "f_aux",
        }
    }
}

impl std::fmt::Display for MapKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A regular map grid. Speeds are `i·speed_step` for `i = 0..n_v`, forces
/// `j·force_step` for `j = −m..=m` (so 0 N is always a breakpoint and halving a
/// step keeps every old breakpoint bit for bit). `socs` is empty for f_ICE.
///
/// Points are numbered row-major over (gear, speed, force[, soc]), the last axis fastest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapGrid {
    pub kind: MapKind,
    pub gears: Vec<u32>,
    pub speed_step_mps: f64,
    pub speed_count: usize,
    pub force_step_n: f64,
    /// m: forces run from −m·step to +m·step.
    pub force_half_count: usize,
    pub socs: Vec<f64>,
    /// The study's speed and force steps [m/s, N], kept when the grid is halved:
    /// the tolerances of the region tests, of landing on a force and of the
    /// detector's signal floors scale with them, not with the refined steps (what
    /// counts as meeting a reference does not change because the grid got denser;
    /// tolerances halved with the steps rejected more and more good points).
    pub tol_speed_step_mps: f64,
    pub tol_force_step_n: f64,
}

impl MapGrid {
    /// Build and check the grid for `kind` from the settings; `gears` are the
    /// gears to map (already resolved), `soc_window` the battery window used when
    /// the settings give no explicit soc levels.
    pub fn from_settings(kind: MapKind, s: &SimplifySettings, gears: &[u32], soc_window: (f64, f64)) -> Result<Self> {
        let field = |f: &str| format!("simplify.{f}");
        let bad = |f: &str, m: String| Error::config("simplify settings", field(f), m);
        if !(s.speed_step_mps.is_finite() && s.speed_step_mps > 0.0) {
            return Err(bad(
                "speed_step_mps",
                format!("must be positive (got {})", s.speed_step_mps),
            ));
        }
        if !(s.speed_max_mps.is_finite() && s.speed_max_mps >= s.speed_step_mps) {
            return Err(bad(
                "speed_max_mps",
                format!(
                    "{} m/s is below the step {} m/s: the speed grid is empty or inverted",
                    s.speed_max_mps, s.speed_step_mps
                ),
            ));
        }
        if !(s.force_step_n.is_finite() && s.force_step_n > 0.0) {
            return Err(bad(
                "force_step_n",
                format!("must be positive (got {})", s.force_step_n),
            ));
        }
        if !(s.force_max_n.is_finite() && s.force_max_n >= s.force_step_n) {
            return Err(bad(
                "force_max_n",
                format!(
                    "{} N is below the step {} N: the force grid is empty or inverted",
                    s.force_max_n, s.force_step_n
                ),
            ));
        }
        if gears.is_empty() {
            return Err(bad("gears", "no gear to map".to_string()));
        }
        if gears.contains(&0) || gears.windows(2).any(|w| w[1] <= w[0]) {
            return Err(bad(
                "gears",
                format!("{gears:?}: gears must be ≥ 1 and strictly increasing"),
            ));
        }
        let socs = match kind {
            MapKind::Ice => Vec::new(),
            MapKind::Em | MapKind::Aux => {
                if !s.soc_levels.is_empty() {
                    s.soc_levels.clone()
                } else {
                    let (lo, hi) = soc_window;
                    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                        return Err(bad(
                            "soc_levels",
                            format!("battery window [{lo}, {hi}] is empty or inverted"),
                        ));
                    }
                    let n = s.soc_level_count;
                    if n < 2 {
                        return Err(bad("soc_level_count", "needs at least 2 levels".to_string()));
                    }
                    (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect()
                }
            }
        };
        if kind != MapKind::Ice {
            if socs.len() < 2 {
                return Err(bad(
                    "soc_levels",
                    "needs at least 2 levels to interpolate in soc".to_string(),
                ));
            }
            if socs.windows(2).any(|w| w[1] <= w[0]) || socs.iter().any(|x| !(0.0..=1.0).contains(x)) {
                return Err(bad(
                    "soc_levels",
                    format!("{socs:?}: must be strictly increasing within [0, 1]"),
                ));
            }
        }
        Ok(MapGrid {
            kind,
            gears: gears.to_vec(),
            speed_step_mps: s.speed_step_mps,
            speed_count: (s.speed_max_mps / s.speed_step_mps + 1e-9).floor() as usize + 1,
            force_step_n: s.force_step_n,
            // f_aux is measured at F_w = 0 only
            force_half_count: if kind == MapKind::Aux {
                0
            } else {
                (s.force_max_n / s.force_step_n + 1e-9).floor() as usize
            },
            socs,
            tol_speed_step_mps: s.speed_step_mps,
            tol_force_step_n: s.force_step_n,
        })
    }

    /// The grid with every continuous step halved (paper Section 3.6.2): speed,
    /// force and, for f_EM, the soc levels (a midpoint between neighbours); every
    /// old point is a point of the new grid ([`MapGrid::refined_index`]).
    pub fn halved(&self) -> MapGrid {
        let mut socs = Vec::with_capacity(2 * self.socs.len());
        for (i, &s) in self.socs.iter().enumerate() {
            if i > 0 {
                socs.push(0.5 * (self.socs[i - 1] + s));
            }
            socs.push(s);
        }
        MapGrid {
            speed_step_mps: self.speed_step_mps / 2.0,
            speed_count: 2 * self.speed_count - 1,
            force_step_n: self.force_step_n / 2.0,
            force_half_count: 2 * self.force_half_count,
            socs,
            ..self.clone()
        }
    }

    pub fn force_count(&self) -> usize {
        2 * self.force_half_count + 1
    }
    /// Number of soc levels (1 for f_ICE, which has no soc axis).
    pub fn soc_count(&self) -> usize {
        self.socs.len().max(1)
    }
    /// Total number of grid points.
    pub fn len(&self) -> usize {
        self.gears.len() * self.speed_count * self.force_count() * self.soc_count()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn speed(&self, i: usize) -> f64 {
        i as f64 * self.speed_step_mps
    }
    pub fn force(&self, j: usize) -> f64 {
        (j as f64 - self.force_half_count as f64) * self.force_step_n
    }
    /// Index of the 0 N breakpoint.
    pub fn zero_force(&self) -> usize {
        self.force_half_count
    }
    /// Row-major point number of (gear, speed, force, soc) indices.
    pub fn index(&self, g: usize, v: usize, f: usize, s: usize) -> usize {
        ((g * self.speed_count + v) * self.force_count() + f) * self.soc_count() + s
    }
    /// Index in `self.halved()` of the point `(g, v, f, s)` of `self`.
    pub fn refined_index(&self, fine: &MapGrid, g: usize, v: usize, f: usize, s: usize) -> usize {
        fine.index(g, 2 * v, 2 * f, if self.socs.is_empty() { s } else { 2 * s })
    }

    /// The chains of this grid: one per (gear, soc level), in a fixed order.
    /// Each chain visits the speeds in ascending order and, per speed, the
    /// positive forces ascending then the negative forces descending (paper 3.6.1).
    pub fn chains(&self) -> Vec<ChainId> {
        let mut out = Vec::with_capacity(self.gears.len() * self.soc_count());
        for g in 0..self.gears.len() {
            for s in 0..self.soc_count() {
                out.push(ChainId {
                    gear_index: g,
                    soc_index: s,
                });
            }
        }
        out
    }

    /// Grid points one chain covers.
    pub fn points_per_chain(&self) -> usize {
        self.speed_count * self.force_count()
    }
}

/// One chain of a grid: a gear and (for f_EM) a soc level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ChainId {
    pub gear_index: usize,
    pub soc_index: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> SimplifySettings {
        SimplifySettings {
            speed_max_mps: 10.0,
            speed_step_mps: 1.0,
            force_max_n: 1000.0,
            force_step_n: 50.0,
            ..SimplifySettings::default()
        }
    }

    #[test]
    fn grid_sizes_and_halving_keep_old_points() {
        let g = MapGrid::from_settings(MapKind::Em, &settings(), &[1, 2], (0.4, 0.6)).unwrap();
        assert_eq!(g.speed_count, 11);
        assert_eq!(g.force_count(), 41);
        assert_eq!(g.socs.len(), 5);
        assert_eq!(g.len(), 2 * 11 * 41 * 5);
        assert_eq!(g.force(g.zero_force()), 0.0);
        let h = g.halved();
        assert_eq!(h.speed_count, 21);
        for v in 0..g.speed_count {
            assert_eq!(g.speed(v).to_bits(), h.speed(2 * v).to_bits());
        }
        for f in 0..g.force_count() {
            assert_eq!(g.force(f).to_bits(), h.force(2 * f).to_bits());
        }
        // soc levels: midpoints between the old ones, which keep their bits and indices
        assert_eq!(h.socs.len(), 9);
        for (s, &x) in g.socs.iter().enumerate() {
            assert_eq!(x.to_bits(), h.socs[2 * s].to_bits());
        }
        assert!((h.socs[1] - 0.5 * (g.socs[0] + g.socs[1])).abs() < 1e-15);
        // the point's coordinates, decoded from its number
        let at = |m: &MapGrid, p: usize| {
            let (ns, nf) = (m.soc_count(), m.force_count());
            let (s, f, v) = (p % ns, (p / ns) % nf, (p / ns / nf) % m.speed_count);
            (p / ns / nf / m.speed_count, m.speed(v), m.force(f), m.socs[s])
        };
        for (gi, v, f, s) in [(0, 0, 0, 0), (1, 10, 40, 4), (1, 3, 7, 2)] {
            assert_eq!(at(&g, g.index(gi, v, f, s)), at(&h, g.refined_index(&h, gi, v, f, s)));
        }
        // f_ICE has no soc axis
        let i = MapGrid::from_settings(MapKind::Ice, &settings(), &[1, 2], (0.4, 0.6)).unwrap();
        assert_eq!(i.halved().soc_count(), 1);
        assert_eq!(i.refined_index(&i.halved(), 1, 2, 3, 0), i.halved().index(1, 4, 6, 0));
        assert_eq!(g.chains().len(), 10);
        assert_eq!(h.chains().len(), 18);
    }

    #[test]
    fn empty_or_inverted_grids_are_errors_naming_the_field() {
        let mut s = settings();
        s.speed_max_mps = 0.5;
        let e = MapGrid::from_settings(MapKind::Ice, &s, &[1], (0.4, 0.6))
            .unwrap_err()
            .to_string();
        assert!(e.contains("speed_max_mps"), "{e}");
        let mut s = settings();
        s.force_step_n = -5.0;
        let e = MapGrid::from_settings(MapKind::Ice, &s, &[1], (0.4, 0.6))
            .unwrap_err()
            .to_string();
        assert!(e.contains("force_step_n"), "{e}");
        let e = MapGrid::from_settings(MapKind::Ice, &settings(), &[], (0.4, 0.6))
            .unwrap_err()
            .to_string();
        assert!(e.contains("gears"), "{e}");
        let e = MapGrid::from_settings(MapKind::Em, &settings(), &[1], (0.6, 0.4))
            .unwrap_err()
            .to_string();
        assert!(e.contains("soc"), "{e}");
        let mut s = settings();
        s.soc_levels = vec![0.5, 0.4];
        let e = MapGrid::from_settings(MapKind::Em, &s, &[1], (0.4, 0.6))
            .unwrap_err()
            .to_string();
        assert!(e.contains("soc_levels"), "{e}");
    }
}
