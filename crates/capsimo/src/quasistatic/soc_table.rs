//! d soc/dt of one stage for every (soc grid point, control) at once: f_EM is
//! evaluated only at the map's soc breakpoints and interpolated linearly in
//! soc, which is exact for a multilinear map (the DP table fill's fast path).

use rayon::prelude::*;

use super::{effective_em_force_n, idle_rule, neutral_rate, SocMap, Stage};

/// Least grid socs (table rows) per rayon task of a fill: a row is a few hundred
/// multiply-adds, too little to be a task of its own (the multi-mode DP fills several
/// modes in parallel already, the one-state DP still gets several tasks per thread).
const ROWS_PER_TASK: usize = 48;

/// Where each soc of a fixed grid lies among an f_EM's soc breakpoints,
/// found once and reused for every stage.
///
/// Invariant: every located bracket reads levels in `first..end`.
#[derive(Debug, Clone)]
pub struct SocGridRates {
    /// Per grid soc: breakpoint index and weight (see [`SocMap::locate_soc`]); None = outside f_EM.
    brackets: Vec<Option<(usize, f64)>>,
    /// The breakpoints the brackets read: `first..end`.
    first: usize,
    end: usize,
    /// The breakpoint values of the map.
    levels: Vec<f64>,
    /// The grid socs.
    socs: Vec<f64>,
}

impl SocGridRates {
    /// Brackets for `socs` on `em`, or None when `em` does not declare its
    /// soc breakpoints (then evaluate point by point).
    pub fn new(em: &dyn SocMap, socs: &[f64]) -> Option<Self> {
        let levels = em.soc_breakpoints()?.to_vec();
        let brackets: Vec<Option<(usize, f64)>> = socs
            .iter()
            .map(|&x| {
                em.locate_soc(x)
                    .filter(|&(i, t)| i < levels.len() && (t == 0.0 || i + 1 < levels.len()))
            })
            .collect();
        let used = brackets
            .iter()
            .flatten()
            .map(|&(i, t)| (i, if t > 0.0 { i + 2 } else { i + 1 }));
        let first = used.clone().map(|u| u.0).min().unwrap_or(0);
        let end = used.map(|u| u.1).max().unwrap_or(0).max(first);
        Some(SocGridRates {
            brackets,
            first,
            end,
            levels,
            socs: socs.to_vec(),
        })
    }

    /// Number of grid socs.
    pub fn len(&self) -> usize {
        self.brackets.len()
    }

    /// Whether the grid is empty.
    pub fn is_empty(&self) -> bool {
        self.brackets.is_empty()
    }

    /// Fills `out` (row-major, one row of `row_len ≥ controls.len()` per grid
    /// soc) with `scale`·[`super::soc_rate_per_s`] for each control, and the
    /// rest of each row with `pad`. `levels_scratch` holds the per-breakpoint
    /// rates (reused: no allocation once it is large enough).
    #[allow(clippy::too_many_arguments)]
    pub fn fill_stage(
        &self,
        em: &dyn SocMap,
        stage: &Stage,
        controls_n: &[f64],
        row_len: usize,
        scale: f64,
        pad: f64,
        levels_scratch: &mut Vec<f64>,
        out: &mut [f64],
    ) {
        self.fill_stage_impl(em, stage, controls_n, row_len, scale, Some(pad), levels_scratch, out);
    }

    /// As [`SocGridRates::fill_stage`] without touching the rest of each row (for tables whose
    /// padding is marked infeasible by its cost, so the increments there are never read).
    #[allow(clippy::too_many_arguments)]
    pub fn fill_stage_unpadded(
        &self,
        em: &dyn SocMap,
        stage: &Stage,
        controls_n: &[f64],
        row_len: usize,
        scale: f64,
        levels_scratch: &mut Vec<f64>,
        out: &mut [f64],
    ) {
        self.fill_stage_impl(em, stage, controls_n, row_len, scale, None, levels_scratch, out);
    }

    /// One row at an arbitrary soc `x` from the per-breakpoint rates `levels` that
    /// [`SocGridRates::fill_stage`] left in its scratch for the same `stage` and `controls_n`
    /// (the per-stage slice of f_EM): `out[u] = scale`·[`super::soc_rate_per_s`] by the same
    /// operations, so the same bits as the point-by-point rate, at two reads per control
    /// instead of a map evaluation. Returns false (and leaves `out` alone) where the slice
    /// does not cover `x` (neutral, or a bracket outside the grid's breakpoints): evaluate
    /// point by point there.
    #[allow(clippy::too_many_arguments)]
    pub fn row_at(
        &self,
        em: &dyn SocMap,
        stage: &Stage,
        controls_n: &[f64],
        scale: f64,
        levels: &[f64],
        x: f64,
        out: &mut [f64],
    ) -> bool {
        let nu = controls_n.len();
        if stage.gear == 0 || out.len() < nu || levels.len() != (self.end - self.first) * nu {
            return false;
        }
        let rule = |f: f64, r: f64| idle_rule(em, stage, effective_em_force_n(stage, f), x, r);
        let head = &mut out[..nu];
        match em.locate_soc(x) {
            None => {
                for (d, &f) in head.iter_mut().zip(controls_n) {
                    *d = scale * rule(f, f64::NAN);
                }
            }
            Some((i, 0.0)) if i >= self.first && i < self.end => {
                let a = &levels[(i - self.first) * nu..(i - self.first + 1) * nu];
                for ((d, &f), &ra) in head.iter_mut().zip(controls_n).zip(a) {
                    *d = scale * rule(f, ra);
                }
            }
            Some((i, t)) if t != 0.0 && i >= self.first && i + 2 <= self.end => {
                let a = &levels[(i - self.first) * nu..(i - self.first + 1) * nu];
                let c = &levels[(i + 1 - self.first) * nu..(i + 2 - self.first) * nu];
                for (((d, &f), &ra), &rc) in head.iter_mut().zip(controls_n).zip(a).zip(c) {
                    *d = scale * rule(f, (1.0 - t) * ra + t * rc);
                }
            }
            Some(_) => return false,
        }
        true
    }

    #[allow(clippy::too_many_arguments)]
    fn fill_stage_impl(
        &self,
        em: &dyn SocMap,
        stage: &Stage,
        controls_n: &[f64],
        row_len: usize,
        scale: f64,
        pad: Option<f64>,
        levels_scratch: &mut Vec<f64>,
        out: &mut [f64],
    ) {
        if row_len == 0 {
            return;
        }
        let controls_n = &controls_n[..controls_n.len().min(row_len)];
        let nu = controls_n.len();
        if stage.gear == 0 {
            out.par_chunks_mut(row_len)
                .zip(self.socs.par_iter())
                .with_min_len(ROWS_PER_TASK)
                .for_each(|(row, &x)| {
                    row[..nu].fill(scale * neutral_rate(em, stage, x));
                    if let Some(p) = pad {
                        row[nu..].fill(p);
                    }
                });
            return;
        }
        let n_lv = self.end - self.first;
        levels_scratch.clear();
        levels_scratch.resize(n_lv * nu, f64::NAN);
        if nu > 0 {
            let levels = &self.levels[self.first..self.end];
            levels_scratch
                .par_chunks_mut(nu)
                .zip(levels.par_iter())
                .for_each(|(lv, &soc)| {
                    for (r, &f) in lv.iter_mut().zip(controls_n) {
                        let f = effective_em_force_n(stage, f);
                        *r = em.soc_dot_per_s(stage.gear, stage.v_mps, f, soc);
                    }
                });
        }
        let lv: &[f64] = levels_scratch;
        let first = self.first;
        out.par_chunks_mut(row_len)
            .zip(self.brackets.par_iter().zip(self.socs.par_iter()))
            .with_min_len(ROWS_PER_TASK)
            .for_each(|(row, (b, &x))| {
                let (head, tail) = row.split_at_mut(nu);
                if let Some(p) = pad {
                    tail.fill(p);
                }
                let rule = |f: f64, r: f64| idle_rule(em, stage, effective_em_force_n(stage, f), x, r);
                match *b {
                    None => {
                        for (d, &f) in head.iter_mut().zip(controls_n) {
                            *d = scale * rule(f, f64::NAN);
                        }
                    }
                    Some((i, 0.0)) => {
                        let a = &lv[(i - first) * nu..(i - first + 1) * nu];
                        for ((d, &f), &ra) in head.iter_mut().zip(controls_n).zip(a) {
                            *d = scale * rule(f, ra);
                        }
                    }
                    Some((i, t)) => {
                        let a = &lv[(i - first) * nu..(i - first + 1) * nu];
                        let c = &lv[(i + 1 - first) * nu..(i + 2 - first) * nu];
                        for (((d, &f), &ra), &rc) in head.iter_mut().zip(controls_n).zip(a).zip(c) {
                            *d = scale * rule(f, (1.0 - t) * ra + t * rc);
                        }
                    }
                }
            });
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::{soc_rate_per_s, EmMap};
    use super::*;
    use crate::map::{Axis, Grid, GridMap, MapMeta, OutputInfo, QuasiStaticMap};

    /// A 4-D f_EM with uneven soc breakpoints [0.2, 0.35, 0.5, 0.8], values
    /// that are not linear in any axis, and NaN holes (one on a breakpoint
    /// whose neighbour levels are defined, so t = 0 must ignore them).
    pub(crate) fn synthetic_em_map() -> QuasiStaticMap {
        let g = Grid::new(vec![
            Axis::discrete("gear", "-", vec![1.0, 2.0]).unwrap(),
            Axis::regular("v_w", "m/s", 0.0, 1.0, 4).unwrap(),
            Axis::regular("f_w", "N", -1000.0, 500.0, 5).unwrap(),
            Axis::new("soc", "-", vec![0.2, 0.35, 0.5, 0.8], false).unwrap(),
        ])
        .unwrap();
        let mut m = GridMap::new(g, vec![OutputInfo::new("dsoc_dt", "1/s")]).unwrap();
        for ig in 0..2 {
            for iv in 0..4 {
                for jf in 0..5 {
                    for ks in 0..4 {
                        let x = (ig * 7 + iv * 3 + jf * 5 + ks * 11) as f64;
                        let f = -1000.0 + 500.0 * jf as f64;
                        let v = -1e-6 * f * (1.0 + iv as f64) * (1.0 + 0.1 * (x.sin())) - 2e-5 * (ks * ks) as f64;
                        m.set(0, &[ig, iv, jf, ks], v).unwrap();
                    }
                }
            }
        }
        for hole in [[0, 1, 4, 2], [1, 2, 0, 0], [0, 0, 2, 3], [0, 2, 2, 1]] {
            m.set(0, &hole, f64::NAN).unwrap();
        }
        QuasiStaticMap::new(MapMeta::new("f_em", None, "test"), m)
    }

    /// soc values on, between, just beyond (by round-off) and outside the breakpoints.
    pub(crate) fn test_socs() -> Vec<f64> {
        let mut s = vec![
            0.1,
            0.2 - 1e-13,
            0.2,
            0.27,
            0.35,
            0.42,
            0.5,
            0.6,
            0.8,
            0.8 + 1e-13,
            0.85,
        ];
        s.extend((0..=60).map(|i| 0.2 + 0.01 * i as f64));
        s
    }

    pub(crate) fn test_stages() -> Vec<Stage> {
        let st = |v_mps: f64, gear: u32| Stage {
            t_s: 0.0,
            dt_s: 0.7,
            v_mps,
            f_w_n: 300.0,
            gear,
        };
        vec![
            st(1.3, 1),
            st(2.0, 2),
            st(1.0, 1),
            st(0.4, 1),
            st(0.01, 1),
            st(0.01, 2),
            st(1.0, 0),
            st(2.5, 2),
        ]
    }

    pub(crate) fn test_controls() -> Vec<f64> {
        let mut u: Vec<f64> = (0..=48).map(|i| -1200.0 + 50.0 * i as f64).collect();
        u.push(0.0);
        u.push(-250.0 + 1e-9);
        u
    }

    /// The table against the point-by-point rates: same NaN pattern, values
    /// within 1e-12 of the rates' magnitude. Returns (NaN count, finite count).
    pub(crate) fn assert_table_matches(em: &dyn SocMap, socs: &[f64]) -> (usize, usize) {
        let rates = SocGridRates::new(em, socs).expect("breakpoints declared");
        let u = test_controls();
        let row = u.len() + 3;
        let mut scratch = Vec::new();
        let mut out = vec![0.0; socs.len() * row];
        let (mut nan, mut fin) = (0, 0);
        for s in test_stages() {
            rates.fill_stage(em, &s, &u, row, s.dt_s, f64::INFINITY, &mut scratch, &mut out);
            let scale = u
                .iter()
                .flat_map(|&f| socs.iter().map(move |&x| (f, x)))
                .map(|(f, x)| soc_rate_per_s(em, &s, f, x).abs())
                .filter(|r| r.is_finite())
                .fold(0.0, f64::max)
                * s.dt_s;
            for (i, &x) in socs.iter().enumerate() {
                for (j, &f) in u.iter().enumerate() {
                    let old = s.dt_s * soc_rate_per_s(em, &s, f, x);
                    let new = out[i * row + j];
                    if old.is_nan() {
                        assert!(new.is_nan(), "stage {s:?} soc {x} F {f}: {new} vs NaN");
                        nan += 1;
                    } else {
                        assert!(
                            (new - old).abs() <= 1e-12 * old.abs().max(scale),
                            "stage {s:?} soc {x} F {f}: {new} vs {old}"
                        );
                        fin += 1;
                    }
                }
                assert!(out[i * row + u.len()..(i + 1) * row]
                    .iter()
                    .all(|&p| p == f64::INFINITY));
            }
        }
        (nan, fin)
    }

    #[test]
    fn grid_table_equals_point_by_point_rates() {
        let q = synthetic_em_map();
        let em = EmMap::new(&q).unwrap();
        let (nan, fin) = assert_table_matches(&em, &test_socs());
        assert!(
            nan > 0 && fin > nan,
            "holes and values both exercised: {nan} NaN, {fin} finite"
        );
        // The hole inside the region at soc 0.35 (gear 1, v 2, F 0) is NaN there and in
        // both neighbouring cells, yet the breakpoints beside it stay defined.
        assert!(em.soc_dot_per_s(1, 2.0, 0.0, 0.35).is_nan());
        assert!(em.soc_dot_per_s(1, 2.0, 0.0, 0.27).is_nan());
        assert!(em.soc_dot_per_s(1, 2.0, 0.0, 0.42).is_nan());
        assert!(em.soc_dot_per_s(1, 2.0, 0.0, 0.2).is_finite());
        assert!(em.soc_dot_per_s(1, 2.0, 0.0, 0.5).is_finite());
        // The hole at the top force (gear 1, v 1, F 1000, soc 0.5) takes that force out of
        // the limits of soc level 0.5 only: the other levels keep their own range, and
        // between 0.35 and 0.5 (where the value blends both levels) the smaller one holds.
        assert_eq!(em.em_force_limits_n(1, 1.0, 0.5).map(|l| l.1), Some(500.0));
        assert_eq!(em.em_force_limits_n(1, 1.0, 0.35).map(|l| l.1), Some(1000.0));
        assert_eq!(em.em_force_limits_n(1, 1.0, 0.4).map(|l| l.1), Some(500.0));
        assert!(em.soc_dot_per_s(1, 1.0, 1000.0, 0.5).is_nan());
        assert!(em.soc_dot_per_s(1, 1.0, 1000.0, 0.42).is_nan());
        assert!(em.soc_dot_per_s(1, 1.0, 1000.0, 0.35).is_finite());
    }

    /// The row at an arbitrary soc from the stage's slice (what the boundary-line search and
    /// the landing read) is the point-by-point rate bit for bit, on and between the
    /// breakpoints, beside the window's edges and where f_EM has holes.
    #[test]
    fn rows_from_the_stage_slice_equal_point_by_point_rates_bit_for_bit() {
        let q = synthetic_em_map();
        let em = EmMap::new(&q).unwrap();
        let grid: Vec<f64> = (0..=60).map(|i| 0.2 + 0.01 * i as f64).collect();
        let rates = SocGridRates::new(&em, &grid).unwrap();
        let u = test_controls();
        let mut scratch = Vec::new();
        let mut table = vec![0.0; grid.len() * u.len()];
        let mut row = vec![0.0; u.len()];
        let (mut used, mut compared) = (0, 0);
        let xs: Vec<f64> = (0..=600)
            .map(|i| 0.2 + 0.001 * i as f64)
            .chain([0.2 + 1e-13, 0.8 - 1e-13])
            .collect();
        for s in test_stages() {
            rates.fill_stage(&em, &s, &u, u.len(), s.dt_s, f64::INFINITY, &mut scratch, &mut table);
            for &x in &xs {
                if !rates.row_at(&em, &s, &u, s.dt_s, &scratch, x, &mut row) {
                    assert_eq!(s.gear, 0, "the slice covers every soc of the window in gear");
                    continue;
                }
                used += 1;
                for (j, &f) in u.iter().enumerate() {
                    let old = s.dt_s * soc_rate_per_s(&em, &s, f, x);
                    assert!(
                        old.to_bits() == row[j].to_bits() || (old.is_nan() && row[j].is_nan()),
                        "stage {s:?} soc {x} F {f}: {} vs {old}",
                        row[j]
                    );
                    compared += 1;
                }
            }
        }
        assert!(used > 0 && compared > used, "{used} rows, {compared} values");
    }

    #[test]
    fn maps_without_breakpoints_have_no_table() {
        let em = super::super::analytic::LosslessBattery {
            energy_j: 1e6,
            f_max_n: 100.0,
        };
        assert!(SocGridRates::new(&em, &[0.5]).is_none());
    }

    #[test]
    fn locate_in_brackets_like_the_axis() {
        let b = [0.2, 0.35, 0.5, 0.8];
        assert_eq!(locate_in_ref(&b, 0.35), Some((1, 0.0)));
        assert_eq!(locate_in_ref(&b, 0.8), Some((3, 0.0)));
        assert_eq!(locate_in_ref(&b, 0.81), None);
        assert_eq!(locate_in_ref(&b, f64::NAN), None);
        let (i, t) = locate_in_ref(&b, 0.65).unwrap();
        assert_eq!(i, 2);
        assert!((t - 0.5).abs() < 1e-12);
    }

    fn locate_in_ref(b: &[f64], x: f64) -> Option<(usize, f64)> {
        super::super::locate_in(b, x)
    }
}
