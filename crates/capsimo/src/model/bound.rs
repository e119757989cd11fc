//! A model with its interface spec resolved: role-based, unit-converted access
//! for the tool's algorithms, with every value checked for finiteness.

use super::{Binding, DynamicModel, InterfaceSpec, ModelError, RemoteLoop, Role, SavedState};
use crate::{Error, Result};

#[derive(Debug, Clone, Copy)]
struct Resolved {
    index: usize,
    scale: f64,
    offset: f64,
}

/// A [`DynamicModel`] plus resolved role bindings. All values in and out are SI.
pub struct BoundModel {
    model: Box<dyn DynamicModel>,
    name: String,
    roles: [Option<Resolved>; Role::ALL.len()],
    spec: InterfaceSpec,
}

impl BoundModel {
    /// Resolve `spec` against the model's signals. Fails on the first unknown
    /// signal or causality mismatch (use [`InterfaceSpec::validate`] to list all).
    pub fn new(model: Box<dyn DynamicModel>, spec: &InterfaceSpec) -> Result<Self> {
        let name = model.identity().name;
        if let Some(e) = spec.validate(&name, model.signals()).into_iter().next() {
            return Err(e);
        }
        let mut roles = [None; Role::ALL.len()];
        for (role, Binding { signal, scale, offset }) in &spec.roles {
            let index = model.signal_index(signal).ok_or_else(|| Error::UnknownSignal {
                model: name.clone(),
                signal: signal.clone(),
            })?;
            roles[role.index()] = Some(Resolved {
                index,
                scale: *scale,
                offset: *offset,
            });
        }
        Ok(BoundModel {
            model,
            name,
            roles,
            spec: spec.clone(),
        })
    }

    /// The spec the model is bound with.
    pub fn spec(&self) -> &InterfaceSpec {
        &self.spec
    }

    /// The model's loop in its own process, if it runs in another one (see [`DynamicModel::remote`]).
    pub fn remote(&mut self) -> Option<&mut dyn RemoteLoop> {
        self.model.remote()
    }

    /// The model's name (from its identity).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether `role` is bound.
    pub fn has(&self, role: Role) -> bool {
        self.roles[role.index()].is_some()
    }

    /// Fail with a clear error unless every role in `needed` is bound; `what`
    /// says what they are needed for (e.g. "the f_EM map").
    pub fn require(&self, needed: &[Role], what: &str) -> Result<()> {
        for r in needed {
            if !self.has(*r) {
                return Err(Error::MissingRole {
                    model: self.name.clone(),
                    role: r.key().to_string(),
                    what: format!("{} — needed for {what}", r.describe()),
                });
            }
        }
        Ok(())
    }

    fn resolved(&self, role: Role) -> Result<Resolved> {
        self.roles[role.index()].ok_or_else(|| Error::MissingRole {
            model: self.name.clone(),
            role: role.key().to_string(),
            what: role.describe().to_string(),
        })
    }

    fn wrap(&self, call: &str, e: ModelError) -> Error {
        Error::Model {
            model: self.name.clone(),
            message: format!("{call}: {}", e.0),
        }
    }

    /// Set a role's signal to an SI value.
    #[inline]
    pub fn set(&mut self, role: Role, si: f64) -> Result<()> {
        let r = self.resolved(role)?;
        let v = (si - r.offset) / r.scale;
        self.model.set(r.index, v).map_err(|e| Error::Model {
            model: self.name.clone(),
            message: format!("set {} = {si}: {}", role.key(), e.0),
        })
    }

    /// Set a role's signal if the role is bound; a no-op otherwise.
    #[inline]
    pub fn set_if_bound(&mut self, role: Role, si: f64) -> Result<()> {
        if self.has(role) {
            self.set(role, si)
        } else {
            Ok(())
        }
    }

    /// Read a role's signal in SI; a non-finite value is an error naming the signal and time.
    #[inline]
    pub fn get(&self, role: Role) -> Result<f64> {
        let r = self.resolved(role)?;
        let v = self
            .model
            .get(r.index)
            .map_err(|e| self.wrap(&format!("get {}", role.key()), e))?;
        let si = v * r.scale + r.offset;
        if si.is_finite() {
            Ok(si)
        } else {
            Err(Error::NonFinite {
                model: self.name.clone(),
                signal: self.model.signals()[r.index].name.clone(),
                value: si,
                time_s: self.model.time(),
            })
        }
    }

    /// Advance by `dt_s`.
    #[inline]
    pub fn step(&mut self, dt_s: f64) -> Result<()> {
        let t = self.model.time();
        self.model
            .step(dt_s)
            .map_err(|e| self.wrap(&format!("step at t = {t} s"), e))
    }

    pub fn time(&self) -> f64 {
        self.model.time()
    }

    /// Where the model ended the simulation itself, if it did (see [`DynamicModel::terminated`]).
    pub fn terminated(&self) -> Option<f64> {
        self.model.terminated()
    }

    pub fn reset(&mut self) -> Result<()> {
        self.model.reset().map_err(|e| self.wrap("reset", e))
    }

    pub fn can_save_state(&self) -> bool {
        self.model.can_save_state()
    }

    pub fn save_state(&mut self) -> Result<SavedState> {
        self.model.save_state().map_err(|e| self.wrap("save_state", e))
    }

    pub fn restore_state(&mut self, s: &SavedState) -> Result<()> {
        self.model.restore_state(s).map_err(|e| self.wrap("restore_state", e))
    }

    /// The underlying model, for reading signals that have no role (trace output).
    pub fn model(&self) -> &dyn DynamicModel {
        self.model.as_ref()
    }

    pub fn model_mut(&mut self) -> &mut dyn DynamicModel {
        self.model.as_mut()
    }
}
