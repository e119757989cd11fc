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
pub mod study;
pub mod svg;

use std::path::{Path, PathBuf};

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

// The results structure is the library's (the CLI and the Python package
// read the same typed values); re-exported here for the report's callers.
pub use capsimo::pipeline::results::{ConfigurationResult, DpStats, FuelFigure, Results, Table};

/// The report's error for one of the library's writers.
fn from_capsimo(e: capsimo::Error) -> ReportError {
    match e {
        capsimo::Error::Io { file, source } => ReportError::Io { path: file, source },
        capsimo::Error::NonFiniteResult { field, value } => ReportError::NonFinite { field, value },
        other => ReportError::Invalid(other.to_string()),
    }
}

/// Writes bytes to `dir/name`, creating `dir`, atomically (temporary file,
/// flushed, renamed: see [`capsimo::io::write_atomic`]), so that a full disk or
/// a crash never leaves a truncated file.
pub fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let p = dir.join(name);
    capsimo::io::write_atomic(&p, bytes).map_err(from_capsimo)?;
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
    let mut out = capsimo::pipeline::results::write_data(dir, r.results, r.trajectories).map_err(from_capsimo)?;
    out.extend(write_page(dir, r)?);
    Ok(out)
}

/// Writes plots/<id>.svg and .png and report.html into `dir` (the data files
/// are the library's: [`capsimo::pipeline::results::write_data`]); returns the paths written.
pub fn write_page(dir: &Path, r: &Report<'_>) -> Result<Vec<PathBuf>> {
    r.results.check().map_err(from_capsimo)?;
    for f in &r.figures {
        if f.id.is_empty() || !f.id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return Err(ReportError::Invalid(format!(
                "figure id '{}' must be letters, digits, - or _",
                f.id
            )));
        }
    }
    let mut out = Vec::new();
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
