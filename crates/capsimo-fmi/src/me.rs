//! Model Exchange import (FMI 2.0 and FMI 3.0): capsimo integrates the FMU's
//! continuous states with its own solvers ([`crate::ode`]: RK4 or
//! Dormand–Prince 5(4) with dense output) and runs its events as the
//! standard prescribes:
//!
//! * **time events**: the FMU's nextEventTime ends an integration there;
//! * **state events**: a zero crossing of an event indicator between two
//!   accepted steps is located on the dense output to the root tolerance of
//!   [`crate::ode::root_tolerance`] (as tight as CVODE's, FMPy's solver), and
//!   the integration stops at it;
//! * **step events**: after every accepted step, when the FMU declares
//!   needsCompletedIntegratorStep, fmiXCompletedIntegratorStep may ask for one;
//! * **event iteration**: enter Event Mode, update the discrete states until
//!   the FMU needs no further update (at most [`MAX_EVENT_ITERATIONS`],
//!   else a clear error), enter Continuous-Time Mode, read the states back
//!   if they changed, and restart the integrator.
//!
//! [`MeInstance`] is a [`DynamicModel`] like a co-simulation instance: `step(dt)`
//! integrates over dt with the inputs held, through every event on the way.
//! Discrete inputs are set in Event Mode (an event iteration at once);
//! continuous inputs in Continuous-Time Mode, and an indicator they make
//! cross zero is an event at that instant. Saved states are FMU states where
//! the FMU declares canGetAndSetFMUstate; otherwise a saved state is the
//! record of every set and step since the last reset, and restoring it resets
//! the FMU and replays them: exact for a deterministic FMU, at the cost of
//! simulating again from time 0 to the saved time (a chain of map generation
//! restores at each speed, so its cost grows with the square of the chain's
//! simulated time).
//!
//! [`simulate_me`] is FMPy's Model Exchange loop (`fmpy.simulation.simulateME`,
//! FMPy 0.3) for `capsimo fmu simulate`.

use crate::description::{FmiVersion, Variability};
use crate::ffi::{self, Interface};
use crate::import::{Core, Fmu, InstanceOptions, Mode, Snapshot};
use crate::ode::{crossed, root_tolerance, Integrator, Method, Stop, System};
use crate::simulate::{isclose, Experiment, Inputs, Interpolation, Run, RunEnd, Trajectory, ValueKind};
use crate::{FmiError, Result};
use capsimo::model::{DynamicModel, InterfaceSpec, ModelError, ModelIdentity, ModelResult, SavedState, SignalInfo};
use std::sync::Arc;

/// Event iterations at one instant before the FMU counts as not converging.
/// Each iteration propagates the discrete changes one level further; a model
/// whose discrete equations need more than this many rounds at one instant
/// (FMPy would loop forever) is taken to have an algebraic loop of discrete
/// variables that never settles.
pub const MAX_EVENT_ITERATIONS: usize = 100;

/// The relative tolerance when neither the caller nor the FMU's
/// DefaultExperiment gives one: 1e-6, ten times tighter than FMPy's 1e-5,
/// because maps are built from differences of steady values.
pub const DEFAULT_RTOL: f64 = 1e-6;

/// Which integrator runs a Model Exchange FMU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverKind {
    /// Adaptive Dormand–Prince 5(4) with dense output.
    #[default]
    Dopri5,
    /// Classical RK4 at a fixed step.
    Rk4,
}

/// How the continuous states of a Model Exchange FMU are integrated.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SolverOptions {
    pub kind: SolverKind,
    /// Relative tolerance of Dormand–Prince (default: the DefaultExperiment's, else [`DEFAULT_RTOL`]).
    pub rtol: Option<f64>,
    /// RK4: the fixed step; Dormand–Prince: the largest step [s] (default:
    /// RK4 the DefaultExperiment's stepSize, Dormand–Prince unbounded).
    pub step_s: Option<f64>,
}

/// How one integration towards a communication point ended (see [`MeInstance::advance`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Advance {
    /// The time reached: the target, or an earlier event.
    pub time_s: f64,
    pub state_event: bool,
    pub step_event: bool,
    /// The FMU asked to end the simulation (fmiXCompletedIntegratorStep).
    pub terminate: bool,
}

/// What the FMPy-style loop needs of a Model Exchange instance, here or in a worker.
pub trait MeSlave {
    fn slave_name(&self) -> String;
    /// The current time (absolute) [s].
    fn now_s(&self) -> f64;
    /// The FMU's next time event, if it announced one.
    fn next_time_event(&self) -> Option<f64>;
    /// Integrate to `t_next_s`, stopping at the first state or step event.
    fn advance(&mut self, t_next_s: f64) -> Result<Advance>;
    /// Enter Event Mode, set `inputs`, iterate, back to Continuous-Time
    /// Mode; true when the FMU asked to end the simulation.
    fn event(&mut self, inputs: &[(usize, f64)]) -> Result<bool>;
    /// Set continuous inputs (Continuous-Time Mode).
    fn set_values(&mut self, values: &[(usize, f64)]) -> Result<()>;
    /// Read these signals into `out` (cleared first).
    fn get_values(&mut self, signals: &[usize], out: &mut Vec<f64>) -> Result<()>;
}

/// One recorded operation since the last reset (the replay log of an FMU
/// without FMU states).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    Set(usize, f64),
    Step(f64),
}

/// A saved state of a Model Exchange instance.
enum MeSnapshot {
    /// The FMU's own state and the integration clock.
    Fmu {
        fmu: Snapshot,
        time: f64,
        t_base: f64,
        h: f64,
        k: u64,
        next_time_event: Option<f64>,
        /// The integrator's next step size (a restored run continues as the saved one would).
        step_hint: f64,
        inputs_changed: bool,
    },
    /// Everything set and stepped since the last reset (replayed from a reset).
    Replay { uid: u64, ops: Vec<Op> },
}

/// One Model Exchange instance of an FMU, a [`DynamicModel`] (see the module doc).
pub struct MeInstance {
    core: Core,
    /// The current time (absolute) [s].
    time: f64,
    t_base: f64,
    h: f64,
    k: u64,
    x: Vec<f64>,
    z: Vec<f64>,
    nominals: Vec<f64>,
    next_time_event: Option<f64>,
    terminated: Option<f64>,
    integ: Integrator,
    needs_cis: bool,
    /// Continuous inputs changed since the indicators were last evaluated.
    inputs_changed: bool,
    fresh: bool,
    since_init: Vec<(usize, f64)>,
    /// Names of the state variables, for messages.
    state_names: Vec<String>,
    /// Replay log (FMUs without FMU states).
    ops: Vec<Op>,
    recording: bool,
    uid: u64,
    /// Whether the last event iteration changed the states' values or nominals.
    changed: (bool, bool),
    /// Event iterations run so far.
    pub events: u64,
}

// SAFETY: as for FmuInstance: calls on one instance never overlap (not Sync,
// every call by &/&mut).
unsafe impl Send for MeInstance {}

/// The FMU seen by the integrator: every evaluation sets time and states first.
struct Rhs<'a> {
    core: &'a mut Core,
    needs_cis: bool,
    terminate: bool,
    state_names: &'a [String],
}

impl Rhs<'_> {
    /// Set time and states; Ok(false) when the FMU discards them.
    fn put(&mut self, t: f64, x: &[f64]) -> Result<bool> {
        let c = self.core.comp;
        let call = self.core.abi().set_time(c, t);
        if call.status == ffi::FMI2_DISCARD {
            return Ok(false);
        }
        self.core.check(call, t)?;
        if !x.is_empty() {
            let call = self.core.abi().set_continuous_states(c, x);
            if call.status == ffi::FMI2_DISCARD {
                return Ok(false);
            }
            self.core.check(call, t)?;
        }
        Ok(true)
    }
}

impl System for Rhs<'_> {
    type Error = FmiError;

    fn derivatives(&mut self, t: f64, x: &[f64], dx: &mut [f64]) -> Result<bool> {
        if !self.put(t, x)? {
            return Ok(false);
        }
        let call = self.core.abi().get_derivatives(self.core.comp, dx);
        if call.status == ffi::FMI2_DISCARD {
            return Ok(false);
        }
        self.core.check(call, t)?;
        // Non-finite derivatives reject the step like a Discard.
        Ok(dx.iter().all(|d| d.is_finite()))
    }

    fn indicators(&mut self, t: f64, x: &[f64], z: &mut [f64]) -> Result<()> {
        if !self.put(t, x)? {
            return Err(discard_error(
                self.core,
                "fmiXSetContinuousStates",
                t,
                x,
                self.state_names,
            ));
        }
        let call = self.core.abi().get_event_indicators(self.core.comp, z);
        if call.status == ffi::FMI2_DISCARD {
            return Err(discard_error(self.core, call.function, t, x, self.state_names));
        }
        self.core.check(call, t)
    }

    fn step_completed(&mut self, t: f64, x: &[f64]) -> Result<bool> {
        if !self.needs_cis {
            return Ok(false);
        }
        if !self.put(t, x)? {
            return Err(discard_error(
                self.core,
                "fmiXSetContinuousStates",
                t,
                x,
                self.state_names,
            ));
        }
        let (call, enter, terminate) = self.core.abi().completed_integrator_step(self.core.comp, true);
        self.core.check(call, t)?;
        if terminate {
            self.terminate = true;
            return Ok(true);
        }
        Ok(enter)
    }

    fn discarded(&mut self, t: f64, x: &[f64]) -> FmiError {
        let function = match self.core.fmu.shared.md.version {
            FmiVersion::V2 => "fmi2GetDerivatives",
            FmiVersion::V3 => "fmi3GetContinuousStateDerivatives",
        };
        discard_error(self.core, function, t, x, self.state_names)
    }
}

/// The error of a Discard the integrator cannot step around: names the FMU,
/// the function, the time and the state variables with their values.
fn discard_error(core: &Core, function: &str, t: f64, x: &[f64], names: &[String]) -> FmiError {
    let states: Vec<String> = names.iter().zip(x).take(8).map(|(n, v)| format!("{n} = {v}")).collect();
    let status = core.abi().status_name(ffi::FMI2_DISCARD);
    FmiError::Model {
        fmu: core.name().to_string(),
        message: format!(
            "{function} returned {status} (or non-finite values) for every step down to the smallest, with the \
             continuous states {}{}",
            if states.is_empty() {
                "(none)".to_string()
            } else {
                states.join(", ")
            },
            if names.len() > 8 { ", ..." } else { "" }
        ),
        time_s: t,
        log: core.sink.take_recent(),
    }
}

impl MeInstance {
    /// Instantiate and initialize a Model Exchange instance of `fmu` (opened for Model Exchange).
    pub fn new(fmu: &Fmu, opts: &InstanceOptions) -> Result<MeInstance> {
        if fmu.interface() != Interface::ModelExchange {
            return Err(FmiError::Unsupported {
                fmu: fmu.description().model_name.clone(),
                message: "opened for Co-Simulation; open it with the Model Exchange interface".into(),
            });
        }
        let md = fmu.description();
        let rtol = opts
            .solver
            .rtol
            .or(md.default_experiment.tolerance)
            .unwrap_or(DEFAULT_RTOL);
        if !(rtol > 0.0 && rtol < 1.0) {
            return Err(FmiError::Input {
                origin: "solver options".into(),
                message: format!("relative tolerance {rtol} must be in (0, 1)"),
            });
        }
        let method = match opts.solver.kind {
            SolverKind::Dopri5 => Method::Dopri5 {
                rtol,
                max_step_s: opts.solver.step_s.unwrap_or(f64::INFINITY),
            },
            SolverKind::Rk4 => {
                let step_s = opts
                    .solver
                    .step_s
                    .or(md.default_experiment.step_size_s)
                    .ok_or_else(|| FmiError::Input {
                        origin: "solver options".into(),
                        message: "RK4 needs a step (the FMU's DefaultExperiment has no stepSize)".into(),
                    })?;
                Method::Rk4 { step_s }
            }
        };
        if let Some(s) = opts.solver.step_s {
            if !(s.is_finite() && s > 0.0) {
                return Err(FmiError::Input {
                    origin: "solver options".into(),
                    message: format!("solver step {s} s must be finite and positive"),
                });
            }
        }
        let core = Core::new(fmu, opts, None)?;
        let state_names = md
            .continuous_states
            .iter()
            .flat_map(|&i| {
                let v = &md.variables[i];
                (0..v.size).map(move |k| crate::import::element_name(v, k))
            })
            .collect();
        static NEXT_UID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        let t0 = core.t0;
        let mut m = MeInstance {
            needs_cis: fmu.capabilities().needs_completed_integrator_step,
            core,
            time: t0,
            t_base: t0,
            h: 0.0,
            k: 0,
            x: Vec::new(),
            z: Vec::new(),
            nominals: Vec::new(),
            next_time_event: None,
            terminated: None,
            integ: Integrator::new(method, 0, 0),
            inputs_changed: false,
            fresh: false,
            since_init: Vec::new(),
            state_names,
            ops: Vec::new(),
            recording: true,
            uid: NEXT_UID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            changed: (false, false),
            events: 0,
        };
        m.initialize()?;
        Ok(m)
    }

    fn name(&self) -> &str {
        self.core.name()
    }

    fn running(&self) -> Result<()> {
        self.core.usable()?;
        match self.terminated {
            Some(t) => Err(FmiError::Terminated {
                fmu: self.name().to_string(),
                time_s: t,
                log: Vec::new(),
            }),
            None => Ok(()),
        }
    }

    /// Initialization as FMPy's simulateME does it: set up, start values,
    /// enter and exit Initialization Mode, event iteration, Continuous-Time Mode.
    fn initialize(&mut self) -> Result<()> {
        let shared = Arc::clone(&self.core.fmu.shared);
        let t0 = self.core.t0;
        // FMPy gives a Model Exchange FMU no tolerance (it is the importer's solver's).
        let tol = self.core.tolerance.take();
        let entered = self.core.enter_initialization();
        self.core.tolerance = tol;
        entered?;
        let call = shared.abi.exit_initialization_mode(self.core.comp);
        self.core.check(call, t0)?;
        self.core.mode = Mode::Stepping;
        self.time = t0;
        self.terminated = None;
        // FMI 2.0 enters Event Mode with fmi2ExitInitializationMode implicitly
        // for the first update; FMI 3.0 is in Event Mode after it.
        if self.iterate_events(t0)? {
            return Err(FmiError::Model {
                fmu: self.name().to_string(),
                message: "the FMU asked to terminate during its initial event update".into(),
                time_s: t0,
                log: self.core.sink.take_recent(),
            });
        }
        let call = shared.abi.enter_continuous_time_mode(self.core.comp);
        self.core.check(call, t0)?;
        let (nx, nz) = match shared.abi.counts(self.core.comp) {
            Some((call, nx, nz)) => {
                self.core.check(call, t0)?;
                (nx, nz)
            }
            None => (
                shared.md.number_of_continuous_states,
                shared.md.number_of_event_indicators,
            ),
        };
        if nx > 1_000_000 || nz > 1_000_000 {
            return Err(FmiError::Model {
                fmu: self.name().to_string(),
                message: format!("{nx} continuous states and {nz} event indicators: too many"),
                time_s: t0,
                log: Vec::new(),
            });
        }
        while self.state_names.len() < nx {
            self.state_names.push(format!("x[{}]", self.state_names.len() + 1));
        }
        self.x = vec![0.0; nx];
        self.z = vec![0.0; nz];
        self.nominals = vec![1.0; nx];
        self.integ = Integrator::new(self.integ.method, nx, nz);
        self.read_back(true, true)?;
        self.t_base = t0;
        self.h = 0.0;
        self.k = 0;
        self.fresh = true;
        self.inputs_changed = false;
        self.since_init.clear();
        Ok(())
    }

    /// Read the states (and nominals) from the FMU and evaluate the indicators at the current time.
    fn read_back(&mut self, states: bool, nominals: bool) -> Result<()> {
        let c = self.core.comp;
        let t = self.time;
        if states {
            let call = self.core.abi().get_continuous_states(c, &mut self.x);
            self.core.check(call, t)?;
        }
        if nominals {
            let call = self.core.abi().get_nominals(c, &mut self.nominals);
            self.core.check(call, t)?;
            self.integ.set_nominals(&self.nominals);
        }
        let call = self.core.abi().get_event_indicators(c, &mut self.z);
        self.core.check(call, t)
    }

    /// Update the discrete states until they settle: Some(terminate) or an error.
    fn iterate_events(&mut self, t: f64) -> Result<bool> {
        let mut changed = (false, false);
        for _ in 0..MAX_EVENT_ITERATIONS {
            let (call, info) = self.core.abi().update_discrete_states(self.core.comp);
            self.core.check(call, t)?;
            changed.0 |= info.values_changed;
            changed.1 |= info.nominals_changed;
            self.next_time_event = info.next_event_time;
            if info.terminate_simulation {
                return Ok(true);
            }
            if !info.discrete_states_need_update {
                self.changed = changed;
                return Ok(false);
            }
        }
        let function = match self.core.fmu.shared.md.version {
            FmiVersion::V2 => "fmi2NewDiscreteStates",
            FmiVersion::V3 => "fmi3UpdateDiscreteStates",
        };
        Err(FmiError::Model {
            fmu: self.name().to_string(),
            message: format!(
                "the event iteration does not converge: {function} still asks for another update after \
                 {MAX_EVENT_ITERATIONS} iterations"
            ),
            time_s: t,
            log: self.core.sink.take_recent(),
        })
    }

    /// The time of the FMU's next time event after now, if it announced one.
    pub fn next_time_event(&self) -> Option<f64> {
        self.next_time_event.filter(|&te| te > self.time)
    }

    /// Integrate from now to `t_next_s` (absolute), stopping at the first state
    /// or step event; the FMU is then at the time reached.
    pub fn advance(&mut self, t_next_s: f64) -> Result<Advance> {
        self.running()?;
        let t_end = t_next_s;
        let mut time = self.time;
        if !(t_end.is_finite() && t_end >= time) {
            return Err(FmiError::Input {
                origin: format!("FMU '{}'", self.name()),
                message: format!("integration end {t_end} s is before the current time {time} s"),
            });
        }
        self.fresh = false;
        self.since_init.clear();
        let mut x = std::mem::take(&mut self.x);
        let mut z = std::mem::take(&mut self.z);
        let names = std::mem::take(&mut self.state_names);
        let mut rhs = Rhs {
            core: &mut self.core,
            needs_cis: self.needs_cis,
            terminate: false,
            state_names: &names,
        };
        let r = if t_end > time {
            self.integ.integrate(&mut rhs, &mut time, t_end, &mut x, &mut z)
        } else {
            Ok(Stop::Reached)
        };
        let terminate = rhs.terminate;
        self.state_names = names;
        self.x = x;
        self.z = z;
        let stop = r?;
        self.time = time;
        Ok(Advance {
            time_s: time,
            state_event: stop == Stop::StateEvent,
            step_event: stop == Stop::StepEvent && !terminate,
            terminate,
        })
    }

    /// An event at the current time: enter Event Mode, set `inputs`, iterate,
    /// enter Continuous-Time Mode, read the states back; true when the FMU
    /// asked to end the simulation.
    pub fn event(&mut self, inputs: &[(usize, f64)]) -> Result<bool> {
        self.running()?;
        let t = self.time;
        let c = self.core.comp;
        let call = self.core.abi().enter_event_mode(c);
        self.core.check(call, t)?;
        for &(s, v) in inputs {
            self.core.write(s, v, t)?;
        }
        self.events += 1;
        self.changed = (false, false);
        if self.iterate_events(t)? {
            self.terminated = Some(t);
            self.core.mode = Mode::Terminated;
            return Ok(true);
        }
        let call = self.core.abi().enter_continuous_time_mode(c);
        self.core.check(call, t)?;
        // FMPy's solver reads the states back after every event; so do we,
        // and the nominals when the FMU says they changed.
        let nominals = self.changed.1;
        self.read_back(true, nominals)?;
        self.integ.restart();
        self.inputs_changed = false;
        Ok(false)
    }

    /// Integrate over `dt_s` from now with the inputs held, through every event on the way.
    fn do_step(&mut self, dt_s: f64) -> Result<()> {
        self.running()?;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(FmiError::Input {
                origin: format!("FMU '{}'", self.name()),
                message: format!("step size {dt_s} s must be finite and positive"),
            });
        }
        if dt_s.to_bits() != self.h.to_bits() {
            self.t_base = self.time;
            self.h = dt_s;
            self.k = 0;
        }
        let target = self.t_base + (self.k + 1) as f64 * self.h;
        if self.inputs_changed {
            // An indicator that a continuous input made cross zero is an event now.
            let before = self.z.clone();
            let c = self.core.comp;
            let t = self.time;
            let call = self.core.abi().set_time(c, t);
            self.core.check(call, t)?;
            let call = self.core.abi().set_continuous_states(c, &self.x);
            self.core.check(call, t)?;
            let call = self.core.abi().get_event_indicators(c, &mut self.z);
            self.core.check(call, t)?;
            self.inputs_changed = false;
            if before.iter().zip(&self.z).any(|(a, b)| crossed(*a, *b)) && self.event(&[])? {
                return Err(self.ended_error());
            }
        }
        loop {
            let tol = root_tolerance(target, self.h);
            let mut t_stop = target;
            let mut time_event = false;
            if let Some(te) = self.next_time_event() {
                if te < target - tol {
                    t_stop = te;
                    time_event = true;
                } else if te <= target + tol {
                    time_event = true;
                }
            }
            let a = self.advance(t_stop)?;
            if a.terminate {
                self.terminated = Some(a.time_s);
                self.core.mode = Mode::Terminated;
                return Err(self.ended_error());
            }
            let reached = a.time_s >= t_stop - root_tolerance(t_stop, self.h);
            if a.state_event || a.step_event || (time_event && reached) {
                if reached {
                    self.time = t_stop;
                }
                if self.event(&[])? {
                    return Err(self.ended_error());
                }
            }
            if reached && t_stop == target {
                break;
            }
        }
        self.k += 1;
        self.time = target;
        Ok(())
    }

    fn ended_error(&self) -> FmiError {
        FmiError::Terminated {
            fmu: self.name().to_string(),
            time_s: self.terminated.unwrap_or(self.time),
            log: self.core.sink.take_recent(),
        }
    }

    /// Whether `signal` must be set in Event Mode (a discrete input or a tunable parameter).
    fn is_discrete(&self, signal: usize) -> bool {
        let sh = &self.core.fmu.shared;
        let v = &sh.md.variables[sh.signal_vars[signal].0];
        matches!(v.variability, Variability::Discrete | Variability::Tunable) || !v.var_type.is_float()
    }

    fn reset_fmu(&mut self) -> Result<()> {
        self.core.reset_component()?;
        self.next_time_event = None;
        self.initialize()?;
        if self.recording {
            self.ops.clear();
        }
        Ok(())
    }

    fn set_signal(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        self.running().map_err(model_err)?;
        self.core.settable(signal)?;
        if self.core.is_fixed_parameter(signal) {
            self.core.keep_start(signal, value)?;
            if self.fresh {
                let inputs = std::mem::take(&mut self.since_init);
                let recording = std::mem::replace(&mut self.recording, false);
                let r = self.reset_fmu();
                self.recording = recording;
                r.map_err(model_err)?;
                for (s, v) in inputs {
                    self.apply_input(s, v).map_err(model_err)?;
                    self.since_init.push((s, v));
                }
                self.fresh = true;
            }
            return Ok(());
        }
        self.apply_input(signal, value).map_err(model_err)?;
        if self.fresh {
            self.since_init.retain(|(s, _)| *s != signal);
            self.since_init.push((signal, value));
        }
        Ok(())
    }

    fn apply_input(&mut self, signal: usize, value: f64) -> Result<()> {
        let fresh = self.fresh;
        if self.is_discrete(signal) {
            if self.event(&[(signal, value)])? {
                return Err(self.ended_error());
            }
        } else {
            self.core.write(signal, value, self.time)?;
            self.inputs_changed = true;
        }
        self.fresh = fresh;
        Ok(())
    }

    fn replay(&mut self, ops: &[Op]) -> Result<()> {
        let recording = std::mem::replace(&mut self.recording, false);
        let r = (|| {
            self.reset_fmu()?;
            for op in ops {
                match *op {
                    Op::Set(s, v) => self.set_signal(s, v).map_err(|e| FmiError::Model {
                        fmu: self.name().to_string(),
                        message: format!("replay of a saved state: set: {}", e.0),
                        time_s: self.time,
                        log: Vec::new(),
                    })?,
                    Op::Step(dt) => self.do_step(dt)?,
                }
            }
            Ok(())
        })();
        self.recording = recording;
        self.ops = ops.to_vec();
        r
    }

    /// Time integration statistics: accepted and rejected steps, derivative evaluations, event iterations.
    pub fn statistics(&self) -> (u64, u64, u64, u64) {
        (
            self.integ.accepted,
            self.integ.rejected,
            self.integ.evaluations,
            self.events,
        )
    }

    /// The current time (absolute) [s].
    pub fn now_s(&self) -> f64 {
        self.time
    }
}

fn model_err(e: FmiError) -> ModelError {
    ModelError::new(e.to_string())
}

impl DynamicModel for MeInstance {
    fn identity(&self) -> ModelIdentity {
        self.core.identity.clone()
    }

    fn signals(&self) -> &[SignalInfo] {
        &self.core.fmu.shared.signals
    }

    fn default_spec(&self) -> Option<InterfaceSpec> {
        self.core.fmu.default_spec()
    }

    fn reset(&mut self) -> ModelResult<()> {
        self.reset_fmu().map_err(model_err)
    }

    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        self.set_signal(signal, value)?;
        if self.recording {
            self.ops.push(Op::Set(signal, value));
        }
        Ok(())
    }

    fn get(&self, signal: usize) -> ModelResult<f64> {
        if signal >= self.core.fmu.shared.signals.len() {
            return Err(ModelError::new(format!("signal index {signal} out of range")));
        }
        self.core.read(signal, self.time).map_err(model_err)
    }

    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        self.do_step(dt_s).map_err(model_err)?;
        if self.recording {
            self.ops.push(Op::Step(dt_s));
        }
        Ok(())
    }

    fn time(&self) -> f64 {
        self.time - self.core.t0
    }

    fn terminated(&self) -> Option<f64> {
        self.terminated.map(|t| t - self.core.t0)
    }

    /// Always: through FMU states, or by replay from reset (see the module doc for its cost).
    fn can_save_state(&self) -> bool {
        true
    }

    fn save_state(&mut self) -> ModelResult<SavedState> {
        if self.core.can_save_state() {
            let fmu = self.core.save_fmu_state(self.time).map_err(model_err)?;
            return Ok(SavedState(Box::new(MeSnapshot::Fmu {
                fmu,
                time: self.time,
                t_base: self.t_base,
                h: self.h,
                k: self.k,
                next_time_event: self.next_time_event,
                step_hint: self.integ.step_hint(),
                inputs_changed: self.inputs_changed,
            })));
        }
        Ok(SavedState(Box::new(MeSnapshot::Replay {
            uid: self.uid,
            ops: self.ops.clone(),
        })))
    }

    fn restore_state(&mut self, state: &SavedState) -> ModelResult<()> {
        let snap = state
            .0
            .downcast_ref::<MeSnapshot>()
            .ok_or_else(|| ModelError::new("the saved state was not made by a Model Exchange instance"))?;
        match snap {
            MeSnapshot::Fmu {
                fmu,
                time,
                t_base,
                h,
                k,
                next_time_event,
                step_hint,
                inputs_changed,
            } => {
                self.core.restore_fmu_state(fmu, self.time).map_err(model_err)?;
                self.core.mode = Mode::Stepping;
                self.time = *time;
                self.t_base = *t_base;
                self.h = *h;
                self.k = *k;
                self.next_time_event = *next_time_event;
                self.terminated = None;
                self.fresh = false;
                self.since_init.clear();
                self.read_back(true, true).map_err(model_err)?;
                self.inputs_changed = *inputs_changed;
                self.integ.set_step_hint(*step_hint);
                Ok(())
            }
            MeSnapshot::Replay { uid, ops } => {
                if *uid != self.uid {
                    return Err(ModelError::new(
                        "a replayed saved state can only be restored by the instance that saved it",
                    ));
                }
                let ops = ops.clone();
                self.replay(&ops).map_err(model_err)
            }
        }
    }
}

impl MeSlave for MeInstance {
    fn slave_name(&self) -> String {
        self.name().to_string()
    }
    fn now_s(&self) -> f64 {
        self.time
    }
    fn next_time_event(&self) -> Option<f64> {
        MeInstance::next_time_event(self)
    }
    fn advance(&mut self, t_next_s: f64) -> Result<Advance> {
        MeInstance::advance(self, t_next_s)
    }
    fn event(&mut self, inputs: &[(usize, f64)]) -> Result<bool> {
        MeInstance::event(self, inputs)
    }
    fn set_values(&mut self, values: &[(usize, f64)]) -> Result<()> {
        for &(s, v) in values {
            self.core.write(s, v, self.time)?;
        }
        Ok(())
    }
    fn get_values(&mut self, signals: &[usize], out: &mut Vec<f64>) -> Result<()> {
        out.clear();
        for &s in signals {
            out.push(self.core.read(s, self.time)?);
        }
        Ok(())
    }
}

/// Run a Model Exchange FMU from `exp.start_s` to `exp.stop_s` as FMPy's
/// simulateME does (FMPy 0.3, `record_events = True`): a row at every
/// communication point `t_k = t0 + k·h` and at each event twice (before and
/// after it); communication points also at input events (the inputs'
/// repeated times and discrete changes) and at the FMU's time events; the
/// integration stops at state events and step events. Continuous inputs are
/// set at each communication point (held in between, as FMPy's solver
/// does), the values after a jump in Event Mode at an input event.
pub fn simulate_me(
    slave: &mut dyn MeSlave,
    exp: &Experiment,
    input: Option<Inputs<'_>>,
    record: &[usize],
    names: Vec<String>,
    kinds: Vec<ValueKind>,
) -> Result<Run> {
    let bad = |message: String| FmiError::Input {
        origin: "simulate".into(),
        message,
    };
    let Experiment {
        start_s: t0,
        stop_s: stop,
        step_s: h,
        ..
    } = *exp;
    if !(h.is_finite() && h > 0.0) {
        return Err(bad(format!("the output interval {h} s must be positive")));
    }
    if !(stop.is_finite() && stop >= t0) {
        return Err(bad(format!("the stop time {stop} s is before the start time {t0} s")));
    }
    if (stop - t0) / h > 1e9 {
        return Err(bad(format!("{h} s steps from {t0} s to {stop} s: more than 10^9 rows")));
    }
    let events = input.map(|i| i.table.events(i.discrete)).unwrap_or_default();
    let next_input_event = |t: f64| {
        events
            .iter()
            .copied()
            .find(|&e| e > t && !isclose(e, t))
            .unwrap_or(f64::INFINITY)
    };
    let values_at = |t: f64, continuous_only: bool, after_event: bool| -> Vec<(usize, f64)> {
        let mut v = Vec::new();
        if let Some(inp) = input {
            for (j, (&s, &m)) in inp.signals.iter().zip(inp.modes).enumerate() {
                if continuous_only && m != Interpolation::Linear {
                    continue;
                }
                v.push((s, inp.table.value(j, t, m, after_event)));
            }
        }
        v
    };
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut values = Vec::with_capacity(record.len());
    let mut sample = |slave: &mut dyn MeSlave, t: f64, rows: &mut Vec<Vec<f64>>| -> Result<()> {
        slave.get_values(record, &mut values)?;
        let mut row = Vec::with_capacity(record.len() + 1);
        row.push(t);
        row.extend_from_slice(&values);
        rows.push(row);
        Ok(())
    };
    let run = |rows: Vec<Vec<f64>>, end: RunEnd| Run {
        trajectory: Trajectory {
            names: names.clone(),
            kinds: kinds.clone(),
            rows,
        },
        end,
    };
    let mut time = slave.now_s();
    if time.to_bits() != t0.to_bits() {
        return Err(bad(format!("the FMU is at t = {time} s, not at the start time {t0} s")));
    }
    let mut n_steps: u64 = 0;
    let end = loop {
        if let Err(e) = sample(slave, time, &mut rows) {
            break RunEnd::Failed(e);
        }
        if time > stop || isclose(time, stop) {
            break RunEnd::Completed;
        }
        let next_regular = t0 + (n_steps + 1) as f64 * h;
        let mut next = next_regular;
        let nie = next_input_event(time);
        if next > nie && !isclose(next, nie) {
            next = nie;
        }
        let nte = slave.next_time_event();
        if let Some(te) = nte {
            if next > te && !isclose(next, te) {
                next = te;
            }
        }
        if next > stop && !isclose(next, stop) {
            next = stop;
        }
        let input_event = isclose(next, nie);
        let time_event = nte.is_some_and(|te| isclose(next, te));
        let a = match slave.advance(next) {
            Ok(a) => a,
            Err(e) => break RunEnd::Failed(e),
        };
        time = a.time_s;
        if let Err(e) = slave.set_values(&values_at(time, true, false)) {
            break RunEnd::Failed(e);
        }
        if isclose(time, next_regular) {
            n_steps += 1;
        }
        if a.terminate {
            break RunEnd::Terminated { at_s: time };
        }
        // The integration reached `next` unless it stopped at a state or step event.
        let reached = !(a.state_event || a.step_event);
        let input_event = input_event && reached;
        let time_event = time_event && reached;
        if input_event || time_event || a.state_event || a.step_event {
            if let Err(e) = sample(slave, time, &mut rows) {
                break RunEnd::Failed(e);
            }
            let after = if input_event {
                values_at(time, false, true)
            } else {
                Vec::new()
            };
            match slave.event(&after) {
                Ok(true) => break RunEnd::Terminated { at_s: time },
                Ok(false) => {}
                Err(e) => break RunEnd::Failed(e),
            }
        }
    };
    Ok(run(rows, end))
}
