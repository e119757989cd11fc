//! `capsimo fmu simulate|info` on third-party-style FMUs written in C
//! (crates/capsimo-fmi/tests/fixtures, built here with the system C
//! compiler), as a user runs them: a binary that crashes and one that is
//! truncated end the command with exit 1 and a message naming the FMU, and
//! leave no unpacked folder behind (the child's TMPDIR is checked); an FMU that
//! ends the simulation itself ends it normally with a note; a step that fails
//! still writes the rows computed before; integers and booleans are written
//! as such; the DefaultExperiment fills in what is not given; no message
//! says its prefix or its OS error twice.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

#[path = "../../capsimo-fmi/tests/common/cfmu.rs"]
mod cfmu;

use std::path::Path;
use std::process::{Command, Output};

/// `capsimo args...` with its own empty TMPDIR `tmp`.
fn capsimo_in(tmp: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_capsimo"))
        .args(args)
        .env("TMPDIR", tmp)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Whatever is left in the child's temporary directory.
fn leftovers(tmp: &Path) -> Vec<String> {
    std::fs::read_dir(tmp)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect()
}

fn fresh_tmp(dir: &Path, name: &str) -> std::path::PathBuf {
    let t = dir.join(name);
    std::fs::create_dir(&t).unwrap();
    t
}

#[test]
fn a_crashing_or_truncated_binary_is_an_error_naming_the_fmu_and_leaves_no_folder() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let crash = cfmu::faulty_fmu(&cc, dir.path(), cfmu::FAULTY_GUID, false, "linux64");
    let out = dir.path().join("out.csv");
    let tmp = fresh_tmp(dir.path(), "t1");
    let o = capsimo_in(
        &tmp,
        &[
            "fmu",
            "simulate",
            crash.to_str().unwrap(),
            "--stop-time",
            "1",
            "--step",
            "0.1",
            "--start",
            "fault_mode=3",
            "--start",
            "fault_time=0.35",
            "-o",
            out.to_str().unwrap(),
        ],
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("FMU 'faulty'") && e.contains("SIGSEGV"), "{e}");
    // t_3 = 0 + 3·0.1, as FMPy computes it
    assert!(
        e.contains("the simulation failed at t = 0.30000000000000004 s; 4 rows"),
        "{e}"
    );
    let error = e.lines().find(|l| l.starts_with("error:")).unwrap();
    assert_eq!(error.matches("faulty").count(), 1, "named once: {error}");
    assert_eq!(
        std::fs::read_to_string(&out).unwrap().lines().count(),
        5,
        "header and the rows before the crash"
    );
    assert!(leftovers(&tmp).is_empty(), "left in TMPDIR: {:?}", leftovers(&tmp));

    let cut = cfmu::truncated_fmu(&cc, dir.path());
    for args in [
        vec![
            "fmu",
            "simulate",
            cut.to_str().unwrap(),
            "--stop-time",
            "1",
            "--step",
            "0.1",
            "-o",
            out.to_str().unwrap(),
        ],
        vec!["fmu", "info", cut.to_str().unwrap()],
    ] {
        let tmp = fresh_tmp(dir.path(), &format!("t-{}", args[1]));
        let o = capsimo_in(&tmp, &args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{}: {e}", args[1]);
        assert!(
            e.contains("FMU 'faulty'") && e.contains("truncated.fmu"),
            "{}: {e}",
            args[1]
        );
        assert!(
            e.contains("loading its binary") || e.contains("cannot load"),
            "{}: {e}",
            args[1]
        );
        assert!(
            leftovers(&tmp).is_empty(),
            "{}: left in TMPDIR: {:?}",
            args[1],
            leftovers(&tmp)
        );
    }
}

#[test]
fn an_fmu_that_ends_the_simulation_itself_ends_the_command_normally() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = cfmu::stepper_fmu(&cc, dir.path(), true, "");
    let out = dir.path().join("out.csv");
    let tmp = fresh_tmp(dir.path(), "t");
    let args = |extra: &[&str]| {
        let mut a = vec![
            "fmu",
            "simulate",
            fmu.to_str().unwrap(),
            "--stop-time",
            "2",
            "--step",
            "0.1",
        ];
        a.extend_from_slice(extra);
        a.extend_from_slice(&["-o", out.to_str().unwrap()]);
        a.into_iter().map(str::to_string).collect::<Vec<_>>()
    };
    for extra in [&[][..], &["--in-process"][..]] {
        let mut a = args(&["--start", "t_end=0.77"]);
        a.extend(extra.iter().map(|s| s.to_string()));
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        let o = capsimo_in(&tmp, &a);
        let e = stderr(&o);
        assert!(o.status.success(), "{e}");
        assert!(e.contains("ended the simulation itself at t = 0.77 s"), "{e}");
        let text = std::fs::read_to_string(&out).unwrap();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let last: Vec<&str> = text.lines().last().unwrap().split(',').collect();
        let col = |n: &str| last[header.iter().position(|h| *h == n).unwrap()];
        assert_eq!((col("time"), col("count"), col("on")), ("0.77", "8", "true"), "{text}");
        assert_eq!(text.lines().count(), 1 + 9, "t = 0, seven grid steps and the cut step");
    }
    assert!(leftovers(&tmp).is_empty(), "left in TMPDIR: {:?}", leftovers(&tmp));

    // A refused step (Discard, not terminated): exit 1, the rows before it written.
    let o = capsimo_in(
        &tmp,
        &args(&["--start", "t_discard=0.45"])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("fmi2DoStep returned fmi2Discard") && e.contains("5 rows"),
        "{e}"
    );
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 6);
    assert_eq!(e.matches("fmi2DoStep returned").count(), 1, "said once: {e}");
    assert_eq!(e.matches("stepper").count(), 1, "named once: {e}");
}

#[test]
fn defaults_come_from_the_default_experiment() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let de = r#"<DefaultExperiment startTime="0.5" stopTime="1.5" stepSize="0.25" tolerance="1e-6"/>"#;
    let fmu = cfmu::stepper_fmu(&cc, dir.path(), false, de);
    let out = dir.path().join("out.csv");
    let tmp = fresh_tmp(dir.path(), "t");
    let o = capsimo_in(
        &tmp,
        &["fmu", "simulate", fmu.to_str().unwrap(), "-o", out.to_str().unwrap()],
    );
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("from the FMU's DefaultExperiment: start 0.5 s, stop 1.5 s, step 0.25 s, tolerance 0.000001"),
        "{e}"
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let times: Vec<&str> = text.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(times, ["0.5", "0.75", "1.0", "1.25", "1.5"]);
    // Without a stop time anywhere: a clear error.
    let plain = cfmu::stepper_fmu(&cc, &fresh_tmp(dir.path(), "p"), false, "");
    let o = capsimo_in(
        &tmp,
        &["fmu", "simulate", plain.to_str().unwrap(), "-o", out.to_str().unwrap()],
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("no --stop-time given and the FMU's DefaultExperiment has no stopTime"),
        "{e}"
    );
    // A start value outside the variable's range.
    let o = capsimo_in(
        &tmp,
        &[
            "fmu",
            "simulate",
            fmu.to_str().unwrap(),
            "--start",
            "a=1000",
            "-o",
            out.to_str().unwrap(),
        ],
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("variable 'a'") && e.contains("above its max = 100"), "{e}");
    assert!(leftovers(&tmp).is_empty(), "left in TMPDIR: {:?}", leftovers(&tmp));
}

#[test]
fn info_loads_the_binary_and_messages_say_things_once() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = cfmu::stepper_fmu(&cc, dir.path(), true, "");
    let tmp = fresh_tmp(dir.path(), "t");
    let o = capsimo_in(&tmp, &["fmu", "info", fmu.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        text.contains("binary: loads in a worker process (fmi2GetVersion \"2.0\", fmi2GetTypesPlatform \"default\")"),
        "{text}"
    );
    // A description that is not XML: the file and "modelDescription.xml" once.
    let lib = cfmu::compile(&cc, dir.path(), "stepper.c", &[], "s.so");
    let bad = cfmu::pack(&dir.path().join("bad.fmu"), "<fmiModelDescription", &lib, "stepper");
    let o = capsimo_in(&tmp, &["fmu", "info", bad.to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert_eq!(e.matches("modelDescription.xml").count(), 1, "{e}");
    assert!(e.contains("bad.fmu: modelDescription.xml: not well-formed XML"), "{e}");
    // A missing file: the OS error once.
    let o = capsimo_in(
        &tmp,
        &[
            "fmu",
            "simulate",
            "/nonexistent/m.fmu",
            "--stop-time",
            "1",
            "--step",
            "0.1",
            "-o",
            "x.csv",
        ],
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert_eq!(e.matches("No such file or directory").count(), 1, "{e}");
    assert!(e.contains("/nonexistent/m.fmu"), "{e}");
    assert!(leftovers(&tmp).is_empty(), "left in TMPDIR: {:?}", leftovers(&tmp));
}

/// `capsimo fmu info x.fmu | head -2`: the reader goes away after two lines;
/// the command exits 0 without a panic message (on 23b97d8 it panicked on EPIPE)
/// and leaves no unpacked folder behind.
#[test]
fn info_into_a_closed_pipe_exits_quietly_and_cleans_up() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let fmu = cfmu::stepper_fmu(&cc, dir.path(), true, "");
    let tmp = fresh_tmp(dir.path(), "t");
    for extra in [&[][..], &["--in-process"][..]] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader); // every write to `writer` now fails with EPIPE
        let o = Command::new(env!("CARGO_BIN_EXE_capsimo"))
            .args(["fmu", "info", fmu.to_str().unwrap()])
            .args(extra)
            .env("TMPDIR", &tmp)
            .stdout(std::process::Stdio::from(writer))
            .output()
            .unwrap();
        let e = stderr(&o);
        assert!(
            o.status.success() && !e.contains("panicked"),
            "{extra:?}: {:?} {e}",
            o.status
        );
        assert!(
            leftovers(&tmp).is_empty(),
            "{extra:?}: left in TMPDIR: {:?}",
            leftovers(&tmp)
        );
    }
}
