//! The trace the quasi-static model is driven by (paper Figure 3): the dynamic
//! model's true wheel speed v_w, wheel force F_w and gear over a cycle, with
//! its CSV form `time_s, v_w_mps, F_w_n, gear` (optional `fuel_kg_s`, `soc`).

use std::path::Path;

use crate::{Error, Result};

/// A recorded (or user-given) trace. Invariants (checked by [`Trace::validate`]):
/// at least two samples, equal lengths, finite strictly increasing times,
/// finite speeds ≥ 0, finite forces, gears ≥ 0 (0 = neutral / clutch open).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trace {
    /// Where the trace came from (file name or `model run`), for error messages.
    pub name: String,
    /// Sample times [s].
    pub time_s: Vec<f64>,
    /// True wheel speed v_w [m/s].
    pub v_w_mps: Vec<f64>,
    /// True traction force at the wheels F_w [N] (all sources and brakes).
    pub f_w_n: Vec<f64>,
    /// Engaged gear γ (0 = neutral).
    pub gear: Vec<u32>,
    /// Fuel flow of the dynamic run [kg/s], when recorded.
    pub fuel_kg_s: Option<Vec<f64>>,
    /// Battery state of charge of the dynamic run [1], when recorded.
    pub soc: Option<Vec<f64>>,
}

/// Column names of the trace CSV, in the order the writer uses.
pub const TRACE_COLUMNS: [&str; 6] = ["time_s", "v_w_mps", "F_w_n", "gear", "fuel_kg_s", "soc"];

impl Trace {
    /// Checks the invariants; the error names the trace, the signal and the sample.
    pub fn validate(&self) -> Result<()> {
        let n = self.time_s.len();
        let bad = |index: usize, message: String| Error::InvalidCycle {
            cycle: format!("trace {}", self.name),
            index,
            message,
        };
        if n < 2 {
            return Err(bad(0, format!("needs at least 2 samples, has {n}")));
        }
        for (what, len) in [
            ("v_w_mps", self.v_w_mps.len()),
            ("F_w_n", self.f_w_n.len()),
            ("gear", self.gear.len()),
            ("fuel_kg_s", self.fuel_kg_s.as_ref().map_or(n, Vec::len)),
            ("soc", self.soc.as_ref().map_or(n, Vec::len)),
        ] {
            if len != n {
                return Err(bad(0, format!("signal {what} has {len} samples, time_s has {n}")));
            }
        }
        for i in 0..n {
            let t = self.time_s[i];
            if !t.is_finite() {
                return Err(bad(i, format!("time_s = {t} is not finite")));
            }
            if i > 0 && t <= self.time_s[i - 1] {
                return Err(bad(i, format!("time_s = {t} s does not increase")));
            }
            let v = self.v_w_mps[i];
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(i, format!("v_w_mps = {v} at t = {t} s must be finite and ≥ 0")));
            }
            let f = self.f_w_n[i];
            if !f.is_finite() {
                return Err(bad(i, format!("F_w_n = {f} at t = {t} s is not finite")));
            }
            for (col, x) in [
                ("v_w_mps", Some(v)),
                ("F_w_n", Some(f)),
                ("fuel_kg_s", self.fuel_kg_s.as_ref().map(|s| s[i])),
                ("soc", self.soc.as_ref().map(|s| s[i])),
            ] {
                if let Some(x) = x {
                    check_sample(col, x).map_err(|m| bad(i, format!("{col} at t = {t} s: {m}")))?;
                }
            }
            if let Some(x) = self.fuel_kg_s.as_ref().map(|s| s[i]) {
                if !x.is_finite() {
                    return Err(bad(i, format!("fuel_kg_s = {x} at t = {t} s is not finite")));
                }
            }
            if let Some(x) = self.soc.as_ref().map(|s| s[i]) {
                if !x.is_finite() {
                    return Err(bad(i, format!("soc = {x} at t = {t} s is not finite")));
                }
            }
        }
        Ok(())
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// Whether the trace has no samples.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// Duration [s]: last sample time minus first.
    pub fn duration_s(&self) -> f64 {
        match (self.time_s.first(), self.time_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// Distance driven [m]: trapezoidal integral of v_w.
    pub fn distance_m(&self) -> f64 {
        trapz(&self.time_s, &self.v_w_mps)
    }

    /// Fuel burnt by the dynamic run [kg] (trapezoidal), when recorded.
    pub fn fuel_kg(&self) -> Option<f64> {
        self.fuel_kg_s.as_ref().map(|f| trapz(&self.time_s, f))
    }

    /// Reads a trace CSV file (see [`Trace::from_csv_str`]).
    pub fn from_csv_path(path: &Path) -> Result<Trace> {
        let text = crate::io::read_text(path, "trace")?;
        Trace::from_csv_str(&text, &path.display().to_string())
    }

    /// Parses a trace CSV: a header with at least `time_s, v_w_mps, F_w_n, gear`
    /// (any order, names case-insensitive), optionally `fuel_kg_s` and `soc`;
    /// lines starting with `#` are comments. Unknown columns are an error, so
    /// that a misspelt optional column is not silently dropped.
    pub fn from_csv_str(text: &str, origin: &str) -> Result<Trace> {
        let perr = |line: usize, message: String| Error::Parse {
            file: origin.into(),
            line,
            message,
        };
        let mut rdr = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .trim(csv::Trim::All)
            .has_headers(true)
            .from_reader(text.as_bytes());
        let header = rdr
            .headers()
            .map_err(|e| perr(1, format!("cannot read the header: {e}")))?
            .clone();
        let mut col = [usize::MAX; 6];
        for (i, h) in header.iter().enumerate() {
            let k = TRACE_COLUMNS
                .iter()
                .position(|c| c.eq_ignore_ascii_case(h))
                .ok_or_else(|| {
                    perr(
                        1,
                        format!(
                            "unknown column '{}' (expected {})",
                            crate::error::quote(h),
                            TRACE_COLUMNS.join(", ")
                        ),
                    )
                })?;
            if col[k] != usize::MAX {
                return Err(perr(1, format!("column '{}' appears twice", crate::error::quote(h))));
            }
            col[k] = i;
        }
        for (k, name) in TRACE_COLUMNS.iter().enumerate().take(4) {
            if col[k] == usize::MAX {
                return Err(perr(1, format!("missing column '{name}'")));
            }
        }
        let mut tr = Trace {
            name: origin.to_string(),
            time_s: Vec::new(),
            v_w_mps: Vec::new(),
            f_w_n: Vec::new(),
            gear: Vec::new(),
            fuel_kg_s: (col[4] != usize::MAX).then(Vec::new),
            soc: (col[5] != usize::MAX).then(Vec::new),
        };
        for rec in rdr.records() {
            let rec = rec.map_err(|e| perr(e.position().map_or(0, |p| p.line() as usize), e.to_string()))?;
            let line = rec.position().map_or(0, |p| p.line() as usize);
            let num = |k: usize| -> Result<f64> {
                let s = rec.get(col[k]).unwrap_or("");
                let x = s.parse::<f64>().map_err(|_| {
                    perr(
                        line,
                        format!(
                            "column {}: '{}' is not a number",
                            TRACE_COLUMNS[k],
                            crate::error::quote(s)
                        ),
                    )
                })?;
                check_sample(TRACE_COLUMNS[k], x)
                    .map_err(|m| perr(line, format!("column {}: {m}", TRACE_COLUMNS[k])))?;
                Ok(x)
            };
            tr.time_s.push(num(0)?);
            tr.v_w_mps.push(num(1)?);
            tr.f_w_n.push(num(2)?);
            let g = num(3)?;
            if !(g >= 0.0 && g.fract() == 0.0 && g <= 64.0) {
                return Err(perr(line, format!("column gear: '{g}' is not a gear number 0..=64")));
            }
            tr.gear.push(g as u32);
            if let Some(v) = tr.fuel_kg_s.as_mut() {
                v.push(num(4)?);
            }
            if let Some(v) = tr.soc.as_mut() {
                v.push(num(5)?);
            }
        }
        tr.validate()?;
        Ok(tr)
    }

    /// The trace as CSV text (the format [`Trace::from_csv_str`] reads).
    pub fn to_csv(&self) -> String {
        use std::fmt::Write;
        let mut s = String::from("time_s,v_w_mps,F_w_n,gear");
        if self.fuel_kg_s.is_some() {
            s.push_str(",fuel_kg_s");
        }
        if self.soc.is_some() {
            s.push_str(",soc");
        }
        s.push('\n');
        for i in 0..self.len() {
            let _ = write!(
                s,
                "{},{},{},{}",
                self.time_s[i], self.v_w_mps[i], self.f_w_n[i], self.gear[i]
            );
            if let Some(f) = &self.fuel_kg_s {
                let _ = write!(s, ",{}", f[i]);
            }
            if let Some(f) = &self.soc {
                let _ = write!(s, ",{}", f[i]);
            }
            s.push('\n');
        }
        s
    }
}

/// Physical bounds of a trace sample (see [`crate::plausible`]); NaN and
/// infinities are left to the finiteness checks.
fn check_sample(column: &str, x: f64) -> std::result::Result<(), String> {
    use crate::plausible::{MAX_FUEL_FLOW_KG_S, MAX_SPEED_MPS, MAX_WHEEL_FORCE_N};
    if !x.is_finite() {
        return Ok(());
    }
    let (lo, hi, why) = match column {
        "v_w_mps" => (
            0.0,
            MAX_SPEED_MPS,
            "a wheel speed ≥ 0 below the speed of sound, 343 m/s",
        ),
        "F_w_n" => (
            -MAX_WHEEL_FORCE_N,
            MAX_WHEEL_FORCE_N,
            "a wheel force within ±3 MN (μ = 1 × a 300 t road train × g)",
        ),
        "fuel_kg_s" => (0.0, MAX_FUEL_FLOW_KG_S, "a fuel flow ≥ 0 and ≤ 1.0 kg/s"),
        "soc" => (0.0, 1.0, "a state of charge as a fraction 0..1"),
        _ => return Ok(()),
    };
    if (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(format!("{x:e} is not plausible: expected {why}"))
    }
}

/// Trapezoidal integral of `y` over `t`.
pub fn trapz(t: &[f64], y: &[f64]) -> f64 {
    t.windows(2)
        .zip(y.windows(2))
        .map(|(t, y)| 0.5 * (y[0] + y[1]) * (t[1] - t[0]))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trip_and_distance() {
        let text = "# a comment\ntime_s,v_w_mps,F_w_n,gear,soc\n0,0,0,1,0.5\n1,2,100,1,0.5\n2,2,-50,2,0.49\n";
        let t = Trace::from_csv_str(text, "t.csv").unwrap();
        assert_eq!(t.gear, vec![1, 1, 2]);
        assert!((t.distance_m() - 3.0).abs() < 1e-12);
        assert!(t.fuel_kg_s.is_none());
        let back = Trace::from_csv_str(&t.to_csv(), "t.csv").unwrap();
        assert_eq!(back, t);
    }

    #[test]
    fn bad_csv_names_line_and_column() {
        let e = Trace::from_csv_str("time_s,v_w_mps,F_w_n,gear\n0,0,0,1\n1,x,0,1\n", "t.csv").unwrap_err();
        let m = e.to_string();
        assert!(m.contains("t.csv:3") && m.contains("v_w_mps"), "{m}");
        let e = Trace::from_csv_str("time_s,v_w_mps,F_w_n\n0,0,0\n1,1,0\n", "t.csv").unwrap_err();
        assert!(e.to_string().contains("missing column 'gear'"), "{e}");
        let e = Trace::from_csv_str("time_s,v_w_mps,F_w_n,gear,fule\n0,0,0,1,0\n", "t.csv").unwrap_err();
        assert!(e.to_string().contains("unknown column 'fule'"), "{e}");
        let e = Trace::from_csv_str("time_s,v_w_mps,F_w_n,gear\n0,0,0,1\n0,1,0,1\n", "t.csv").unwrap_err();
        assert!(e.to_string().contains("does not increase"), "{e}");
        let e = Trace::from_csv_str("time_s,v_w_mps,F_w_n,gear\n0,0,0,1\n1,-1,0,1\n", "t.csv").unwrap_err();
        assert!(e.to_string().contains("≥ 0"), "{e}");
    }
}
