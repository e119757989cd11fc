//! Co-simulation of one FMU with inputs from a table, the way FMPy's
//! co-simulation loop (`fmpy.simulation.simulateCS`, FMPy 0.3) runs it: the
//! loop behind `capsimo fmu simulate`, and the CSV formats it reads and writes.
//!
//! **Input CSV**: a header `time,<name>,<name>...`, times non-decreasing; a
//! time given twice is a jump (the first row is the value before it, the
//! second the value after). At the time `t` of a step, each input gets its
//! table value at `t` *after* any jump there: linearly interpolated for
//! continuous reals, held from the last row at or before `t` for integers,
//! booleans, enumerations and discrete or tunable reals; before the first row
//! the first value, after the last row the last value. Times closer than
//! 1e-9 relative count as equal, as Python's `math.isclose` in FMPy.
//!
//! **Time grid**: communication points `t_k = t_0 + k·h`, each step from one
//! point to the next (`h_k = t_{k+1} − t_k`, never an accumulated sum). When
//! the FMU declares `canHandleVariableCommunicationStepSize`, the loop also
//! stops at each input event between grid points (a repeated time, or a change
//! of a discrete input) and takes a shorter last step to land on the stop
//! time; otherwise it holds the grid and ends at the last grid point not
//! after the stop time.
//!
//! **Self-termination**: when fmi2DoStep returns fmi2Discard and the FMU says
//! fmi2Terminated, the last row is its fmi2LastSuccessfulTime and the run
//! ends normally; an FMI 3.0 FMU that sets terminateSimulation ends the run
//! after the row of that step (with fmi3Discard at its lastSuccessfulTime).
//! Any other failure ends the run with the rows so far.
//!
//! **FMI 3.0** (FMPy's `simulateCS` for fmi3): with early return allowed, a
//! step that returns early ends at its lastSuccessfulTime, the row is written
//! there and the next step starts from it; with Event Mode used, the inputs
//! are applied before each step with their values before any jump, and after
//! a step that reports eventHandlingNeeded or ends at an input event the FMU
//! goes through Event Mode (the inputs after the jump, the discrete-state
//! update, Step Mode) and a second row is written at that time.
//!
//! **Output CSV**: `time`, then one column per recorded variable, one row at
//! `t_0` and one after every step; reals in shortest round-trip form,
//! integers and enumerations as integers, booleans as `true`/`false`.

use crate::import::{FmuInstance, StepEnd};
use crate::{FmiError, Result};
use capsimo::model::DynamicModel;
use std::io::Write;
use std::path::Path;

/// How a column of an input table is read between rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    Linear,
    Hold,
}

/// `math.isclose(a, b)` of Python with its defaults (rel_tol = 1e-9, abs_tol = 0),
/// the comparison FMPy makes of every time.
pub fn isclose(a: f64, b: f64) -> bool {
    if a == b {
        return true;
    }
    if a.is_infinite() || b.is_infinite() {
        return false;
    }
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs())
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

/// A CSV field as a number: a finite real, or `true`/`false` (1 and 0).
fn parse_field(f: &str) -> Option<f64> {
    if f.eq_ignore_ascii_case("true") {
        return Some(1.0);
    }
    if f.eq_ignore_ascii_case("false") {
        return Some(0.0);
    }
    f.parse::<f64>().ok().filter(|v| v.is_finite())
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
                parse_field(f).ok_or_else(|| err(line, format!("column '{col}': '{f}' is not a finite number")))
            });
            let t = vals.next().unwrap_or_else(|| Err(err(line, "empty row".into())))?;
            if let Some(&prev) = times_s.last() {
                if t < prev {
                    return Err(err(line, format!("time {t} is before the previous row's {prev}")));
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

    /// Value of column `j` at `t_s`, as FMPy's `Input.interpolate`: with
    /// `after_event`, the value after a jump at `t_s` (what the loop applies
    /// before each step); without, the value before it (at initialization).
    pub fn value(&self, j: usize, t_s: f64, mode: Interpolation, after_event: bool) -> f64 {
        let t = &self.times_s;
        let col = &self.columns[j];
        let n = t.len();
        if n < 2 {
            return col[0];
        }
        // First index with t[i] >= t_s (numpy's searchsorted, side left).
        let i0 = t.partition_point(|&x| x < t_s);
        if i0 == 0 {
            return col[0];
        }
        if i0 == n {
            return col[n - 1];
        }
        match mode {
            Interpolation::Hold => {
                let mut i = i0 - 1;
                if after_event {
                    while i + 1 < n && (t[i + 1] < t_s || isclose(t_s, t[i + 1])) {
                        i += 1;
                    }
                }
                col[i]
            }
            Interpolation::Linear => {
                let mut i = i0;
                if isclose(t_s, t[i]) && i < n - 1 && isclose(t[i], t[i + 1]) {
                    if after_event {
                        while i < n - 1 && isclose(t[i], t[i + 1]) {
                            i += 1;
                        }
                    }
                    return col[i];
                }
                // t[i0 - 1] < t_s <= t[i0], so the interval is never empty.
                let (t0, t1) = (t[i0 - 1], t[i0]);
                let w0 = (t1 - t_s) / (t1 - t0);
                let w1 = 1.0 - w0;
                w0 * col[i0 - 1] + w1 * col[i0]
            }
        }
    }

    /// Times of the input events, sorted, as FMPy's `Input.findEvents`: every
    /// time given twice, and every row where a column marked `discrete`
    /// changes its value.
    pub fn events(&self, discrete: &[bool]) -> Vec<f64> {
        let t = &self.times_s;
        let mut ev = Vec::new();
        if t.len() >= 2 {
            for i in 0..t.len() - 1 {
                if t[i + 1] == t[i] {
                    ev.push(t[i]);
                }
            }
            for (col, _) in self.columns.iter().zip(discrete).filter(|(_, d)| **d) {
                for i in 0..t.len() - 1 {
                    if col[i + 1] != col[i] {
                        ev.push(t[i + 1]);
                    }
                }
            }
        }
        ev.sort_by(f64::total_cmp);
        ev.dedup();
        ev
    }
}

/// The first event after `t_s` (not within isclose of it), as FMPy's `Input.nextEvent`.
fn next_event(events: &[f64], t_s: f64) -> f64 {
    events
        .iter()
        .copied()
        .find(|&e| e > t_s && !isclose(e, t_s))
        .unwrap_or(f64::INFINITY)
}

/// What a recorded column holds, for writing it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValueKind {
    Real,
    /// Integers and enumerations.
    Integer,
    Boolean,
}

/// A recorded run: `rows[k][0]` is the time, then one value per name.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub names: Vec<String>,
    /// One per name (reals when empty).
    pub kinds: Vec<ValueKind>,
    pub rows: Vec<Vec<f64>>,
}

/// One CSV field of `v` written as `kind`.
pub fn format_value(v: f64, kind: ValueKind) -> String {
    match kind {
        ValueKind::Real => format!("{v:?}"),
        ValueKind::Integer if v.fract() == 0.0 && v.abs() < 1e15 => format!("{}", v as i64),
        ValueKind::Integer => format!("{v:?}"),
        ValueKind::Boolean => (if v != 0.0 { "true" } else { "false" }).to_string(),
    }
}

impl Trajectory {
    /// Write as CSV: header `time,<names>`, values as [`format_value`] writes them.
    /// The file is replaced atomically (a temporary file renamed over it).
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        crate::archive::write_replacing(path, |file| self.write_csv_to(file, path))
    }

    fn write_csv_to(&self, file: &mut std::fs::File, path: &Path) -> Result<()> {
        let mut w = std::io::BufWriter::new(file);
        let io = |e: std::io::Error| FmiError::io(path, e);
        let mut line = String::from("time");
        for n in &self.names {
            line.push(',');
            line.push_str(&csv_name(n));
        }
        writeln!(w, "{line}").map_err(io)?;
        for row in &self.rows {
            line.clear();
            line.push_str(&format!("{:?}", row[0]));
            for (j, v) in row[1..].iter().enumerate() {
                line.push(',');
                line.push_str(&format_value(*v, self.kinds.get(j).copied().unwrap_or(ValueKind::Real)));
            }
            writeln!(w, "{line}").map_err(io)?;
        }
        w.flush().map_err(io)?;
        Ok(())
    }

    /// Column of `name`, if recorded.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let j = self.names.iter().position(|n| n == name)? + 1;
        Some(self.rows.iter().map(|r| r[j]).collect())
    }
}

/// A variable name as a CSV field (quoted when it holds a comma or a quote).
fn csv_name(n: &str) -> String {
    if n.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", n.replace('"', "\"\""))
    } else {
        n.to_string()
    }
}

/// What the co-simulation loop needs of a slave: stepping to given
/// communication points, reading and writing several values at once.
pub trait Slave {
    /// The name for messages.
    fn slave_name(&self) -> String;
    /// The current communication point (absolute FMU time) [s].
    fn now_s(&self) -> f64;
    /// One fmi2DoStep from the current communication point to `t_next_s`.
    fn step_to(&mut self, t_next_s: f64) -> Result<StepEnd>;
    /// Set these (signal, value) pairs.
    fn set_values(&mut self, values: &[(usize, f64)]) -> Result<()>;
    /// Read these signals into `out` (cleared first).
    fn get_values(&mut self, signals: &[usize], out: &mut Vec<f64>) -> Result<()>;
    /// FMI 3.0 with Event Mode: whether the last step reported eventHandlingNeeded.
    fn event_pending(&self) -> bool {
        false
    }
    /// FMI 3.0 with Event Mode: Event Mode with `inputs`, the discrete-state
    /// update, Step Mode; true when the FMU asked to end the simulation.
    fn handle_event(&mut self, _inputs: &[(usize, f64)]) -> Result<bool> {
        Err(FmiError::Input {
            origin: self.slave_name(),
            message: "this FMU instance does not use Event Mode".into(),
        })
    }
}

impl Slave for FmuInstance {
    fn slave_name(&self) -> String {
        self.identity().name
    }

    fn now_s(&self) -> f64 {
        FmuInstance::now_s(self)
    }

    fn step_to(&mut self, t_next_s: f64) -> Result<StepEnd> {
        FmuInstance::step_to(self, t_next_s)
    }

    fn set_values(&mut self, values: &[(usize, f64)]) -> Result<()> {
        for &(s, v) in values {
            self.set(s, v).map_err(|e| FmiError::Variable {
                fmu: self.identity().name,
                name: self.signals()[s].name.clone(),
                message: e.0,
            })?;
        }
        Ok(())
    }

    fn get_values(&mut self, signals: &[usize], out: &mut Vec<f64>) -> Result<()> {
        out.clear();
        for &s in signals {
            let v = self.get(s).map_err(|e| FmiError::Variable {
                fmu: self.identity().name,
                name: self.signals()[s].name.clone(),
                message: e.0,
            })?;
            out.push(v);
        }
        Ok(())
    }

    fn event_pending(&self) -> bool {
        FmuInstance::event_pending(self)
    }

    fn handle_event(&mut self, inputs: &[(usize, f64)]) -> Result<bool> {
        FmuInstance::handle_event(self, inputs)
    }
}

/// The experiment: start, stop and communication step [s], and whether the
/// FMU can take steps of other sizes (`canHandleVariableCommunicationStepSize`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Experiment {
    pub start_s: f64,
    pub stop_s: f64,
    pub step_s: f64,
    pub variable_steps: bool,
    /// FMI 3.0: the instance uses Event Mode (FMPy's `use_event_mode`).
    pub event_mode: bool,
}

/// Inputs: table column j goes to signal `signals[j]`, read with `modes[j]`;
/// `discrete[j]` marks the columns whose changes are input events.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a> {
    pub table: &'a InputTable,
    pub signals: &'a [usize],
    pub modes: &'a [Interpolation],
    pub discrete: &'a [bool],
}

/// How a run ended.
#[derive(Debug)]
pub enum RunEnd {
    /// At the stop time.
    Completed,
    /// At the last grid point before the stop time: the FMU cannot take the
    /// shorter last step (no variable communication step size).
    GridEnd { at_s: f64 },
    /// The FMU ended the simulation itself; the last row is its last successful time.
    Terminated { at_s: f64 },
    /// A call failed; the trajectory holds the rows up to the failure.
    Failed(FmiError),
}

/// A recorded run and how it ended.
#[derive(Debug)]
pub struct Run {
    pub trajectory: Trajectory,
    pub end: RunEnd,
}

/// Run `slave` (initialized at `exp.start_s`) to `exp.stop_s` as FMPy's
/// co-simulation loop does (see the module doc), recording the signals
/// `record` (named `names`, written as `kinds`). Bad settings are an error;
/// a failure during the run is [`RunEnd::Failed`] with the rows so far.
pub fn simulate(
    slave: &mut dyn Slave,
    exp: &Experiment,
    input: Option<Inputs<'_>>,
    record: &[usize],
    names: Vec<String>,
    kinds: Vec<ValueKind>,
) -> Result<Run> {
    let bad = |message: String| FmiError::Input {
        origin: "simulate".into(),
        message,
    };
    let Experiment {
        start_s: t0,
        stop_s: stop,
        step_s: h,
        variable_steps,
        event_mode,
    } = *exp;
    if !(h.is_finite() && h > 0.0) {
        return Err(bad(format!("the step {h} s must be positive")));
    }
    if !t0.is_finite() {
        return Err(bad(format!("the start time {t0} s is not finite")));
    }
    if !(stop.is_finite() && stop >= t0) {
        return Err(bad(format!("the stop time {stop} s is before the start time {t0} s")));
    }
    let n_grid = ((stop - t0) / h).ceil();
    if n_grid > 1e9 {
        return Err(bad(format!(
            "{n_grid} steps of {h} s from {t0} s to {stop} s: more than 10^9 rows"
        )));
    }
    if slave.now_s().to_bits() != t0.to_bits() {
        return Err(bad(format!(
            "the FMU is at t = {} s, not at the start time {t0} s",
            slave.now_s()
        )));
    }
    let events = input.map(|i| i.table.events(i.discrete)).unwrap_or_default();
    let mut sets: Vec<(usize, f64)> = Vec::new();
    let mut apply = |slave: &mut dyn Slave, t: f64, after_event: bool| -> Result<()> {
        if let Some(inp) = input {
            sets.clear();
            for (j, (&s, &m)) in inp.signals.iter().zip(inp.modes).enumerate() {
                sets.push((s, inp.table.value(j, t, m, after_event)));
            }
            slave.set_values(&sets)?;
        }
        Ok(())
    };
    let mut rows: Vec<Vec<f64>> = Vec::with_capacity(n_grid as usize + 1);
    let mut values = Vec::with_capacity(record.len());
    let mut sample = |slave: &mut dyn Slave, t: f64, rows: &mut Vec<Vec<f64>>| -> Result<()> {
        slave.get_values(record, &mut values)?;
        let mut row = Vec::with_capacity(record.len() + 1);
        row.push(t);
        row.extend_from_slice(&values);
        rows.push(row);
        Ok(())
    };
    let run = |rows: Vec<Vec<f64>>, end: RunEnd| Run {
        trajectory: Trajectory {
            names: names.clone(),
            kinds: kinds.clone(),
            rows,
        },
        end,
    };
    let mut time = t0;
    // FMPy applies the inputs in initialization mode, before the jump at t_0.
    if let Err(e) = apply(slave, time, false).and_then(|_| sample(slave, time, &mut rows)) {
        return Ok(run(rows, RunEnd::Failed(e)));
    }
    let mut n_steps: u64 = 0;
    // FMI 3.0 with Event Mode: the inputs were set in the last Event Mode.
    let mut input_applied = false;
    let end = loop {
        if time > stop || isclose(time, stop) {
            break RunEnd::Completed;
        }
        let next_regular = t0 + (n_steps + 1) as f64 * h;
        let mut next = next_regular;
        let next_ev = next_event(&events, time);
        if variable_steps && next > next_ev && !isclose(next, next_ev) {
            next = next_ev;
        }
        if next > stop && !isclose(next, stop) {
            if variable_steps {
                next = stop;
            } else {
                break RunEnd::GridEnd { at_s: time };
            }
        }
        let input_event = isclose(next, next_ev);
        if !input_applied {
            if let Err(e) = apply(slave, time, !event_mode) {
                break RunEnd::Failed(e);
            }
        }
        match slave.step_to(next) {
            // The time reached: `next`, or earlier after an early return.
            Ok(StepEnd::Done) => time = slave.now_s(),
            Ok(StepEnd::Terminated { at_s }) => {
                break match sample(slave, at_s, &mut rows) {
                    Ok(()) => RunEnd::Terminated { at_s },
                    Err(e) => RunEnd::Failed(e),
                };
            }
            Err(e) => break RunEnd::Failed(e),
        }
        if let Err(e) = sample(slave, time, &mut rows) {
            break RunEnd::Failed(e);
        }
        input_applied = false;
        if event_mode && (input_event || slave.event_pending()) {
            let mut after = Vec::new();
            if let Some(inp) = input {
                for (j, (&s, &m)) in inp.signals.iter().zip(inp.modes).enumerate() {
                    after.push((s, inp.table.value(j, time, m, true)));
                }
            }
            match slave.handle_event(&after) {
                Ok(terminate) => {
                    if let Err(e) = sample(slave, time, &mut rows) {
                        break RunEnd::Failed(e);
                    }
                    if terminate {
                        break RunEnd::Terminated { at_s: time };
                    }
                }
                Err(e) => break RunEnd::Failed(e),
            }
            input_applied = true;
        }
        if isclose(time, next_regular) {
            n_steps += 1;
        }
    };
    Ok(run(rows, end))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_like_fmpy() {
        let t = InputTable::parse_csv("time,a\n0,0\n1,10\n3,30\n", "in.csv").unwrap();
        let lin = |x| t.value(0, x, Interpolation::Linear, true);
        assert_eq!(lin(-1.0), 0.0);
        assert_eq!(lin(0.5), 5.0);
        assert_eq!(lin(1.0), 10.0);
        assert_eq!(lin(2.0), 20.0);
        assert_eq!(lin(9.0), 30.0);
        let hold = |x, after| t.value(0, x, Interpolation::Hold, after);
        assert_eq!(hold(0.5, true), 0.0);
        assert_eq!(hold(1.0, true), 10.0);
        // Without after_event, FMPy holds the row before a row at that very time.
        assert_eq!(hold(1.0, false), 0.0);
        assert_eq!(hold(1.0 + 1e-12, true), 10.0);
        assert_eq!(hold(1.0 - 1e-12, true), 10.0, "within isclose of the row");
        assert_eq!(hold(2.9, true), 10.0);
    }

    #[test]
    fn a_repeated_time_is_a_jump() {
        let t = InputTable::parse_csv("time,u,n\n0,0,0\n1,1,0\n1,5,2\n2,5,2\n", "in.csv").unwrap();
        assert_eq!(t.value(0, 1.0, Interpolation::Linear, true), 5.0);
        assert_eq!(t.value(0, 1.0, Interpolation::Linear, false), 1.0);
        assert_eq!(t.value(0, 0.5, Interpolation::Linear, true), 0.5);
        assert_eq!(t.value(1, 1.0, Interpolation::Hold, true), 2.0);
        assert_eq!(t.value(1, 0.99, Interpolation::Hold, true), 0.0);
        assert_eq!(t.events(&[false, true]), vec![1.0]);
        assert_eq!(next_event(&t.events(&[false, false]), 0.5), 1.0);
        assert_eq!(next_event(&[1.0], 1.0), f64::INFINITY);
    }

    #[test]
    fn csv_errors_name_line_and_column() {
        let e = InputTable::parse_csv("t,a\n0,1\n", "in.csv").unwrap_err().to_string();
        assert!(e.contains("in.csv:1") && e.contains("'time'"), "{e}");
        let e = InputTable::parse_csv("time,a\n1,1\n0,2\n", "in.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("in.csv:3") && e.contains("before the previous"), "{e}");
        let e = InputTable::parse_csv("time,a\n0,x\n", "in.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("in.csv:2") && e.contains("column 'a'"), "{e}");
        let t = InputTable::parse_csv("time,b\n0,true\n1,False\n", "in.csv").unwrap();
        assert_eq!(t.columns[0], vec![1.0, 0.0]);
    }

    #[test]
    fn values_are_written_as_their_type() {
        assert_eq!(format_value(0.1, ValueKind::Real), "0.1");
        assert_eq!(format_value(3.0, ValueKind::Real), "3.0");
        assert_eq!(format_value(3.0, ValueKind::Integer), "3");
        assert_eq!(format_value(-2.0, ValueKind::Integer), "-2");
        assert_eq!(format_value(1.0, ValueKind::Boolean), "true");
        assert_eq!(format_value(0.0, ValueKind::Boolean), "false");
    }
}
