//! Signal descriptions of a model: name, causality, unit.

use serde::{Deserialize, Serialize};

/// How a signal may be used across the boundary (FMI's causality).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Causality {
    /// Set by the tool.
    Input,
    /// Read by the tool.
    Output,
    /// A tunable parameter: settable, normally before a run.
    Parameter,
    /// Internal but visible: readable, not settable.
    Local,
}

impl Causality {
    /// Whether the tool may write the signal.
    pub fn settable(self) -> bool {
        matches!(self, Causality::Input | Causality::Parameter)
    }
}

impl std::fmt::Display for Causality {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = match self {
            Causality::Input => "an input",
            Causality::Output => "an output",
            Causality::Parameter => "a parameter",
            Causality::Local => "a local variable",
        };
        f.write_str(s)
    }
}

/// One signal of a model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SignalInfo {
    /// The model's own name for the signal.
    pub name: String,
    pub causality: Causality,
    /// SI unit as text (`m/s`, `N`, `kg/s`, `1`, `1/s`, ...); empty when unknown.
    pub unit: String,
    /// Human description.
    pub description: String,
    /// Start value of an input or parameter, if known.
    pub start: Option<f64>,
}

impl SignalInfo {
    pub fn new(name: &str, causality: Causality, unit: &str, description: &str) -> Self {
        SignalInfo {
            name: name.to_string(),
            causality,
            unit: unit.to_string(),
            description: description.to_string(),
            start: None,
        }
    }

    pub fn with_start(mut self, start: f64) -> Self {
        self.start = Some(start);
        self
    }
}
