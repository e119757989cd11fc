//! The optimum checked on the real thing: the optimal split commanded into the
//! dynamic model over the cycle (roles `split_command_enable`,
//! `split_em_force`, `ice_enable`), and the conversion of a recorded run into
//! the [`Trace`] the quasi-static model is driven by.

use crate::cycle::DriveCycle;
use crate::model::{BoundModel, Role};
use crate::quasistatic::{Stage, Trace};
use crate::sim::CycleRun;
use crate::{Error, Result};

/// Negative wheel speeds down to this [m/s] are read as standstill.
pub const ROLLBACK_TOL_MPS: f64 = 0.1;

/// A recorded dynamic run as a trace (gear, soc and fuel flow included).
/// Needs the `gear` role to have been bound during the run.
pub fn trace_from_run(run: &CycleRun, name: &str) -> Result<Trace> {
    let mut gear = Vec::with_capacity(run.gear.len());
    for (i, &g) in run.gear.iter().enumerate() {
        if !(g.is_finite() && g >= 0.0) {
            return Err(Error::TraceLacks {
                trace: name.to_string(),
                what: format!(
                    "gear at t = {} s (role 'gear' unbound or not finite); the quasi-static model needs the gear sequence",
                    run.time_s.get(i).copied().unwrap_or(f64::NAN)
                ),
            });
        }
        gear.push(g.round() as u32);
    }
    // A model that stops may roll back by a few mm/s before its brakes hold;
    // the quasi-static model drives forwards only, so that is read as standstill.
    let v_w_mps = run
        .v_w_mps
        .iter()
        .map(|&v| if (-ROLLBACK_TOL_MPS..0.0).contains(&v) { 0.0 } else { v })
        .collect();
    let t = Trace {
        name: name.to_string(),
        time_s: run.time_s.clone(),
        v_w_mps,
        f_w_n: run.f_w_n.clone(),
        gear,
        fuel_kg_s: Some(run.fuel_flow_kg_s.clone()),
        soc: run.soc.clone(),
    };
    t.validate()?;
    Ok(t)
}

/// The optimum to replay: per stage the EM and engine forces, and the optimal
/// soc at the stage boundaries (`soc.len() == stages.len() + 1`).
#[derive(Debug, Clone, Copy)]
pub struct SplitPlan<'a> {
    pub stages: &'a [Stage],
    pub f_em_n: &'a [f64],
    pub f_ice_n: &'a [f64],
    pub soc: &'a [f64],
}

/// Gain of the soc tracking of the replay [N of EM force per unit soc error].
/// The dynamic model's machine and battery differ a little from f_EM, and an
/// open-loop replay of the optimal forces drifts away from the optimal soc
/// over a cycle; 20 kN per unit soc corrects a 0.01 error with 200 N.
pub const REPLAY_SOC_GAIN_N: f64 = 20_000.0;

/// The soc correction of the replay is at most this share of the planned engine force.
pub const REPLAY_CORRECTION_SHARE: f64 = 0.3;

/// The speed tolerance of the regulatory drive-cycle tests [m/s]: ±2 km/h (UN
/// R83/R101 and WLTP, 40 CFR 86.115). A replay that falls further behind the
/// cycle than this hands the split back to the model's own controller until it
/// is within the tolerance again: a planned split the dynamic model cannot give
/// (the engine at full load while the machine charges, in a shift transient the
/// quasi-static model does not have) must not make the car miss the cycle.
pub const CYCLE_SPEED_TOLERANCE_MPS: f64 = 2.0 / 3.6;

/// Replays an optimum in the dynamic model over `cycle`: the model's driver
/// follows the cycle as in [`crate::sim::run_cycle`], and the split follows the
/// plan. Engine on in the plan and running in the model: the EM force is
/// commanded (corrected by [`REPLAY_SOC_GAIN_N`] towards the planned soc) and
/// the engine makes up the rest of what the driver asks. Engine on in the plan
/// but not yet running in the model (cranking, or held off by the model's
/// minimum on/off time): the model's own split, engine enabled. Pure electric
/// driving: the engine held off and the model's own split lets the EM follow
/// the driver (a fixed EM force would leave the driver's corrections to
/// nobody). Braking and standstill: the planned (regenerating) EM force, engine
/// off. Whenever the car lags the cycle by more than
/// [`CYCLE_SPEED_TOLERANCE_MPS`], the model's own split (engine as planned).
/// Returns the recorded run.
pub fn replay_split(
    model: &mut BoundModel,
    cycle: &DriveCycle,
    plan: &SplitPlan<'_>,
    soc_initial: f64,
    comm_step_s: f64,
) -> Result<CycleRun> {
    let SplitPlan {
        stages,
        f_em_n,
        f_ice_n,
        soc: soc_plan,
    } = *plan;
    model.require(
        &[
            Role::SpeedRef,
            Role::WheelSpeed,
            Role::WheelForce,
            Role::FuelFlow,
            Role::SplitCommandEnable,
            Role::SplitEmForce,
            Role::IceEnable,
        ],
        "replaying the optimal power split",
    )?;
    if stages.is_empty()
        || f_em_n.len() != stages.len()
        || f_ice_n.len() != stages.len()
        || soc_plan.len() != stages.len() + 1
    {
        return Err(Error::LengthMismatch(format!(
            "replay: {} stages, {} EM forces, {} engine forces, {} soc values",
            stages.len(),
            f_em_n.len(),
            f_ice_n.len(),
            soc_plan.len()
        )));
    }
    let dt = comm_step_s;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(Error::config(
            "study",
            "simplify.comm_step_s",
            format!("{dt} must be > 0"),
        ));
    }
    model.reset()?;
    model.set_if_bound(Role::SocInitial, soc_initial)?;
    model.set(Role::SplitCommandEnable, 1.0)?;
    let t0 = cycle.time_s[0];
    let t_end = cycle.time_s[cycle.time_s.len() - 1] - t0;
    let n = (t_end / dt - 1e-9).ceil().max(0.0) as usize;
    let has_slope = model.has(Role::SlopeRef);
    let has_soc = model.has(Role::Soc);
    let mut run = CycleRun {
        soc: has_soc.then(|| Vec::with_capacity(n + 1)),
        ..CycleRun::default()
    };
    let record = |model: &BoundModel, run: &mut CycleRun, t: f64, vr: f64| {
        crate::sim::record_sample(model, run, t, vr, &[], &[])
    };
    let stage_at = |t: f64| -> usize {
        let k = stages.partition_point(|s| s.t_s <= t + 1e-9);
        k.saturating_sub(1).min(stages.len() - 1)
    };
    // Engine on: the EM force is commanded and the engine makes up the rest of
    // whatever the driver asks. Pure electric driving: the engine is held off
    // and the model's own split lets the EM follow the driver, since a fixed
    // EM force would leave the driver's corrections to nobody. Braking and
    // standstill: the (regenerating) EM force is commanded, the engine off.
    let has_ice_on = model.has(Role::IceOn);
    let command = |model: &mut BoundModel, t: f64, v_ref: f64| -> Result<()> {
        let k = stage_at(t);
        let engine_on = f_ice_n[k] > 0.0;
        let electric = !engine_on && stages[k].f_w_n > 0.0 && !stages[k].standstill();
        let running = !has_ice_on || model.get(Role::IceOn)? > 0.5;
        let lagging = v_ref - model.get(Role::WheelSpeed)? > CYCLE_SPEED_TOLERANCE_MPS;
        let own_split = electric || (engine_on && !running) || lagging;
        let mut f_em = f_em_n[k];
        if engine_on && running && has_soc {
            let s = &stages[k];
            let w = ((t - s.t_s) / s.dt_s).clamp(0.0, 1.0);
            let planned = soc_plan[k] + w * (soc_plan[k + 1] - soc_plan[k]);
            // Bounded so that charging harder never asks the engine for much
            // more than the plan gave it (it may be near full load).
            let room = REPLAY_CORRECTION_SHARE * f_ice_n[k];
            f_em += (REPLAY_SOC_GAIN_N * (model.get(Role::Soc)? - planned)).clamp(-room, room);
        }
        model.set(Role::SplitCommandEnable, if own_split { 0.0 } else { 1.0 })?;
        model.set(Role::SplitEmForce, f_em)?;
        model.set(Role::IceEnable, if engine_on { 1.0 } else { 0.0 })?;
        Ok(())
    };
    let v0 = cycle.speed_at(t0);
    model.set(Role::SpeedRef, v0)?;
    if has_slope {
        model.set(Role::SlopeRef, cycle.slope_at(t0))?;
    }
    command(model, t0, v0)?;
    record(model, &mut run, 0.0, v0)?;
    let start = std::time::Instant::now();
    for k in 0..n {
        let t = k as f64 * dt;
        let t_next = ((k + 1) as f64 * dt).min(t_end);
        let vr = cycle.speed_at(t0 + t_next);
        model.set(Role::SpeedRef, vr)?;
        if has_slope {
            model.set(Role::SlopeRef, cycle.slope_at(t0 + t_next))?;
        }
        command(model, stages[0].t_s + t, vr)?;
        model.step(t_next - t)?;
        record(model, &mut run, t_next, vr)?;
    }
    run.wall_s = start.elapsed().as_secs_f64();
    Ok(run)
}
