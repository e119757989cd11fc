//! Drive cycles r(t) = [v_r(t), α_r(t)]: bundled standard cycles, CSV import
//! with validation, and NEDC built from its regulatory definition.
//!
//! A [`DriveCycle`] is a table of samples; between samples the reference is
//! linear in time, before the first and after the last sample it is held
//! constant. All quantities are SI: time in s, speed in m/s, slope in rad.

mod builtin;
mod import;
mod nedc;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

pub use builtin::BUILTIN_NAMES;

/// A drive cycle sampled at strictly increasing times. Speeds in m/s (finite,
/// ≥ 0), slopes in rad (positive uphill). Between samples the reference is
/// linear in time.
///
/// The fields are public for reading; code that builds a cycle from its own
/// vectors should go through [`DriveCycle::new`], which checks the invariants.
/// The query methods never panic, even on a cycle that breaks them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveCycle {
    /// Name as the user refers to it (`nedc`, `wltc3b`, or the file stem).
    pub name: String,
    /// Sample times [s], strictly increasing, starting at 0.
    pub time_s: Vec<f64>,
    /// Reference speed [m/s].
    pub speed_mps: Vec<f64>,
    /// Road slope [rad]; all zeros when the source has none.
    pub slope_rad: Vec<f64>,
}

/// Unit of a speed column in a cycle file or study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpeedUnit {
    /// Metres per second.
    Mps,
    /// Kilometres per hour (1 km/h = 1/3.6 m/s).
    Kmh,
    /// Miles per hour (1 mph = 0.44704 m/s exactly).
    Mph,
}

impl SpeedUnit {
    /// Metres per second in one unit of `self`.
    pub fn mps_per_unit(self) -> f64 {
        match self {
            SpeedUnit::Mps => 1.0,
            SpeedUnit::Kmh => 1.0 / 3.6,
            SpeedUnit::Mph => 0.44704,
        }
    }

    /// The spelling used in column names and study files: `mps`, `kmh`, `mph`.
    pub fn as_str(self) -> &'static str {
        match self {
            SpeedUnit::Mps => "mps",
            SpeedUnit::Kmh => "kmh",
            SpeedUnit::Mph => "mph",
        }
    }
}

impl std::fmt::Display for SpeedUnit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for SpeedUnit {
    type Err = Error;

    /// Parses `mps`, `m/s`, `kmh`, `km/h`, `mph` (case-insensitive).
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "mps" | "m/s" => Ok(SpeedUnit::Mps),
            "kmh" | "km/h" | "kph" => Ok(SpeedUnit::Kmh),
            "mph" => Ok(SpeedUnit::Mph),
            other => Err(Error::UnknownUnit {
                unit: other.to_string(),
                expected: "mps, kmh or mph".into(),
            }),
        }
    }
}

/// Summary figures of a cycle, as `capsimo cycles` prints them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CycleInfo {
    /// Cycle name.
    pub name: String,
    /// Duration [s]: last sample time minus first.
    pub duration_s: f64,
    /// Distance [km], trapezoidal integral of the speed.
    pub distance_km: f64,
    /// Highest reference speed [km/h].
    pub max_speed_kmh: f64,
    /// Average speed over the whole duration, stops included [km/h].
    pub avg_speed_kmh: f64,
    /// Number of samples.
    pub samples: usize,
}

/// Largest road slope accepted anywhere: ±45° (a 100 % grade).
pub const MAX_SLOPE_RAD: f64 = std::f64::consts::FRAC_PI_4;

impl DriveCycle {
    /// Builds a cycle from its vectors and checks the invariants: at least two
    /// samples, equal lengths, finite strictly increasing times starting at 0 s,
    /// finite speeds ≥ 0 m/s and below the speed of sound
    /// ([`crate::plausible::MAX_SPEED_MPS`]), finite slopes within ±[`MAX_SLOPE_RAD`].
    /// An empty `slope_rad` means a flat road.
    pub fn new(name: impl Into<String>, time_s: Vec<f64>, speed_mps: Vec<f64>, slope_rad: Vec<f64>) -> Result<Self> {
        let slope_rad = if slope_rad.is_empty() {
            vec![0.0; time_s.len()]
        } else {
            slope_rad
        };
        let cycle = DriveCycle {
            name: name.into(),
            time_s,
            speed_mps,
            slope_rad,
        };
        cycle.validate()?;
        Ok(cycle)
    }

    /// Checks the invariants listed at [`DriveCycle::new`]; the error names the
    /// cycle and the first offending sample index.
    pub fn validate(&self) -> Result<()> {
        let bad = |index: usize, message: String| Error::InvalidCycle {
            cycle: self.name.clone(),
            index,
            message,
        };
        let n = self.time_s.len();
        if n < 2 {
            return Err(bad(0, format!("needs at least 2 samples, has {n}")));
        }
        if self.speed_mps.len() != n || self.slope_rad.len() != n {
            return Err(bad(
                0,
                format!(
                    "time_s, speed_mps and slope_rad have different lengths ({n}, {}, {})",
                    self.speed_mps.len(),
                    self.slope_rad.len()
                ),
            ));
        }
        if self.time_s[0] != 0.0 {
            return Err(bad(
                0,
                format!("time must start at 0 s, starts at {} s", self.time_s[0]),
            ));
        }
        for i in 0..n {
            let (t, v, a) = (self.time_s[i], self.speed_mps[i], self.slope_rad[i]);
            if !t.is_finite() {
                return Err(bad(i, format!("time {t} s is not finite")));
            }
            if i > 0 && t <= self.time_s[i - 1] {
                return Err(bad(
                    i,
                    format!("time {t} s does not increase (previous {} s)", self.time_s[i - 1]),
                ));
            }
            if !v.is_finite() || v < 0.0 {
                return Err(bad(i, format!("speed {v} m/s is not a finite value >= 0")));
            }
            if v > crate::plausible::MAX_SPEED_MPS {
                return Err(bad(
                    i,
                    format!(
                        "speed {v:e} m/s is faster than sound in air ({} m/s), which no wheeled vehicle reaches",
                        crate::plausible::MAX_SPEED_MPS
                    ),
                ));
            }
            if !a.is_finite() || a.abs() > MAX_SLOPE_RAD {
                return Err(bad(i, format!("slope {a} rad is not finite or beyond ±45°")));
            }
        }
        Ok(())
    }

    /// A bundled cycle by name (case-insensitive, `-` read as `_`), aliases
    /// included: `nedc`, `wltc3b` (`wltc_class3b`, `wltc`), `udds`, `ftp75`,
    /// `hwfet`, `us06`, `artemis_urban`, `artemis_rural`,
    /// `artemis_motorway_130`, `artemis_motorway_150`.
    /// An unknown name gives [`Error::UnknownCycle`] listing the known names.
    pub fn builtin(name: &str) -> Result<DriveCycle> {
        builtin::load(name)
    }

    /// Canonical names of the bundled cycles, in display order.
    pub fn builtin_names() -> &'static [&'static str] {
        BUILTIN_NAMES
    }

    /// The New European Driving Cycle built from its regulatory definition
    /// (4 × ECE-15 + EUDC), 1 Hz, 1181 samples at t = 0…1180 s.
    pub fn nedc() -> DriveCycle {
        nedc::build()
    }

    /// Reads a cycle from a CSV file (format: see [`DriveCycle::from_csv_str`]).
    /// The cycle is named after the file stem.
    pub fn from_csv_path(path: &Path, units: Option<SpeedUnit>) -> Result<DriveCycle> {
        let text = crate::io::read_text(path, "drive cycle")?;
        import::parse(&text, path, units)
    }

    /// Parses a cycle from CSV text; `origin_name` is the file name used in
    /// error messages, and its stem names the cycle.
    ///
    /// Header: `time_s`, one speed column (`speed_mps`, `speed_kmh`,
    /// `speed_mph`, or a bare `speed` with `units` given), optionally one slope
    /// column (`slope_rad`, `slope_percent` as grade %, `slope_deg`). Lines
    /// starting with `#` and blank lines are skipped. At least 2 rows, strictly
    /// increasing times (shifted so the first is 0 s), finite speeds ≥ 0,
    /// finite slopes within ±45°, no empty or missing cells. Every failure is an
    /// [`Error::Parse`] with the 1-based line and the column.
    pub fn from_csv_str(text: &str, origin_name: &str, units: Option<SpeedUnit>) -> Result<DriveCycle> {
        import::parse(text, Path::new(origin_name), units)
    }

    /// A built-in cycle name, else a path to a CSV file, else an error saying
    /// it is neither (listing the built-in names).
    pub fn resolve(arg: &str) -> Result<DriveCycle> {
        Self::resolve_with_units(arg, None)
    }

    /// As [`DriveCycle::resolve`], with the unit of a bare `speed` column of a
    /// CSV file (ignored for built-in cycles).
    pub fn resolve_with_units(arg: &str, units: Option<SpeedUnit>) -> Result<DriveCycle> {
        if builtin::is_builtin(arg) {
            return builtin::load(arg);
        }
        let path = Path::new(arg);
        if path.is_file() {
            return Self::from_csv_path(path, units);
        }
        Err(Error::UnknownCycle {
            name: arg.to_string(),
            known: format!("{}; or the path of an existing CSV file", BUILTIN_NAMES.join(", ")),
        })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// True when the cycle has no samples (never for a validated cycle).
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// Duration [s]: last sample time minus first; 0 for fewer than 2 samples.
    pub fn duration_s(&self) -> f64 {
        match (self.time_s.first(), self.time_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// Distance [m]: trapezoidal integral of the speed, exact for the
    /// piecewise-linear reference.
    pub fn distance_m(&self) -> f64 {
        self.time_s
            .windows(2)
            .zip(self.speed_mps.windows(2))
            .map(|(t, v)| 0.5 * (v[0] + v[1]) * (t[1] - t[0]))
            .sum()
    }

    /// Highest reference speed [m/s]; 0 for an empty cycle.
    pub fn max_speed_mps(&self) -> f64 {
        self.speed_mps.iter().copied().fold(0.0, f64::max)
    }

    /// Reference speed [m/s] at time `t_s` [s], linear between samples and
    /// held at the end values outside the cycle. NaN for an empty cycle or a NaN
    /// time. Allocation-free; O(1) on uniformly sampled cycles, O(log n) else.
    pub fn speed_at(&self, t_s: f64) -> f64 {
        interpolate(&self.time_s, &self.speed_mps, t_s)
    }

    /// Road slope [rad] at time `t_s` [s], interpolated like [`DriveCycle::speed_at`].
    pub fn slope_at(&self, t_s: f64) -> f64 {
        interpolate(&self.time_s, &self.slope_rad, t_s)
    }

    /// Reference acceleration [m/s²] at time `t_s` [s]: the slope of the
    /// linear segment [t_i, t_i+1) that holds `t_s` (so at a sample time, the
    /// segment that starts there); 0 before the start and from the last sample
    /// on, where the speed is held. NaN for an empty cycle or a NaN time.
    pub fn accel_at(&self, t_s: f64) -> f64 {
        let n = self.time_s.len().min(self.speed_mps.len());
        if n == 0 || t_s.is_nan() {
            return f64::NAN;
        }
        let t = &self.time_s[..n];
        if t_s < t[0] || t_s >= t[n - 1] {
            return 0.0;
        }
        let i = segment(t, t_s);
        let dt = t[i + 1] - t[i];
        if dt > 0.0 {
            (self.speed_mps[i + 1] - self.speed_mps[i]) / dt
        } else {
            0.0
        }
    }

    /// The same reference sampled every `dt_s` [s] from 0 (linear
    /// interpolation), for a time grid other than the file's. The last sample is
    /// at the end of the cycle even when `dt_s` does not divide the duration, so
    /// the duration is kept. `dt_s` must be finite and > 0.
    pub fn resample(&self, dt_s: f64) -> Result<DriveCycle> {
        self.validate()?;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(Error::InvalidCycle {
                cycle: self.name.clone(),
                index: 0,
                message: format!("resampling step {dt_s} s must be finite and > 0"),
            });
        }
        let end_s = self.duration_s();
        // The tolerance keeps e.g. 1180 / 0.1 from losing its last step to rounding.
        let steps = (end_s / dt_s + 1e-9).floor() as usize;
        let mut time_s: Vec<f64> = (0..=steps).map(|k| k as f64 * dt_s).collect();
        if let Some(last) = time_s.last_mut() {
            if end_s - *last > 1e-9 * dt_s {
                time_s.push(end_s);
            } else {
                *last = end_s;
            }
        }
        let speed_mps = time_s.iter().map(|&t| self.speed_at(t)).collect();
        let slope_rad = time_s.iter().map(|&t| self.slope_at(t)).collect();
        DriveCycle::new(self.name.clone(), time_s, speed_mps, slope_rad)
    }

    /// Summary figures (name, duration, distance, max and average speed, samples).
    pub fn info(&self) -> CycleInfo {
        let duration_s = self.duration_s();
        let distance_m = self.distance_m();
        CycleInfo {
            name: self.name.clone(),
            duration_s,
            distance_km: distance_m / 1000.0,
            max_speed_kmh: self.max_speed_mps() * 3.6,
            avg_speed_kmh: if duration_s > 0.0 {
                distance_m / duration_s * 3.6
            } else {
                0.0
            },
            samples: self.len(),
        }
    }
}

/// Index i of the segment [t[i], t[i+1]] that holds `x`, for t[0] <= x < t[n-1]
/// and n >= 2. The guess from uniform spacing is exact for 1 Hz cycles; a
/// wrong guess falls back to a binary search.
fn segment(t: &[f64], x: f64) -> usize {
    let n = t.len();
    let last = n - 2;
    let span = t[n - 1] - t[0];
    if span > 0.0 {
        let guess = ((x - t[0]) / span * (n - 1) as f64).floor();
        if guess >= 0.0 {
            let g = (guess as usize).min(last);
            if t[g] <= x && x < t[g + 1] {
                return g;
            }
        }
    }
    // First index with t > x, minus one: t[i] <= x < t[i+1].
    t.partition_point(|&ti| ti <= x).saturating_sub(1).min(last)
}

fn interpolate(t: &[f64], y: &[f64], x: f64) -> f64 {
    let n = t.len().min(y.len());
    if n == 0 || x.is_nan() {
        return f64::NAN;
    }
    let (t, y) = (&t[..n], &y[..n]);
    if x <= t[0] {
        return y[0];
    }
    if x >= t[n - 1] {
        return y[n - 1];
    }
    let i = segment(t, x);
    let dt = t[i + 1] - t[i];
    if dt > 0.0 {
        y[i] + (y[i + 1] - y[i]) * (x - t[i]) / dt
    } else {
        y[i]
    }
}

#[cfg(test)]
mod tests;
