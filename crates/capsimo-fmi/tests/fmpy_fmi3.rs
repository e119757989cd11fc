//! FMI 3.0 co-simulation: capsimo's loop against FMPy's (`simulateCS` for
//! fmi3, FMPy 0.3.32) on a third-party-style FMU in C
//! (tests/fixtures/stepper3.c, built here with the system C compiler) that
//! uses every type FMI 3.0 adds, arrays, an internal time event, early
//! return, Event Mode and self-termination, and shows as outputs what the
//! master did. Both run the same FMU with the same inputs (Float64, Int32,
//! Boolean, Int8, Float32, with jumps and changes between grid points; an
//! array set by start values) and must give the same rows bit for bit, the
//! time column included — stronger than the 1e-9 relative the issue asks.
//! Also: FMU states move between instances, a clock and an array bound to a
//! scalar role are refused with errors naming the FMU and the variable.
//! Needs FMPy in `.venv` and a C compiler; the test fails without them (see
//! `capsimo-testkit` for the local skip).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

#[path = "common/cfmu.rs"]
mod cfmu;

use capsimo::model::{Binding, DynamicModel, InterfaceSpec, Role};
use capsimo_fmi::simulate::{simulate, Experiment, InputTable, Inputs, Interpolation, RunEnd, Slave, ValueKind};
use capsimo_fmi::worker::{WorkerCommand, WorkerInstance, WorkerOptions};
use capsimo_fmi::{Fmu, FmuFactory, InstanceOptions, VarType, Variability};
use std::path::{Path, PathBuf};
use std::process::Command;

use capsimo_testkit::{fmpy_python, repo_root};

fn tools() -> Option<(PathBuf, PathBuf)> {
    let py = capsimo_testkit::require_tool(
        "fmpy",
        fmpy_python(),
        "Make the venv with `bash tests/fmpy/setup.sh` (FMPy in .venv at the repository root); .ci/run does.",
    )?;
    Some((py, cfmu::cc()?))
}

/// The variables both record: FMPy's names (arrays whole) ...
const FMPY_RECORD: [&str; 15] = [
    "x", "count", "last_h", "t_now", "t_start", "tol", "events", "ticks", "y", "pair", "level", "early", "on", "neg",
    "big",
];
/// ... and capsimo's signals (arrays by element), in the same column order.
const RECORD: [&str; 16] = [
    "x", "count", "last_h", "t_now", "t_start", "tol", "events", "ticks", "y", "pair[1]", "pair[2]", "level", "early",
    "on", "neg", "big",
];

struct Case<'a> {
    fmu: &'a Path,
    stop: f64,
    step: f64,
    input: Option<&'a str>,
    /// Start values: (capsimo name, FMPy name, value text).
    starts: &'a [(&'a str, f64)],
    /// Array start values for FMPy, as "name=v1 v2 v3" (capsimo gets the elements).
    array_starts: &'a [(&'a str, &'a [f64])],
    early_return: bool,
    event_mode: bool,
}

impl Default for Case<'_> {
    fn default() -> Self {
        Case {
            fmu: Path::new(""),
            stop: 1.0,
            step: 0.1,
            input: None,
            starts: &[],
            array_starts: &[],
            early_return: false,
            event_mode: false,
        }
    }
}

fn fmpy_rows(py: &Path, dir: &Path, c: &Case<'_>) -> Vec<Vec<f64>> {
    let raw = dir.join("fmpy.f64");
    let mut cmd = Command::new(py);
    cmd.arg(repo_root().join("tests/fmpy/simulate.py"))
        .arg(c.fmu)
        .args(["--start-time", "0", "--stop-time", &format!("{:?}", c.stop)])
        .args(["--step", &format!("{:?}", c.step)]);
    if let Some(text) = c.input {
        let p = dir.join("in.csv");
        std::fs::write(&p, text).unwrap();
        cmd.arg("--input").arg(p);
    }
    for (n, v) in c.starts {
        cmd.arg("--start").arg(format!("{n}={v:?}"));
    }
    for (n, vs) in c.array_starts {
        let t: Vec<String> = vs.iter().map(|v| format!("{v:?}")).collect();
        cmd.arg("--start").arg(format!("{n}={}", t.join(" ")));
    }
    if c.early_return {
        cmd.arg("--early-return");
    }
    if c.event_mode {
        cmd.arg("--event-mode");
    }
    cmd.arg("--variables").arg(FMPY_RECORD.join(",")).arg("--raw").arg(&raw);
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "FMPy failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&raw).unwrap();
    let width = RECORD.len() + 1;
    let vals: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect();
    assert_eq!(vals.len() % width, 0);
    vals.chunks(width).map(<[f64]>::to_vec).collect()
}

enum Where {
    InProcess,
    Worker,
}

fn capsimo_run(c: &Case<'_>, place: Where) -> capsimo_fmi::simulate::Run {
    let fmu = Fmu::open(c.fmu).unwrap();
    let md = fmu.description().clone();
    let mut starts: Vec<(String, f64)> = c.starts.iter().map(|(n, v)| (n.to_string(), *v)).collect();
    for (n, vs) in c.array_starts {
        for (k, v) in vs.iter().enumerate() {
            starts.push((format!("{n}[{}]", k + 1), *v));
        }
    }
    let opts = WorkerOptions {
        starts,
        start_time_s: Some(0.0),
        stop_time_s: Some(c.stop),
        tolerance: None,
        early_return_allowed: c.early_return,
        event_mode_used: c.event_mode,
        ..Default::default()
    };
    let mut local;
    let mut worker;
    let slave: &mut dyn Slave = match place {
        Where::InProcess => {
            local = fmu.instantiate(&opts.instance_options()).unwrap();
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
            modes.push(if v.var_type.is_float() && v.variability == Variability::Continuous {
                Interpolation::Linear
            } else {
                Interpolation::Hold
            });
            discrete.push(matches!(v.variability, Variability::Discrete | Variability::Tunable));
        }
    }
    let record: Vec<usize> = RECORD
        .iter()
        .map(|n| fmu.signals().iter().position(|s| &s.name == n).unwrap())
        .collect();
    let kinds = RECORD
        .iter()
        .map(|n| match md.variable(n.split('[').next().unwrap()).unwrap().var_type {
            VarType::Boolean => ValueKind::Boolean,
            t if t.is_integer() => ValueKind::Integer,
            _ => ValueKind::Real,
        })
        .collect();
    let exp = Experiment {
        start_s: 0.0,
        stop_s: c.stop,
        step_s: c.step,
        variable_steps: fmu.capabilities().can_handle_variable_communication_step_size,
        event_mode: c.event_mode,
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

fn assert_same(ours: &[Vec<f64>], theirs: &[Vec<f64>], what: &str) {
    assert_eq!(ours.len(), theirs.len(), "{what}: number of rows");
    for (k, (a, b)) in ours.iter().zip(theirs).enumerate() {
        for (j, (x, y)) in a.iter().zip(b).enumerate() {
            let name = if j == 0 { "time" } else { RECORD[j - 1] };
            assert!(x == y, "{what}: row {k} {name}: capsimo {x:?}, FMPy {y:?}");
        }
    }
}

fn col(rows: &[Vec<f64>], name: &str) -> Vec<f64> {
    let j = RECORD.iter().position(|r| *r == name).unwrap() + 1;
    rows.iter().map(|r| r[j]).collect()
}

/// A Float64 ramp with a jump at 0.35 s, an Int32 and an Int8 that change
/// between grid points, a Boolean that jumps at 0.7 s, a Float32 ramp (values
/// exact in single precision, as FMPy keeps its table in the input's type).
const INPUT: &str = "time,u,n,b,k8,f32\n0,0,0,1,0,0\n0.35,1.75,0,1,0,0.5\n0.35,-1,1,1,2,0.5\n0.52,0,1,1,2,0.25\n\
                     0.7,0.5,2,1,-3,0.25\n0.7,0.5,2,0,-3,0.25\n0.93,1,3,0,-3,1.5\n1.2,2,3,1,5,1.5\n";

#[test]
fn typed_inputs_arrays_and_jumps_step_as_in_fmpy() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    for variable in [true, false] {
        let fmu = cfmu::stepper3_fmu(&cc, dir.path(), variable, "", "", "");
        let case = Case {
            fmu: &fmu,
            stop: 1.5,
            step: 0.1,
            input: Some(INPUT),
            starts: &[("a", 2.0)],
            array_starts: &[("w", &[0.5, -0.25, 1.0])],
            ..Default::default()
        };
        let theirs = fmpy_rows(&py, dir.path(), &case);
        for place in [Where::InProcess, Where::Worker] {
            let run = capsimo_run(&case, place);
            assert!(matches!(run.end, RunEnd::Completed), "{:?}", run.end);
            assert_same(&run.trajectory.rows, &theirs, &format!("variable step {variable}"));
        }
        assert_eq!(
            col(&theirs, "pair[2]").last(),
            Some(&1.25),
            "the array start values reached the FMU"
        );
        let rows = theirs.len();
        assert_eq!(
            rows,
            if variable { 16 + 2 } else { 16 },
            "rows (events between grid points)"
        );
    }
}

#[test]
fn internal_events_early_return_and_event_mode_as_in_fmpy() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = cfmu::stepper3_fmu(&cc, dir.path(), true, "", "", "");
    for (early_return, event_mode) in [(false, false), (true, false), (false, true), (true, true)] {
        let case = Case {
            fmu: &fmu,
            stop: 1.0,
            step: 0.1,
            input: Some(INPUT),
            starts: &[("t_event", 0.25), ("period", 0.3)],
            early_return,
            event_mode,
            ..Default::default()
        };
        let theirs = fmpy_rows(&py, dir.path(), &case);
        for place in [Where::InProcess, Where::Worker] {
            let run = capsimo_run(&case, place);
            assert!(matches!(run.end, RunEnd::Completed), "{:?}", run.end);
            assert_same(
                &run.trajectory.rows,
                &theirs,
                &format!("early return {early_return}, event mode {event_mode}"),
            );
        }
        // Ticks at 0.25, 0.55, 0.85; early returns stop at each of them.
        assert_eq!(col(&theirs, "ticks").last(), Some(&3.0));
        assert_eq!(
            col(&theirs, "early").last(),
            Some(&if early_return { 3.0 } else { 0.0 })
        );
        let times: Vec<f64> = theirs.iter().map(|r| r[0]).collect();
        assert_eq!(times.contains(&0.25), early_return, "a row at the early return");
    }
}

#[test]
fn an_fmu_that_sets_terminate_simulation_ends_the_run_normally() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = cfmu::stepper3_fmu(&cc, dir.path(), true, "", "", "");
    for early_return in [false, true] {
        let case = Case {
            fmu: &fmu,
            stop: 2.0,
            step: 0.1,
            input: Some(INPUT),
            starts: &[("t_end", 0.77)],
            early_return,
            ..Default::default()
        };
        let theirs = fmpy_rows(&py, dir.path(), &case);
        for place in [Where::InProcess, Where::Worker] {
            let run = capsimo_run(&case, place);
            assert!(matches!(run.end, RunEnd::Terminated { .. }), "{:?}", run.end);
            assert_same(&run.trajectory.rows, &theirs, "terminateSimulation");
        }
        // Without early return the step that passes t_end completes (0.8); with it the FMU stops at 0.77.
        assert_eq!(theirs.last().unwrap()[0], if early_return { 0.77 } else { 0.8 });
    }
}

/// capsimo's guarantees beyond FMPy (which raises on any fmi3Discard): a
/// Discard with terminateSimulation ends the run normally at the
/// lastSuccessfulTime; a Discard without it fails with the rows so far.
#[test]
fn discard_with_and_without_termination() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = cfmu::stepper3_fmu(&cc, dir.path(), true, "", "", "");
    let case = Case {
        fmu: &fmu,
        stop: 2.0,
        step: 0.1,
        starts: &[("t_end", 0.77), ("end_mode", 1.0)],
        ..Default::default()
    };
    for place in [Where::InProcess, Where::Worker] {
        let run = capsimo_run(&case, place);
        assert!(
            matches!(run.end, RunEnd::Terminated { at_s } if at_s == 0.77),
            "{:?}",
            run.end
        );
        assert_eq!(run.trajectory.rows.last().unwrap()[0], 0.77);
    }
    let case = Case {
        fmu: &fmu,
        stop: 2.0,
        step: 0.1,
        starts: &[("t_discard", 0.45)],
        ..Default::default()
    };
    for place in [Where::InProcess, Where::Worker] {
        let run = capsimo_run(&case, place);
        let RunEnd::Failed(e) = &run.end else {
            panic!("{:?}", run.end)
        };
        let e = e.to_string();
        assert!(
            e.contains("FMU 'stepper3'") && e.contains("fmi3DoStep returned fmi3Discard") && e.contains("step refused"),
            "{e}"
        );
        assert_eq!(run.trajectory.rows.len(), 5);
    }
}

#[test]
fn fmu_states_move_between_instances_and_errors_name_the_variable() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = cfmu::stepper3_fmu(&cc, dir.path(), true, "", "", "");
    let fmu = Fmu::open(&path).unwrap();
    let opts = InstanceOptions {
        starts: vec![("w[2]".into(), 1.5)],
        ..Default::default()
    };
    let mut a = fmu.instantiate(&opts).unwrap();
    let mut b = fmu.instantiate(&opts).unwrap();
    let (x, u, k8) = (
        a.signal_index("x").unwrap(),
        a.signal_index("u").unwrap(),
        a.signal_index("k8").unwrap(),
    );
    a.set(u, 2.0).unwrap();
    for _ in 0..5 {
        a.step(0.1).unwrap();
    }
    let snap = a.save_state().unwrap();
    b.restore_state(&snap).unwrap();
    assert_eq!((b.time(), b.get(x).unwrap()), (a.time(), a.get(x).unwrap()));
    a.step(0.1).unwrap();
    b.step(0.1).unwrap();
    assert_eq!(a.get(x).unwrap(), b.get(x).unwrap());
    // typed values are checked against their type
    let e = a.set(k8, 200.0).unwrap_err().0;
    assert!(e.contains("'k8'") && e.contains("Int8"), "{e}");
    let e = fmu
        .instantiate(&InstanceOptions {
            starts: vec![("a".into(), 1000.0)],
            ..Default::default()
        })
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("variable 'a'") && e.contains("above its max = 100"), "{e}");
}

#[test]
fn an_fmu_that_needs_clocks_is_refused_naming_the_clock() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let clock = r#"<Clock name="tick" valueReference="28" causality="input" intervalVariability="periodic"/>
    <Float64 name="sampled" valueReference="29" causality="output" variability="discrete" clocks="28" initial="calculated"/>"#;
    let path = cfmu::stepper3_fmu(&cc, dir.path(), true, "", clock, "-clock");
    let fmu = Fmu::open(&path).unwrap();
    assert_eq!(fmu.description().clocks().count(), 1);
    let e = fmu.instantiate(&InstanceOptions::default()).err().unwrap().to_string();
    assert!(
        e.contains("FMU 'stepper3'") && e.contains("variable 'tick'") && e.contains("Clock") && e.contains("sampled"),
        "{e}"
    );
    let cmd = WorkerCommand {
        program: PathBuf::from(env!("CARGO_BIN_EXE_capsimo-fmi-worker")),
        args: vec![],
    };
    let e = WorkerInstance::spawn_with(&path, &cmd, &WorkerOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("variable 'tick'"), "{e}");
}

#[test]
fn an_array_bound_to_a_scalar_role_is_refused_naming_it() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = cfmu::stepper3_fmu(&cc, dir.path(), true, "", "", "");
    let fmu = Fmu::open(&path).unwrap();
    let spec = InterfaceSpec::default().with(Role::SpeedRef, Binding::new("w"));
    let e = FmuFactory::new(fmu.clone(), InstanceOptions::default(), spec.clone())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("FMU 'stepper3'")
            && e.contains("variable 'w'")
            && e.contains("Float64[3]")
            && e.contains("speed_ref")
            && e.contains("'w[1]'"),
        "{e}"
    );
    let cmd = WorkerCommand {
        program: PathBuf::from(env!("CARGO_BIN_EXE_capsimo-fmi-worker")),
        args: vec![],
    };
    let e = capsimo_fmi::worker::WorkerFactory::new(&path, cmd, Vec::new(), spec)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("variable 'w'") && e.contains("speed_ref"), "{e}");
    // One element of it is a scalar input.
    let ok = InterfaceSpec::default().with(Role::SpeedRef, Binding::new("w[2]"));
    FmuFactory::new(fmu, InstanceOptions::default(), ok).unwrap();
}
