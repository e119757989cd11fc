//! Fixed-step co-simulation of one model with inputs from a table: the loop
//! behind `capsimo fmu simulate`, and the CSV formats it reads and writes.
//!
//! Input CSV: a header `time,<name>,<name>...`, times strictly increasing.
//! Before the step from t_k, each input is set to its table value at t_k:
//! linearly interpolated for continuous reals, held from the last row at or
//! before t_k for integers, booleans, enumerations and discrete reals; before
//! the first row the first value is held, after the last row the last value
//! (the same rules as FMPy). Output CSV: `time` then one column per recorded
//! signal, one row at t = 0 and one after each step, t_k = k·h.

use crate::{FmiError, Result};
use capsimo::model::DynamicModel;
use std::path::Path;

/// How a column of an input table is read between rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    Linear,
    Hold,
}

/// Input signals over time.
#[derive(Debug, Clone, PartialEq)]
pub struct InputTable {
    /// Where the table came from, for errors.
    pub origin: String,
    pub names: Vec<String>,
    pub times_s: Vec<f64>,
    /// `columns[j][i]` is signal `names[j]` at `times_s[i]`.
    pub columns: Vec<Vec<f64>>,
}

impl InputTable {
    /// Read a CSV file whose first column is `time` [s].
    pub fn from_csv(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| FmiError::io(path, e))?;
        Self::parse_csv(&text, &path.display().to_string())
    }

    /// Parse CSV text; `origin` names it in errors (`origin:line`).
    pub fn parse_csv(text: &str, origin: &str) -> Result<Self> {
        let err = |line: usize, message: String| FmiError::Input {
            origin: format!("{origin}:{line}"),
            message,
        };
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let header = rdr
            .headers()
            .map_err(|e| err(1, format!("unreadable header: {e}")))?
            .clone();
        if header.get(0) != Some("time") {
            return Err(err(1, "the first column must be named 'time'".into()));
        }
        let names: Vec<String> = header.iter().skip(1).map(str::to_string).collect();
        if names.is_empty() {
            return Err(err(1, "no input columns after 'time'".into()));
        }
        for (j, n) in names.iter().enumerate() {
            if n.is_empty() || names[..j].contains(n) {
                return Err(err(1, format!("column {} name '{n}' is empty or repeated", j + 2)));
            }
        }
        let mut times_s = Vec::new();
        let mut columns = vec![Vec::new(); names.len()];
        for (r, rec) in rdr.records().enumerate() {
            let line = r + 2;
            let rec = rec.map_err(|e| err(line, format!("unreadable row: {e}")))?;
            if rec.len() != names.len() + 1 {
                return Err(err(line, format!("{} fields, expected {}", rec.len(), names.len() + 1)));
            }
            let mut vals = rec.iter().enumerate().map(|(j, f)| {
                let col = header.get(j).unwrap_or("?");
                f.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| err(line, format!("column '{col}': '{f}' is not a finite number")))
            });
            let t = vals.next().unwrap_or_else(|| Err(err(line, "empty row".into())))?;
            if let Some(&prev) = times_s.last() {
                if t <= prev {
                    return Err(err(line, format!("time {t} is not after the previous row's {prev}")));
                }
            }
            times_s.push(t);
            for (col, v) in columns.iter_mut().zip(vals) {
                col.push(v?);
            }
        }
        if times_s.is_empty() {
            return Err(err(2, "no data rows".into()));
        }
        Ok(InputTable {
            origin: origin.to_string(),
            names,
            times_s,
            columns,
        })
    }

    /// Value of column `j` at `t_s`.
    pub fn value(&self, j: usize, t_s: f64, mode: Interpolation) -> f64 {
        let t = &self.times_s;
        let col = &self.columns[j];
        // First index with t[i] >= t_s (numpy's searchsorted, side left).
        let i0 = t.partition_point(|&x| x < t_s);
        if i0 == 0 {
            return col[0];
        }
        if i0 == t.len() {
            return col[t.len() - 1];
        }
        match mode {
            Interpolation::Hold => {
                if t[i0] == t_s {
                    col[i0]
                } else {
                    col[i0 - 1]
                }
            }
            Interpolation::Linear => {
                let (t0, t1) = (t[i0 - 1], t[i0]);
                let w0 = (t1 - t_s) / (t1 - t0);
                let w1 = 1.0 - w0;
                w0 * col[i0 - 1] + w1 * col[i0]
            }
        }
    }
}

/// A recorded run: `rows[k][0]` is the time, then one value per name.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub names: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl Trajectory {
    /// Write as CSV: header `time,<names>`, values in shortest round-trip form.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut w = csv::Writer::from_path(path).map_err(|e| FmiError::io(path, std::io::Error::other(e)))?;
        let ioe = |e: csv::Error| FmiError::io(path, std::io::Error::other(e));
        let mut header = vec!["time".to_string()];
        header.extend(self.names.iter().cloned());
        w.write_record(&header).map_err(ioe)?;
        for row in &self.rows {
            w.write_record(row.iter().map(|v| format!("{v:?}"))).map_err(ioe)?;
        }
        w.flush().map_err(|e| FmiError::io(path, e))?;
        Ok(())
    }

    /// Column of `name`, if recorded.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let j = self.names.iter().position(|n| n == name)? + 1;
        Some(self.rows.iter().map(|r| r[j]).collect())
    }
}

/// Run `model` (already reset) from t = 0 to `stop_time_s` in steps of
/// `step_s`, setting inputs from `input` (column j to signal `input_signals[j]`
/// read with `modes[j]`) and recording the signals `record`.
pub fn simulate(
    model: &mut dyn DynamicModel,
    input: Option<(&InputTable, &[usize], &[Interpolation])>,
    record: &[usize],
    stop_time_s: f64,
    step_s: f64,
) -> Result<Trajectory> {
    let name = model.identity().name;
    let bad = |message: String| FmiError::Input {
        origin: "simulate".into(),
        message,
    };
    if !(step_s.is_finite() && step_s > 0.0) {
        return Err(bad(format!("--step {step_s} must be positive")));
    }
    if !(stop_time_s.is_finite() && stop_time_s >= 0.0) {
        return Err(bad(format!("--stop-time {stop_time_s} must be non-negative")));
    }
    let n = (stop_time_s / step_s).round();
    if (n * step_s - stop_time_s).abs() > 1e-9 * stop_time_s.max(step_s) {
        return Err(bad(format!(
            "--stop-time {stop_time_s} is not a whole number of steps of {step_s}"
        )));
    }
    let n = n as u64;
    let model_err = |call: &str, t: f64, e: capsimo::model::ModelError| FmiError::Input {
        origin: format!("model '{name}'"),
        message: format!("{call} at t = {t} s: {}", e.0),
    };
    let apply = |model: &mut dyn DynamicModel, t: f64| -> Result<()> {
        if let Some((table, sigs, modes)) = input {
            for (j, (&s, &m)) in sigs.iter().zip(modes).enumerate() {
                model
                    .set(s, table.value(j, t, m))
                    .map_err(|e| model_err(&format!("set '{}'", table.names[j]), t, e))?;
            }
        }
        Ok(())
    };
    let names = record.iter().map(|&i| model.signals()[i].name.clone()).collect();
    let mut rows = Vec::with_capacity(n as usize + 1);
    let sample = |model: &dyn DynamicModel, t: f64| -> Result<Vec<f64>> {
        let mut row = Vec::with_capacity(record.len() + 1);
        row.push(t);
        for &i in record {
            let v = model
                .get(i)
                .map_err(|e| model_err(&format!("get '{}'", model.signals()[i].name), t, e))?;
            row.push(v);
        }
        Ok(row)
    };
    apply(model, 0.0)?;
    rows.push(sample(model, 0.0)?);
    for k in 0..n {
        let t = k as f64 * step_s;
        apply(model, t)?;
        model.step(step_s).map_err(|e| model_err("step", t, e))?;
        rows.push(sample(model, (k + 1) as f64 * step_s)?);
    }
    Ok(Trajectory { names, rows })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_like_fmpy() {
        let t = InputTable::parse_csv("time,a\n0,0\n1,10\n3,30\n", "in.csv").unwrap();
        assert_eq!(t.value(0, -1.0, Interpolation::Linear), 0.0);
        assert_eq!(t.value(0, 0.5, Interpolation::Linear), 5.0);
        assert_eq!(t.value(0, 1.0, Interpolation::Linear), 10.0);
        assert_eq!(t.value(0, 2.0, Interpolation::Linear), 20.0);
        assert_eq!(t.value(0, 9.0, Interpolation::Linear), 30.0);
        assert_eq!(t.value(0, 0.5, Interpolation::Hold), 0.0);
        assert_eq!(t.value(0, 1.0, Interpolation::Hold), 10.0);
        assert_eq!(t.value(0, 2.9, Interpolation::Hold), 10.0);
    }

    #[test]
    fn csv_errors_name_line_and_column() {
        let e = InputTable::parse_csv("t,a\n0,1\n", "in.csv").unwrap_err().to_string();
        assert!(e.contains("in.csv:1") && e.contains("'time'"), "{e}");
        let e = InputTable::parse_csv("time,a\n0,1\n0,2\n", "in.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("in.csv:3") && e.contains("not after"), "{e}");
        let e = InputTable::parse_csv("time,a\n0,x\n", "in.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("in.csv:2") && e.contains("column 'a'"), "{e}");
    }

    #[test]
    fn simulate_records_k_h_points() {
        let mut m = crate::testmodel::FirstOrderVehicle::new();
        let table = InputTable::parse_csv("time,speed_ref\n0,0\n10,10\n", "in.csv").unwrap();
        let out = simulate(
            &mut m,
            Some((&table, &[crate::testmodel::sig::SPEED_REF], &[Interpolation::Linear])),
            &[crate::testmodel::sig::WHEEL_SPEED],
            1.0,
            0.1,
        )
        .unwrap();
        assert_eq!(out.rows.len(), 11);
        assert_eq!(out.rows[3][0], 3.0 * 0.1);
        assert!(out.rows[10][1] > 0.0);
        assert!(simulate(&mut m, None, &[], 1.05, 0.1).is_err());
    }
}
