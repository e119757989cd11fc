//! Why the headline differs from the paper's: the same optimum with one
//! assumption changed at a time, each a measured figure (paper Section 6.1:
//! "the quasi-static model is oversimplified and lower fuel improvement is to
//! be expected if … the frequent ICE on/off … are penalized").
//! * no electric driving: the engine runs whenever the wheels need traction
//!   (stop-start and regeneration stay): what the free on/off buys beyond them;
//! * half the machine: the EM force limits halved;
//! * half the soc window: the battery's usable range halved (around soc_0 and the target);
//! * the conventional car's idling: its fuel at standstill and in neutral.

use serde::{Deserialize, Serialize};

use super::{optimize_parallel, DpSetup};
use crate::quasistatic::{FuelMap, Run, SocMap, Stage};

/// f_EM with its force limits scaled (the machine's torque and power alike).
pub struct ScaledMachine<'a> {
    pub inner: &'a dyn SocMap,
    pub scale: f64,
}

impl SocMap for ScaledMachine<'_> {
    fn soc_dot_per_s(&self, gear: u32, v_mps: f64, f_em_n: f64, soc: f64) -> f64 {
        match self.em_force_limits_n(gear, v_mps, soc) {
            Some((lo, hi)) if f_em_n >= lo - 1e-6 && f_em_n <= hi + 1e-6 => {
                self.inner.soc_dot_per_s(gear, v_mps, f_em_n, soc)
            }
            _ if f_em_n == 0.0 => self.inner.soc_dot_per_s(gear, v_mps, 0.0, soc),
            _ => f64::NAN,
        }
    }
    fn em_force_limits_n(&self, gear: u32, v_mps: f64, soc: f64) -> Option<(f64, f64)> {
        self.inner
            .em_force_limits_n(gear, v_mps, soc)
            .map(|(lo, hi)| (self.scale * lo, self.scale * hi))
    }
    fn soc_breakpoints(&self) -> Option<&[f64]> {
        self.inner.soc_breakpoints()
    }
    fn locate_soc(&self, soc: f64) -> Option<(usize, f64)> {
        self.inner.locate_soc(soc)
    }
    fn no_traction_drain_per_s(&self, gear: u32, v_mps: f64, soc: f64) -> Option<f64> {
        self.inner.no_traction_drain_per_s(gear, v_mps, soc)
    }
}

/// One assumption changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    /// Short name (`no_electric_driving`, `half_machine`, `half_soc_window`).
    pub name: String,
    /// What was changed, in words.
    pub description: String,
    /// The optimum's fuel [kg] and l/100 km, and final soc; None with `error` when unsolvable.
    pub fuel_kg: Option<f64>,
    pub fuel_l_per_100km: Option<f64>,
    pub soc_final: Option<f64>,
    pub error: Option<String>,
}

/// The optimum with each assumption of the module docs changed (same stages, maps,
/// grids and final soc as `setup`).
pub fn assumption_variants(stages: &[Stage], fuel: &dyn FuelMap, em: &dyn SocMap, setup: &DpSetup) -> Vec<Variant> {
    let half = ScaledMachine { inner: em, scale: 0.5 };
    // Half the width, centred between soc_0 and the target (so it holds both), inside the window.
    let half_w = 0.5 * (setup.soc_max - setup.soc_min);
    let target = match setup.final_soc {
        super::FinalSoc::Exact { soc_f } | super::FinalSoc::Penalty { soc_f, .. } => soc_f,
    };
    let centre = (0.5 * (setup.soc_initial + target)).clamp(setup.soc_min + 0.5 * half_w, setup.soc_max - 0.5 * half_w);
    // The same soc step (half the points), so the DP's resolution does not change with the window.
    let narrow = DpSetup {
        soc_min: centre - 0.5 * half_w,
        soc_max: centre + 0.5 * half_w,
        soc_points: (setup.soc_points.saturating_sub(1) / 2).max(2) + 1,
        ..*setup
    };
    let cases: [(&str, String, &dyn SocMap, DpSetup); 3] = [
        (
            "no_electric_driving",
            "engine on whenever the wheels need traction (stop-start and regeneration kept)".to_string(),
            em,
            DpSetup {
                electric_driving: false,
                ..*setup
            },
        ),
        ("half_machine", "machine force limits halved".to_string(), &half, *setup),
        (
            "half_soc_window",
            format!("soc window halved to [{:.3}, {:.3}]", narrow.soc_min, narrow.soc_max),
            em,
            narrow,
        ),
    ];
    cases
        .into_iter()
        .map(
            |(name, description, m, s)| match optimize_parallel(stages, fuel, m, &s) {
                Ok(o) => Variant {
                    name: name.to_string(),
                    description,
                    fuel_kg: Some(o.run.fuel_kg),
                    fuel_l_per_100km: Some(o.run.l_per_100km()),
                    soc_final: Some(o.run.soc_final()),
                    error: None,
                },
                Err(e) => Variant {
                    name: name.to_string(),
                    description,
                    fuel_kg: None,
                    fuel_l_per_100km: None,
                    soc_final: None,
                    error: Some(e.to_string()),
                },
            },
        )
        .collect()
}

/// What the engine does over a hybrid run: starts (off → on between stages)
/// and the share of the distance driven with traction but no engine.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EngineUse {
    pub starts: usize,
    /// Distance with F_w > 0 and the engine off over the distance with F_w > 0.
    pub electric_traction_share: f64,
    /// Stages with the engine on.
    pub on_stages: usize,
}

/// The engine's starts and electric share of a quasi-static run.
pub fn engine_use(stages: &[Stage], run: &Run) -> EngineUse {
    let mut starts = 0;
    let mut was_on = false;
    let (mut ev, mut traction) = (0.0, 0.0);
    let mut on_stages = 0;
    for (s, sp) in stages.iter().zip(&run.split) {
        let on = sp.f_ice_n > 0.0;
        if on && !was_on {
            starts += 1;
        }
        was_on = on;
        on_stages += usize::from(on);
        if s.f_w_n > 0.0 && !s.standstill() {
            let d = s.v_mps * s.dt_s;
            traction += d;
            if !on {
                ev += d;
            }
        }
    }
    EngineUse {
        starts,
        electric_traction_share: if traction > 0.0 { ev / traction } else { 0.0 },
        on_stages,
    }
}

/// The conventional car's fuel at standstill and in neutral [kg] (what stop-start would save).
pub fn idle_fuel_kg(stages: &[Stage], run: &Run) -> f64 {
    stages
        .iter()
        .zip(&run.fuel_kg_s)
        .filter(|(s, _)| s.standstill() || s.gear == 0)
        .map(|(s, m)| m * s.dt_s)
        .sum()
}

/// The largest force × speed f_EM's limits allow over the gears and speeds (a
/// stand-in for the machine's peak power at the wheels) [W], at soc `soc`.
pub fn machine_peak_power_w(em: &dyn SocMap, gears: &[u32], v_max: f64, soc: f64) -> f64 {
    let mut best = 0.0;
    for &g in gears {
        for i in 0..=200 {
            let v = v_max * f64::from(i) / 200.0;
            if let Some((_, hi)) = em.em_force_limits_n(g, v, soc) {
                let p = hi * v;
                if p > best {
                    best = p;
                }
            }
        }
    }
    best
}
