//! The study file: which configurations (models) to compare, on which cycle,
//! with which simplification grid, detector, validation and optimizer
//! settings. Defaults are the paper's; every value is validated with the field
//! named. Relative paths are resolved against the study file's folder.

use crate::model::Powertrain;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A whole study (`study.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Study {
    pub study: StudyInfo,
    /// The configurations to evaluate and compare; at least one.
    pub configurations: Vec<Configuration>,
    #[serde(default)]
    pub simplify: SimplifySettings,
    #[serde(default)]
    pub optimize: OptimizeSettings,
    /// Resource limits the up-front estimate checks the study against.
    #[serde(default)]
    pub limits: LimitSettings,
    /// Folder the study file was read from (not part of the file).
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// Name of the file it was read from, for error messages.
    #[serde(skip)]
    pub origin: String,
}

/// `[limits]`: what a study may use; checked by [`crate::estimate`] before work starts.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitSettings {
    /// Peak memory the study may use [GB = 1e9 bytes]; default: half of the machine's RAM.
    pub memory_gb: Option<f64>,
}

/// `[study]`: name and drive cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyInfo {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// A built-in cycle name (`nedc`, `wltc3b`, ...) or a CSV path.
    pub cycle: String,
    /// Unit of a bare `speed` column in a user cycle CSV (`mps`, `kmh`, `mph`).
    #[serde(default)]
    pub cycle_speed_unit: Option<String>,
    /// Where map caches live (default: `<out>/cache` of each run, or `.capsimo-cache` next to the study).
    #[serde(default)]
    pub cache_dir: Option<PathBuf>,
}

/// `[[configurations]]`: one powertrain to evaluate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Configuration {
    /// Short unique name used in reports (`conventional`, `parallel`).
    pub name: String,
    pub powertrain: Powertrain,
    /// `builtin:conventional`, `builtin:parallel`, or a path to an `.fmu`.
    #[serde(default)]
    pub model: Option<String>,
    /// Vehicle parameter overrides for a built-in model (TOML file path).
    #[serde(default)]
    pub vehicle: Option<PathBuf>,
    /// Signal map (role → variable) for an FMU (TOML file with a `[roles]` table).
    #[serde(default)]
    pub signal_map: Option<PathBuf>,
    /// Maps from elsewhere instead of a model: `f_ice` (and `f_em`) files
    /// (long-format CSV or native JSON).
    #[serde(default)]
    pub maps: Option<MapFiles>,
    /// Trace from elsewhere instead of a model run: CSV `time_s, v_w_mps, F_w_n, gear`.
    #[serde(default)]
    pub trace: Option<PathBuf>,
    /// The configuration the others are compared against (at most one; default: the first).
    #[serde(default)]
    pub baseline: bool,
}

/// Map files given by the user.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapFiles {
    pub f_ice: PathBuf,
    #[serde(default)]
    pub f_em: Option<PathBuf>,
    /// The hybrid's no-traction drain f_aux(gear, v_w, soc) → dsoc_dt (optional;
    /// without it d soc/dt is 0 wherever the machine gives no force and f_EM has
    /// no value, and the report says so).
    #[serde(default)]
    pub f_aux: Option<PathBuf>,
}

/// `[simplify]`: the grid and the simulation settings of map generation
/// (paper Sections 3.3–3.7). Defaults follow the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimplifySettings {
    /// Speed grid: 0 ..= speed_max by speed_step [m/s] (paper: 0–70 by 1).
    pub speed_max_mps: f64,
    pub speed_step_mps: f64,
    /// Force grid: −force_max ..= force_max by force_step [N] (paper: ±20 kN by 50 N).
    pub force_max_n: f64,
    pub force_step_n: f64,
    /// Explicit soc levels for f_EM; empty = `soc_level_count` levels across the battery window.
    pub soc_levels: Vec<f64>,
    pub soc_level_count: usize,
    /// Gears to map; empty = all the model has (found automatically).
    pub gears: Vec<u32>,
    /// Communication step with the model during map generation [s].
    pub comm_step_s: f64,
    /// Cap on simulated time per grid point [s]; a point that has not settled by then is reported.
    pub point_time_cap_s: f64,
    /// Steady-state detector settings (Section 3.5).
    pub steady: SteadySettings,
    /// Validation threshold fit_lim [%] (Section 3.7, default 80).
    pub fit_lim_percent: f64,
    /// Refinement also runs while a validated map replays less than this share
    /// of the cycle [%] (default 95).
    pub coverage_lim_percent: f64,
    /// Maximum number of grid-halving refinement rounds (Section 3.6.2).
    pub max_refinements: usize,
    /// Worker threads (0 = all cores). Results do not depend on it.
    pub threads: usize,
}

impl Default for SimplifySettings {
    fn default() -> Self {
        SimplifySettings {
            speed_max_mps: 70.0,
            speed_step_mps: 1.0,
            force_max_n: 20_000.0,
            force_step_n: 50.0,
            soc_levels: Vec::new(),
            soc_level_count: 5,
            gears: Vec::new(),
            comm_step_s: 0.1,
            point_time_cap_s: 60.0,
            steady: SteadySettings::default(),
            fit_lim_percent: 80.0,
            coverage_lim_percent: 95.0,
            max_refinements: 2,
            threads: 0,
        }
    }
}

/// Detector settings: window N_w, tolerance ε, significances θ_j (eq. 12–16).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SteadySettings {
    pub window: usize,
    pub tolerance: f64,
    /// One θ per observed signal (3 for both f_ICE and f_EM); empty = all 1.
    pub significance: Vec<f64>,
}

impl Default for SteadySettings {
    fn default() -> Self {
        SteadySettings {
            window: 10,
            tolerance: 1e-3,
            significance: Vec::new(),
        }
    }
}

/// How the final soc constraint (19e) is handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FinalState {
    /// c·(soc(t_f) − soc_f)² added to the cost (paper eq. 20).
    Penalty,
    /// soc(t_f) = soc_f: the DP solves for the boundary-line window soc_f ± one soc grid step,
    /// then the forward run's end is moved onto soc_f by re-solving one stage's EM force.
    Exact,
    /// soc(t_f) anywhere in [soc_final_min, soc_final_max] at no cost (DPM's default).
    Window,
}

/// A state of the DP (`[optimize] states`): soc always; the engine on/off and the gear optionally
/// (paper Section 4.3, eq. 26).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DpState {
    Soc,
    Engine,
    Gear,
}

/// How the stored cost-to-go of the multi-state DP is kept (`[optimize] cost_storage`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CostStorageSetting {
    /// Offsets in f64, values in f32 (half the memory; the default).
    #[default]
    F32,
    F64,
}

/// A switching cost of the multi-state DP in the study: kg of fuel, or `"measured"`: what one
/// switch costs in the configuration's dynamic model, measured through the black box
/// ([`crate::optimize::switching`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SwitchCost {
    Kg(f64),
    Measured,
}

impl SwitchCost {
    /// The cost in kg when given as a number.
    pub fn kg(self) -> Option<f64> {
        match self {
            SwitchCost::Kg(x) => Some(x),
            SwitchCost::Measured => None,
        }
    }
}

impl Serialize for SwitchCost {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            SwitchCost::Kg(x) => s.serialize_f64(*x),
            SwitchCost::Measured => s.serialize_str("measured"),
        }
    }
}

impl<'de> Deserialize<'de> for SwitchCost {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = SwitchCost;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a cost in kg of fuel or \"measured\"")
            }
            fn visit_f64<E: serde::de::Error>(self, x: f64) -> std::result::Result<SwitchCost, E> {
                Ok(SwitchCost::Kg(x))
            }
            fn visit_i64<E: serde::de::Error>(self, x: i64) -> std::result::Result<SwitchCost, E> {
                Ok(SwitchCost::Kg(x as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, x: u64) -> std::result::Result<SwitchCost, E> {
                Ok(SwitchCost::Kg(x as f64))
            }
            fn visit_str<E: serde::de::Error>(self, x: &str) -> std::result::Result<SwitchCost, E> {
                if x == "measured" {
                    Ok(SwitchCost::Measured)
                } else {
                    Err(E::custom(format!(
                        "\"{x}\": expected a cost in kg of fuel or \"measured\""
                    )))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// `[optimize]`: the optimal-control problem (19) and the DP grids (Section 3.9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizeSettings {
    /// Criterion: `fuel` (eq. 19).
    pub criterion: String,
    pub soc_initial: f64,
    pub soc_final: f64,
    pub soc_min: f64,
    pub soc_max: f64,
    pub final_state: FinalState,
    /// Penalty coefficient c of eq. 20 [kg per unit soc²].
    pub penalty: f64,
    /// Number of soc grid points (the set X).
    pub soc_points: usize,
    /// Number of control (EM force) grid points (the set U).
    pub control_points: usize,
    /// DP time step (the set T) [s].
    pub dt_s: f64,
    /// Launch rule for f_ICE maps from elsewhere (maps capsimo made always use it):
    /// below the lowest speed line a gear's map defines, the engine runs as on that
    /// line, its clutch slipping at idle. `false`: such points are outside f_ICE
    /// (a conventional car then cannot launch in that gear: its replay stops with
    /// an error naming the step; a hybrid launches on its machine).
    pub launch_clutch_slip: bool,
    /// Battery energy per unit soc [kWh] (capacity × mean open-circuit voltage),
    /// to state battery energy in kWh (net energy of each run, kWh/100 km of a
    /// charge-depleting study). Optional: without it those figures are given in
    /// soc instead, and the report says so.
    pub battery_energy_kwh: Option<f64>,
    /// The final window of `final_state = "window"` [1].
    pub soc_final_min: Option<f64>,
    pub soc_final_max: Option<f64>,
    /// The DP's states: `["soc"]` (the paper's didactic problem, eq. 19; default),
    /// `["soc", "engine"]` or `["soc", "engine", "gear"]` (Section 4.3, eq. 26).
    pub states: Vec<DpState>,
    /// eq. 26's c1 [kg of fuel, or "measured"]: charged on every engine start and every stop
    /// (sets both `engine_start_kg` and `engine_stop_kg`; give either c1 or those two).
    pub c1_kg: Option<SwitchCost>,
    /// Charged on every engine start [kg of fuel, or "measured"] (default 0).
    pub engine_start_kg: Option<SwitchCost>,
    /// Charged on every engine stop [kg of fuel, or "measured"] (default 0).
    pub engine_stop_kg: Option<SwitchCost>,
    /// soc one engine start draws from the battery [1] (default 0).
    pub engine_start_soc: f64,
    /// eq. 26's c2 [kg of fuel, or "measured"]: charged on every gear change, min(|Δγ|, 1)
    /// (default 0).
    pub c2_kg: Option<SwitchCost>,
    /// The gears the DP may choose with `states` including `gear` (0 = neutral); default:
    /// neutral and every gear of f_ICE.
    pub gears: Option<Vec<u32>>,
    /// Storage of the multi-state DP's cost-to-go (`f32`, the default, or `f64`).
    pub cost_storage: CostStorageSetting,
    /// A sweep of eq. 26's c1 [kg of fuel per start and per stop]: the multi-state optimum for
    /// each value (engine starts against fuel, `switching_sweep_<configuration>.csv`); none by default.
    pub c1_sweep_kg: Option<Vec<f64>>,
}

impl OptimizeSettings {
    /// Whether the engine state is a DP state.
    pub fn engine_state(&self) -> bool {
        self.states.contains(&DpState::Engine)
    }
    /// Whether the gear is a DP state.
    pub fn gear_state(&self) -> bool {
        self.states.contains(&DpState::Gear)
    }
    /// (start, stop) costs from `c1_kg` or the separate keys (0 kg where none is given).
    pub fn start_stop_kg(&self) -> (SwitchCost, SwitchCost) {
        match self.c1_kg {
            Some(c) => (c, c),
            None => (
                self.engine_start_kg.unwrap_or(SwitchCost::Kg(0.0)),
                self.engine_stop_kg.unwrap_or(SwitchCost::Kg(0.0)),
            ),
        }
    }
    /// The gear-change cost c2 (0 kg where none is given).
    pub fn shift_kg(&self) -> SwitchCost {
        self.c2_kg.unwrap_or(SwitchCost::Kg(0.0))
    }
    /// Whether every switching cost is physical: measured through the model, or zero (a cost in
    /// kg is a penalty the user chose, not fuel the model burns).
    pub fn switching_costs_physical(&self) -> bool {
        let (a, b) = self.start_stop_kg();
        [a, b, self.shift_kg()]
            .iter()
            .all(|c| *c == SwitchCost::Measured || *c == SwitchCost::Kg(0.0))
    }

    /// Whether any switching cost is to be measured through the model.
    pub fn measures_switch_costs(&self) -> bool {
        let (a, b) = self.start_stop_kg();
        [a, b, self.shift_kg()].contains(&SwitchCost::Measured)
    }
}

impl Default for OptimizeSettings {
    fn default() -> Self {
        // Paper Section 6.1: soc window of 20 % placed symmetrically around 50 %, charge sustaining.
        OptimizeSettings {
            criterion: "fuel".to_string(),
            soc_initial: 0.5,
            soc_final: 0.5,
            soc_min: 0.4,
            soc_max: 0.6,
            final_state: FinalState::Exact,
            penalty: 1000.0,
            soc_points: 401,
            control_points: 201,
            dt_s: 1.0,
            launch_clutch_slip: true,
            battery_energy_kwh: None,
            soc_final_min: None,
            soc_final_max: None,
            states: vec![DpState::Soc],
            c1_kg: None,
            engine_start_kg: None,
            engine_stop_kg: None,
            engine_start_soc: 0.0,
            c2_kg: None,
            gears: None,
            cost_storage: CostStorageSetting::F32,
            c1_sweep_kg: None,
        }
    }
}

/// The built-in default study, equal to `studies/paper-example-1.toml`.
pub const DEFAULT_STUDY_TOML: &str = include_str!("../../../studies/paper-example-1.toml");

impl Study {
    /// Parse and validate study TOML text; `origin` names the file in errors,
    /// `base_dir` resolves relative paths.
    pub fn from_toml(text: &str, origin: &str, base_dir: &Path) -> Result<Study> {
        let mut s: Study = toml::from_str(text).map_err(|e| {
            let (field, msg) = split_toml_error(&e, text);
            Error::config(origin, field, msg)
        })?;
        s.base_dir = base_dir.to_path_buf();
        s.origin = origin.to_string();
        s.validate()?;
        Ok(s)
    }

    /// Read a study file.
    pub fn load(path: &Path) -> Result<Study> {
        let text = crate::io::read_text(path, "study file")?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Study::from_toml(&text, &path.display().to_string(), &base)
    }

    /// The built-in default study (paper Example 1: conventional vs parallel HEV on NEDC).
    pub fn default_study() -> Result<Study> {
        Study::from_toml(DEFAULT_STUDY_TOML, "builtin:paper-example-1", Path::new("."))
    }

    /// Resolve a path from the study against the study's folder.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }

    /// The baseline configuration: the one marked `baseline = true`, else the first.
    pub fn baseline(&self) -> &Configuration {
        self.configurations
            .iter()
            .find(|c| c.baseline)
            .unwrap_or(&self.configurations[0])
    }

    fn err(&self, field: impl Into<String>, msg: impl Into<String>) -> Error {
        Error::config(self.origin.clone(), field, msg)
    }

    /// Check every value; the first problem is returned with its field named.
    pub fn validate(&self) -> Result<()> {
        if self.study.name.trim().is_empty() {
            return Err(self.err("study.name", "must not be empty"));
        }
        if self.study.cycle.trim().is_empty() {
            return Err(self.err("study.cycle", "must name a built-in cycle or a CSV file"));
        }
        if self.configurations.is_empty() {
            return Err(self.err("configurations", "at least one [[configurations]] entry is needed"));
        }
        let mut names = std::collections::HashSet::new();
        let mut baselines = 0;
        for (i, c) in self.configurations.iter().enumerate() {
            let f = |x: &str| format!("configurations[{i}].{x}");
            if c.name.trim().is_empty() {
                return Err(self.err(f("name"), "must not be empty"));
            }
            if !names.insert(c.name.as_str()) {
                return Err(self.err(f("name"), format!("'{}' is used twice", c.name)));
            }
            baselines += usize::from(c.baseline);
            if c.powertrain == Powertrain::Combined {
                return Err(self.err(
                    f("powertrain"),
                    "the combined (parallel-series) powertrain is not implemented in this version: \
                     its maps (f_EM1, f_EM2, f_trn) and its DP do not exist yet; use conventional or parallel",
                ));
            }
            match (&c.model, &c.maps) {
                (None, None) => return Err(self.err(f("model"), "give either `model` or `maps` (with `trace`)")),
                (Some(_), Some(_)) => return Err(self.err(f("maps"), "give either `model` or `maps`, not both")),
                (None, Some(m)) => {
                    if c.trace.is_none() {
                        return Err(self.err(
                            f("trace"),
                            "maps from elsewhere need a trace CSV (time_s, v_w_mps, F_w_n, gear)",
                        ));
                    }
                    if c.powertrain != Powertrain::Conventional && m.f_em.is_none() {
                        return Err(self.err(f("maps.f_em"), "a hybrid powertrain needs an f_EM map"));
                    }
                }
                (Some(m), None) => {
                    if !(m.starts_with("builtin:") || m.ends_with(".fmu")) {
                        return Err(self.err(f("model"), format!("'{m}' is neither `builtin:NAME` nor an .fmu path")));
                    }
                }
            }
        }
        if baselines > 1 {
            return Err(self.err("configurations", "at most one configuration may set baseline = true"));
        }
        let s = &self.simplify;
        positive(self, "simplify.speed_step_mps", s.speed_step_mps)?;
        positive(self, "simplify.speed_max_mps", s.speed_max_mps)?;
        positive(self, "simplify.force_step_n", s.force_step_n)?;
        positive(self, "simplify.force_max_n", s.force_max_n)?;
        positive(self, "simplify.comm_step_s", s.comm_step_s)?;
        positive(self, "simplify.point_time_cap_s", s.point_time_cap_s)?;
        if s.speed_max_mps > crate::plausible::MAX_SPEED_MPS {
            return Err(self.err(
                "simplify.speed_max_mps",
                format!(
                    "{} m/s is faster than sound in air ({} m/s), which no wheeled vehicle reaches",
                    s.speed_max_mps,
                    crate::plausible::MAX_SPEED_MPS
                ),
            ));
        }
        if s.force_max_n > crate::plausible::MAX_WHEEL_FORCE_N {
            return Err(self.err(
                "simplify.force_max_n",
                format!(
                    "{} N is beyond what tyres transmit on any road vehicle (±3 MN: μ = 1 × a 300 t road train × g)",
                    s.force_max_n
                ),
            ));
        }
        if s.speed_step_mps > s.speed_max_mps {
            return Err(self.err(
                "simplify.speed_step_mps",
                "is larger than speed_max_mps: the grid would be empty",
            ));
        }
        if s.force_step_n > s.force_max_n {
            return Err(self.err(
                "simplify.force_step_n",
                "is larger than force_max_n: the grid would be empty",
            ));
        }
        if s.soc_levels.is_empty() && s.soc_level_count < 2 {
            return Err(self.err(
                "simplify.soc_level_count",
                "needs at least 2 levels to interpolate in soc",
            ));
        }
        for (i, w) in s.soc_levels.windows(2).enumerate() {
            if w[1] <= w[0] {
                return Err(self.err(
                    format!("simplify.soc_levels[{}]", i + 1),
                    "soc levels must be strictly increasing",
                ));
            }
        }
        if s.soc_levels.iter().any(|x| !(0.0..=1.0).contains(x)) {
            return Err(self.err("simplify.soc_levels", "every level must lie in [0, 1]"));
        }
        if s.gears.contains(&0) {
            return Err(self.err("simplify.gears", "gears are numbered from 1"));
        }
        if s.steady.window < 2 {
            return Err(self.err("simplify.steady.window", "must be at least 2 samples"));
        }
        if !(s.steady.tolerance > 0.0 && s.steady.tolerance < 1.0) {
            return Err(self.err("simplify.steady.tolerance", "must lie in (0, 1)"));
        }
        if s.steady.significance.iter().any(|t| !(t.is_finite() && *t >= 0.0))
            || (!s.steady.significance.is_empty() && s.steady.significance.iter().all(|t| *t == 0.0))
        {
            return Err(self.err("simplify.steady.significance", "θ must be finite, ≥ 0 and not all zero"));
        }
        if !(s.fit_lim_percent > 0.0 && s.fit_lim_percent <= 100.0) {
            return Err(self.err("simplify.fit_lim_percent", "must lie in (0, 100]"));
        }
        if !(s.coverage_lim_percent >= 0.0 && s.coverage_lim_percent <= 100.0) {
            return Err(self.err("simplify.coverage_lim_percent", "must lie in [0, 100]"));
        }
        let o = &self.optimize;
        if o.criterion != "fuel" {
            return Err(self.err(
                "optimize.criterion",
                format!("unknown criterion '{}'; known: fuel", o.criterion),
            ));
        }
        for (name, v) in [
            ("optimize.soc_initial", o.soc_initial),
            ("optimize.soc_final", o.soc_final),
            ("optimize.soc_min", o.soc_min),
            ("optimize.soc_max", o.soc_max),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(self.err(name, format!("{v} is outside [0, 1]")));
            }
        }
        if o.soc_min >= o.soc_max {
            return Err(self.err(
                "optimize.soc_min",
                format!("the soc window [{}, {}] is empty", o.soc_min, o.soc_max),
            ));
        }
        if !(o.soc_min..=o.soc_max).contains(&o.soc_initial) {
            return Err(self.err("optimize.soc_initial", "lies outside [soc_min, soc_max]"));
        }
        if !(o.soc_min..=o.soc_max).contains(&o.soc_final) {
            return Err(self.err("optimize.soc_final", "lies outside [soc_min, soc_max]"));
        }
        if o.soc_points < 3 {
            return Err(self.err("optimize.soc_points", "needs at least 3 points"));
        }
        if o.control_points < 2 {
            return Err(self.err("optimize.control_points", "needs at least 2 points"));
        }
        positive(self, "optimize.dt_s", o.dt_s)?;
        if !(o.penalty.is_finite() && o.penalty >= 0.0) {
            return Err(self.err("optimize.penalty", "must be finite and ≥ 0"));
        }
        if let Some(gb) = self.limits.memory_gb {
            if !(gb.is_finite() && gb > 0.0) {
                return Err(self.err(
                    "limits.memory_gb",
                    format!("must be a positive number of GB (got {gb})"),
                ));
            }
        }
        if let Some(e) = o.battery_energy_kwh {
            if !(e.is_finite() && e > 0.0) {
                return Err(self.err(
                    "optimize.battery_energy_kwh",
                    format!("must be a positive finite number (got {e})"),
                ));
            }
            if e > crate::plausible::MAX_PACK_ENERGY_KWH {
                return Err(self.err(
                    "optimize.battery_energy_kwh",
                    format!(
                        "{e} kWh is not a vehicle's traction battery (at most {} kWh, ten times the largest \
                         battery-electric trucks'); is it given in Wh?",
                        crate::plausible::MAX_PACK_ENERGY_KWH
                    ),
                ));
            }
        }
        self.validate_final_and_states()
    }

    /// The final window and the multi-state keys of `[optimize]`.
    fn validate_final_and_states(&self) -> Result<()> {
        let o = &self.optimize;
        match (o.final_state, o.soc_final_min, o.soc_final_max) {
            (FinalState::Window, None, _) => {
                return Err(self.err("optimize.soc_final_min", "final_state = \"window\" needs soc_final_min"));
            }
            (FinalState::Window, _, None) => {
                return Err(self.err("optimize.soc_final_max", "final_state = \"window\" needs soc_final_max"));
            }
            (FinalState::Window, Some(lo), Some(hi)) => {
                if !(lo.is_finite() && lo >= o.soc_min && lo <= o.soc_max) {
                    return Err(self.err(
                        "optimize.soc_final_min",
                        format!("{lo} lies outside [soc_min, soc_max] = [{}, {}]", o.soc_min, o.soc_max),
                    ));
                }
                if !(hi.is_finite() && hi >= lo && hi <= o.soc_max) {
                    return Err(self.err(
                        "optimize.soc_final_max",
                        format!("{hi} must lie in [soc_final_min, soc_max] = [{lo}, {}]", o.soc_max),
                    ));
                }
            }
            (_, Some(_), _) => {
                return Err(self.err("optimize.soc_final_min", "is only used with final_state = \"window\""));
            }
            (_, _, Some(_)) => {
                return Err(self.err("optimize.soc_final_max", "is only used with final_state = \"window\""));
            }
            _ => {}
        }
        if o.states.first() != Some(&DpState::Soc) {
            return Err(self.err(
                "optimize.states",
                "must start with \"soc\" (e.g. [\"soc\", \"engine\"])",
            ));
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(d) = o.states.iter().find(|s| !seen.insert(**s)) {
            return Err(self.err("optimize.states", format!("{d:?} is listed twice")));
        }
        if o.gear_state() && !o.engine_state() {
            return Err(self.err(
                "optimize.states",
                "the gear as a state needs the engine state too: [\"soc\", \"engine\", \"gear\"]",
            ));
        }
        for (field, v) in [
            ("optimize.c1_kg", o.c1_kg.and_then(SwitchCost::kg)),
            ("optimize.engine_start_kg", o.engine_start_kg.and_then(SwitchCost::kg)),
            ("optimize.engine_stop_kg", o.engine_stop_kg.and_then(SwitchCost::kg)),
            ("optimize.engine_start_soc", Some(o.engine_start_soc)),
            ("optimize.c2_kg", o.c2_kg.and_then(SwitchCost::kg)),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(self.err(field, format!("must be finite and ≥ 0 (got {v})")));
                }
            }
        }
        if let Some(v) = &o.c1_sweep_kg {
            if let Some(m) = crate::optimize::c1_sweep::sweep_values_problem(v) {
                return Err(self.err("optimize.c1_sweep_kg", m));
            }
        }
        if o.c1_kg.is_some() && (o.engine_start_kg.is_some() || o.engine_stop_kg.is_some()) {
            return Err(self.err(
                "optimize.c1_kg",
                "give either c1_kg (start and stop alike) or engine_start_kg / engine_stop_kg, not both",
            ));
        }
        if o.measures_switch_costs() {
            if let Some((i, c)) = self
                .configurations
                .iter()
                .enumerate()
                .find(|(_, c)| c.model.is_none() && c.powertrain == Powertrain::Parallel)
            {
                return Err(self.err(
                    "optimize.c1_kg",
                    format!(
                        "a switching cost given as \"measured\" is measured through the model, and \
                         configurations[{i}] ('{}') brings maps without a model: give the cost in kg",
                        c.name
                    ),
                ));
            }
        }
        let switching =
            o.c1_kg.is_some() || o.engine_start_kg.is_some() || o.engine_stop_kg.is_some() || o.engine_start_soc != 0.0;
        if switching && !o.engine_state() {
            return Err(self.err(
                "optimize.states",
                "engine start/stop costs need the engine as a state: states = [\"soc\", \"engine\"]",
            ));
        }
        if (o.shift_kg() != SwitchCost::Kg(0.0) || o.gears.is_some()) && !o.gear_state() {
            return Err(self.err(
                "optimize.states",
                "c2_kg and gears need the gear as a state: states = [\"soc\", \"engine\", \"gear\"]",
            ));
        }
        if let Some(g) = &o.gears {
            if g.is_empty() || g.windows(2).any(|w| w[0] >= w[1]) {
                return Err(self.err(
                    "optimize.gears",
                    "must list at least one gear, strictly ascending (0 = neutral)",
                ));
            }
        }
        Ok(())
    }

    /// The effective configuration (defaults filled in) as TOML, to be written next to results.
    pub fn effective_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| Error::Serialize {
            what: "the study".into(),
            message: e.to_string(),
        })
    }
}

fn positive(s: &Study, field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(s.err(field, format!("must be a positive finite number (got {v})")))
    }
}

/// Turn a toml error into (where, message): the line and the key text at the span.
fn split_toml_error(e: &toml::de::Error, text: &str) -> (String, String) {
    let msg = e.message().trim().to_string();
    let field = match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            let key = text.get(span.clone()).unwrap_or("").trim();
            if let Some(path) = field_path_at(text, span.start) {
                format!("{path} (line {line})")
            } else if key.is_empty() || key.contains('\n') {
                format!("line {line}")
            } else {
                format!("{} (line {line})", crate::error::quote(key))
            }
        }
        None => "(file)".to_string(),
    };
    (field, msg)
}

/// The dotted path of the key or value at byte `pos` of `text` (`optimize.states`,
/// `configurations[1].model`), so that an error at a value names its field rather than
/// quoting the value; `None` when `pos` lies in no key or value (or the text does not parse).
fn field_path_at(text: &str, pos: usize) -> Option<String> {
    let doc = toml_edit::ImDocument::parse(text).ok()?;
    path_in_table(doc.as_table(), "", pos)
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn contains(span: Option<std::ops::Range<usize>>, pos: usize) -> bool {
    span.is_some_and(|s| s.contains(&pos))
}

fn path_in_table(table: &toml_edit::Table, path: &str, pos: usize) -> Option<String> {
    for (name, item) in table.iter() {
        let here = join(path, name);
        if table.key(name).is_some_and(|k| contains(k.span(), pos)) {
            return Some(here);
        }
        let found = match item {
            toml_edit::Item::Value(v) => path_in_value(v, &here, pos),
            toml_edit::Item::Table(t) => path_in_table(t, &here, pos),
            toml_edit::Item::ArrayOfTables(a) => a
                .iter()
                .enumerate()
                .find_map(|(i, t)| path_in_table(t, &format!("{here}[{i}]"), pos)),
            toml_edit::Item::None => None,
        };
        if found.is_some() {
            return found;
        }
    }
    None
}

fn path_in_value(v: &toml_edit::Value, path: &str, pos: usize) -> Option<String> {
    if !contains(v.span(), pos) {
        return None;
    }
    match v {
        toml_edit::Value::InlineTable(t) => {
            for (name, inner) in t.iter() {
                let here = join(path, name);
                if t.key(name).is_some_and(|k| contains(k.span(), pos)) {
                    return Some(here);
                }
                if let Some(found) = path_in_value(inner, &here, pos) {
                    return Some(found);
                }
            }
            Some(path.to_string())
        }
        // an element of an array is named by its array: `optimize.states`
        _ => Some(path.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Review finding: an unknown `optimize.states` value named the value (`"motor"`), not the field.
    #[test]
    fn a_bad_value_names_its_field_path() {
        let e = with("[optimize]\nstates = [\"soc\", \"motor\"]\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("optimize.states"), "{e}");
        assert!(e.contains("motor"), "the message still says what was wrong: {e}");
        let e = with("[optimize]\nsoc_points = \"many\"\n").unwrap_err().to_string();
        assert!(e.contains("optimize.soc_points"), "{e}");
        // inside an array of tables, the entry is numbered
        let text = "[study]\nname = \"t\"\ncycle = \"nedc\"\n[[configurations]]\nname = \"a\"\n\
                    powertrain = \"parallel\"\nmodel = \"builtin:parallel\"\n[[configurations]]\nname = \"b\"\n\
                    powertrain = \"hovercraft\"\nmodel = \"builtin:parallel\"\n";
        let e = Study::from_toml(text, "t.toml", Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(e.contains("configurations[1].powertrain"), "{e}");
    }

    #[test]
    fn default_study_parses() {
        let s = Study::default_study().unwrap();
        assert_eq!(s.study.cycle, "nedc");
        assert_eq!(s.configurations.len(), 2);
        assert_eq!(s.baseline().name, "conventional");
        assert_eq!(s.optimize.soc_min, 0.4);
    }

    fn with(extra: &str) -> Result<Study> {
        let text = format!(
            "[study]\nname = \"t\"\ncycle = \"nedc\"\n[[configurations]]\nname = \"a\"\npowertrain = \"parallel\"\nmodel = \"builtin:parallel\"\n{extra}"
        );
        Study::from_toml(&text, "t.toml", Path::new("."))
    }

    #[test]
    fn bad_values_name_the_field() {
        for (extra, field) in [
            ("[optimize]\nsoc_min = 0.7\nsoc_max = 0.6\n", "optimize.soc_min"),
            ("[simplify]\nforce_step_n = -1.0\n", "simplify.force_step_n"),
            ("[simplify]\nspeed_step_mps = 100.0\n", "simplify.speed_step_mps"),
            ("[simplify.steady]\ntolerance = 2.0\n", "simplify.steady.tolerance"),
            ("[optimize]\ncriterion = \"nox\"\n", "optimize.criterion"),
            ("[simplify]\nsoc_levels = [0.6, 0.5]\n", "simplify.soc_levels[1]"),
            ("[simplify]\nspeed_max_mps = 1e6\n", "simplify.speed_max_mps"),
            ("[simplify]\nforce_max_n = 1e9\n", "simplify.force_max_n"),
            ("[limits]\nmemory_gb = -1.0\n", "limits.memory_gb"),
            (
                "[simplify]\ncoverage_lim_percent = 120.0\n",
                "simplify.coverage_lim_percent",
            ),
            ("[optimize]\nbattery_energy_kwh = -2.0\n", "optimize.battery_energy_kwh"),
            (
                "[optimize]\nbattery_energy_kwh = 2.0e6\n",
                "optimize.battery_energy_kwh",
            ),
        ] {
            let e = with(extra).unwrap_err().to_string();
            assert!(e.contains("t.toml") && e.contains(field), "{extra:?} -> {e}");
        }
    }

    /// Documented in the enum but not implemented: refused when the study is
    /// read, not deep inside a run.
    #[test]
    fn the_combined_powertrain_is_refused_at_parse_time() {
        let text = "[study]\nname = \"t\"\ncycle = \"nedc\"\n[[configurations]]\nname = \"c\"\npowertrain = \"combined\"\nmodel = \"builtin:parallel\"\n";
        let e = Study::from_toml(text, "t.toml", Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("t.toml") && e.contains("configurations[0].powertrain") && e.contains("not implemented"),
            "{e}"
        );
    }

    #[test]
    fn unknown_field_is_rejected() {
        let e = with("[optimize]\nsoc_mni = 0.3\n").unwrap_err().to_string();
        assert!(e.contains("soc_mni"), "{e}");
    }

    #[test]
    fn effective_config_round_trips() {
        let s = Study::default_study().unwrap();
        let t = s.effective_toml().unwrap();
        let back = Study::from_toml(&t, "eff.toml", Path::new(".")).unwrap();
        assert_eq!(back.configurations, s.configurations);
        assert_eq!(back.simplify, s.simplify);
        assert_eq!(back.optimize, s.optimize);
    }

    #[test]
    fn multi_state_keys_parse_and_bad_ones_name_the_field() {
        let s = with(
            "[optimize]\nstates = [\"soc\", \"engine\", \"gear\"]\nengine_start_kg = 2e-4\nengine_stop_kg = 1e-4\n\
             c2_kg = 5e-5\ngears = [0, 1, 2]\nfinal_state = \"window\"\nsoc_final_min = 0.48\nsoc_final_max = 0.52\n\
             cost_storage = \"f64\"\n",
        )
        .unwrap();
        assert!(s.optimize.engine_state() && s.optimize.gear_state());
        assert_eq!(s.optimize.start_stop_kg(), (SwitchCost::Kg(2e-4), SwitchCost::Kg(1e-4)));
        assert_eq!(s.optimize.shift_kg(), SwitchCost::Kg(5e-5));
        assert_eq!(s.optimize.final_state, FinalState::Window);
        let c1 = with("[optimize]\nstates = [\"soc\", \"engine\"]\nc1_kg = 3e-4\n").unwrap();
        assert_eq!(
            c1.optimize.start_stop_kg(),
            (SwitchCost::Kg(3e-4), SwitchCost::Kg(3e-4))
        );
        let t = c1.effective_toml().unwrap();
        let back = Study::from_toml(&t, "eff.toml", Path::new(".")).unwrap();
        assert_eq!(back.optimize, c1.optimize);
        // "measured" for any of them, and it survives the effective study
        let m = with(
            "[optimize]\nstates = [\"soc\", \"engine\", \"gear\"]\nengine_start_kg = \"measured\"\n\
             engine_stop_kg = 0\nc2_kg = \"measured\"\n",
        )
        .unwrap();
        assert_eq!(m.optimize.start_stop_kg(), (SwitchCost::Measured, SwitchCost::Kg(0.0)));
        assert!(m.optimize.measures_switch_costs());
        assert!(!c1.optimize.measures_switch_costs());
        let back = Study::from_toml(&m.effective_toml().unwrap(), "eff.toml", Path::new(".")).unwrap();
        assert_eq!(back.optimize, m.optimize);
        assert!(
            m.optimize.switching_costs_physical(),
            "measured and zero costs are physical"
        );
        assert!(
            !c1.optimize.switching_costs_physical(),
            "3e-4 kg is a penalty the user chose"
        );
        // "measured" needs a model: a configuration of maps is refused at parse time, named
        let maps_only = Study::from_toml(
            &format!(
                "{}\n[optimize]\nstates = [\"soc\", \"engine\"]\nc1_kg = \"measured\"\n",
                std::fs::read_to_string(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/../../studies/maps-from-elsewhere/study.toml"
                ))
                .unwrap()
                .split("[optimize]")
                .next()
                .unwrap()
            ),
            "m.toml",
            Path::new(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../studies/maps-from-elsewhere"
            )),
        )
        .unwrap_err()
        .to_string();
        assert!(
            maps_only.contains("m.toml")
                && maps_only.contains("configurations[1]")
                && maps_only.contains("optimize.c1_kg"),
            "{maps_only}"
        );
        for (extra, field) in [
            (
                "[optimize]\nfinal_state = \"window\"\nsoc_final_max = 0.5\n",
                "optimize.soc_final_min",
            ),
            (
                "[optimize]\nfinal_state = \"window\"\nsoc_final_min = 0.5\n",
                "optimize.soc_final_max",
            ),
            (
                "[optimize]\nfinal_state = \"window\"\nsoc_final_min = 0.3\nsoc_final_max = 0.5\n",
                "optimize.soc_final_min",
            ),
            (
                "[optimize]\nfinal_state = \"window\"\nsoc_final_min = 0.52\nsoc_final_max = 0.5\n",
                "optimize.soc_final_max",
            ),
            ("[optimize]\nsoc_final_min = 0.45\n", "optimize.soc_final_min"),
            ("[optimize]\nstates = [\"engine\"]\n", "optimize.states"),
            ("[optimize]\nstates = [\"soc\", \"gear\"]\n", "optimize.states"),
            (
                "[optimize]\nstates = [\"soc\", \"engine\", \"engine\"]\n",
                "optimize.states",
            ),
            ("[optimize]\nc1_kg = 1e-4\n", "optimize.states"),
            ("[optimize]\nc1_sweep_kg = []\n", "optimize.c1_sweep_kg"),
            ("[optimize]\nc1_sweep_kg = [0.0, -1e-4]\n", "optimize.c1_sweep_kg"),
            (
                "[optimize]\nstates = [\"soc\", \"engine\"]\nc2_kg = 1e-4\n",
                "optimize.states",
            ),
            (
                "[optimize]\nstates = [\"soc\", \"engine\"]\nc1_kg = -1.0\n",
                "optimize.c1_kg",
            ),
            (
                "[optimize]\nstates = [\"soc\", \"engine\"]\nc1_kg = 1e-4\nengine_start_kg = 1e-4\n",
                "optimize.c1_kg",
            ),
            (
                "[optimize]\nstates = [\"soc\", \"engine\", \"gear\"]\ngears = [2, 1]\n",
                "optimize.gears",
            ),
            (
                "[optimize]\nstates = [\"soc\", \"engine\"]\nengine_start_kg = \"measure\"\n",
                // toml names the value and its line, not the key
                "expected a cost in kg of fuel or \"measured\"",
            ),
        ] {
            let e = with(extra).unwrap_err().to_string();
            assert!(e.contains(field), "{extra}: {e}");
        }
    }
}
