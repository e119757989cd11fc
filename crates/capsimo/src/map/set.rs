//! The quasi-static model's lookup tables as a bundle: a [`QuasiStaticMap`] is
//! one table (a [`GridMap`]) with its load limits and metadata (which model it
//! simplifies, how it was made); a [`MapSet`] holds the tables of one powertrain.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::grid::GridMap;
use super::limits::ForceLimits;
use crate::model::ModelIdentity;
use crate::{Error, Result};

/// Conventional names shared by the simplifier, the quasi-static models and the
/// optimizer, so that they find each other's axes and outputs. Units are SI.
pub mod names {
    /// f_ICE of the parallel powertrain: (gear, v_w, f_w) → mdot_f (paper eq. 6).
    pub const F_ICE: &str = "f_ice";
    /// f_EM of the parallel powertrain: (gear, v_w, f_w, soc) → dsoc_dt (eq. 6).
    pub const F_EM: &str = "f_em";
    /// The no-traction drain of a hybrid: (gear, v_w, soc) → dsoc_dt, d soc/dt with
    /// the machine idle and F_w = 0 (auxiliaries, the idle machine's losses),
    /// measured with the engine holding the speed; used wherever the machine
    /// gives no force and f_EM has no value.
    pub const F_AUX: &str = "f_aux";
    /// f_EM1 of the combined powertrain: (omega_s, tau_s, soc) → dsoc_dt (eq. 24).
    pub const F_EM1: &str = "f_em1";
    /// f_EM2 of the combined powertrain: (v_w, f_w, soc) → dsoc_dt (eq. 24).
    pub const F_EM2: &str = "f_em2";
    /// f_trn of the combined powertrain: (gear, v_w, f_w) → omega_s, tau_s (eq. 24).
    pub const F_TRN: &str = "f_trn";

    /// Gear axis (discrete), unit `-`.
    pub const GEAR: &str = "gear";
    /// Wheel speed axis, `m/s`.
    pub const SPEED: &str = "v_w";
    /// Wheel force axis, `N`.
    pub const FORCE: &str = "f_w";
    /// State of charge axis, `-` (fraction 0..1).
    pub const SOC: &str = "soc";
    /// Shaft speed axis/output, `rad/s`.
    pub const SHAFT_SPEED: &str = "omega_s";
    /// Shaft torque axis/output, `N*m`.
    pub const SHAFT_TORQUE: &str = "tau_s";
    /// Coolant temperature axis, `K`.
    pub const COOLANT_TEMP: &str = "t_coolant";

    /// Fuel mass flow output, `kg/s`.
    pub const MDOT_F: &str = "mdot_f";
    /// SOC derivative output, `1/s`.
    pub const DSOC_DT: &str = "dsoc_dt";
    /// Coolant temperature derivative output, `K/s`.
    pub const DT_COOLANT_DT: &str = "dt_coolant_dt";
    /// SOC derivative from the auxiliaries, `1/s` (combined f_ICE, eq. 24).
    pub const DSOC_AUX_DT: &str = "dsoc_aux_dt";
}

/// How a map came to be; carried through every format that has room for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// What produced it: `simplify`, `csv:<file>`, `mat:<file>`, … (free text).
    pub source: String,
    /// capsimo version that produced it.
    #[serde(default)]
    pub tool_version: String,
    /// Creation time as the producer chose to write it (e.g. RFC 3339), or empty.
    #[serde(default)]
    pub created: String,
    /// Settings that shaped the map (grid spec, detector parameters, …), as JSON.
    #[serde(default)]
    pub params: serde_json::Value,
    /// Anything a human should know (e.g. "grid refined twice").
    #[serde(default)]
    pub note: String,
}

impl Provenance {
    /// Provenance stamped with this crate's version.
    pub fn new(source: impl Into<String>) -> Self {
        Provenance {
            source: source.into(),
            tool_version: env!("CARGO_PKG_VERSION").to_string(),
            ..Default::default()
        }
    }
}

/// Metadata of one lookup table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapMeta {
    /// Which table this is, e.g. [`names::F_ICE`].
    pub kind: String,
    /// The dynamic model it simplifies (`None` for maps brought in from elsewhere).
    #[serde(default)]
    pub model: Option<ModelIdentity>,
    /// How it was made.
    #[serde(default)]
    pub provenance: Provenance,
}

impl MapMeta {
    /// Metadata for a table of `kind` made from `model` by `source`.
    pub fn new(kind: impl Into<String>, model: Option<ModelIdentity>, source: impl Into<String>) -> Self {
        MapMeta {
            kind: kind.into(),
            model,
            provenance: Provenance::new(source),
        }
    }
}

/// One lookup table of the quasi-static model, with the limits of its load
/// axis (19a–19b) when it has one.
#[derive(Debug, Clone, PartialEq)]
pub struct QuasiStaticMap {
    /// Metadata.
    pub meta: MapMeta,
    /// The table.
    pub map: GridMap,
    /// Limits of the load axis over the leading axes, if known.
    pub limits: Option<ForceLimits>,
}

impl QuasiStaticMap {
    /// A table without limits.
    pub fn new(meta: MapMeta, map: GridMap) -> Self {
        QuasiStaticMap {
            meta,
            map,
            limits: None,
        }
    }

    /// A table with limits computed from its region over axis `load_axis`
    /// (see [`ForceLimits::from_map`]).
    pub fn with_region_limits(meta: MapMeta, map: GridMap, load_axis: usize) -> Result<Self> {
        let limits = ForceLimits::from_map(&map, load_axis, None)?;
        Ok(QuasiStaticMap {
            meta,
            map,
            limits: Some(limits),
        })
    }

    /// Checks that the limits (if any) are over the leading axes of the map.
    pub fn validate(&self) -> Result<()> {
        if let Some(l) = &self.limits {
            let axes = self.map.axes();
            let n = l.leading().ndim();
            let trailing_ok = match l.trailing() {
                Some(t) => n < axes.len() && t.axes() == &axes[n + 1..],
                None => true,
            };
            let ok = n < axes.len()
                && l.leading().axes() == &axes[..n]
                && axes[n].name() == l.load_name()
                && axes[n].unit() == l.load_unit()
                && trailing_ok;
            if !ok {
                return Err(Error::config(
                    "map",
                    format!("{}.limits", self.meta.kind),
                    format!(
                        "limits over {:?} of '{}' (then {:?}) do not match the axes of the map ({:?})",
                        l.leading().axes().iter().map(|a| a.name()).collect::<Vec<_>>(),
                        l.load_name(),
                        l.trailing()
                            .map(|t| t.axes().iter().map(|a| a.name()).collect::<Vec<_>>())
                            .unwrap_or_default(),
                        axes.iter().map(|a| a.name()).collect::<Vec<_>>()
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The lookup tables of one powertrain, keyed by kind (`f_ice`, `f_em`, …).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MapSet {
    /// Tables by kind; the key equals `meta.kind` of its table.
    pub maps: BTreeMap<String, QuasiStaticMap>,
}

impl MapSet {
    /// An empty set.
    pub fn new() -> Self {
        MapSet::default()
    }

    /// Adds (or replaces) a table under its `meta.kind`.
    pub fn insert(&mut self, map: QuasiStaticMap) {
        self.maps.insert(map.meta.kind.clone(), map);
    }

    /// The table of `kind`, if present.
    pub fn get(&self, kind: &str) -> Option<&QuasiStaticMap> {
        self.maps.get(kind)
    }

    /// The table of `kind`, or an error naming it.
    pub fn require(&self, kind: &str) -> Result<&QuasiStaticMap> {
        self.maps.get(kind).ok_or_else(|| {
            Error::config(
                "maps",
                kind,
                format!(
                    "no '{kind}' map (have: {})",
                    self.maps.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    }
}
