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

/// The acceptance of a replay (issue 12): the final soc within this of the target [1]...
pub const ACCEPT_SOC_FINAL: f64 = 0.02;
/// ...never beyond the soc window by more than this [1]...
pub const ACCEPT_SOC_WINDOW_MARGIN: f64 = 0.01;
/// ...speed-error RMS below this [km/h]...
pub const ACCEPT_SPEED_RMS_KMH: f64 = 2.0;
/// ...and the charge-corrected fuel within this of the DP's prediction [%].
pub const ACCEPT_FUEL_PERCENT: f64 = 3.0;

/// What [`replay_modal`] needs beside the plan.
#[derive(Debug, Clone)]
pub struct ModalReplaySettings {
    pub soc_initial: f64,
    /// The study's target final soc.
    pub soc_target: f64,
    /// The study's soc window.
    pub soc_min: f64,
    pub soc_max: f64,
    /// Communication step [s] (the study's `simplify.comm_step_s`).
    pub comm_step_s: f64,
    /// The study's charge correction (one-state DP's regression), for the corrected fuel.
    pub charge: Option<super::charge::ChargeCorrection>,
    /// Whether the switching costs the plan was charged are physical (each measured through the
    /// model, or zero): then the fuel they stand for belongs to the prediction the replay is held
    /// to; a penalty chosen for drivability does not (the prediction is the plan's fuel alone).
    pub switching_physical: bool,
}

/// How a replay of a plan went (issue 12 item 5).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayReport {
    /// Fuel the dynamic model burned [kg] (trapezoid over the communication samples).
    pub fuel_kg: f64,
    pub distance_m: f64,
    pub fuel_l_per_100km: f64,
    pub soc_initial: f64,
    pub soc_final: f64,
    pub soc_target: f64,
    /// soc_final − soc_target.
    pub soc_final_error: f64,
    /// The fuel corrected to net battery energy zero [kg] (None: no correction known).
    pub corrected_fuel_kg: Option<f64>,
    /// The plan's quasi-static fuel [kg] and the DP's criterion (fuel + switching costs) [kg].
    pub plan_fuel_kg: f64,
    pub plan_criterion_kg: f64,
    /// The prediction the replay is held to [kg]: the plan's fuel corrected to the reference soc
    /// from its own final soc, plus the fuel of its switches when their costs are physical
    /// ([`ModalReplaySettings::switching_physical`]).
    pub predicted_corrected_kg: Option<f64>,
    /// (corrected replay fuel − prediction) / prediction [%].
    pub corrected_vs_plan_percent: Option<f64>,
    /// Largest shortfall behind the cycle [km/h] and when [s]; RMS of v_ref − v_w [km/h].
    pub worst_speed_deficit_kmh: f64,
    pub worst_speed_deficit_t_s: f64,
    pub speed_error_rms_kmh: f64,
    /// Lowest and highest soc, when, and the time below soc_min / above soc_max [s].
    pub soc_excursion: super::charge::SocExcursion,
    /// Time the split was handed back to the model's own controller because the car lagged the
    /// cycle by more than [`CYCLE_SPEED_TOLERANCE_MPS`] [s], and how many times it was.
    pub handed_back_s: f64,
    pub handed_back_count: usize,
    /// Engine starts the plan has and the model made (x_ICE rising; None without `ice_on`).
    pub planned_starts: usize,
    pub replayed_starts: Option<usize>,
    /// Time the model's engine was off where the plan has it on, and on where the plan has it
    /// off [s] (None without `ice_on`).
    pub engine_on_planned_off_s: Option<f64>,
    pub engine_off_planned_on_s: Option<f64>,
    /// Whether the gear was commanded (gears optimised and `gear_request` bound), and the time the
    /// model's gear differed from a planned gear ≥ 1 [s] (None: not commanded or no `gear`).
    pub gears_commanded: bool,
    pub gear_differs_s: Option<f64>,
    /// What the reader must know (e.g. a planned neutral, which `gear_request` cannot command).
    pub notes: Vec<String>,
}

/// One check of the acceptance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayAcceptance {
    pub soc_final_ok: bool,
    pub soc_window_ok: bool,
    pub speed_rms_ok: bool,
    /// None: no charge correction, so no corrected fuel.
    pub fuel_ok: Option<bool>,
}

impl ReplayReport {
    /// The acceptance with the study's soc window [soc_min, soc_max].
    pub fn acceptance(&self, soc_min: f64, soc_max: f64) -> ReplayAcceptance {
        ReplayAcceptance {
            soc_final_ok: self.soc_final_error.abs() <= ACCEPT_SOC_FINAL,
            soc_window_ok: self.soc_excursion.soc_min >= soc_min - ACCEPT_SOC_WINDOW_MARGIN
                && self.soc_excursion.soc_max <= soc_max + ACCEPT_SOC_WINDOW_MARGIN,
            speed_rms_ok: self.speed_error_rms_kmh < ACCEPT_SPEED_RMS_KMH,
            fuel_ok: self.corrected_vs_plan_percent.map(|p| p.abs() <= ACCEPT_FUEL_PERCENT),
        }
    }
}

/// A replayed plan: the recorded run (with `ice_on`, `own_split` and `soc_planned` among its
/// extra signals) and its report.
#[derive(Debug, Clone)]
pub struct ModalReplay {
    pub run: CycleRun,
    pub report: ReplayReport,
}

/// Replays a multi-state plan ([`super::multistate::ModalOptimum`]) in the dynamic model over
/// `cycle` (issue 12 item 5): per stage the planned engine state through `ice_enable` and, when
/// the plan chose its gears, the planned gear through `gear_request` (a planned neutral is left
/// to the model's own schedule: the role has no value for neutral; said in the notes).
///
/// * Engine on in the plan: the split commanded, F_EM as planned plus the soc tracking of
///   [`REPLAY_SOC_GAIN_N`] once the engine runs (bounded by [`REPLAY_CORRECTION_SHARE`] of the
///   planned engine force), the engine giving the rest of what the driver asks. While it cranks
///   the command stands: the model does in a start what it does, which is what
///   [`super::switching`] measured as the start's cost.
/// * Engine off in traction: the engine held off, the model's own split (the machine follows the
///   driver). Braking and standstill: the planned (regenerating) EM force, engine off.
/// * Whenever the car lags the cycle by more than [`CYCLE_SPEED_TOLERANCE_MPS`], the model's own
///   split (engine and gear as planned), counted in the report.
///
/// `stages` are the plan's stages (`plan.run`, `plan.engine_on`, ... have one entry per stage).
pub fn replay_modal(
    model: &mut BoundModel,
    cycle: &DriveCycle,
    stages: &[Stage],
    plan: &super::multistate::ModalOptimum,
    settings: &ModalReplaySettings,
) -> Result<ModalReplay> {
    model.require(
        &[
            Role::SpeedRef,
            Role::WheelSpeed,
            Role::WheelForce,
            Role::FuelFlow,
            Role::Soc,
            Role::SplitCommandEnable,
            Role::SplitEmForce,
            Role::IceEnable,
        ],
        "replaying the multi-state plan",
    )?;
    let n_st = stages.len();
    if n_st == 0
        || plan.f_em_n.len() != n_st
        || plan.engine_on.len() != n_st
        || plan.gear.len() != n_st
        || plan.run.split.len() != n_st
        || plan.run.soc.len() != n_st + 1
    {
        return Err(Error::LengthMismatch(format!(
            "replay of the multi-state plan: {n_st} stages, {} EM forces, {} engine states, {} gears, {} splits, \
             {} soc values",
            plan.f_em_n.len(),
            plan.engine_on.len(),
            plan.gear.len(),
            plan.run.split.len(),
            plan.run.soc.len()
        )));
    }
    let dt = settings.comm_step_s;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(Error::config(
            "study",
            "simplify.comm_step_s",
            format!("{dt} must be > 0"),
        ));
    }
    if cycle.time_s.len() < 2 {
        return Err(Error::InvalidCycle {
            cycle: cycle.name.clone(),
            index: 0,
            message: "fewer than 2 samples".to_string(),
        });
    }
    let mut notes = Vec::new();
    let command_gears = plan.gears_optimised;
    if command_gears {
        model.require(
            &[Role::GearRequest],
            "commanding the planned gears (optimize.states with \"gear\")",
        )?;
        if plan.gear.iter().zip(stages).any(|(&g, s)| g == 0 && !s.standstill()) {
            notes.push(
                "the plan puts the gearbox in neutral while moving; gear_request cannot command neutral (0 is the \
                 model's own schedule), so those stages ran in the gear the model chose"
                    .to_string(),
            );
        }
    }
    let has_ice_on = model.has(Role::IceOn);
    let has_gear = model.has(Role::Gear);
    let has_slope = model.has(Role::SlopeRef);
    model.reset()?;
    model.set_if_bound(Role::SocInitial, settings.soc_initial)?;
    model.set_if_bound(Role::GearRequest, 0.0)?;
    let t0 = cycle.time_s[0];
    let t_end = cycle.time_s[cycle.time_s.len() - 1] - t0;
    let n = (t_end / dt - 1e-9).ceil().max(0.0) as usize;
    let mut run = CycleRun {
        soc: Some(Vec::with_capacity(n + 1)),
        extra: ["ice_on", "own_split", "soc_planned", "gear_planned"]
            .iter()
            .map(|s| (s.to_string(), Vec::with_capacity(n + 1)))
            .collect(),
        ..CycleRun::default()
    };
    let stage_at = |t: f64| -> usize {
        let k = stages.partition_point(|s| s.t_s <= t + 1e-9);
        k.saturating_sub(1).min(n_st - 1)
    };
    let planned_soc = |t: f64, k: usize| {
        let s = &stages[k];
        let w = ((t - s.t_s) / s.dt_s).clamp(0.0, 1.0);
        plan.run.soc[k] + w * (plan.run.soc[k + 1] - plan.run.soc[k])
    };
    // returns whether the split was handed back
    let command = |model: &mut BoundModel, t: f64, v_ref: f64| -> Result<bool> {
        let k = stage_at(t);
        let s = &stages[k];
        let on = plan.engine_on[k];
        let f_ice = plan.run.split[k].f_ice_n;
        if command_gears {
            model.set(Role::GearRequest, f64::from(plan.gear[k]))?;
        }
        let lagging = v_ref - model.get(Role::WheelSpeed)? > CYCLE_SPEED_TOLERANCE_MPS;
        let traction = s.f_w_n > 0.0 && !s.standstill();
        let own = lagging || (!on && traction);
        let mut f_em = plan.f_em_n[k];
        let running = !has_ice_on || model.get(Role::IceOn)? > 0.5;
        if on && running && !own {
            let room = REPLAY_CORRECTION_SHARE * f_ice.max(0.0);
            f_em += (REPLAY_SOC_GAIN_N * (model.get(Role::Soc)? - planned_soc(t, k))).clamp(-room, room);
        }
        model.set(Role::SplitCommandEnable, if own { 0.0 } else { 1.0 })?;
        model.set(Role::SplitEmForce, f_em)?;
        model.set(Role::IceEnable, if on { 1.0 } else { 0.0 })?;
        Ok(lagging)
    };
    let record = |model: &BoundModel, run: &mut CycleRun, t: f64, vr: f64, own: bool| -> Result<()> {
        crate::sim::record_sample(model, run, t, vr, &[], &[])?;
        let k = stage_at(stages[0].t_s + t);
        let ice = if has_ice_on { model.get(Role::IceOn)? } else { f64::NAN };
        run.extra[0].1.push(ice);
        run.extra[1].1.push(if own { 1.0 } else { 0.0 });
        run.extra[2].1.push(planned_soc(stages[0].t_s + t, k));
        run.extra[3].1.push(f64::from(plan.gear[k]));
        Ok(())
    };
    let v0 = cycle.speed_at(t0);
    model.set(Role::SpeedRef, v0)?;
    if has_slope {
        model.set(Role::SlopeRef, cycle.slope_at(t0))?;
    }
    let mut own = command(model, stages[0].t_s, v0)?;
    record(model, &mut run, 0.0, v0, own)?;
    let start = std::time::Instant::now();
    for k in 0..n {
        let t = k as f64 * dt;
        let t_next = ((k + 1) as f64 * dt).min(t_end);
        let vr = cycle.speed_at(t0 + t_next);
        model.set(Role::SpeedRef, vr)?;
        if has_slope {
            model.set(Role::SlopeRef, cycle.slope_at(t0 + t_next))?;
        }
        own = command(model, stages[0].t_s + t, vr)?;
        model.step(t_next - t)?;
        record(model, &mut run, t_next, vr, own)?;
    }
    run.wall_s = start.elapsed().as_secs_f64();
    let report = modal_report(
        &run,
        stages,
        plan,
        settings,
        command_gears && has_gear,
        has_ice_on,
        notes,
    );
    Ok(ModalReplay { run, report })
}

/// The report of a recorded replay (see [`ReplayReport`]).
fn modal_report(
    run: &CycleRun,
    stages: &[Stage],
    plan: &super::multistate::ModalOptimum,
    settings: &ModalReplaySettings,
    gear_known: bool,
    has_ice_on: bool,
    notes: Vec<String>,
) -> ReplayReport {
    let fuel_kg = run.fuel_kg();
    let distance_m = run.distance_m();
    let soc = run.soc.as_deref().unwrap_or(&[]);
    let soc_final = soc.last().copied().unwrap_or(f64::NAN);
    let time = &run.time_s;
    let n = time.len();
    // each sample stands for half the interval to either neighbour
    let weight = |i: usize| {
        let l = if i > 0 { 0.5 * (time[i] - time[i - 1]) } else { 0.0 };
        let r = if i + 1 < n { 0.5 * (time[i + 1] - time[i]) } else { 0.0 };
        l + r
    };
    let (mut worst, mut worst_t, mut sq, mut tw) = (f64::NEG_INFINITY, f64::NAN, 0.0, 0.0);
    for (i, &t) in time.iter().enumerate() {
        let e = (run.v_ref_mps[i] - run.v_w_mps[i]) * 3.6;
        if e > worst {
            worst = e;
            worst_t = t;
        }
        let w = weight(i);
        sq += w * e * e;
        tw += w;
    }
    let own = run.extra("own_split").unwrap_or(&[]);
    let mut handed_back_s = 0.0;
    let mut handed_back_count = 0;
    for i in 0..own.len() {
        // the flag of sample i is the command of the step that follows it
        if own[i] > 0.5 && i + 1 < n {
            handed_back_s += time[i + 1] - time[i];
            if i == 0 || own[i - 1] <= 0.5 {
                handed_back_count += 1;
            }
        }
    }
    let stage_at = |t: f64| -> usize {
        let k = stages.partition_point(|s| s.t_s <= stages[0].t_s + t + 1e-9);
        k.saturating_sub(1).min(stages.len() - 1)
    };
    let (mut starts, mut on_off, mut off_on) = (0usize, 0.0, 0.0);
    let mut gear_diff = 0.0;
    let ice = run.extra("ice_on").unwrap_or(&[]);
    for i in 0..n {
        let w = weight(i);
        let k = stage_at(time[i]);
        if has_ice_on {
            let model_on = ice[i] > 0.5;
            if i > 0 && model_on && ice[i - 1] <= 0.5 {
                starts += 1;
            }
            match (plan.engine_on[k], model_on) {
                (false, true) => on_off += w,
                (true, false) => off_on += w,
                _ => {}
            }
        }
        if gear_known && plan.gear[k] > 0 && (run.gear[i].round() - f64::from(plan.gear[k])).abs() > 0.5 {
            gear_diff += w;
        }
    }
    let corrected = settings
        .charge
        .as_ref()
        .and_then(|c| c.corrected_kg(fuel_kg, soc_final));
    let predicted = settings
        .charge
        .as_ref()
        .and_then(|c| c.corrected_kg(plan.run.fuel_kg, plan.run.soc_final()))
        .map(|p| {
            if settings.switching_physical {
                p + (plan.criterion_kg - plan.run.fuel_kg)
            } else {
                p
            }
        });
    ReplayReport {
        fuel_kg,
        distance_m,
        fuel_l_per_100km: crate::quasistatic::l_per_100km(fuel_kg, distance_m),
        soc_initial: settings.soc_initial,
        soc_final,
        soc_target: settings.soc_target,
        soc_final_error: soc_final - settings.soc_target,
        corrected_fuel_kg: corrected,
        plan_fuel_kg: plan.run.fuel_kg,
        plan_criterion_kg: plan.criterion_kg,
        predicted_corrected_kg: predicted,
        corrected_vs_plan_percent: corrected.zip(predicted).map(|(c, p)| 100.0 * (c - p) / p),
        worst_speed_deficit_kmh: worst,
        worst_speed_deficit_t_s: worst_t,
        speed_error_rms_kmh: if tw > 0.0 { (sq / tw).sqrt() } else { f64::NAN },
        soc_excursion: super::charge::soc_excursion(time, soc, settings.soc_min, settings.soc_max),
        handed_back_s,
        handed_back_count,
        planned_starts: plan.starts,
        replayed_starts: has_ice_on.then_some(starts),
        engine_on_planned_off_s: has_ice_on.then_some(on_off),
        engine_off_planned_on_s: has_ice_on.then_some(off_on),
        gears_commanded: plan.gears_optimised,
        gear_differs_s: gear_known.then_some(gear_diff),
        notes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optimize::charge::{ChargeCorrection, ChargeMethod};
    use crate::optimize::multistate::{optimize_modal, GearChoice, ModalOptimum, ModalSetup, SwitchCosts};
    use crate::optimize::switching::{measure_switch_costs, SwitchMeasureSetup};
    use crate::optimize::{DpSetup, FinalSoc};
    use crate::quasistatic::stages_from_trace;
    use crate::sim::{run_cycle, CycleRunOptions};
    use crate::simplify::steady::{SteadyParams, DEFAULT_Z_FLOOR};
    use crate::simplify::testmodel::{StartToy, StartToyParams};

    /// Two trips of 70 s: launch, cruise, brake, stand.
    fn slice() -> DriveCycle {
        let pts = [
            (0.0, 0.0),
            (4.0, 0.0),
            (16.0, 12.0),
            (40.0, 12.0),
            (50.0, 0.0),
            (56.0, 0.0),
            (62.0, 6.0),
            (80.0, 8.0),
            (88.0, 0.0),
            (92.0, 0.0),
        ];
        let t: Vec<f64> = pts.iter().map(|p| p.0).collect();
        let v: Vec<f64> = pts.iter().map(|p| p.1).collect();
        let n = t.len();
        DriveCycle::new("slice", t, v, vec![0.0; n]).unwrap()
    }

    fn bound(p: &StartToyParams) -> BoundModel {
        BoundModel::new(Box::new(StartToy::new(p.clone())), &StartToy::spec()).unwrap()
    }

    struct Case {
        p: StartToyParams,
        plan: ModalOptimum,
        stages: Vec<Stage>,
        settings: ModalReplaySettings,
    }

    /// The plan of the analytic model on the slice (its own maps, exactly), with the switching
    /// costs measured through the model at the cruise speed: a start's fuel and its charge (as
    /// the DP's own soc shift), a stop's and a shift's fuel.
    fn case(gears: GearChoice) -> Case {
        let p = StartToyParams::default();
        let mut m = bound(&p);
        let cycle = slice();
        let own = run_cycle(
            &mut m,
            &cycle,
            &CycleRunOptions {
                comm_step_s: 0.1,
                soc_initial: Some(0.5),
                ..CycleRunOptions::default()
            },
        )
        .unwrap();
        let stages = stages_from_trace(&trace_from_run(&own, "slice").unwrap(), 1.0).unwrap();
        let ms = SwitchMeasureSetup {
            comm_step_s: 0.1,
            soc_level: 0.5,
            steady: SteadyParams {
                z_floor: vec![DEFAULT_Z_FLOOR, DEFAULT_Z_FLOOR, 1.0, 50.0],
                ..SteadyParams::default()
            },
            cap_s: 60.0,
            gears: vec![1, 2, 3, 4],
        };
        let meas = measure_switch_costs(&mut m, &[12.0], &ms).unwrap();
        assert!(meas.start.fuel_kg > 0.0 && meas.start.soc < 0.0, "{meas:?}");
        let costs = SwitchCosts {
            start_kg: meas.start.fuel_kg,
            stop_kg: meas.stop.fuel_kg,
            shift_kg: meas.shift.map_or(0.0, |s| s.fuel_kg),
            start_soc: -meas.start.soc,
        };
        let setup = ModalSetup {
            dp: DpSetup {
                soc_initial: 0.5,
                soc_min: 0.48,
                soc_max: 0.52,
                soc_points: 161,
                control_points: 21,
                final_soc: FinalSoc::Exact { soc_f: 0.5 },
                electric_driving: true,
            },
            gears,
            costs,
            storage: capsimo_dp::CostStorage::F64,
        };
        let plan = optimize_modal(&stages, &p, &p, &setup).unwrap();
        // the marginal fuel of charge of this model: its engine's a1 per joule at the wheels of a
        // lossless machine and battery
        let charge = ChargeCorrection {
            soc_reference: 0.5,
            kg_per_soc: Some(p.fuel_a1 * p.battery_energy_j),
            method: ChargeMethod::None {
                reason: "analytic".to_string(),
            },
            battery_energy_kwh: None,
        };
        Case {
            settings: ModalReplaySettings {
                soc_initial: 0.5,
                soc_target: 0.5,
                soc_min: 0.48,
                soc_max: 0.52,
                comm_step_s: 0.1,
                charge: Some(charge),
                switching_physical: true,
            },
            p,
            plan,
            stages,
        }
    }

    fn check_follows(c: &Case) -> ReplayReport {
        let mut m = bound(&c.p);
        let r = replay_modal(&mut m, &slice(), &c.stages, &c.plan, &c.settings)
            .unwrap()
            .report;
        let dt = c.settings.comm_step_s;
        assert!(
            c.plan.starts >= 1,
            "the plan never starts the engine: {:?}",
            c.plan.engine_on
        );
        // the engine as planned: every start made, off only while it cranks (and for the
        // sample at each switch, which belongs to the stage before)
        assert_eq!(r.replayed_starts, Some(c.plan.starts), "{r:?}");
        let switches = (c.plan.starts + c.plan.stops) as f64;
        let off = r.engine_off_planned_on_s.unwrap();
        let on = r.engine_on_planned_off_s.unwrap();
        assert!(
            off <= c.plan.starts as f64 * c.p.crank_s + switches * dt + 1e-9,
            "{r:?}"
        );
        assert!(on <= switches * dt + 1e-9, "{r:?}");
        assert_eq!((r.handed_back_s, r.handed_back_count), (0.0, 0), "{r:?}");
        // the acceptance
        let a = r.acceptance(c.settings.soc_min, c.settings.soc_max);
        assert!(
            a.soc_final_ok && a.soc_window_ok && a.speed_rms_ok && a.fuel_ok == Some(true),
            "{a:?} {r:?}"
        );
        r
    }

    #[test]
    fn the_replay_follows_the_engine_plan_and_reports_it() {
        let c = case(GearChoice::FromTrace);
        let r = check_follows(&c);
        assert!(!r.gears_commanded && r.gear_differs_s.is_none());
        assert_eq!(r.planned_starts, c.plan.starts);
        assert!((r.soc_final_error - (r.soc_final - 0.5)).abs() < 1e-15);
        // the fuel is the model's own: the same run through run_cycle's integral
        assert!(r.fuel_kg > 0.0 && r.distance_m > 0.0);
    }

    #[test]
    fn the_replay_commands_the_planned_gears() {
        let c = case(GearChoice::Optimize(vec![0, 1, 2, 3, 4]));
        assert!(c.plan.gears_optimised);
        let r = check_follows(&c);
        assert!(r.gears_commanded);
        // the model's gear is the planned one except for the sample at each shift
        let gd = r.gear_differs_s.unwrap();
        assert!(
            gd <= c.plan.shifts as f64 * c.settings.comm_step_s + 1e-9,
            "{gd} s for {} shifts",
            c.plan.shifts
        );
    }

    #[test]
    fn a_plan_of_the_wrong_length_is_refused() {
        let c = case(GearChoice::FromTrace);
        let mut m = bound(&c.p);
        let e = replay_modal(&mut m, &slice(), &c.stages[1..], &c.plan, &c.settings).unwrap_err();
        assert!(e.to_string().contains("stages"), "{e}");
    }
}
