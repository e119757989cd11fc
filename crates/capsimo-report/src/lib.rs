//! Reports of a capsimo study: the figures (SVG and PNG, drawn by one layout
//! code), the offline HTML report with the SVGs inlined, results.json and
//! trajectories.csv. Nothing here fetches or links anything outside the
//! output folder, and no output holds NaN (missing values are JSON null or
//! empty CSV cells).
#![forbid(unsafe_code)]

pub mod figures;
pub mod html;
pub mod plot;
pub mod png;
pub mod svg;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use html::{Section, TextTable};
pub use plot::{Bars, Figure, Heat, Rgb, Series, Style};

/// Errors of the report writers.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// A file or folder could not be written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A value that must be finite is not (the field is named).
    #[error("result field '{field}' is not finite ({value})")]
    NonFinite { field: String, value: f64 },
    /// A figure or table is malformed.
    #[error("{0}")]
    Invalid(String),
}

/// Result alias of the report crate.
pub type Result<T, E = ReportError> = std::result::Result<T, E>;

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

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
                Err(ReportError::NonFinite { field, value: v })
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

/// Writes bytes to `dir/name`, creating `dir`.
pub fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let p = dir.join(name);
    std::fs::write(&p, bytes).map_err(io(&p))?;
    Ok(p)
}

/// Everything a report consists of.
pub struct Report<'a> {
    pub title: String,
    pub subtitle: String,
    pub results: &'a Results,
    pub sections: Vec<Section>,
    pub figures: Vec<Figure>,
    pub trajectories: &'a Table,
}

/// Writes results.json, trajectories.csv, plots/<id>.svg and .png and
/// report.html into `dir`; returns the paths written.
pub fn write_report(dir: &Path, r: &Report<'_>) -> Result<Vec<PathBuf>> {
    r.results.check()?;
    for f in &r.figures {
        if f.id.is_empty() || !f.id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return Err(ReportError::Invalid(format!(
                "figure id '{}' must be letters, digits, - or _",
                f.id
            )));
        }
    }
    let mut out = Vec::new();
    let json = serde_json::to_string_pretty(r.results)
        .map_err(|e| ReportError::Invalid(format!("cannot serialise results: {e}")))?;
    out.push(write_file(dir, "results.json", json.as_bytes())?);
    out.push(write_file(dir, "trajectories.csv", r.trajectories.to_csv().as_bytes())?);
    let plots = dir.join("plots");
    let mut svgs = Vec::new();
    for f in &r.figures {
        let s = svg::to_svg(f);
        out.push(write_file(&plots, &format!("{}.svg", f.id), s.as_bytes())?);
        out.push(write_file(&plots, &format!("{}.png", f.id), &png::to_png(f))?);
        svgs.push(s);
    }
    let page = html::page(&r.title, &r.subtitle, &r.sections, &r.figures, &svgs);
    out.push(write_file(dir, "report.html", page.as_bytes())?);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn results() -> Results {
        Results {
            study: "s".into(),
            cycle: "nedc".into(),
            baseline: "conventional".into(),
            configurations: vec![ConfigurationResult {
                name: "conventional".into(),
                powertrain: "conventional".into(),
                fuel_l_per_100km: 7.0,
                fuel_kg: 0.58,
                soc_final: None,
                fuel_l_per_100km_replayed: Some(7.4),
                fuel_kg_replayed: Some(0.6),
                soc_final_replayed: None,
                fuel_l_per_100km_own_controller: None,
                soc_final_own_controller: None,
                distance_km: 11.0,
                improvement_percent: None,
                fuel_l_per_100km_charge_corrected: None,
                improvement_charge_corrected_percent: None,
                figures: vec![],
            }],
            improvement_percent: None,
            dp: None,
            extra: Default::default(),
            notes: vec![],
        }
    }

    #[test]
    fn writes_all_files_without_nan() {
        let dir = tempfile::tempdir().unwrap();
        let mut t = Table::default();
        t.push("time_s", vec![0.0, 1.0]);
        t.push("soc", vec![0.5, f64::NAN]);
        let mut f = Figure::new("soc", "soc", "t [s]", "soc [-]");
        f.series
            .push(Series::new("soc", vec![0.0, 1.0], vec![0.5, 0.6], Style::Line));
        let res = results();
        let rep = Report {
            title: "T".into(),
            subtitle: "S".into(),
            results: &res,
            sections: vec![],
            figures: vec![f],
            trajectories: &t,
        };
        let files = write_report(dir.path(), &rep).unwrap();
        assert_eq!(files.len(), 5);
        let csv = std::fs::read_to_string(dir.path().join("trajectories.csv")).unwrap();
        assert_eq!(csv, "time_s,soc\n0,0.5\n1,\n");
        let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
        assert!(html.contains("<svg") && !html.contains("NaN"));
        let json = std::fs::read_to_string(dir.path().join("results.json")).unwrap();
        assert!(!json.contains("NaN"));
    }

    #[test]
    fn non_finite_result_is_refused() {
        let mut r = results();
        r.configurations[0].fuel_kg = f64::NAN;
        let e = r.check().unwrap_err().to_string();
        assert!(e.contains("configurations[0].fuel_kg"), "{e}");
    }
}
