//! Interface spec: binds the tool's roles to a model's own signal names, with
//! optional unit scaling (`si = model_value * scale + offset`).

use super::{Causality, Role, SignalInfo};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How one role maps onto a model signal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Binding {
    /// The model's signal name.
    pub signal: String,
    /// SI value = model value × scale + offset.
    #[serde(default = "one")]
    pub scale: f64,
    #[serde(default)]
    pub offset: f64,
}

fn one() -> f64 {
    1.0
}

impl Binding {
    pub fn new(signal: &str) -> Self {
        Binding {
            signal: signal.to_string(),
            scale: 1.0,
            offset: 0.0,
        }
    }
    /// Model value → SI.
    #[inline]
    pub fn to_si(&self, model_value: f64) -> f64 {
        model_value * self.scale + self.offset
    }
    /// SI → model value.
    #[inline]
    pub fn from_si(&self, si: f64) -> f64 {
        (si - self.offset) / self.scale
    }
}

#[derive(Deserialize)]
#[serde(untagged)]
enum BindingRepr {
    Name(String),
    Full(Binding),
}

/// The role → signal map of one model.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct InterfaceSpec {
    pub roles: BTreeMap<Role, Binding>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    roles: BTreeMap<String, BindingRepr>,
}

impl InterfaceSpec {
    /// Bind each role to a signal of the same name as its key (how built-in models name them).
    pub fn identity(roles: &[Role]) -> Self {
        InterfaceSpec {
            roles: roles.iter().map(|r| (*r, Binding::new(r.key()))).collect(),
        }
    }

    pub fn with(mut self, role: Role, binding: Binding) -> Self {
        self.roles.insert(role, binding);
        self
    }

    pub fn get(&self, role: Role) -> Option<&Binding> {
        self.roles.get(&role)
    }

    /// Parse a spec from TOML text:
    /// ```toml
    /// [roles]
    /// speed_ref = "vRef"                                  # same units as SI
    /// wheel_force = { signal = "Fw_kN", scale = 1000.0 }  # model kN → N
    /// ```
    /// `origin` names the file in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let file: SpecFile = toml::from_str(text).map_err(|e| Error::config(origin, "roles", e.to_string()))?;
        Self::from_table(file.roles, origin)
    }

    fn from_table(table: BTreeMap<String, BindingRepr>, origin: &str) -> Result<Self> {
        let mut roles = BTreeMap::new();
        for (key, repr) in table {
            let role = Role::from_key(&key).ok_or_else(|| {
                let known: Vec<&str> = Role::ALL.iter().map(|r| r.key()).collect();
                Error::config(
                    origin,
                    format!("roles.{key}"),
                    format!("unknown role; known roles: {}", known.join(", ")),
                )
            })?;
            let b = match repr {
                BindingRepr::Name(signal) => Binding::new(&signal),
                BindingRepr::Full(b) => b,
            };
            if b.signal.is_empty() {
                return Err(Error::config(
                    origin,
                    format!("roles.{key}.signal"),
                    "empty signal name",
                ));
            }
            if !b.scale.is_finite() || b.scale == 0.0 {
                return Err(Error::config(
                    origin,
                    format!("roles.{key}.scale"),
                    "must be finite and non-zero",
                ));
            }
            if !b.offset.is_finite() {
                return Err(Error::config(origin, format!("roles.{key}.offset"), "must be finite"));
            }
            roles.insert(role, b);
        }
        Ok(InterfaceSpec { roles })
    }

    /// Check every binding against the model's signals: the name must exist
    /// and the causality must suit the role. Returns every problem found.
    pub fn validate(&self, model_name: &str, signals: &[SignalInfo]) -> Vec<Error> {
        let mut problems = Vec::new();
        for (role, b) in &self.roles {
            match signals.iter().find(|s| s.name == b.signal) {
                None => problems.push(Error::UnknownSignal {
                    model: model_name.to_string(),
                    signal: b.signal.clone(),
                }),
                Some(s) if !role.accepts(s.causality) => problems.push(Error::Causality {
                    model: model_name.to_string(),
                    signal: b.signal.clone(),
                    actual: s.causality.to_string(),
                    wanted: if role.is_input() {
                        Causality::Input.to_string()
                    } else {
                        Causality::Output.to_string()
                    },
                }),
                Some(_) => {}
            }
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names_and_scaled_bindings() {
        let s = InterfaceSpec::from_toml(
            "[roles]\nspeed_ref = \"vRef\"\nwheel_force = { signal = \"Fw_kN\", scale = 1000.0 }\n",
            "map.toml",
        )
        .unwrap();
        assert_eq!(s.get(Role::SpeedRef).unwrap().signal, "vRef");
        let b = s.get(Role::WheelForce).unwrap();
        assert_eq!(b.to_si(1.5), 1500.0);
        assert_eq!(b.from_si(1500.0), 1.5);
    }

    #[test]
    fn unknown_role_is_named() {
        let e = InterfaceSpec::from_toml("[roles]\nspeedref = \"v\"\n", "map.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("map.toml") && msg.contains("roles.speedref"), "{msg}");
    }

    #[test]
    fn zero_scale_rejected() {
        let e =
            InterfaceSpec::from_toml("[roles]\nspeed_ref = { signal = \"v\", scale = 0.0 }\n", "m.toml").unwrap_err();
        assert!(e.to_string().contains("roles.speed_ref.scale"));
    }

    #[test]
    fn validate_reports_missing_and_causality() {
        let sigs = vec![
            SignalInfo::new("v", Causality::Output, "m/s", ""),
            SignalInfo::new("vr", Causality::Input, "m/s", ""),
        ];
        let spec = InterfaceSpec::default()
            .with(Role::SpeedRef, Binding::new("v")) // output used as input
            .with(Role::WheelSpeed, Binding::new("v"))
            .with(Role::WheelForce, Binding::new("nope"));
        let p = spec.validate("m", &sigs);
        assert_eq!(p.len(), 2);
        let text: Vec<String> = p.iter().map(|e| e.to_string()).collect();
        assert!(text.iter().any(|t| t.contains("no signal named 'nope'")));
        assert!(text.iter().any(|t| t.contains("'v'") && t.contains("an output")));
    }
}
