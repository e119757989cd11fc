//! What one engine start, one engine stop and one gear shift cost in the dynamic model, measured
//! through the black box (issue 12 item 2: the physical defaults of eq. 26's c1 and c2).
//!
//! At each of a few constant speeds the model is driven twice through its roles only:
//!
//! * **start**: run B holds the engine off (`ice_enable = 0`, the model's own split, so the
//!   machine drives) until the steady-state detector says the car is steady at the speed, then
//!   commands the engine on and the engine alone (`split_command_enable = 1`, `split_em_force = 0`,
//!   `ice_enable = 1`: what the replay commands for a planned engine-on stage); run C drives the
//!   same speed with the engine already on under the same command.
//! * **stop**: B holds the engine on (as C above), then commands it off (`ice_enable = 0`, the
//!   model's own split); C drives with the engine already off.
//! * **shift** (when `gear_request` and `gear` are bound): B holds the engine on in gear γ (the
//!   gear the model's own schedule chose at that speed), then requests γ + 1 (γ − 1 in the top
//!   gear); C holds γ + 1 throughout.
//!
//! Before the event the soc is held at the study's initial soc through ν (`soc_disturbance`, as
//! map generation holds it, eq. 11), so that both runs meet the event at the same soc; from the
//! event on ν = 0 and the soc moves freely. B's transient is integrated from its event until the
//! detector (Section 3.5, over fuel flow, d soc/dt, v_w and F_w) says B is steady again, over a
//! time T; C, already steady, is integrated over the same T from its own event instant (where
//! only ν is released) and must still read steady at the end. The switch's cost is the difference
//! B − C: fuel [kg] and soc [1] (negative: the switch drew charge). A stage of the multi-state
//! DP charges steady-state fuel for the state it is in, so what the switch costs beyond that is
//! exactly this difference.
//!
//! The DP charges one number per switch in kg: [`SwitchMeasurement::fuel_equivalent_kg`] values
//! the soc part at the study's charge-correction slope (kg of fuel per unit soc, the same factor
//! every corrected fuel figure uses), so the criterion and the corrected figures speak one
//! currency. The costs are averaged over the speeds (each speed weighs the same); each speed's
//! figures are kept in the results.

use serde::{Deserialize, Serialize};

use crate::cycle::DriveCycle;
use crate::model::{BoundModel, Role};
use crate::simplify::steady::{SteadyParams, SteadyStateDetector, DEFAULT_Z_FLOOR};
use crate::{Error, Result};

/// What the results call a cost measured by this module.
pub const MEASURED: &str = "measured through the model";

/// Acceleration of the reference ramp from standstill to the measurement speed [m/s²]: NEDC's
/// steepest urban acceleration is 1.04 m/s² (UN R83 Annex 4a), half of it is a ramp any car in
/// the cycle's class follows on its machine alone.
pub const RAMP_MPS2: f64 = 0.5;

/// Time constant of the soc hold before the event [s] (as map generation's).
const SOC_HOLD_TAU_S: f64 = crate::simplify::chain::SOC_HOLD_TAU_S;

/// The soc counts as held at its level within this (map generation's tolerance).
const SOC_HOLD_TOL: f64 = 1e-4;

/// The quantiles of the cycle's moving time whose speeds are measured at.
pub const SPEED_QUANTILES: [f64; 3] = [0.25, 0.5, 0.75];

/// Settings of a measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct SwitchMeasureSetup {
    /// Communication step [s] (the study's `simplify.comm_step_s`).
    pub comm_step_s: f64,
    /// soc held before the event (the study's `optimize.soc_initial`).
    pub soc_level: f64,
    /// The detector: the study's window and tolerance over the four observed signals (fuel flow,
    /// d soc/dt, v_w, F_w, θ = 1 each), with z_max floors of one speed and one force step of the
    /// study's grid for v_w and F_w (as map generation has them).
    pub steady: SteadyParams,
    /// Longest a settle may take [s] (the study's `simplify.point_time_cap_s`).
    pub cap_s: f64,
    /// The gears f_ICE knows (the shift goes to a neighbour among them).
    pub gears: Vec<u32>,
}

impl SwitchMeasureSetup {
    /// From the study's `[simplify]` and `[optimize]` tables and f_ICE's gears.
    pub fn from_study(study: &crate::study::Study, gears: &[u32]) -> Self {
        let s = &study.simplify;
        SwitchMeasureSetup {
            comm_step_s: s.comm_step_s,
            soc_level: study.optimize.soc_initial,
            steady: SteadyParams {
                window: s.steady.window,
                tolerance: s.steady.tolerance,
                significance: Vec::new(),
                z_floor: vec![DEFAULT_Z_FLOOR, DEFAULT_Z_FLOOR, s.speed_step_mps, s.force_step_n],
            },
            cap_s: s.point_time_cap_s,
            gears: gears.to_vec(),
        }
    }
}

/// One switch measured at one speed: B − C over the transient.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SwitchTransient {
    /// Fuel burned beyond the run without the switch [kg].
    pub fuel_kg: f64,
    /// soc change beyond the run without the switch [1] (negative: the switch drew charge).
    pub soc: f64,
    /// How long B took to settle after the event [s].
    pub duration_s: f64,
    /// Gear held through the event (the shift: the gear before).
    pub gear: u32,
    /// The shift's gear after (None for a start or a stop).
    pub to_gear: Option<u32>,
    /// B's largest shortfall behind the reference speed during the transient [m/s].
    pub speed_dip_mps: f64,
}

/// The three switches at one speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwitchPoint {
    pub speed_mps: f64,
    pub start: SwitchTransient,
    pub stop: SwitchTransient,
    /// None where the model has no gear request, or a single gear.
    pub shift: Option<SwitchTransient>,
}

/// A switch's mean cost over the speeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanCost {
    pub fuel_kg: f64,
    /// [1], negative: drawn.
    pub soc: f64,
}

/// What one engine start, stop and gear shift cost in the dynamic model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwitchMeasurement {
    /// Always [`MEASURED`].
    pub method: String,
    pub model: String,
    /// The speeds measured at [m/s] (see [`measurement_speeds`]).
    pub speeds_mps: Vec<f64>,
    pub points: Vec<SwitchPoint>,
    pub start: MeanCost,
    pub stop: MeanCost,
    pub shift: Option<MeanCost>,
    /// What the reader must know (e.g. why no shift was measured).
    pub notes: Vec<String>,
}

impl SwitchMeasurement {
    /// A mean cost in kg of fuel: fuel − (kg per unit soc) · soc, i.e. the charge a switch draws
    /// valued at the charge correction's slope. A cost that comes out below zero (a transient
    /// that saved energy, within the measurement's resolution) is charged as 0; the caller notes it.
    pub fn fuel_equivalent_kg(c: &MeanCost, kg_per_soc: f64) -> f64 {
        c.fuel_kg - kg_per_soc * c.soc
    }
}

/// The speeds to measure at: the 25, 50 and 75 % quantiles of the speed over the cycle's moving
/// time (samples above one speed step, weighted by their time), each rounded to the map grid's
/// speed step (the speeds where the car spends its driving, on grid speeds whose steady states
/// the maps hold), duplicates removed. NEDC at 1 m/s: 9, 14 and 19 m/s (32, 50 and 70 km/h).
pub fn measurement_speeds(cycle: &DriveCycle, speed_step_mps: f64) -> Result<Vec<f64>> {
    if !(speed_step_mps.is_finite() && speed_step_mps > 0.0) {
        return Err(Error::config(
            "study",
            "simplify.speed_step_mps",
            format!("{speed_step_mps} must be > 0"),
        ));
    }
    let mut samples: Vec<(f64, f64)> = Vec::with_capacity(cycle.time_s.len());
    for w in 0..cycle.time_s.len().saturating_sub(1) {
        let dt = cycle.time_s[w + 1] - cycle.time_s[w];
        let v = 0.5 * (cycle.speed_mps[w] + cycle.speed_mps[w + 1]);
        if v > speed_step_mps && dt > 0.0 {
            samples.push((v, dt));
        }
    }
    if samples.is_empty() {
        return Err(Error::InvalidCycle {
            cycle: cycle.name.clone(),
            index: 0,
            message: format!(
                "never faster than one speed step ({speed_step_mps} m/s): no speed to measure an engine start at"
            ),
        });
    }
    samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = samples.iter().map(|s| s.1).sum();
    let mut out: Vec<f64> = Vec::with_capacity(SPEED_QUANTILES.len());
    for q in SPEED_QUANTILES {
        let mut acc = 0.0;
        let mut v = samples[samples.len() - 1].0;
        for &(vi, dt) in &samples {
            acc += dt;
            if acc >= q * total {
                v = vi;
                break;
            }
        }
        let g = ((v / speed_step_mps).round() * speed_step_mps).max(speed_step_mps);
        if !out.iter().any(|&x| (x - g).abs() < 1e-9) {
            out.push(g);
        }
    }
    Ok(out)
}

/// The engine state and gear a run holds.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Hold {
    engine_on: bool,
    /// None: the gear the model is in when the plateau is reached.
    gear: Option<u32>,
}

/// One run's transient after its event.
#[derive(Debug, Clone, Copy)]
struct Transient {
    fuel_kg: f64,
    soc: f64,
    duration_s: f64,
    gear: u32,
    dip_mps: f64,
}

/// Commands a hold: engine on and alone (the split commanded, F_EM = 0), or off (the model's own
/// split, so the machine follows the driver); the gear requested when given.
fn command(m: &mut BoundModel, h: Hold) -> Result<()> {
    if h.engine_on {
        m.set(Role::IceEnable, 1.0)?;
        m.set(Role::SplitCommandEnable, 1.0)?;
    } else {
        m.set(Role::IceEnable, 0.0)?;
        m.set(Role::SplitCommandEnable, 0.0)?;
    }
    m.set(Role::SplitEmForce, 0.0)?;
    if let Some(g) = h.gear {
        m.set(Role::GearRequest, f64::from(g))?;
    }
    Ok(())
}

/// The model's own split, the engine enabled or held off.
fn own_control(m: &mut BoundModel, engine: bool) -> Result<()> {
    m.set(Role::IceEnable, if engine { 1.0 } else { 0.0 })?;
    m.set(Role::SplitCommandEnable, 0.0)?;
    m.set(Role::SplitEmForce, 0.0)
}

fn observe(m: &BoundModel, has_soc_dot: bool) -> Result<[f64; 4]> {
    Ok([
        m.get(Role::FuelFlow)?,
        if has_soc_dot { m.get(Role::SocDot)? } else { 0.0 },
        m.get(Role::WheelSpeed)?,
        m.get(Role::WheelForce)?,
    ])
}

/// Drives `v` holding `pre` until steady, switches to `post` and integrates until steady again,
/// but for at least `min_s`.
fn run(
    m: &mut BoundModel,
    setup: &SwitchMeasureSetup,
    v: f64,
    pre: Hold,
    post: Hold,
    min_s: f64,
    what: &str,
) -> Result<Transient> {
    let dt = setup.comm_step_s;
    let has_nu = m.has(Role::SocDisturbance);
    let has_soc_dot = m.has(Role::SocDot);
    let has_gear_req = m.has(Role::GearRequest);
    let mut det = SteadyStateDetector::new(4, dt, &setup.steady)?;
    m.reset()?;
    m.set_if_bound(Role::SocInitial, setup.soc_level)?;
    if has_gear_req {
        m.set(Role::GearRequest, 0.0)?;
    }
    // The ramp under the model's own controller (engine enabled as the hold has it): a split
    // commanded from standstill may leave the car standing (an engine asked for force before it
    // can run, the machine asked for none).
    own_control(m, pre.engine_on)?;
    let cap = (setup.cap_s / dt).ceil().max(1.0) as usize;
    let ramp_steps = ((v / RAMP_MPS2) / dt).ceil() as usize;
    let hold_soc = |m: &mut BoundModel| -> Result<bool> {
        let soc = m.get(Role::Soc)?;
        if has_nu && has_soc_dot {
            let soc_dot = m.get(Role::SocDot)?;
            m.set(
                Role::SocDisturbance,
                -soc_dot + (setup.soc_level - soc) / SOC_HOLD_TAU_S,
            )?;
            Ok((soc - setup.soc_level).abs() <= SOC_HOLD_TOL)
        } else {
            Ok(true)
        }
    };
    let name = m_name(m);
    let fail = |phase: &str, t: f64| Error::Model {
        model: name.clone(),
        message: format!(
            "measuring {what} at {v} m/s: the run did not settle {phase} within simplify.point_time_cap_s = {} s \
                 (t = {t:.1} s)",
            setup.cap_s
        ),
    };
    // ramp to the speed (the gear the model's own schedule chooses), then settle at it
    let mut k = 0usize;
    while k < ramp_steps {
        k += 1;
        m.set(Role::SpeedRef, (RAMP_MPS2 * k as f64 * dt).min(v))?;
        hold_soc(m)?;
        m.step(dt)?;
    }
    m.set(Role::SpeedRef, v)?;
    command(m, Hold { gear: None, ..pre })?;
    let gear_now = if m.has(Role::Gear) {
        m.get(Role::Gear)?.round().max(0.0) as u32
    } else {
        0
    };
    let pre_gear = pre.gear.or((has_gear_req && gear_now > 0).then_some(gear_now));
    if let Some(g) = pre_gear {
        m.set(Role::GearRequest, f64::from(g))?;
    }
    let mut settled = false;
    for _ in 0..cap {
        let soc_ok = hold_soc(m)?;
        m.step(dt)?;
        if det.push(&observe(m, has_soc_dot)?) && soc_ok {
            settled = true;
            break;
        }
    }
    if !settled {
        return Err(fail("before the event", m.time()));
    }
    // the event: the post hold, ν released
    let gear = pre_gear.unwrap_or(gear_now);
    command(
        m,
        Hold {
            gear: post.gear.or(pre_gear),
            ..post
        },
    )?;
    m.set_if_bound(Role::SocDisturbance, 0.0)?;
    det.reset();
    let soc0 = m.get(Role::Soc)?;
    let mut fuel_prev = m.get(Role::FuelFlow)?;
    let mut fuel = 0.0;
    let mut dip: f64 = 0.0;
    let min_steps = (min_s / dt).round().max(0.0) as usize;
    let mut steady = false;
    let mut n = 0usize;
    for _ in 0..cap + min_steps {
        m.step(dt)?;
        n += 1;
        let z = observe(m, has_soc_dot)?;
        fuel += 0.5 * (fuel_prev + z[0]) * dt;
        fuel_prev = z[0];
        dip = dip.max(v - z[2]);
        steady = det.push(&z);
        if steady && n >= min_steps {
            break;
        }
    }
    if !steady {
        return Err(fail("after the event", m.time()));
    }
    Ok(Transient {
        fuel_kg: fuel,
        soc: m.get(Role::Soc)? - soc0,
        duration_s: n as f64 * dt,
        gear,
        dip_mps: dip,
    })
}

/// Rounds of aligning the two runs' settling times before a measurement is given up.
const MAX_ALIGN_ROUNDS: usize = 8;

/// The gear the model's own schedule is in when a ramp to `v` under its own controller reaches
/// it (0 where the model reports no gear).
fn plateau_gear(m: &mut BoundModel, setup: &SwitchMeasureSetup, v: f64) -> Result<u32> {
    let dt = setup.comm_step_s;
    m.reset()?;
    m.set_if_bound(Role::SocInitial, setup.soc_level)?;
    if m.has(Role::GearRequest) {
        m.set(Role::GearRequest, 0.0)?;
    }
    own_control(m, true)?;
    let ramp_steps = ((v / RAMP_MPS2) / dt).ceil() as usize;
    for k in 1..=ramp_steps {
        m.set(Role::SpeedRef, (RAMP_MPS2 * k as f64 * dt).min(v))?;
        m.step(dt)?;
    }
    Ok(if m.has(Role::Gear) {
        m.get(Role::Gear)?.round().max(0.0) as u32
    } else {
        0
    })
}

fn m_name(m: &BoundModel) -> String {
    m.name().to_string()
}

/// B − C for one switch at speed `v`.
fn measure_one(
    m: &mut BoundModel,
    setup: &SwitchMeasureSetup,
    v: f64,
    (b_pre, b_post): (Hold, Hold),
    c: Hold,
    what: &str,
) -> Result<SwitchTransient> {
    // Both runs are integrated over the same time T after their events, each steady at its end:
    // B until steady, C until steady and at least as long, B again at least as long as C, ...
    // (the detector fires on a slow tail at slightly different times; the tail is the same in
    // both runs and cancels in the difference).
    let mut min_s = 0.0;
    let mut pair = None;
    for _ in 0..MAX_ALIGN_ROUNDS {
        let b = run(m, setup, v, b_pre, b_post, min_s, what)?;
        let r = run(m, setup, v, c, c, b.duration_s, what)?;
        if r.duration_s <= b.duration_s + 0.5 * setup.comm_step_s {
            pair = Some((b, r));
            break;
        }
        min_s = r.duration_s;
    }
    let Some((b, r)) = pair else {
        return Err(Error::Model {
            model: m_name(m),
            message: format!(
                "measuring {what} at {v} m/s: the run with the switch and the run without it were never steady at \
                 the same time after their events ({MAX_ALIGN_ROUNDS} tries)"
            ),
        });
    };
    Ok(SwitchTransient {
        fuel_kg: b.fuel_kg - r.fuel_kg,
        soc: b.soc - r.soc,
        duration_s: b.duration_s,
        gear: b.gear,
        to_gear: b_post.gear.filter(|&g| Some(g) != b_pre.gear),
        speed_dip_mps: b.dip_mps,
    })
}

/// Measures what one engine start, one stop and (where the model takes a gear request) one gear
/// shift cost at each speed of `speeds_mps` (see the module docs). A model without `ice_enable`
/// (a conventional car) or without the split command cannot be asked for a start and is refused
/// with the missing role named.
pub fn measure_switch_costs(
    m: &mut BoundModel,
    speeds_mps: &[f64],
    setup: &SwitchMeasureSetup,
) -> Result<SwitchMeasurement> {
    m.require(
        &[
            Role::SpeedRef,
            Role::WheelSpeed,
            Role::WheelForce,
            Role::FuelFlow,
            Role::Soc,
            Role::IceEnable,
            Role::SplitCommandEnable,
            Role::SplitEmForce,
        ],
        "measuring what an engine start and stop cost (optimize.engine_start_kg = \"measured\")",
    )?;
    if speeds_mps.is_empty() || speeds_mps.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(Error::config(
            "switching-cost measurement",
            "speeds",
            format!("need at least one speed, each finite and > 0 (got {speeds_mps:?})"),
        ));
    }
    if !(setup.cap_s.is_finite() && setup.cap_s > 0.0) {
        return Err(Error::config(
            "study",
            "simplify.point_time_cap_s",
            format!("{} must be > 0", setup.cap_s),
        ));
    }
    let mut notes = Vec::new();
    let can_shift = m.has(Role::GearRequest) && m.has(Role::Gear);
    if !can_shift {
        notes.push(
            "no gear shift measured: the model binds no gear_request and gear (c2 stays as the study gives it)"
                .to_string(),
        );
    }
    let off = Hold {
        engine_on: false,
        gear: None,
    };
    let on = Hold {
        engine_on: true,
        gear: None,
    };
    let mut points = Vec::with_capacity(speeds_mps.len());
    for &v in speeds_mps {
        // one gear for every run at this speed: the one the model's own schedule chose with the
        // engine on (runs in different gears would integrate the gears' difference, not the switch's)
        let g = plateau_gear(m, setup, v)?;
        let held = (m.has(Role::GearRequest) && g > 0).then_some(g);
        let off = Hold { gear: held, ..off };
        let on = Hold { gear: held, ..on };
        let start = measure_one(m, setup, v, (off, on), on, "an engine start")?;
        let stop = measure_one(m, setup, v, (on, off), off, "an engine stop")?;
        let shift = if can_shift {
            let next = setup.gears.iter().copied().filter(|&x| x > g).min();
            let prev = setup.gears.iter().copied().filter(|&x| x > 0 && x < g).max();
            match (g > 0).then_some(next.or(prev)).flatten() {
                Some(to) => {
                    let b = (
                        Hold {
                            engine_on: true,
                            gear: Some(g),
                        },
                        Hold {
                            engine_on: true,
                            gear: Some(to),
                        },
                    );
                    let c = Hold {
                        engine_on: true,
                        gear: Some(to),
                    };
                    Some(measure_one(m, setup, v, b, c, "a gear shift")?)
                }
                None => {
                    notes.push(format!(
                        "no gear shift measured at {v} m/s: gear {g} has no neighbour among f_ICE's gears {:?}",
                        setup.gears
                    ));
                    None
                }
            }
        } else {
            None
        };
        points.push(SwitchPoint {
            speed_mps: v,
            start,
            stop,
            shift,
        });
    }
    let mean = |f: &dyn Fn(&SwitchPoint) -> Option<SwitchTransient>| -> Option<MeanCost> {
        let xs: Vec<SwitchTransient> = points.iter().filter_map(f).collect();
        (!xs.is_empty()).then(|| MeanCost {
            fuel_kg: xs.iter().map(|x| x.fuel_kg).sum::<f64>() / xs.len() as f64,
            soc: xs.iter().map(|x| x.soc).sum::<f64>() / xs.len() as f64,
        })
    };
    let start = mean(&|p| Some(p.start)).unwrap_or(MeanCost { fuel_kg: 0.0, soc: 0.0 });
    let stop = mean(&|p| Some(p.stop)).unwrap_or(MeanCost { fuel_kg: 0.0, soc: 0.0 });
    let shift = mean(&|p| p.shift);
    Ok(SwitchMeasurement {
        method: MEASURED.to_string(),
        model: m.name().to_string(),
        speeds_mps: speeds_mps.to_vec(),
        points,
        start,
        stop,
        shift,
        notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{DynamicModel, InterfaceSpec};
    use crate::simplify::testmodel::{StartToy, StartToyParams, ToyModel, ToyParams};

    fn setup(p: &StartToyParams) -> SwitchMeasureSetup {
        SwitchMeasureSetup {
            comm_step_s: 0.1,
            soc_level: p.soc_initial,
            steady: SteadyParams {
                z_floor: vec![DEFAULT_Z_FLOOR, DEFAULT_Z_FLOOR, 1.0, 50.0],
                ..SteadyParams::default()
            },
            cap_s: 60.0,
            gears: (1..=p.ratios.len() as u32).collect(),
        }
    }

    fn bound(p: &StartToyParams) -> BoundModel {
        BoundModel::new(Box::new(StartToy::new(p.clone())), &StartToy::spec()).unwrap()
    }

    /// The trapezoid over communication samples of a piecewise-constant rate misses at most half
    /// a step of each jump: the tolerance of a measured fuel figure.
    fn trapz_tol(dt: f64, jumps: &[f64]) -> f64 {
        0.5 * dt * jumps.iter().map(|j| j.abs()).sum::<f64>() + 1e-12
    }

    /// On the analytic model every switch costs what its parameters say: a start the crank's
    /// fuel less the running fuel it replaces, and the crank's traction and starter energy from
    /// the battery; a stop its run-on fuel and no charge; a shift its synchronisation fuel.
    #[test]
    fn a_start_a_stop_and_a_shift_cost_what_the_analytic_model_says() {
        let p = StartToyParams::default();
        let s = setup(&p);
        let mut m = bound(&p);
        let speeds = [8.0, 15.0];
        let r = measure_switch_costs(&mut m, &speeds, &s).unwrap();
        assert_eq!(r.method, MEASURED);
        assert_eq!(r.points.len(), 2);
        for pt in &r.points {
            let v = pt.speed_mps;
            let g = p.default_gear(v);
            let road = p.road_n(v);
            let r_on = p.fuel(g, v, road);
            let r_crank = p.start_fuel_kg / p.crank_s;
            // How far from its equilibrium the settled car still is: the detector fires once each
            // signal's relative rate is below about θ-share·ε (here 4ε per second), and the
            // driver's first-order approach (time constant 1/kp) leaves an offset of rate × 1/kp
            // in F_w; at the switch that offset's fuel shows for one communication step.
            let f_off = 4.0 * s.steady.tolerance * road / p.kp_per_s;
            let trapz_tol = |jumps: &[f64]| trapz_tol(s.comm_step_s, jumps) + p.fuel_a1 * f_off * v * s.comm_step_s;
            // start
            let want_fuel = p.start_fuel_kg - r_on * p.crank_s;
            let want_soc = -(road * v + p.starter_power_w) * p.crank_s / p.battery_energy_j;
            let tol = trapz_tol(&[r_crank, r_on - r_crank]);
            assert_eq!(pt.start.gear, g);
            assert!(
                (pt.start.fuel_kg - want_fuel).abs() <= tol,
                "{v} m/s start fuel {} want {want_fuel} ± {tol}",
                pt.start.fuel_kg
            );
            // The speed is the same in both runs (the machine fills in), so soc is exact but for
            // the offset's power over the transient (each run settles at its own offset).
            let soc_tol = |t: &SwitchTransient| 2.0 * f_off * v * t.duration_s / p.battery_energy_j + 1e-15;
            let tol_soc = soc_tol(&pt.start);
            assert!(
                (pt.start.soc - want_soc).abs() <= tol_soc,
                "{v} m/s start soc {} want {want_soc} ± {tol_soc}",
                pt.start.soc
            );
            // stop
            let r_stop = p.stop_fuel_kg / p.stop_s;
            let tol = trapz_tol(&[r_stop - r_on, r_stop]);
            assert!(
                (pt.stop.fuel_kg - p.stop_fuel_kg).abs() <= tol,
                "{v} m/s stop fuel {} want {} ± {tol}",
                pt.stop.fuel_kg,
                p.stop_fuel_kg
            );
            assert!(
                pt.stop.soc.abs() <= soc_tol(&pt.stop),
                "{v} m/s stop soc {}",
                pt.stop.soc
            );
            // shift, to the neighbouring gear
            let sh = pt.shift.unwrap();
            let to = sh.to_gear.unwrap();
            assert!(
                to == g + 1 || (g == p.ratios.len() as u32 && to == g - 1),
                "{g} -> {to}"
            );
            let r_to = p.fuel(to, v, road);
            let r_sync = p.shift_fuel_kg / p.shift_s;
            let tol = trapz_tol(&[r_to + r_sync - r_on, r_sync]);
            assert!(
                (sh.fuel_kg - p.shift_fuel_kg).abs() <= tol,
                "{v} m/s shift fuel {} want {} ± {tol}",
                sh.fuel_kg,
                p.shift_fuel_kg
            );
            assert!(sh.soc.abs() <= soc_tol(&sh), "{v} m/s shift soc {}", sh.soc);
            assert!(
                pt.start.speed_dip_mps < 0.05 * v,
                "{v} m/s dip {}",
                pt.start.speed_dip_mps
            );
        }
        // the means are the means of the speeds
        let mf = (r.points[0].start.fuel_kg + r.points[1].start.fuel_kg) / 2.0;
        assert!((r.start.fuel_kg - mf).abs() < 1e-15);
        // a start's fuel equivalent values its charge at the slope given
        let b = 0.4;
        let eq = SwitchMeasurement::fuel_equivalent_kg(&r.start, b);
        assert!((eq - (r.start.fuel_kg - b * r.start.soc)).abs() < 1e-15 && eq > r.start.fuel_kg);
    }

    /// A model that cannot switch its engine off (no ice_enable: a conventional car) is refused
    /// with the role named, before anything runs.
    #[test]
    fn a_model_without_ice_enable_is_refused_naming_the_role() {
        let toy = ToyModel::new(ToyParams::default());
        let spec = InterfaceSpec {
            roles: ToyModel::spec()
                .roles
                .into_iter()
                .filter(|(r, _)| *r != Role::IceEnable)
                .collect(),
        };
        assert!(toy.default_spec().is_some());
        let mut m = BoundModel::new(Box::new(toy), &spec).unwrap();
        let p = StartToyParams::default();
        let e = measure_switch_costs(&mut m, &[10.0], &setup(&p))
            .unwrap_err()
            .to_string();
        assert!(e.contains("ice_enable") && e.contains("engine start"), "{e}");
    }

    #[test]
    fn nedc_is_measured_at_its_moving_time_quartiles_on_grid_speeds() {
        let c = DriveCycle::builtin("nedc").unwrap();
        let v = measurement_speeds(&c, 1.0).unwrap();
        assert_eq!(v.len(), 3, "{v:?}");
        assert!(v.windows(2).all(|w| w[0] < w[1]), "{v:?}");
        for x in &v {
            assert!((x - x.round()).abs() < 1e-12 && *x > 1.0 && *x <= 120.0 / 3.6, "{v:?}");
        }
        assert!(measurement_speeds(&c, 0.0).is_err());
    }
}
