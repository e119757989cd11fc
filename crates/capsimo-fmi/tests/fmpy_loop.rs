//! capsimo's co-simulation loop against FMPy's on a third-party-style FMU in
//! C (tests/fixtures/stepper.c, built here with the system C compiler) whose
//! outputs show everything the master does: every communication point and
//! step size, the start time and tolerance it was set up with. Both run the
//! same FMU with the same inputs — real, integer and boolean, with jumps (a
//! repeated time) and changes between grid points — and must give the same
//! rows bit for bit, the time column included: with and without
//! canHandleVariableCommunicationStepSize, when the FMU ends the simulation
//! itself, with the DefaultExperiment's settings, and over 2·10^6 steps.
//! Needs FMPy in `.venv` (`bash tests/fmpy/setup.sh`) and a C compiler; the
//! test fails without them (see `capsimo-testkit` for the local skip).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

#[path = "common/cfmu.rs"]
mod cfmu;

use capsimo::model::DynamicModel;
use capsimo_fmi::simulate::{simulate, Experiment, InputTable, Inputs, Interpolation, RunEnd, Slave, ValueKind};
use capsimo_fmi::worker::{WorkerCommand, WorkerInstance, WorkerOptions};
use capsimo_fmi::{Fmu, InstanceOptions, VarType, Variability};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use capsimo_testkit::{fmpy_python, repo_root};

fn tools() -> Option<(PathBuf, PathBuf)> {
    let py = capsimo_testkit::require_tool(
        "fmpy",
        fmpy_python(),
        "Make the venv with `bash tests/fmpy/setup.sh` (FMPy in .venv at the repository root); .ci/run does.",
    )?;
    Some((py, cfmu::cc()?))
}

/// The variables both tools record, in this order.
const RECORD: [&str; 10] = [
    "x", "count", "last_h", "t_now", "on", "level", "y", "t_start", "tol", "events",
];

struct Case<'a> {
    fmu: &'a Path,
    start: Option<f64>,
    stop: Option<f64>,
    step: Option<f64>,
    input: Option<&'a str>,
    starts: &'a [(&'a str, f64)],
}

/// FMPy's rows: `--raw` output (time and RECORD as float64), and its wall time.
fn fmpy_rows(py: &Path, dir: &Path, c: &Case<'_>) -> (Vec<Vec<f64>>, f64) {
    let (rows, _, wall) = fmpy_run(py, dir, c, &RECORD, &[]);
    (rows, wall)
}

/// FMPy's rows of time and `variables`, the values of `finals` at the end
/// (name, text as simulate.py writes it), and the wall time of the script.
fn fmpy_run(
    py: &Path,
    dir: &Path,
    c: &Case<'_>,
    variables: &[&str],
    finals: &[&str],
) -> (Vec<Vec<f64>>, Vec<(String, String)>, f64) {
    let raw = dir.join("fmpy.f64");
    let mut cmd = Command::new(py);
    cmd.arg(repo_root().join("tests/fmpy/simulate.py")).arg(c.fmu);
    for (flag, v) in [("--start-time", c.start), ("--stop-time", c.stop), ("--step", c.step)] {
        if let Some(v) = v {
            cmd.arg(flag).arg(format!("{v:?}"));
        }
    }
    if let Some(text) = c.input {
        let p = dir.join("in.csv");
        std::fs::write(&p, text).unwrap();
        cmd.arg("--input").arg(p);
    }
    for (n, v) in c.starts {
        cmd.arg("--start").arg(format!("{n}={v:?}"));
    }
    cmd.arg("--variables").arg(variables.join(",")).arg("--raw").arg(&raw);
    if !finals.is_empty() {
        cmd.arg("--final").arg(finals.join(","));
    }
    let t = Instant::now();
    let out = cmd.output().unwrap();
    let wall = t.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "FMPy failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&raw).unwrap();
    let width = variables.len() + 1;
    let vals: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect();
    assert_eq!(vals.len() % width, 0);
    let finals = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_once(','))
        .map(|(n, v)| (n.to_string(), v.to_string()))
        .collect();
    (vals.chunks(width).map(<[f64]>::to_vec).collect(), finals, wall)
}

enum Where {
    InProcess,
    Worker,
}

/// capsimo's run of the same case, as `capsimo fmu simulate` sets it up.
fn capsimo_run(c: &Case<'_>, place: Where) -> capsimo_fmi::simulate::Run {
    let fmu = Fmu::open(c.fmu).unwrap();
    let md = fmu.description().clone();
    let de = md.default_experiment;
    let start = c.start.or(de.start_time_s).unwrap_or(0.0);
    let stop = c.stop.or(de.stop_time_s).unwrap();
    let step = c.step.or(de.step_size_s).unwrap();
    let opts = WorkerOptions {
        starts: c.starts.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        start_time_s: Some(start),
        stop_time_s: Some(stop),
        tolerance: de.tolerance,
        ..Default::default()
    };
    let mut local;
    let mut worker;
    let slave: &mut dyn Slave = match place {
        Where::InProcess => {
            local = fmu
                .instantiate(&InstanceOptions {
                    starts: opts.starts.clone(),
                    start_time_s: opts.start_time_s,
                    stop_time_s: opts.stop_time_s,
                    tolerance: opts.tolerance,
                    ..Default::default()
                })
                .unwrap();
            &mut local
        }
        Where::Worker => {
            let cmd = WorkerCommand {
                program: PathBuf::from(env!("CARGO_BIN_EXE_capsimo-fmi-worker")),
                args: vec![],
            };
            worker = WorkerInstance::spawn_with(c.fmu, &cmd, &opts).unwrap();
            &mut worker
        }
    };
    let table = c.input.map(|t| InputTable::parse_csv(t, "in.csv").unwrap());
    let (mut sigs, mut modes, mut discrete) = (Vec::new(), Vec::new(), Vec::new());
    if let Some(t) = &table {
        for n in &t.names {
            let v = md.variable(n).unwrap();
            sigs.push(fmu.signals().iter().position(|s| &s.name == n).unwrap());
            modes.push(
                if v.var_type == VarType::Real && v.variability == Variability::Continuous {
                    Interpolation::Linear
                } else {
                    Interpolation::Hold
                },
            );
            discrete.push(matches!(v.variability, Variability::Discrete | Variability::Tunable));
        }
    }
    let record: Vec<usize> = RECORD
        .iter()
        .map(|n| fmu.signals().iter().position(|s| &s.name == n).unwrap())
        .collect();
    let kinds = RECORD
        .iter()
        .map(|n| match md.variable(n).unwrap().var_type {
            VarType::Boolean => ValueKind::Boolean,
            VarType::Integer | VarType::Enumeration => ValueKind::Integer,
            _ => ValueKind::Real,
        })
        .collect();
    let exp = Experiment {
        start_s: start,
        stop_s: stop,
        step_s: step,
        variable_steps: md.co_simulation.unwrap().can_handle_variable_communication_step_size,
        event_mode: false,
    };
    simulate(
        slave,
        &exp,
        table.as_ref().map(|t| Inputs {
            table: t,
            signals: &sigs,
            modes: &modes,
            discrete: &discrete,
        }),
        &record,
        RECORD.iter().map(|s| s.to_string()).collect(),
        kinds,
    )
    .unwrap()
}

/// Every row and value equal to the bit (-0.0 and 0.0 alike).
fn assert_same(ours: &[Vec<f64>], theirs: &[Vec<f64>], what: &str) {
    assert_eq!(ours.len(), theirs.len(), "{what}: number of rows");
    for (k, (a, b)) in ours.iter().zip(theirs).enumerate() {
        for (j, (x, y)) in a.iter().zip(b).enumerate() {
            let name = if j == 0 { "time" } else { RECORD[j - 1] };
            assert!(x == y, "{what}: row {k} {name}: capsimo {x:?}, FMPy {y:?}");
        }
    }
}

/// A real input ramp with a jump at 0.35 s (given twice), an integer input that
/// changes between grid points, a boolean that jumps at 0.7 s.
const INPUT: &str =
    "time,u,n,b\n0,0,0,1\n0.35,1.75,0,1\n0.35,-1,1,1\n0.52,0,1,1\n0.7,0.5,2,1\n0.7,0.5,2,0\n0.93,1,3,0\n1.2,2,3,1\n";

#[test]
fn inputs_with_jumps_between_grid_points_step_as_in_fmpy() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    for variable in [true, false] {
        let fmu = cfmu::stepper_fmu(&cc, dir.path(), variable, "");
        let case = Case {
            fmu: &fmu,
            start: Some(0.0),
            stop: Some(1.5),
            step: Some(0.1),
            input: Some(INPUT),
            starts: &[("a", 2.0)],
        };
        let (theirs, _) = fmpy_rows(&py, dir.path(), &case);
        for place in [Where::InProcess, Where::Worker] {
            let run = capsimo_run(&case, place);
            assert!(matches!(run.end, RunEnd::Completed), "{:?}", run.end);
            assert_same(&run.trajectory.rows, &theirs, &format!("variable step {variable}"));
        }
        let events = *theirs.last().unwrap().last().unwrap();
        let rows = theirs.len();
        if variable {
            // 15 grid steps plus a stop at each event off the grid: the jump
            // at 0.35 and the change of n at 0.93 (0.7 and 1.2 are on the grid,
            // 0.52 only bends the ramp of the continuous u).
            assert_eq!(rows, 16 + 2, "rows");
            assert!(events > 0.0, "steps of other sizes were taken");
        } else {
            assert_eq!((rows, events), (16, 0.0), "the grid is held");
        }
    }
}

#[test]
fn an_fmu_that_ends_the_simulation_itself_ends_the_run_normally() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    for variable in [true, false] {
        let fmu = cfmu::stepper_fmu(&cc, dir.path(), variable, "");
        let case = Case {
            fmu: &fmu,
            start: Some(0.0),
            stop: Some(2.0),
            step: Some(0.1),
            input: Some(INPUT),
            starts: &[("t_end", 0.77)],
        };
        let (theirs, _) = fmpy_rows(&py, dir.path(), &case);
        for place in [Where::InProcess, Where::Worker] {
            let run = capsimo_run(&case, place);
            assert!(
                matches!(run.end, RunEnd::Terminated { at_s } if at_s == 0.77),
                "{:?}",
                run.end
            );
            assert_same(&run.trajectory.rows, &theirs, "self-terminating");
        }
        assert_eq!(
            theirs.last().unwrap()[0],
            0.77,
            "the last row is at the last successful time"
        );
    }
}

#[test]
fn a_discarded_step_fails_the_run_but_keeps_its_rows() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = cfmu::stepper_fmu(&cc, dir.path(), true, "");
    let case = Case {
        fmu: &fmu,
        start: Some(0.0),
        stop: Some(2.0),
        step: Some(0.1),
        input: None,
        starts: &[("t_discard", 0.45)],
    };
    for place in [Where::InProcess, Where::Worker] {
        let run = capsimo_run(&case, place);
        let RunEnd::Failed(e) = &run.end else {
            panic!("{:?}", run.end)
        };
        let e = e.to_string();
        assert!(
            e.contains("fmi2DoStep returned fmi2Discard") && e.contains("step refused"),
            "{e}"
        );
        // t = 0 and the four steps before the refused one
        assert_eq!(run.trajectory.rows.len(), 5);
        assert_eq!(run.trajectory.rows[4][0], 0.4);
    }
}

#[test]
fn the_default_experiment_sets_start_stop_step_and_tolerance() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let de = r#"<DefaultExperiment startTime="0.25" stopTime="3.25" tolerance="1e-07" stepSize="0.01"/>"#;
    let fmu = cfmu::stepper_fmu(&cc, dir.path(), false, de);
    let case = Case {
        fmu: &fmu,
        start: None,
        stop: None,
        step: None,
        input: Some(INPUT),
        starts: &[],
    };
    let (theirs, _) = fmpy_rows(&py, dir.path(), &case);
    let run = capsimo_run(&case, Where::InProcess);
    assert_same(&run.trajectory.rows, &theirs, "DefaultExperiment");
    let last = theirs.last().unwrap();
    assert_eq!((theirs.len(), last[0]), (301, 3.25));
    assert_eq!(
        (last[8], last[9]),
        (0.25, 1e-7),
        "t_start and tol the FMU was set up with"
    );
}

/// FMPy's loop costs about 16 µs a step here when it records nothing but the
/// time (30 µs with one variable, 120 µs with inputs and three types), so the
/// long run compares the time column of every row, and the FMU's state after
/// the last step, which sums up every step it was given: its count of steps,
/// the last step size, its own time, the state x integrated step by step, and
/// the number of steps of another size than the first.
#[test]
fn two_million_steps_on_the_same_time_grid_as_fmpy() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = cfmu::stepper_fmu(&cc, dir.path(), false, "");
    // h = 0.1 is not a binary fraction: an accumulated t would drift from k·h.
    let n = 2_000_000u32;
    let case = Case {
        fmu: &fmu,
        start: Some(0.0),
        stop: Some(f64::from(n) * 0.1),
        step: Some(0.1),
        input: None,
        starts: &[("a", 0.01)],
    };
    let finals = ["x", "count", "last_h", "t_now", "events"];
    let (theirs, their_finals, fmpy_wall) = fmpy_run(&py, dir.path(), &case, &[], &finals);
    let t = Instant::now();
    let run = capsimo_run(&case, Where::InProcess);
    let ours_wall = t.elapsed().as_secs_f64();
    assert!(matches!(run.end, RunEnd::Completed), "{:?}", run.end);
    let rows = &run.trajectory.rows;
    assert_eq!(theirs.len(), n as usize + 1);
    assert_eq!(rows.len(), theirs.len());
    for (k, (a, b)) in rows.iter().zip(&theirs).enumerate() {
        assert!(a[0] == b[0], "time of row {k}: capsimo {:?}, FMPy {:?}", a[0], b[0]);
    }
    let last = rows.last().unwrap();
    assert_eq!(their_finals.len(), finals.len(), "{their_finals:?}");
    for (name, text) in &their_finals {
        let j = RECORD.iter().position(|r| r == name).unwrap();
        let ours = capsimo_fmi::simulate::format_value(last[j + 1], run.trajectory.kinds[j]);
        assert_eq!(&ours, text, "{name} after {n} steps");
    }
    let mut acc = 0.0f64;
    for _ in 0..n {
        acc += 0.1;
    }
    assert_ne!(acc, last[0], "an accumulated time would differ");
    println!("{n} steps: FMPy {fmpy_wall:.1} s (whole script), capsimo in process {ours_wall:.1} s");
}

#[test]
fn start_values_outside_min_max_are_refused() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = Fmu::open(cfmu::stepper_fmu(&cc, dir.path(), true, "")).unwrap();
    let e = fmu
        .instantiate(&InstanceOptions {
            starts: vec![("a".into(), 1000.0)],
            ..Default::default()
        })
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("variable 'a'") && e.contains("start value 1000 is above its max = 100"),
        "{e}"
    );
    let mut m = fmu.instantiate(&InstanceOptions::default()).unwrap();
    let a = m.signal_index("a").unwrap();
    let e = m.set(a, 0.001).unwrap_err().0;
    assert!(e.contains("below its min = 0.01"), "{e}");
}
