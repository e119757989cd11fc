//! Forward simulation of a (black-box) dynamic model over a drive cycle,
//! through [`BoundModel`] only: the reference is fed at a communication step,
//! the model integrates inside, and the roles of interest are recorded.

use crate::cycle::DriveCycle;
use crate::model::{BoundModel, Role};
use crate::{Error, Result};

/// Options of [`run_cycle`].
#[derive(Debug, Clone, PartialEq)]
pub struct CycleRunOptions {
    /// Communication step [s] (> 0): inputs are held for this long (the model may sub-step).
    pub comm_step_s: f64,
    /// Model signals (by the model's own names) recorded in addition to the roles.
    pub extra_signals: Vec<String>,
    /// Input roles forced to a value for the whole run (e.g. `IceEnable = 1`, `EmEnable = 0`).
    pub overrides: Vec<(Role, f64)>,
    /// Initial soc, set through `SocInitial` after the reset when the role is bound.
    pub soc_initial: Option<f64>,
    /// Stop after this many seconds of cycle time (`None` = the whole cycle).
    pub max_time_s: Option<f64>,
}

impl Default for CycleRunOptions {
    fn default() -> Self {
        CycleRunOptions {
            comm_step_s: 0.1,
            extra_signals: Vec::new(),
            overrides: Vec::new(),
            soc_initial: None,
            max_time_s: None,
        }
    }
}

/// A recorded run, one entry per communication instant (t = 0 included).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CycleRun {
    pub time_s: Vec<f64>,
    /// Reference speed v_r [m/s].
    pub v_ref_mps: Vec<f64>,
    /// Wheel speed v_w [m/s].
    pub v_w_mps: Vec<f64>,
    /// Wheel force F_w [N].
    pub f_w_n: Vec<f64>,
    /// Engaged gear (NaN when the role is unbound).
    pub gear: Vec<f64>,
    /// Fuel flow [kg/s].
    pub fuel_flow_kg_s: Vec<f64>,
    /// soc, when bound.
    pub soc: Option<Vec<f64>>,
    /// d soc/dt [1/s], when bound.
    pub soc_dot: Option<Vec<f64>>,
    /// The extra signals asked for, in the order asked.
    pub extra: Vec<(String, Vec<f64>)>,
    /// Wall-clock time spent stepping the model [s].
    pub wall_s: f64,
}

impl CycleRun {
    /// An extra signal's trace by name.
    pub fn extra(&self, name: &str) -> Option<&[f64]> {
        self.extra.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_slice())
    }

    /// Fuel used [kg]: trapezoidal integral of the fuel flow.
    pub fn fuel_kg(&self) -> f64 {
        trapz(&self.time_s, &self.fuel_flow_kg_s)
    }

    /// Distance driven [m]: trapezoidal integral of the wheel speed.
    pub fn distance_m(&self) -> f64 {
        trapz(&self.time_s, &self.v_w_mps)
    }

    /// Simulated time [s].
    pub fn duration_s(&self) -> f64 {
        self.time_s.last().copied().unwrap_or(0.0) - self.time_s.first().copied().unwrap_or(0.0)
    }
}

/// Trapezoidal integral of `y` over `t`.
pub fn trapz(t: &[f64], y: &[f64]) -> f64 {
    t.windows(2)
        .zip(y.windows(2))
        .map(|(t, y)| 0.5 * (y[0] + y[1]) * (t[1] - t[0]))
        .sum()
}

/// Drive `model` over `cycle`: reset, apply `soc_initial` and the overrides, then at every
/// communication step set the reference speed and slope (their values at the step's end, as
/// a driver looking one step ahead) and advance. Needs `SpeedRef`, `WheelSpeed`, `WheelForce`
/// and `FuelFlow`; `SlopeRef`, `Gear`, `Soc`, `SocDot` are used when bound.
pub fn run_cycle(model: &mut BoundModel, cycle: &DriveCycle, opts: &CycleRunOptions) -> Result<CycleRun> {
    let dt = opts.comm_step_s;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(Error::config(
            "run options",
            "comm_step_s",
            format!("{dt} must be finite and > 0"),
        ));
    }
    model.require(
        &[Role::SpeedRef, Role::WheelSpeed, Role::WheelForce, Role::FuelFlow],
        "running a drive cycle",
    )?;
    if cycle.time_s.len() < 2 {
        return Err(Error::InvalidCycle {
            cycle: cycle.name.clone(),
            index: 0,
            message: "fewer than 2 samples".into(),
        });
    }
    let mut extra_idx = Vec::with_capacity(opts.extra_signals.len());
    for name in &opts.extra_signals {
        let i = model.model().signal_index(name).ok_or_else(|| Error::UnknownSignal {
            model: model.name().to_string(),
            signal: name.clone(),
        })?;
        extra_idx.push(i);
    }
    for (role, _) in &opts.overrides {
        if !role.is_input() {
            return Err(Error::Causality {
                model: model.name().to_string(),
                signal: role.key().to_string(),
                actual: "not an input role".into(),
                wanted: "an override".into(),
            });
        }
    }
    model.reset()?;
    if let Some(s) = opts.soc_initial {
        model.set_if_bound(Role::SocInitial, s)?;
    }
    for (role, value) in &opts.overrides {
        model.set(*role, *value)?;
    }
    let t0 = cycle.time_s[0];
    let mut t_end = cycle.time_s[cycle.time_s.len() - 1] - t0;
    if let Some(m) = opts.max_time_s {
        t_end = t_end.min(m.max(0.0));
    }
    let n = (t_end / dt - 1e-9).ceil().max(0.0) as usize;
    let has_slope = model.has(Role::SlopeRef) && !opts.overrides.iter().any(|(r, _)| *r == Role::SlopeRef);
    let has_soc = model.has(Role::Soc);
    let has_soc_dot = model.has(Role::SocDot);
    let mut run = CycleRun {
        soc: has_soc.then(|| Vec::with_capacity(n + 1)),
        soc_dot: has_soc_dot.then(|| Vec::with_capacity(n + 1)),
        extra: opts
            .extra_signals
            .iter()
            .map(|s| (s.clone(), Vec::with_capacity(n + 1)))
            .collect(),
        ..CycleRun::default()
    };
    let record = |model: &BoundModel, run: &mut CycleRun, t: f64, vr: f64| {
        record_sample(model, run, t, vr, &extra_idx, &opts.extra_signals)
    };
    let v0 = cycle.speed_at(t0);
    model.set(Role::SpeedRef, v0)?;
    if has_slope {
        model.set(Role::SlopeRef, cycle.slope_at(t0))?;
    }
    record(model, &mut run, 0.0, v0)?;
    let start = std::time::Instant::now();
    for k in 0..n {
        let t_next = ((k + 1) as f64 * dt).min(t_end);
        let h = t_next - k as f64 * dt;
        let vr = cycle.speed_at(t0 + t_next);
        model.set(Role::SpeedRef, vr)?;
        if has_slope {
            model.set(Role::SlopeRef, cycle.slope_at(t0 + t_next))?;
        }
        model.step(h)?;
        record(model, &mut run, t_next, vr)?;
    }
    run.wall_s = start.elapsed().as_secs_f64();
    Ok(run)
}

/// Append one sample to `run`: time, reference, the standard role signals (soc and
/// d soc/dt where `run` records them) and the extra signals at model indices `extra_idx`.
pub(crate) fn record_sample(
    model: &BoundModel,
    run: &mut CycleRun,
    t: f64,
    vr: f64,
    extra_idx: &[usize],
    extra_names: &[String],
) -> Result<()> {
    run.time_s.push(t);
    run.v_ref_mps.push(vr);
    run.v_w_mps.push(model.get(Role::WheelSpeed)?);
    run.f_w_n.push(model.get(Role::WheelForce)?);
    run.gear.push(if model.has(Role::Gear) {
        model.get(Role::Gear)?
    } else {
        f64::NAN
    });
    run.fuel_flow_kg_s.push(model.get(Role::FuelFlow)?);
    if let Some(s) = run.soc.as_mut() {
        s.push(model.get(Role::Soc)?);
    }
    if let Some(s) = run.soc_dot.as_mut() {
        s.push(model.get(Role::SocDot)?);
    }
    for (k, &i) in extra_idx.iter().enumerate() {
        let v = model.model().get(i).map_err(|e| Error::Model {
            model: model.name().to_string(),
            message: format!("get {}: {}", extra_names[k], e.0),
        })?;
        run.extra[k].1.push(v);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapz_is_exact_for_linear() {
        assert!((trapz(&[0.0, 1.0, 3.0], &[0.0, 1.0, 3.0]) - 4.5).abs() < 1e-12);
    }
}
