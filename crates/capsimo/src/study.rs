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
    /// Folder the study file was read from (not part of the file).
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// Name of the file it was read from, for error messages.
    #[serde(skip)]
    pub origin: String,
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
    /// soc(t_f) = soc_f exactly (boundary-line method).
    Exact,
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
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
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
        if let Some(e) = o.battery_energy_kwh {
            if !(e.is_finite() && e > 0.0) {
                return Err(self.err(
                    "optimize.battery_energy_kwh",
                    format!("must be a positive finite number (got {e})"),
                ));
            }
        }
        Ok(())
    }

    /// The effective configuration (defaults filled in) as TOML, to be written next to results.
    pub fn effective_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| Error::Other(format!("cannot serialize the study: {e}")))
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
            if key.is_empty() || key.contains('\n') {
                format!("line {line}")
            } else {
                format!("{key} (line {line})")
            }
        }
        None => "(file)".to_string(),
    };
    (field, msg)
}

#[cfg(test)]
mod tests {
    use super::*;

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
            (
                "[simplify]\ncoverage_lim_percent = 120.0\n",
                "simplify.coverage_lim_percent",
            ),
            ("[optimize]\nbattery_energy_kwh = -2.0\n", "optimize.battery_energy_kwh"),
        ] {
            let e = with(extra).unwrap_err().to_string();
            assert!(e.contains("t.toml") && e.contains(field), "{extra:?} -> {e}");
        }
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
}
