//! The typed results of a study: every configuration's fuel figures, each
//! with its final soc and charge-corrected value, the DP's size and speed,
//! the named comparisons (`extra`) and the reader's notes, as results.json
//! holds them; and the trajectories table (trajectories.csv). The writers of
//! these two data files live here too ([`write_data`]); the figures and the
//! HTML page are drawn by capsimo-report from the same values.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// One fuel figure of a configuration, with everything it needs to be read:
/// a hybrid's fuel is meaningless without its final soc, so each carries it,
/// the charge-corrected fuel (net battery energy zero) or why there is none,
/// and how far soc left the window on the way.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FuelFigure {
    /// What the figure is (`optimum`, `optimum replayed in the dynamic model`, …).
    pub what: String,
    /// `quasi-static` or `dynamic`.
    pub model: String,
    pub fuel_l_per_100km: f64,
    pub fuel_kg: f64,
    /// Final soc (None for a conventional car).
    pub soc_final: Option<f64>,
    /// Fuel corrected to net battery energy zero [l/100 km] (see `charge_correction`).
    pub charge_corrected_l_per_100km: Option<f64>,
    /// Net battery energy of the run, soc_final − soc_initial in kWh (> 0 charged) [kWh].
    pub net_battery_kwh: Option<f64>,
    /// Electricity taken from the battery per distance [kWh/100 km] (charge-depleting studies).
    pub electricity_kwh_per_100km: Option<f64>,
    /// Lowest and highest soc on the way.
    pub soc_min: Option<f64>,
    pub soc_max: Option<f64>,
    /// Whether soc left [soc_min, soc_max] of the study.
    pub leaves_soc_window: Option<bool>,
    /// Why a figure above is missing, or what the reader must know.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

/// One configuration's numbers in results.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigurationResult {
    pub name: String,
    /// `conventional`, `parallel`, ...
    pub powertrain: String,
    /// Quasi-static fuel: the DP optimum for a hybrid, f_ICE replayed on the
    /// car's own trace for a conventional car [l/100 km].
    pub fuel_l_per_100km: f64,
    pub fuel_kg: f64,
    /// Final soc of the optimum (null for a conventional car).
    pub soc_final: Option<f64>,
    /// Fuel the dynamic model burns when the optimal split is commanded into
    /// it (for a conventional car: the dynamic run itself) [l/100 km].
    pub fuel_l_per_100km_replayed: Option<f64>,
    pub fuel_kg_replayed: Option<f64>,
    pub soc_final_replayed: Option<f64>,
    /// Fuel of the dynamic model with its own (rule-based) controller [l/100 km].
    pub fuel_l_per_100km_own_controller: Option<f64>,
    pub soc_final_own_controller: Option<f64>,
    /// Distance of the car's trace [km].
    pub distance_km: f64,
    /// Improvement over the baseline [%] (null for the baseline).
    pub improvement_percent: Option<f64>,
    /// The optimum corrected to net battery energy zero [l/100 km] (null when not
    /// corrected; the figure's notes say why).
    #[serde(default)]
    pub fuel_l_per_100km_charge_corrected: Option<f64>,
    /// Improvement of the charge-corrected optimum over the baseline [%].
    #[serde(default)]
    pub improvement_charge_corrected_percent: Option<f64>,
    /// Every fuel figure of the configuration, each with its final soc and charge-corrected value.
    #[serde(default)]
    pub figures: Vec<FuelFigure>,
}

/// DP size and speed in results.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DpStats {
    pub soc_points: usize,
    pub control_points: usize,
    pub stages: usize,
    pub dt_s: f64,
    pub final_state: String,
    /// End-to-end wall time of the optimisation (problem build, backward, forward) [s].
    pub wall_s: f64,
    pub evaluations_per_s: f64,
}

/// The whole results.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    pub study: String,
    pub cycle: String,
    pub baseline: String,
    pub configurations: Vec<ConfigurationResult>,
    /// Improvement of the (first) hybrid over the baseline [%].
    pub improvement_percent: Option<f64>,
    pub dp: Option<DpStats>,
    /// Further named results (validation fits, comparisons, convergence), free-form JSON.
    #[serde(default)]
    pub extra: serde_json::Map<String, serde_json::Value>,
    /// Modelling notes a reader needs to interpret the numbers.
    #[serde(default)]
    pub notes: Vec<String>,
}

impl Results {
    /// Checks that every number that must be finite is.
    pub fn check(&self) -> Result<()> {
        let chk = |field: String, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(Error::NonFiniteResult { field, value: v })
            }
        };
        for (i, c) in self.configurations.iter().enumerate() {
            let f = |x: &str| format!("configurations[{i}].{x}");
            chk(f("fuel_l_per_100km"), c.fuel_l_per_100km)?;
            chk(f("fuel_kg"), c.fuel_kg)?;
            chk(f("distance_km"), c.distance_km)?;
            for (n, v) in [
                ("soc_final", c.soc_final),
                ("fuel_l_per_100km_replayed", c.fuel_l_per_100km_replayed),
                ("fuel_kg_replayed", c.fuel_kg_replayed),
                ("soc_final_replayed", c.soc_final_replayed),
                ("fuel_l_per_100km_own_controller", c.fuel_l_per_100km_own_controller),
                ("soc_final_own_controller", c.soc_final_own_controller),
                ("improvement_percent", c.improvement_percent),
                ("fuel_l_per_100km_charge_corrected", c.fuel_l_per_100km_charge_corrected),
                (
                    "improvement_charge_corrected_percent",
                    c.improvement_charge_corrected_percent,
                ),
            ] {
                if let Some(v) = v {
                    chk(f(n), v)?;
                }
            }
            for (j, g) in c.figures.iter().enumerate() {
                let f = |x: &str| format!("configurations[{i}].figures[{j}].{x}");
                chk(f("fuel_l_per_100km"), g.fuel_l_per_100km)?;
                chk(f("fuel_kg"), g.fuel_kg)?;
                for (n, v) in [
                    ("soc_final", g.soc_final),
                    ("charge_corrected_l_per_100km", g.charge_corrected_l_per_100km),
                    ("net_battery_kwh", g.net_battery_kwh),
                    ("electricity_kwh_per_100km", g.electricity_kwh_per_100km),
                    ("soc_min", g.soc_min),
                    ("soc_max", g.soc_max),
                ] {
                    if let Some(v) = v {
                        chk(f(n), v)?;
                    }
                }
            }
        }
        if let Some(v) = self.improvement_percent {
            chk("improvement_percent".into(), v)?;
        }
        if let Some(d) = &self.dp {
            chk("dp.wall_s".into(), d.wall_s)?;
            chk("dp.evaluations_per_s".into(), d.evaluations_per_s)?;
        }
        Ok(())
    }
}

/// A numeric table with named columns (equal lengths), written as CSV with
/// empty cells for non-finite values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    pub columns: Vec<(String, Vec<f64>)>,
}

impl Table {
    /// Adds a column.
    pub fn push(&mut self, name: &str, values: Vec<f64>) {
        self.columns.push((name.to_string(), values));
    }

    /// CSV text; shorter columns are padded with empty cells.
    pub fn to_csv(&self) -> String {
        use std::fmt::Write;
        let n = self.columns.iter().map(|c| c.1.len()).max().unwrap_or(0);
        let mut s = self.columns.iter().map(|c| c.0.clone()).collect::<Vec<_>>().join(",");
        s.push('\n');
        for i in 0..n {
            for (j, (_, v)) in self.columns.iter().enumerate() {
                if j > 0 {
                    s.push(',');
                }
                if let Some(x) = v.get(i).filter(|x| x.is_finite()) {
                    let _ = write!(s, "{x}");
                }
            }
            s.push('\n');
        }
        s
    }
}

/// Writes results.json (pretty JSON) and trajectories.csv into `dir`
/// (created), each atomically; refuses results holding a non-finite number
/// ([`Results::check`]). Returns the two paths.
pub fn write_data(dir: &Path, results: &Results, trajectories: &Table) -> Result<Vec<PathBuf>> {
    results.check()?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let json = serde_json::to_string_pretty(results).map_err(|e| Error::Serialize {
        what: "results.json".into(),
        message: e.to_string(),
    })?;
    let rp = dir.join("results.json");
    crate::io::write_atomic(&rp, json.as_bytes())?;
    let tp = dir.join("trajectories.csv");
    crate::io::write_atomic(&tp, trajectories.to_csv().as_bytes())?;
    Ok(vec![rp, tp])
}
