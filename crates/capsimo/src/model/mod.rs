//! The black-box boundary: a dynamic vehicle model seen as a co-simulation unit
//! (named real signals with causality, a clock, `step(dt)`, optional state
//! save/restore), the roles of the paper's Sections 3.1 and 4.1, the interface
//! spec that binds roles to a model's own signal names, and the requirement check.

mod bound;
mod requirements;
mod role;
mod signal;
mod spec;

pub use bound::BoundModel;
pub use requirements::{
    check_requirements, check_soc_window, Powertrain, Requirement, RequirementReport, RequirementStatus,
};
pub use role::Role;
pub use signal::{Causality, SignalInfo};
pub use spec::{Binding, InterfaceSpec};

use std::any::Any;

/// Identity of a model: what it is, and a fingerprint of everything that
/// changes its behaviour (parameters, data files, the binary). Map caches are
/// keyed by it, so two models with equal identity must behave identically.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ModelIdentity {
    /// Short name, e.g. `builtin:parallel` or the FMU's model name.
    pub name: String,
    /// Fingerprint of parameters, data and code version (any stable string, e.g. a hex hash).
    pub fingerprint: String,
}

/// An opaque snapshot of a model's full state, made by
/// [`DynamicModel::save_state`] and only meaningful to the model (of the same
/// identity) that made it.
pub struct SavedState(pub Box<dyn Any + Send>);

impl std::fmt::Debug for SavedState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SavedState(..)")
    }
}

/// The error a model implementation reports across the boundary. The caller
/// adds the model's name and the call that failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ModelError(pub String);

impl ModelError {
    pub fn new(message: impl Into<String>) -> Self {
        ModelError(message.into())
    }
}

/// Result of a call across the black-box boundary.
pub type ModelResult<T> = std::result::Result<T, ModelError>;

/// A dynamic vehicle model, possibly a black box (paper eq. 1): the tool sees
/// only named real-valued signals, sets inputs, advances time and reads outputs.
///
/// Signals are addressed by their index in [`DynamicModel::signals`] (like an
/// FMI value reference), so a hot loop looks names up once and then calls
/// `set`/`get` with integers. Booleans and integers travel as reals
/// (0.0 / 1.0, 1.0, 2.0, ...).
///
/// Contract:
/// * after `reset` the model is at `time() == 0` in its initial state, with
///   every input at its start value;
/// * `step(dt)` advances the model from `time()` to `time() + dt` with the
///   inputs held constant (zero-order hold), whatever internal solver it uses;
/// * `get` of an output after `step` returns its value at the new time;
/// * if `can_save_state()` is true, `restore_state(save_state())` returns the
///   model to exactly the saved state, time included.
pub trait DynamicModel: Send {
    /// What this model is; used for caching and reports.
    fn identity(&self) -> ModelIdentity;
    /// All signals the model exposes, indexed by position.
    fn signals(&self) -> &[SignalInfo];
    /// Return to the initial state at time 0, inputs at their start values.
    fn reset(&mut self) -> ModelResult<()>;
    /// Set an input (or tunable parameter) signal, by index.
    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()>;
    /// Read any signal, by index, at the current time.
    fn get(&self, signal: usize) -> ModelResult<f64>;
    /// Advance time by `dt_s` seconds with inputs held.
    fn step(&mut self, dt_s: f64) -> ModelResult<()>;
    /// Current model time in seconds.
    fn time(&self) -> f64;
    /// `Some(t)` once the model has ended the simulation itself at time `t`
    /// (an FMU's fmi2Terminated): `step` then fails until the next `reset`.
    /// A caller that sees a failed `step` asks this to tell an end the model
    /// chose from a failure.
    fn terminated(&self) -> Option<f64> {
        None
    }
    /// Whether `save_state` / `restore_state` are available.
    fn can_save_state(&self) -> bool {
        false
    }
    /// Snapshot the full model state (FMI's get-FMU-state).
    fn save_state(&mut self) -> ModelResult<SavedState> {
        Err(ModelError::new("this model cannot save its state"))
    }
    /// Return to a snapshot made by `save_state` of this model.
    fn restore_state(&mut self, _state: &SavedState) -> ModelResult<()> {
        Err(ModelError::new("this model cannot restore a state"))
    }
    /// The interface spec the model suggests for itself (built-in models bind
    /// every role they have; an FMU has none unless a signal map is given).
    fn default_spec(&self) -> Option<InterfaceSpec> {
        None
    }
    /// Look a signal up by name.
    fn signal_index(&self, name: &str) -> Option<usize> {
        self.signals().iter().position(|s| s.name == name)
    }
    /// A model that runs in another process (an FMU in a worker) may run
    /// loops of the method there, next to itself (map generation's settle
    /// loop, `simplify::chain::Settler`): one message per grid point instead
    /// of one per step. None for a model in this process.
    fn remote(&mut self) -> Option<&mut dyn RemoteLoop> {
        None
    }
}

/// A loop of the method run in the process that holds the model (see
/// [`DynamicModel::remote`]). Requests and replies are one line of JSON each,
/// in the format of the loop named by `kind` (`settle-setup`, `settle`).
pub trait RemoteLoop {
    /// Send `request` to the loop `kind` and return its reply.
    fn call(&mut self, kind: &str, request: &str) -> ModelResult<String>;
}

/// Makes fresh, independent instances of one model, so that map generation can
/// run one instance per worker thread.
pub trait ModelFactory: Send + Sync {
    /// Identity shared by every instance this factory makes.
    fn identity(&self) -> ModelIdentity;
    /// A new instance, already reset.
    fn create(&self) -> ModelResult<Box<dyn DynamicModel>>;
    /// The interface spec to use with these instances.
    fn spec(&self) -> InterfaceSpec;
    /// How many instances may exist at once (an FMU may allow only one).
    fn max_instances(&self) -> usize {
        usize::MAX
    }
}
