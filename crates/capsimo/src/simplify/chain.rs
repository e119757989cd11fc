//! One chain of map generation: a model instance held in one gear (and soc
//! level), moved from one stationary grid point to the next without restarting
//! (paper Section 3.6.1), with soc held by the disturbance ν (Section 3.4), the
//! wheel force put on its grid value through F_load, and the operating region
//! found where the vehicle stops meeting its references.
//!
//! The loop that runs step by step — settle a point until the steady-state
//! detector fires, holding soc by ν and landing the force on its grid value —
//! is the [`Settler`]. The [`ChainRunner`] (the chain: order of the points,
//! anchors, snapshots, region) asks it one grid point at a time, through a
//! [`SettleRequest`] and its [`SettleReply`]. When the model runs in another
//! process (an FMU in a worker, [`crate::model::RemoteLoop`]), the settler runs
//! there, next to the model, and each grid point costs one message instead of
//! one per step; the requests and replies cross as JSON (reals exactly), so
//! the maps are the same bit for bit.

use super::grid::{ChainId, MapGrid, MapKind};
use super::steady::{SteadyParams, SteadyStateDetector};
use crate::model::{BoundModel, InterfaceSpec, Role};
use crate::study::SimplifySettings;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// Time constant of the soc correction added to ν = −d soc/dt [s]: it pulls
/// soc back to its level (and moves it there at the start of a chain).
pub(crate) const SOC_HOLD_TAU_S: f64 = 1.0;
/// soc must be this close to its level before a point may count as settled.
const SOC_HOLD_TOL: f64 = 1e-4;
/// Force corrections of F_load per point before settling for a landing within
/// [`FORCE_ACCEPT_FRACTION`] instead of [`FORCE_LAND_FRACTION`].
const FORCE_CORRECTIONS_EXACT: usize = 4;
/// Corrections before giving up on a point altogether. A settle that the detector
/// ends while the driver is still closing the last hundredths of m/s measures F_w
/// with the vehicle's inertia in it; four corrections left points 0.3 N outside
/// the acceptance band (HEV f_ICE, 5th gear, −4 kN), more let the drift die out.
const MAX_FORCE_CORRECTIONS: usize = 8;
/// Fraction of the force step within which the measured F_w counts as on the grid.
const FORCE_LAND_FRACTION: f64 = 0.01;
/// A point whose F_w is still further than this fraction of the force step
/// from its grid value after the corrections is not kept (the paper's
/// half-step rule would keep such points, with values of a neighbouring force,
/// when the grid is coarse).
const FORCE_ACCEPT_FRACTION: f64 = 0.1;
/// Likewise for v_w against the speed reference: the model's own driver holds
/// the speed exactly unless the powertrain saturates, so a larger miss means
/// the point is outside (stricter than the paper's half step, same reason).
const SPEED_ACCEPT_FRACTION: f64 = 0.1;
/// Two settles that end this close together (fraction of the speed step) off
/// the speed reference mean a steady state at the wrong speed.
const STEADY_OFFSET_FRACTION: f64 = 0.01;
/// A chain gives up after unsettled points spanning this share of the force
/// range in a row (an engine's fuel-cut zone spans up to its drag force, which
/// can exceed 1 kN at the wheels in first gear).
const UNSETTLED_SPAN_TO_STOP_FRACTION: f64 = 0.25;
/// Inside a run of unsettled points the cap is cut by this factor: the limit
/// cycle that kept the previous point from settling usually persists, and each
/// such point would otherwise cost the full cap.
const UNSETTLED_RUN_CAP_DIVISOR: usize = 4;
/// Consecutive unreachable speeds (after a reachable one) that end a chain.
const UNREACHABLE_SPEEDS_TO_STOP: usize = 2;
/// The 0 m/s column is simulated at this fraction of the speed step (within the
/// speed acceptance band of [`SPEED_ACCEPT_FRACTION`]). At a standstill a wheel
/// force does no work and the model's driver holds the car on its brakes, so the
/// value there would be idling whatever F_w; the quasi-static model needs the
/// limit v → 0+ instead, a launch (slipping clutch, machine at stall), which is
/// what the cycle passes through when it leaves 0 m/s.
pub const ZERO_SPEED_CREEP_FRACTION: f64 = 0.1;

/// The speed reference used for grid speed `v_grid_mps` (see [`ZERO_SPEED_CREEP_FRACTION`]).
pub fn speed_reference(v_grid_mps: f64, speed_step_mps: f64) -> f64 {
    if v_grid_mps == 0.0 {
        ZERO_SPEED_CREEP_FRACTION * speed_step_mps
    } else {
        v_grid_mps
    }
}

/// How long each point is simulated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum StopRule {
    /// Until the steady-state detector fires (or the point cap is hit).
    Detector,
    /// Exactly this long, whatever the signals do (the paper's comparison).
    Fixed { duration_s: f64 },
}

/// What is already known about a point of the grid before a chain runs (refinement).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prior {
    Unknown,
    Value(f64),
    Outside,
}

/// Everything one finished chain produced; the unit of the resume journal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainResult {
    pub chain: ChainId,
    /// Per speed index, the accepted force index range `[lo, hi]` (None: speed unreachable).
    pub ranges: Vec<Option<(usize, usize)>>,
    /// Accepted points: (grid point number, map value); journaled as IEEE bits
    /// so a resumed run is bit-identical.
    #[serde(with = "f64_bits")]
    pub points: Vec<(usize, f64)>,
    /// Grid point numbers that never settled within the cap, between accepted points
    /// of their speed (holes inside the region, stored as NaN).
    pub unsettled: Vec<usize>,
    /// Points that never settled beyond the last accepted force of their speed: the
    /// region ends before them (outside, NaN), but they were not proven outside by a
    /// test either, so they are reported apart from the holes.
    #[serde(default)]
    pub unsettled_beyond_limit: Vec<usize>,
    /// Model time simulated by this chain [s].
    pub simulated_s: f64,
    /// Grid points simulated (new points only, tests included).
    pub simulated_points: usize,
    /// Region tests: points simulated and found outside (paper: n_γ·n_v of them).
    pub tests: usize,
    /// Longest time any accepted point took to settle [s].
    pub max_settle_s: f64,
    /// Why the chain ended before its last point, when the model ended the
    /// simulation itself (an FMU's fmi2Terminated): its finished points are
    /// kept, the rest of the chain is outside (NaN).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended_by_model: Option<String>,
}

/// How one settle ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Settle {
    /// Detector fired (or fixed time elapsed): values at that instant.
    Steady { v: f64, f: f64, y: f64, elapsed_s: f64 },
    /// Cap reached without settling and without leaving the region.
    Unsettled,
    /// Moved backwards or left the speed reference: outside the region.
    Outside,
    /// The model ended the simulation itself (see [`SettleReply::ended_at`]).
    Ended,
}

/// What the settle loop of one runner needs to know, fixed for the runner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettleSetup {
    pub kind: MapKind,
    /// Communication step [s].
    pub comm_step_s: f64,
    /// Steps before a point counts as unsettled.
    pub steps_cap: usize,
    /// The study's speed and force steps (tolerances stay those of the first grid) [m/s], [N].
    pub tol_speed_step_mps: f64,
    pub tol_force_step_n: f64,
    pub stop: StopRule,
    /// soc, its derivative and the disturbance ν are bound.
    pub hold_soc: bool,
    /// The detector's parameters (floors included).
    pub steady: SteadyParams,
    /// The spec the model is bound with (for a settler in another process).
    pub spec: InterfaceSpec,
}

/// One request to the settle loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum SettleRequest {
    /// Settle at zero load at speed `v_ref` (an anchor: no abort band).
    Anchor { v_ref: f64, soc_level: Option<f64> },
    /// Settle grid point (v_ref, f_grid), landing F_w on f_grid by correcting
    /// F_load from the road-load estimate `road_est`; `short_cap` inside a
    /// run of unsettled points.
    Point {
        v_ref: f64,
        f_grid: f64,
        road_est: f64,
        short_cap: bool,
        soc_level: Option<f64>,
    },
}

/// What the force landing of one grid point found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointOutcome {
    /// The last settle on the speed: (map value y, F_grid − F_w).
    pub accepted: Option<(f64, f64)>,
    /// The cap was reached within the references.
    pub unsettled: bool,
    /// Settled twice at the same wrong speed: the force is beyond the powertrain.
    pub offset: bool,
    /// Some settle missed the speed reference.
    pub missed_speed: bool,
    /// Longest settling time of the point's settles [s].
    pub settle_s: f64,
    /// The road-load estimate after the point.
    pub road_est: f64,
}

/// The reply to a [`SettleRequest`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SettleReply {
    /// The anchor's settle (for a point: its last settle).
    pub settle: Settle,
    /// The point's outcome (None for an anchor).
    pub point: Option<PointOutcome>,
    /// Communication steps simulated.
    pub steps: u64,
    /// Model time at which the model ended the simulation, if it did.
    pub ended_at: Option<f64>,
}

/// The settle loop: holds one model's inputs until the point is steady, the
/// cap is hit or the vehicle leaves the region; lands the force on its grid value.
pub struct Settler {
    setup: SettleSetup,
    detector: SteadyStateDetector,
    steps: u64,
    ended_at: Option<f64>,
}

impl Settler {
    pub fn new(setup: SettleSetup) -> Result<Self> {
        let detector = SteadyStateDetector::new(3, setup.comm_step_s, &setup.steady)?;
        Ok(Settler {
            setup,
            detector,
            steps: 0,
            ended_at: None,
        })
    }

    /// The setup this settler was made with.
    pub fn setup(&self) -> &SettleSetup {
        &self.setup
    }

    /// Run one request on `m`.
    pub fn run(&mut self, m: &mut BoundModel, req: &SettleRequest) -> Result<SettleReply> {
        self.steps = 0;
        self.ended_at = None;
        let (settle, point) = match *req {
            SettleRequest::Anchor { v_ref, soc_level } => (
                self.settle(m, v_ref, 0.0, false, false, soc_level.unwrap_or(f64::NAN))?,
                None,
            ),
            SettleRequest::Point { .. } => {
                let (s, p) = self.land(m, req)?;
                (s, Some(p))
            }
        };
        Ok(SettleReply {
            settle,
            point,
            steps: self.steps,
            ended_at: self.ended_at,
        })
    }

    /// A request as JSON, run on `m`, its reply as JSON (what a worker process serves).
    pub fn run_json(&mut self, m: &mut BoundModel, request: &str) -> Result<String> {
        let req: SettleRequest = serde_json::from_str(request).map_err(|e| Error::Serialize {
            what: "settle request".into(),
            message: e.to_string(),
        })?;
        let reply = self.run(m, &req)?;
        serde_json::to_string(&reply).map_err(|e| Error::Serialize {
            what: "settle reply".into(),
            message: e.to_string(),
        })
    }

    /// Land the force of one grid point: up to [`MAX_FORCE_CORRECTIONS`] settles.
    fn land(&mut self, m: &mut BoundModel, req: &SettleRequest) -> Result<(Settle, PointOutcome)> {
        let SettleRequest::Point {
            v_ref,
            f_grid,
            road_est,
            short_cap,
            soc_level,
        } = *req
        else {
            return Err(Error::Internal("settle: not a point request".into()));
        };
        let soc_level = soc_level.unwrap_or(f64::NAN);
        let tol_v = self.setup.tol_speed_step_mps;
        let tol_f = self.setup.tol_force_step_n;
        let land_tol = FORCE_LAND_FRACTION * tol_f;
        let mut road_est = road_est;
        let mut f_load = f_grid - road_est;
        let mut accepted = None;
        let mut unsettled = false;
        let mut settle_s = 0.0;
        let mut last_miss_v = None;
        let mut offset = false;
        let mut last = Settle::Unsettled;
        for attempt in 1..=MAX_FORCE_CORRECTIONS {
            last = self.settle(m, v_ref, f_load, true, short_cap, soc_level)?;
            match last {
                Settle::Outside | Settle::Ended => break,
                // The cap was reached without leaving the region (no backwards
                // motion, speed kept within the abort band): a limit cycle or a
                // slow drift, e.g. an engine toggling fuel cut at a small negative
                // load. Reported and left NaN; points beyond may still settle.
                Settle::Unsettled => {
                    unsettled = true;
                    break;
                }
                Settle::Steady { v, f, y, elapsed_s } => {
                    settle_s = f64::max(settle_s, elapsed_s);
                    if (v - v_ref).abs() > SPEED_ACCEPT_FRACTION * tol_v {
                        // Off the speed. Settled at the same wrong speed twice:
                        // the force is beyond the powertrain (outside). Different
                        // speeds each time: a detector firing in the lull of a
                        // limit cycle, so try again (unsettled if it never lands).
                        accepted = None;
                        let same = last_miss_v.is_some_and(|p: f64| (v - p).abs() <= STEADY_OFFSET_FRACTION * tol_v);
                        if same {
                            offset = true;
                            break;
                        }
                        last_miss_v = Some(v);
                        continue;
                    }
                    road_est = f - f_load;
                    let err = f_grid - f;
                    accepted = Some((y, err));
                    let accept_tol = FORCE_ACCEPT_FRACTION * tol_f;
                    if err.abs() <= land_tol || (attempt >= FORCE_CORRECTIONS_EXACT && err.abs() <= accept_tol) {
                        break;
                    }
                    f_load += err;
                }
            }
        }
        Ok((
            last,
            PointOutcome {
                accepted,
                unsettled,
                offset,
                missed_speed: last_miss_v.is_some(),
                settle_s,
                road_est,
            },
        ))
    }

    /// Hold the inputs until the point is steady, the cap is hit, or the vehicle leaves the region.
    fn settle(
        &mut self,
        m: &mut BoundModel,
        v_ref: f64,
        f_load: f64,
        is_point: bool,
        short_cap: bool,
        soc_level: f64,
    ) -> Result<Settle> {
        let setup = &self.setup;
        let dt = setup.comm_step_s;
        m.set(Role::SpeedRef, v_ref)?;
        m.set(Role::WheelLoadForce, f_load)?;
        let brakes = match setup.kind {
            MapKind::Ice | MapKind::Aux => 1.0,
            MapKind::Em => f64::from(u8::from(f_load >= 0.0)),
        };
        m.set(Role::BrakeEnable, brakes)?;
        self.detector.reset();
        let abort_mps = 2.0 * setup.tol_speed_step_mps;
        let fixed_steps = match setup.stop {
            StopRule::Fixed { duration_s } => Some(((duration_s / dt).round() as usize).max(1)),
            StopRule::Detector => None,
        };
        let point_cap = if short_cap {
            (setup.steps_cap / UNSETTLED_RUN_CAP_DIVISOR).max(1)
        } else {
            setup.steps_cap
        };
        let cap = fixed_steps.unwrap_or(point_cap);
        for k in 1..=cap {
            let mut soc_ok = true;
            if setup.hold_soc && soc_level.is_finite() {
                let soc = m.get(Role::Soc)?;
                let soc_dot = m.get(Role::SocDot)?;
                // eq. 11 plus a proportional pull toward the level
                m.set(Role::SocDisturbance, -soc_dot + (soc_level - soc) / SOC_HOLD_TAU_S)?;
                soc_ok = (soc - soc_level).abs() <= SOC_HOLD_TOL;
            }
            if let Err(e) = m.step(dt) {
                return match m.terminated() {
                    Some(t) => {
                        self.ended_at = Some(t);
                        Ok(Settle::Ended)
                    }
                    None => Err(e),
                };
            }
            self.steps += 1;
            let v = m.get(Role::WheelSpeed)?;
            let f = m.get(Role::WheelForce)?;
            let y = match setup.kind {
                MapKind::Ice => m.get(Role::FuelFlow)?,
                MapKind::Em | MapKind::Aux => m.get(Role::SocDot)?,
            };
            // Moving backwards (paper 3.6.1, case 1); a little slack at standstill.
            if v < -(0.5 * setup.tol_speed_step_mps).min(0.1) || (v_ref > 0.0 && v < 0.0) {
                return Ok(Settle::Outside);
            }
            if is_point && (v - v_ref).abs() > abort_mps {
                return Ok(Settle::Outside);
            }
            let z = [y, v, f];
            let fired = self.detector.push(&z);
            let done = match fixed_steps {
                Some(n) => k >= n,
                None => fired && soc_ok,
            };
            if done {
                return Ok(Settle::Steady {
                    v,
                    f,
                    y,
                    elapsed_s: k as f64 * dt,
                });
            }
        }
        Ok(Settle::Unsettled)
    }
}

/// Runs chains of one grid on one model instance.
pub struct ChainRunner<'a> {
    m: BoundModel,
    grid: &'a MapGrid,
    settings: &'a SimplifySettings,
    hold_soc: bool,
    soc_level: f64,
    /// The settle loop, here beside the model.
    settler: Settler,
    /// The model runs the settle loop in its own process (set up there).
    remote: bool,
    simulated_s: f64,
    /// Model time at which the model ended the simulation in this chain.
    ended_at: Option<f64>,
}

impl<'a> ChainRunner<'a> {
    /// Check that the model has the roles this map needs.
    pub fn required_roles(kind: MapKind) -> &'static [Role] {
        match kind {
            // u_ICE is not needed for f_ICE: a model without it (a conventional car) cannot
            // switch its engine off, which is the state f_ICE needs anyway.
            MapKind::Ice => &[
                Role::GearRequest,
                Role::BrakeEnable,
                Role::SpeedRef,
                Role::WheelLoadForce,
                Role::Gear,
                Role::FuelFlow,
                Role::WheelSpeed,
                Role::WheelForce,
            ],
            MapKind::Em | MapKind::Aux => &[
                Role::GearRequest,
                Role::IceEnable,
                Role::EmEnable,
                Role::BrakeEnable,
                Role::SpeedRef,
                Role::WheelLoadForce,
                Role::Gear,
                Role::Soc,
                Role::SocDot,
                Role::SocDisturbance,
                Role::WheelSpeed,
                Role::WheelForce,
            ],
        }
    }

    /// A runner of `grid`'s chains on `m`. A model that offers a
    /// [`crate::model::RemoteLoop`] (an FMU in a worker process) gets the
    /// settle loop set up in its own process; any other runs it here.
    pub fn new(mut m: BoundModel, grid: &'a MapGrid, settings: &'a SimplifySettings, stop: StopRule) -> Result<Self> {
        m.require(Self::required_roles(grid.kind), &format!("the {} map", grid.kind))?;
        // Floors of z_max for v_w and F_w at one grid step, so that a point
        // near 0 m/s or 0 N is judged on changes relative to the grid spacing.
        let mut params = SteadyParams::from(&settings.steady);
        params.z_floor = vec![
            super::steady::DEFAULT_Z_FLOOR,
            grid.tol_speed_step_mps,
            grid.tol_force_step_n,
        ];
        let hold_soc = m.has(Role::Soc) && m.has(Role::SocDot) && m.has(Role::SocDisturbance);
        let steps_cap = (settings.point_time_cap_s / settings.comm_step_s).ceil().max(1.0) as usize;
        let setup = SettleSetup {
            kind: grid.kind,
            comm_step_s: settings.comm_step_s,
            steps_cap,
            tol_speed_step_mps: grid.tol_speed_step_mps,
            tol_force_step_n: grid.tol_force_step_n,
            stop,
            hold_soc,
            steady: params,
            spec: m.spec().clone(),
        };
        let settler = Settler::new(setup)?;
        let name = m.name().to_string();
        let remote = match m.remote() {
            Some(r) => {
                let json = serde_json::to_string(settler.setup()).map_err(|e| Error::Serialize {
                    what: "settle setup".into(),
                    message: e.to_string(),
                })?;
                r.call("settle-setup", &json).map_err(|e| Error::Model {
                    model: name,
                    message: format!("settle-setup: {}", e.0),
                })?;
                true
            }
            None => false,
        };
        Ok(ChainRunner {
            m,
            grid,
            settings,
            hold_soc,
            soc_level: f64::NAN,
            settler,
            remote,
            simulated_s: 0.0,
            ended_at: None,
        })
    }

    /// Whether the settle loop runs in the model's own process.
    pub fn settles_remotely(&self) -> bool {
        self.remote
    }

    /// One request to the settle loop, here or in the model's process; the
    /// simulated time and the model's end are booked here.
    fn settle_request(&mut self, req: SettleRequest) -> Result<SettleReply> {
        let reply = if self.remote {
            let json = serde_json::to_string(&req).map_err(|e| Error::Serialize {
                what: "settle request".into(),
                message: e.to_string(),
            })?;
            let name = self.m.name().to_string();
            let remote = self
                .m
                .remote()
                .ok_or_else(|| Error::Internal("the model no longer runs the settle loop".into()))?;
            let text = remote.call("settle", &json).map_err(|e| Error::Model {
                model: name,
                message: format!("settle: {}", e.0),
            })?;
            serde_json::from_str::<SettleReply>(&text).map_err(|e| Error::Serialize {
                what: format!("settle reply '{text}'"),
                message: e.to_string(),
            })?
        } else {
            self.settler.run(&mut self.m, &req)?
        };
        // Added step by step, as a loop here would: the same sum either way.
        let dt = self.settings.comm_step_s;
        for _ in 0..reply.steps {
            self.simulated_s += dt;
        }
        if let Some(t) = reply.ended_at {
            self.ended_at = Some(t);
        }
        Ok(reply)
    }

    fn soc_level_opt(&self) -> Option<f64> {
        self.soc_level.is_finite().then_some(self.soc_level)
    }

    /// Settle at zero load at `v_ref` (an anchor).
    fn anchor(&mut self, v_ref: f64) -> Result<Settle> {
        let soc_level = self.soc_level_opt();
        Ok(self.settle_request(SettleRequest::Anchor { v_ref, soc_level })?.settle)
    }

    /// Run one chain from the model's initial state. `prior[p]` (refinement)
    /// says which points are known already; they are not simulated again.
    pub fn run(&mut self, chain: ChainId, prior: Option<&[Prior]>) -> Result<ChainResult> {
        let grid = self.grid;
        let gear = grid.gears[chain.gear_index];
        self.simulated_s = 0.0;
        self.ended_at = None;
        self.m.reset()?;
        let m = &mut self.m;
        m.set(Role::GearRequest, f64::from(gear))?;
        match grid.kind {
            MapKind::Ice => {
                m.set_if_bound(Role::IceEnable, 1.0)?;
                m.set_if_bound(Role::EmEnable, 0.0)?;
                m.set(Role::BrakeEnable, 1.0)?;
            }
            MapKind::Em => {
                m.set(Role::IceEnable, 0.0)?;
                m.set(Role::EmEnable, 1.0)?;
                m.set(Role::BrakeEnable, 1.0)?;
            }
            // The machine idle, the engine holding the speed.
            MapKind::Aux => {
                m.set(Role::IceEnable, 1.0)?;
                m.set(Role::EmEnable, 0.0)?;
                m.set(Role::BrakeEnable, 1.0)?;
            }
        }
        m.set(Role::SpeedRef, 0.0)?;
        m.set(Role::WheelLoadForce, 0.0)?;
        m.set_if_bound(Role::SlopeRef, 0.0)?;
        self.soc_level = match grid.kind {
            MapKind::Em | MapKind::Aux => grid.socs[chain.soc_index],
            MapKind::Ice if self.hold_soc => self.m.get(Role::Soc)?,
            MapKind::Ice => f64::NAN,
        };
        let mut out = ChainResult {
            chain,
            ranges: vec![None; grid.speed_count],
            points: Vec::new(),
            unsettled: Vec::new(),
            unsettled_beyond_limit: Vec::new(),
            simulated_s: 0.0,
            simulated_points: 0,
            tests: 0,
            max_settle_s: 0.0,
            ended_by_model: None,
        };
        let can_save = self.m.can_save_state();
        let mut reached_any = false;
        let mut unreachable_run = 0;
        for vi in 0..grid.speed_count {
            let v_ref = speed_reference(grid.speed(vi), grid.tol_speed_step_mps);
            let column_known_outside = prior.is_some_and(|p| {
                (0..grid.force_count())
                    .all(|fi| p[grid.index(chain.gear_index, vi, fi, chain.soc_index)] == Prior::Outside)
            });
            if column_known_outside {
                continue;
            }
            // The anchor: the settled zero-load point of this speed, where the road load is measured.
            let anchor = self.anchor(v_ref)?;
            if self.ended_at.is_some() {
                self.note_end(&mut out, grid.speed(vi));
                break;
            }
            let (f_road, ok) = match anchor {
                Settle::Steady { v, f, .. } => (f, (v - v_ref).abs() <= 0.5 * grid.tol_speed_step_mps),
                _ => (f64::NAN, false),
            };
            let ok = ok && self.m.get(Role::Gear)?.round() == f64::from(gear);
            if !ok {
                unreachable_run += 1;
                if reached_any && unreachable_run >= UNREACHABLE_SPEEDS_TO_STOP {
                    break;
                }
                continue;
            }
            reached_any = true;
            unreachable_run = 0;
            let saved = if can_save { Some(self.m.save_state()?) } else { None };
            let zf = grid.zero_force();
            let hi = self.run_points(chain, vi, f_road, (zf..grid.force_count()).collect(), prior, &mut out)?;
            if self.ended_at.is_some() {
                out.ranges[vi] = hi.map(|hi| (zf, hi));
                self.note_end(&mut out, grid.speed(vi));
                break;
            }
            match &saved {
                Some(s) => self.m.restore_state(s)?,
                // Without snapshots, go back to the zero-load point by simulating.
                None => {
                    self.anchor(v_ref)?;
                }
            }
            let lo = self.run_points(chain, vi, f_road, (0..zf).rev().collect(), prior, &mut out)?;
            if self.ended_at.is_some() {
                out.ranges[vi] = match (lo, hi) {
                    (Some(lo), Some(hi)) => Some((lo, hi)),
                    (None, Some(hi)) => Some((zf, hi)),
                    (Some(lo), None) => Some((lo, lo)),
                    (None, None) => None,
                };
                self.note_end(&mut out, grid.speed(vi));
                break;
            }
            match &saved {
                Some(s) => self.m.restore_state(s)?,
                None => {
                    self.anchor(v_ref)?;
                }
            }
            out.ranges[vi] = match (lo, hi) {
                (Some(lo), Some(hi)) => Some((lo, hi)),
                (None, Some(hi)) => Some((zf, hi)),
                (Some(lo), None) => Some((lo, lo)),
                (None, None) => None,
            };
        }
        out.simulated_s = self.simulated_s;
        Ok(out)
    }

    /// Record why the chain ends early: the model ended the simulation itself.
    fn note_end(&self, out: &mut ChainResult, v_grid_mps: f64) {
        let t = self.ended_at.unwrap_or(f64::NAN);
        out.ended_by_model = Some(format!(
            "model '{}' ended the simulation itself at t = {t} s of the chain, at {v_grid_mps} m/s \
             (for an FMU: fmi2DoStep returned fmi2Discard with fmi2Terminated); the chain ends there, its {} \
             finished points are kept and the rest of it is outside the map",
            self.m.name(),
            out.points.len()
        ));
    }

    /// Visit `forces` (force indices, in order) at speed `vi`; returns the last
    /// force index accepted before the region ended.
    fn run_points(
        &mut self,
        chain: ChainId,
        vi: usize,
        f_road: f64,
        forces: Vec<usize>,
        prior: Option<&[Prior]>,
        out: &mut ChainResult,
    ) -> Result<Option<usize>> {
        let grid = self.grid;
        let v_ref = speed_reference(grid.speed(vi), grid.tol_speed_step_mps);
        let mut road_est = f_road;
        let mut last = None;
        let mut unsettled_run = 0usize;
        // unsettled points since the last accepted one: holes if a later point is
        // accepted, beyond the limit if none is
        let mut pending: Vec<usize> = Vec::new();
        let max_force = grid.force_half_count as f64 * grid.force_step_n;
        for fi in forces {
            let p = grid.index(chain.gear_index, vi, fi, chain.soc_index);
            match prior.map(|pr| pr[p]).unwrap_or(Prior::Unknown) {
                Prior::Value(x) => {
                    out.points.push((p, x));
                    out.unsettled.append(&mut pending);
                    last = Some(fi);
                    continue;
                }
                Prior::Outside => break,
                Prior::Unknown => {}
            }
            let f_grid = grid.force(fi);
            out.simulated_points += 1;
            let req = SettleRequest::Point {
                v_ref,
                f_grid,
                road_est,
                short_cap: unsettled_run > 0,
                soc_level: self.soc_level_opt(),
            };
            let o = self
                .settle_request(req)?
                .point
                .ok_or_else(|| Error::Internal("settle reply without a point outcome".into()))?;
            road_est = o.road_est;
            let (accepted, mut unsettled, offset, settle_s) = (o.accepted, o.unsettled, o.offset, o.settle_s);
            if self.ended_at.is_some() {
                // Not a test: the model ended before the point was decided.
                out.simulated_points -= 1;
                break;
            }
            if accepted.is_none() && !unsettled && !offset && o.missed_speed {
                unsettled = true;
            }
            match accepted {
                // Speed held but F_w never landed on its grid value: with v_w steady,
                // F_w = F_road + F_load, so this is an oscillation (e.g. fuel cut
                // toggling), not a force the vehicle cannot meet: unsettled, not outside.
                Some((_, err)) if !unsettled && err.abs() > FORCE_ACCEPT_FRACTION * grid.tol_force_step_n => {
                    pending.push(p);
                    unsettled_run += 1;
                    if unsettled_run as f64 * grid.force_step_n >= UNSETTLED_SPAN_TO_STOP_FRACTION * max_force {
                        out.tests += 1;
                        break;
                    }
                }
                Some((y, _)) if !unsettled => {
                    unsettled_run = 0;
                    out.points.push((p, y));
                    out.unsettled.append(&mut pending);
                    out.max_settle_s = out.max_settle_s.max(settle_s);
                    last = Some(fi);
                }
                // Within the references but never steady: reported and left NaN;
                // the chain goes on, but the limits end at the last accepted point.
                _ if unsettled => {
                    pending.push(p);
                    unsettled_run += 1;
                    if unsettled_run as f64 * grid.force_step_n >= UNSETTLED_SPAN_TO_STOP_FRACTION * max_force {
                        out.tests += 1;
                        break;
                    }
                    continue;
                }
                _ => {
                    out.tests += 1;
                    break;
                }
            }
        }
        out.unsettled_beyond_limit.append(&mut pending);
        Ok(last)
    }
}

/// Which chain this is, for messages: "f_em map, chain gear 2, soc 0.5".
pub(crate) fn chain_label(grid: &MapGrid, chain: ChainId) -> String {
    let soc = grid
        .socs
        .get(chain.soc_index)
        .map(|s| format!(", soc {s}"))
        .unwrap_or_default();
    format!("{} map, chain gear {}{soc}", grid.kind, grid.gears[chain.gear_index])
}

/// Wrap an error from inside a chain with where it happened.
pub(crate) fn chain_error(grid: &MapGrid, chain: ChainId, e: Error) -> Error {
    e.context(chain_label(grid, chain))
}

mod f64_bits {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[(usize, f64)], s: S) -> Result<S::Ok, S::Error> {
        let bits: Vec<(usize, u64)> = v.iter().map(|(p, x)| (*p, x.to_bits())).collect();
        bits.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<(usize, f64)>, D::Error> {
        let bits = Vec::<(usize, u64)>::deserialize(d)?;
        Ok(bits.into_iter().map(|(p, b)| (p, f64::from_bits(b))).collect())
    }
}
