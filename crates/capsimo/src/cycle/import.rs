//! CSV import of drive cycles with validation: every rejected input becomes an
//! [`Error::Parse`] naming the file, the 1-based line and the column.
//!
//! Hand-written rather than built on the `csv` crate so that blank lines,
//! `#` comments and line numbers are under our control; cycle files hold only
//! plain numbers, so quoting rules are not needed beyond stripping `"`.

use std::path::Path;

use super::{DriveCycle, SpeedUnit};
use crate::error::quote;
use crate::plausible::MAX_SPEED_MPS;
use crate::{Error, Result};

/// Unit of a slope column.
#[derive(Clone, Copy, PartialEq)]
enum SlopeUnit {
    Rad,
    /// Grade: 100 · rise / run.
    Percent,
    Deg,
}

impl SlopeUnit {
    /// Converts to rad, or says why the value is out of range (beyond ±45°).
    fn to_rad(self, x: f64) -> std::result::Result<f64, String> {
        let (rad, limit, unit) = match self {
            SlopeUnit::Rad => (x, super::MAX_SLOPE_RAD, "rad"),
            SlopeUnit::Percent => ((x / 100.0).atan(), 100.0, "%"),
            SlopeUnit::Deg => (x.to_radians(), 45.0, "°"),
        };
        // Compare in the file's own unit so that exactly 45° / 100 % is accepted.
        if x.abs() > limit {
            Err(format!("slope {x} {unit} is beyond ±45° (±{limit} {unit})"))
        } else {
            Ok(rad.clamp(-super::MAX_SLOPE_RAD, super::MAX_SLOPE_RAD))
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Column {
    Time,
    Speed(Option<SpeedUnit>),
    Slope(SlopeUnit),
}

const ACCEPTED: &str = "time_s; speed_mps, speed_kmh, speed_mph (or speed with a unit given); \
                        optional slope_rad, slope_percent, slope_deg";

fn column_kind(name: &str) -> std::result::Result<Column, String> {
    Ok(match name {
        "time_s" => Column::Time,
        "speed_mps" => Column::Speed(Some(SpeedUnit::Mps)),
        "speed_kmh" => Column::Speed(Some(SpeedUnit::Kmh)),
        "speed_mph" => Column::Speed(Some(SpeedUnit::Mph)),
        "speed" => Column::Speed(None),
        "slope_rad" => Column::Slope(SlopeUnit::Rad),
        "slope_percent" => Column::Slope(SlopeUnit::Percent),
        "slope_deg" => Column::Slope(SlopeUnit::Deg),
        "time" | "t" => return Err(format!("column '{name}' has no unit: name it time_s (seconds)")),
        "slope" | "grade" => {
            return Err(format!(
                "column '{name}' has no unit: name it slope_rad, slope_percent or slope_deg"
            ))
        }
        "" => return Err("a column has an empty name".to_string()),
        other => {
            return Err(format!(
                "unknown column '{}' (accepted: {ACCEPTED})",
                crate::error::quote(other)
            ))
        }
    })
}

/// Splits a line on `,`, trimming blanks and surrounding double quotes.
fn cells(line: &str) -> impl Iterator<Item = &str> {
    line.split(',').map(|c| c.trim().trim_matches('"').trim())
}

/// Parses CSV text into a cycle; `file` only names the origin in messages and
/// (by its stem) the cycle. See [`DriveCycle::from_csv_str`] for the format.
pub(super) fn parse(text: &str, file: &Path, units: Option<SpeedUnit>) -> Result<DriveCycle> {
    let err = |line: usize, message: String| Error::Parse {
        file: file.to_path_buf(),
        line,
        message,
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));

    let Some((header_line, header)) = lines.next() else {
        return Err(err(
            1,
            "empty file: expected a header such as 'time_s,speed_kmh' and at least 2 rows".to_string(),
        ));
    };
    if header.contains(';') && !header.contains(',') {
        return Err(err(
            header_line,
            format!(
                "columns must be separated by ',' (this header uses ';': '{}')",
                crate::error::quote(header)
            ),
        ));
    }

    // Column layout: positions of time, speed, optional slope, and their names.
    let names: Vec<String> = cells(header).map(|c| c.to_ascii_lowercase()).collect();
    let mut time_col = None;
    let mut speed_col: Option<(usize, Option<SpeedUnit>)> = None;
    let mut slope_col: Option<(usize, SlopeUnit)> = None;
    for (i, name) in names.iter().enumerate() {
        let kind = column_kind(name).map_err(|m| err(header_line, format!("column {}: {m}", i + 1)))?;
        let duplicate = match kind {
            Column::Time => time_col.replace(i).is_some(),
            Column::Speed(u) => speed_col.replace((i, u)).is_some(),
            Column::Slope(u) => slope_col.replace((i, u)).is_some(),
        };
        if duplicate {
            return Err(err(
                header_line,
                format!(
                    "column '{}': a second {} column; give exactly one",
                    quote(name),
                    kind_word(kind)
                ),
            ));
        }
    }
    let time_col =
        time_col.ok_or_else(|| err(header_line, format!("missing column 'time_s' (accepted: {ACCEPTED})")))?;
    let (speed_col, header_unit) = speed_col.ok_or_else(|| {
        err(
            header_line,
            format!("missing speed column: speed_mps, speed_kmh or speed_mph (accepted: {ACCEPTED})"),
        )
    })?;
    let speed_unit = match (header_unit, units) {
        (Some(h), Some(u)) if h != u => {
            return Err(err(
                header_line,
                format!(
                    "column '{}' is in {h}, but the unit given for this cycle is {u}",
                    names[speed_col]
                ),
            ))
        }
        (Some(h), _) => h,
        (None, Some(u)) => u,
        (None, None) => {
            return Err(err(
                header_line,
                "column 'speed' has no unit: name it speed_mps, speed_kmh or speed_mph, \
                 or give the unit (mps, kmh, mph) with the cycle"
                    .to_string(),
            ))
        }
    };
    let mps_per_unit = speed_unit.mps_per_unit();

    let mut time_s = Vec::new();
    let mut speed_mps = Vec::new();
    let mut slope_rad = Vec::new();
    let mut row_lines = Vec::new();
    let mut last_line = header_line;
    for (line_no, line) in lines {
        last_line = line_no;
        let row: Vec<&str> = cells(line).collect();
        if row.len() != names.len() {
            let message = if row.len() < names.len() {
                format!(
                    "{} cells but the header has {} columns: no value for column '{}'",
                    row.len(),
                    names.len(),
                    names[row.len()]
                )
            } else {
                format!("{} cells but the header has only {} columns", row.len(), names.len())
            };
            return Err(err(line_no, message));
        }
        let number = |col: usize| -> Result<f64> {
            let cell = row[col];
            let name = &names[col];
            if cell.is_empty() {
                return Err(err(line_no, format!("column '{name}': empty cell")));
            }
            let x: f64 = cell
                .parse()
                .map_err(|_| err(line_no, format!("column '{name}': '{}' is not a number", quote(cell))))?;
            if !x.is_finite() {
                return Err(err(
                    line_no,
                    format!("column '{name}': '{}' is not a finite number", quote(cell)),
                ));
            }
            Ok(x)
        };
        // Check every cell, unused ones too, so no row is silently half-read.
        for col in 0..names.len() {
            number(col)?;
        }
        let t = number(time_col)?;
        if let (Some(&prev), Some(&prev_line)) = (time_s.last(), row_lines.last()) {
            if t <= prev {
                return Err(err(
                    line_no,
                    format!(
                        "column '{}': time {t} s does not increase (line {prev_line} has {prev} s)",
                        names[time_col]
                    ),
                ));
            }
        }
        let v = number(speed_col)?;
        if v < 0.0 {
            return Err(err(
                line_no,
                format!("column '{}': negative speed {v} {speed_unit}", names[speed_col]),
            ));
        }
        let v_mps = v * mps_per_unit;
        if v_mps > MAX_SPEED_MPS {
            return Err(err(
                line_no,
                format!(
                    "column '{}': speed {v} {speed_unit} ({v_mps:.4e} m/s) is faster than sound in air \
                     ({MAX_SPEED_MPS} m/s), which no wheeled vehicle reaches; is the unit right?",
                    names[speed_col]
                ),
            ));
        }
        let a = match slope_col {
            Some((col, unit)) => unit
                .to_rad(number(col)?)
                .map_err(|m| err(line_no, format!("column '{}': {m}", names[col])))?,
            None => 0.0,
        };
        time_s.push(t);
        // + 0.0 turns a "-0" into 0.
        speed_mps.push(v_mps + 0.0);
        slope_rad.push(a);
        row_lines.push(line_no);
    }
    if time_s.len() < 2 {
        return Err(err(
            last_line,
            format!("needs at least 2 data rows, found {}", time_s.len()),
        ));
    }

    // Cycles may start at any t0 (e.g. a cut from a longer log); time is
    // shifted so that the first sample is at 0 s.
    let t0 = time_s[0];
    for t in time_s.iter_mut() {
        *t -= t0;
    }
    if let Some(i) = (1..time_s.len()).find(|&i| time_s[i] <= time_s[i - 1]) {
        return Err(err(
            row_lines[i],
            format!(
                "column '{}': times too close to tell apart once shifted to start at 0 s",
                names[time_col]
            ),
        ));
    }

    let name = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "cycle".to_string());
    Ok(DriveCycle {
        name,
        time_s,
        speed_mps,
        slope_rad,
    })
}

fn kind_word(kind: Column) -> &'static str {
    match kind {
        Column::Time => "time",
        Column::Speed(_) => "speed",
        Column::Slope(_) => "slope",
    }
}
