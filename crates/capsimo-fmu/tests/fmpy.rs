//! Third-party check: FMUs exported by capsimo (FMI 2.0 and FMI 3.0
//! co-simulation, every built-in model and the first-order test model),
//! simulated by FMPy and by our importer with the same step and inputs, agree
//! on every output column to 1e-9 relative, with an absolute floor of 1e-15
//! in each signal's SI unit (differences below it count as none: values near
//! zero, e.g. a fuel flow of 0 against 1e-300), and on the time column to
//! 1e-12 relative. Needs `.venv/bin/python` with FMPy (`bash
//! tests/fmpy/setup.sh`); without it the test fails (see `capsimo-testkit`
//! for the local skip).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::model::DynamicModel;
use capsimo_fmi::export::{export_fmu, locate_library, ExportOptions};
use capsimo_fmi::simulate::{simulate, Experiment, InputTable, Inputs, Interpolation, RunEnd, Trajectory, ValueKind};
use capsimo_fmi::{FmiVersion, Fmu, InstanceOptions};
use std::path::Path;
use std::process::Command;

use capsimo_testkit::{fmpy_python, repo_root};

/// Worst relative difference over every output and row; also checks shapes.
fn compare(ours: &Trajectory, theirs: &InputTable) -> f64 {
    assert_eq!(ours.names, theirs.names, "same output columns");
    assert_eq!(ours.rows.len(), theirs.times_s.len(), "same number of rows");
    // An empty comparison would pass without checking anything.
    assert!(!ours.names.is_empty() && ours.rows.len() > 10, "nothing to compare");
    let mut worst = 0.0f64;
    for (k, row) in ours.rows.iter().enumerate() {
        assert!(
            (row[0] - theirs.times_s[k]).abs() <= 1e-12 * row[0].abs().max(1.0),
            "time at row {k}"
        );
        for (j, name) in ours.names.iter().enumerate() {
            let (a, b) = (row[j + 1], theirs.columns[j][k]);
            let rel = (a - b).abs() / a.abs().max(b.abs()).max(1e-300);
            let rel = if (a - b).abs() < ABS_FLOOR { 0.0 } else { rel };
            assert!(
                rel <= 1e-9,
                "{name} at t = {} s: capsimo {a}, FMPy {b} (rel {rel:e})",
                row[0]
            );
            worst = worst.max(rel);
        }
    }
    worst
}

/// Absolute floor of the comparison, in the signal's SI unit.
const ABS_FLOOR: f64 = 1e-15;

fn check_source(
    py: &Path,
    source: &str,
    version: FmiVersion,
    input_csv: &str,
    stop: f64,
    step: f64,
    starts: &[(&str, f64)],
) {
    let dir = tempfile::tempdir().unwrap();
    let fmu_path = dir.path().join("m.fmu");
    export_fmu(&ExportOptions {
        source: source.into(),
        vehicle: None,
        library: locate_library().expect("libcapsimo_fmu.so next to the test binary"),
        out: fmu_path.clone(),
        version,
    })
    .unwrap();
    let input_path = dir.path().join("in.csv");
    std::fs::write(&input_path, input_csv).unwrap();
    let fmpy_out = dir.path().join("fmpy.csv");
    let mut cmd = Command::new(py);
    cmd.arg(repo_root().join("tests/fmpy/simulate.py"))
        .arg(&fmu_path)
        .args(["--stop-time", &stop.to_string(), "--step", &step.to_string()])
        .arg("--input")
        .arg(&input_path)
        .arg("--output")
        .arg(&fmpy_out);
    for (n, v) in starts {
        cmd.arg("--start").arg(format!("{n}={v:?}"));
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "FMPy failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs = InputTable::from_csv(&fmpy_out).unwrap();

    let fmu = Fmu::open(&fmu_path).unwrap();
    assert_eq!(fmu.description().version, version, "{source}: the FMU's FMI version");
    let mut m = fmu
        .instantiate(&InstanceOptions {
            starts: starts.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
            ..Default::default()
        })
        .unwrap();
    let table = InputTable::from_csv(&input_path).unwrap();
    let sigs: Vec<usize> = table.names.iter().map(|n| m.signal_index(n).unwrap()).collect();
    let modes = vec![Interpolation::Linear; sigs.len()];
    let discrete = vec![false; sigs.len()];
    let record: Vec<usize> = m
        .signals()
        .iter()
        .enumerate()
        .filter(|(_, s)| s.causality == capsimo::model::Causality::Output)
        .map(|(i, _)| i)
        .collect();
    let names = record.iter().map(|&i| m.signals()[i].name.clone()).collect();
    let exp = Experiment {
        start_s: 0.0,
        stop_s: stop,
        step_s: step,
        variable_steps: fmu.capabilities().can_handle_variable_communication_step_size,
        event_mode: false,
    };
    let inputs = Inputs {
        table: &table,
        signals: &sigs,
        modes: &modes,
        discrete: &discrete,
    };
    let run = simulate(
        &mut m,
        &exp,
        Some(inputs),
        &record,
        names,
        vec![ValueKind::Real; record.len()],
    )
    .unwrap();
    assert!(matches!(run.end, RunEnd::Completed), "{:?}", run.end);
    let ours = run.trajectory;
    let worst = compare(&ours, &theirs);
    println!(
        "{source} ({version:?}): capsimo importer vs FMPy: {} rows x {} outputs, worst relative difference {worst:e}",
        ours.rows.len(),
        ours.names.len()
    );
}

#[test]
fn fmpy_agrees_with_our_importer() {
    let Some(py) = capsimo_testkit::require_tool(
        "fmpy",
        fmpy_python(),
        "Make the venv with `bash tests/fmpy/setup.sh` (FMPy in .venv at the repository root); .ci/run does.",
    ) else {
        return;
    };
    let input = "time,speed_ref,wheel_load_force,slope_ref,ice_enable\n\
                 0,0,0,0,1\n5,12,100,0,1\n12,12,-300,0.02,1\n15,20,0,0.03,0\n22,5,50,-0.01,0\n30,0,0,0,1\n";
    for version in [FmiVersion::V2, FmiVersion::V3] {
        check_source(
            &py,
            "test:first-order",
            version,
            input,
            30.0,
            0.1,
            &[("soc_initial", 0.55), ("mass_kg", 1320.0)],
        );
    }
}

#[test]
fn fmpy_agrees_on_the_parallel_hev() {
    let Some(py) = capsimo_testkit::require_tool(
        "fmpy",
        fmpy_python(),
        "Make the venv with `bash tests/fmpy/setup.sh` (FMPy in .venv at the repository root); .ci/run does.",
    ) else {
        return;
    };
    let input = "time,speed_ref,slope_ref,wheel_load_force\n\
                 0,0,0,0\n8,10,0,0\n20,16,0.01,200\n30,16,0,0\n38,4,-0.01,0\n44,0,0,0\n";
    for version in [FmiVersion::V2, FmiVersion::V3] {
        check_source(
            &py,
            "builtin:parallel",
            version,
            input,
            50.0,
            0.1,
            &[("soc_initial", 0.6)],
        );
    }
}

/// The conventional car (an automatic with its torque converter on main):
/// both FMI versions against FMPy on a launch, a cruise with a hill and a stop.
#[test]
fn fmpy_agrees_on_the_conventional_car() {
    let Some(py) = capsimo_testkit::require_tool(
        "fmpy",
        fmpy_python(),
        "Make the venv with `bash tests/fmpy/setup.sh` (FMPy in .venv at the repository root); .ci/run does.",
    ) else {
        return;
    };
    let input = "time,speed_ref,slope_ref,wheel_load_force\n\
                 0,0,0,0\n10,14,0,0\n25,22,0.02,0\n35,22,-0.02,-200\n45,0,0,0\n";
    for version in [FmiVersion::V2, FmiVersion::V3] {
        check_source(&py, "builtin:conventional", version, input, 50.0, 0.1, &[]);
    }
}

/// Every built-in model has an FMPy check above.
#[test]
fn every_builtin_is_checked_against_fmpy() {
    let this = include_str!("fmpy.rs");
    for name in capsimo_vehicles::builtin_names() {
        assert!(
            this.contains(&format!("\"builtin:{name}\"")),
            "builtin:{name} has no FMPy comparison here"
        );
    }
}
