//! The importer against a third-party-style FMU written in C (tests/fixtures/faulty.c,
//! compiled here with the system C compiler): variable types, logging, state
//! serialization, and every fault the importer must turn into a clear error.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::model::{DynamicModel, InterfaceSpec, ModelFactory};
use capsimo_fmi::archive::{write, Entry};
use capsimo_fmi::worker::{WorkerCommand, WorkerInstance};
use capsimo_fmi::{Fmu, FmuFactory, InstanceOptions, LogRecord};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

#[path = "common/cfmu.rs"]
mod cfmu;

const GUID: &str = cfmu::FAULTY_GUID;

/// Build faulty.fmu in `dir`; `platform` is the folder to put the library in.
/// Fails when there is no C compiler (skips where CAPSIMO_ALLOW_SKIP says `cc`).
fn faulty_fmu(dir: &Path, guid: &str, once: bool, platform: &str) -> Option<PathBuf> {
    Some(cfmu::faulty_fmu(&cfmu::cc()?, dir, guid, once, platform))
}

fn sig(m: &dyn DynamicModel, name: &str) -> usize {
    m.signal_index(name).unwrap()
}

fn collecting_log() -> (capsimo_fmi::LogCallback, Arc<Mutex<Vec<LogRecord>>>) {
    let logs = Arc::new(Mutex::new(Vec::new()));
    let l2 = logs.clone();
    (Arc::new(move |r: &LogRecord| l2.lock().unwrap().push(r.clone())), logs)
}

fn opts(starts: &[(&str, f64)]) -> InstanceOptions {
    InstanceOptions {
        starts: starts.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        ..Default::default()
    }
}

#[test]
fn types_analytic_solution_and_formatted_log() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), GUID, false, "linux64") else {
        return;
    };
    let fmu = Fmu::open(path).unwrap();
    // The String variable is not a signal; the others are.
    assert_eq!(fmu.signals().len(), 8);
    let (log, logs) = collecting_log();
    let mut m = fmu
        .instantiate(&InstanceOptions {
            log: Some(log),
            ..opts(&[("a", 2.0)])
        })
        .unwrap();
    let (x, u, on, count, level) = (
        sig(&m, "x"),
        sig(&m, "u"),
        sig(&m, "on"),
        sig(&m, "count"),
        sig(&m, "level"),
    );
    assert_eq!(m.get(on).unwrap(), 1.0);
    m.set(u, 3.0).unwrap();
    for _ in 0..10 {
        m.step(0.1).unwrap();
    }
    // dx/dt = -a x + u, x(0) = 0: x(1) = u/a (1 - e^{-a}).
    let exact = 1.5 * (1.0 - (-2.0f64).exp());
    assert!((m.get(x).unwrap() - exact).abs() < 1e-12);
    assert_eq!(m.get(count).unwrap(), 10.0);
    assert_eq!(m.get(level).unwrap(), 2.0);
    // Booleans take 0 or 1 only, integers integral values only.
    assert!(m.set(on, 0.5).unwrap_err().0.contains("neither 0 nor 1"));
    m.set(on, 0.0).unwrap();
    m.step(0.1).unwrap();
    assert!(m.get(x).unwrap() < exact);
    // The C-variadic logger was formatted by the shim and routed to this instance.
    let logs = logs.lock().unwrap();
    let w = logs.iter().find(|r| r.status == "fmi2Warning").expect("a warning");
    assert_eq!(
        (w.message.as_str(), w.fmu.as_str(), w.category.as_str()),
        ("step 2: a warning", "faulty", "logStatusWarning")
    );
}

#[test]
fn serialized_state_moves_between_instances() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), GUID, false, "linux64") else {
        return;
    };
    let fmu = Fmu::open(path).unwrap();
    let mut a = fmu.instantiate(&opts(&[])).unwrap();
    let mut b = fmu.instantiate(&opts(&[])).unwrap();
    let (x, u) = (sig(&a, "x"), sig(&a, "u"));
    a.set(u, 1.0).unwrap();
    for _ in 0..5 {
        a.step(0.2).unwrap();
    }
    let snap = a.save_state().unwrap();
    b.restore_state(&snap).unwrap();
    assert_eq!((b.time(), b.get(x).unwrap()), (a.time(), a.get(x).unwrap()));
    a.step(0.2).unwrap();
    b.step(0.2).unwrap();
    assert_eq!(a.get(x).unwrap(), b.get(x).unwrap());
}

#[test]
fn discard_error_and_fatal_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), GUID, false, "linux64") else {
        return;
    };
    let fmu = Fmu::open(path).unwrap();

    let mut m = fmu
        .instantiate(&opts(&[("fault_mode", 1.0), ("fault_time", 0.25)]))
        .unwrap();
    m.step(0.1).unwrap();
    let snap = m.save_state().unwrap();
    m.step(0.1).unwrap();
    let e = m.step(0.1).unwrap_err().0;
    assert!(
        e.contains("FMU 'faulty': fmi2DoStep returned fmi2Discard at t = 0.2 s"),
        "{e}"
    );
    assert!(e.contains("step discarded at t=0.2 (count 2)"), "{e}");
    // After a discard the instance is still usable: go back and take smaller steps.
    m.restore_state(&snap).unwrap();
    m.step(0.05).unwrap();
    assert!((m.time() - 0.15).abs() < 1e-15);

    let mut m = fmu
        .instantiate(&opts(&[("fault_mode", 2.0), ("fault_time", 0.25)]))
        .unwrap();
    m.step(0.1).unwrap();
    m.step(0.1).unwrap();
    let e = m.step(0.1).unwrap_err().0;
    assert!(
        e.contains("fmi2DoStep returned fmi2Error at t = 0.2 s") && e.contains("solver failed"),
        "{e}"
    );
    let e = m.get(0).unwrap_err().0;
    assert!(e.contains("unusable after an earlier fmi2Error"), "{e}");
    m.reset().unwrap();
    m.step(0.1).unwrap();

    let mut m = fmu
        .instantiate(&opts(&[("fault_mode", 4.0), ("fault_time", 0.05)]))
        .unwrap();
    let e = m.step(0.1).unwrap_err().0;
    assert!(
        e.contains("fmi2Fatal at t = 0 s") && e.contains("memory corrupted"),
        "{e}"
    );
    let e = m.reset().unwrap_err().0;
    assert!(e.contains("no further call"), "{e}");
}

#[test]
fn wrong_guid_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), "{not-the-binary-guid}", false, "linux64") else {
        return;
    };
    let fmu = Fmu::open(path).unwrap();
    let e = fmu.instantiate(&opts(&[])).err().unwrap().to_string();
    assert!(e.contains("FMU 'faulty': fmi2Instantiate returned NULL"), "{e}");
    assert!(e.contains("wrong GUID '{not-the-binary-guid}'"), "{e}");
}

#[test]
fn no_binary_for_this_platform() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), GUID, false, "win64") else {
        return;
    };
    let e = Fmu::open(path).unwrap_err().to_string();
    assert!(
        e.contains("no binary for this platform") && e.contains("binaries/linux64/faulty.so"),
        "{e}"
    );
    assert!(e.contains("the FMU has binaries for: win64"), "{e}");
}

#[test]
fn not_an_fmu() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("junk.fmu");
    std::fs::write(&p, b"PK but not really").unwrap();
    let e = Fmu::open(&p).unwrap_err().to_string();
    assert!(e.contains("junk.fmu: not an FMU: not a zip archive"), "{e}");
    let p = dir.path().join("plain.zip");
    write(
        &p,
        &[Entry::Bytes {
            name: "readme.txt".into(),
            data: b"hi".to_vec(),
        }],
    )
    .unwrap();
    let e = Fmu::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("plain.zip: not an FMU: the archive has no modelDescription.xml"),
        "{e}"
    );
}

#[test]
fn signal_map_with_a_missing_variable() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), GUID, false, "linux64") else {
        return;
    };
    let fmu = Fmu::open(path).unwrap();
    let spec = InterfaceSpec::from_toml("[roles]\nspeed_ref = \"u\"\nwheel_speed = \"v_wheel\"\n", "map.toml").unwrap();
    let e = FmuFactory::new(fmu, opts(&[]), spec).err().unwrap().to_string();
    assert!(e.contains("model 'faulty' has no signal named 'v_wheel'"), "{e}");
}

#[test]
fn instantiated_only_once_per_process() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), GUID, true, "linux64") else {
        return;
    };
    let fmu = Fmu::open(path).unwrap();
    let spec = InterfaceSpec::from_toml("[roles]\nspeed_ref = \"u\"\n", "map.toml").unwrap();
    let f = FmuFactory::new(fmu.clone(), opts(&[]), spec).unwrap();
    assert_eq!(f.max_instances(), 1);
    let a = f.create().unwrap();
    let e = f.create().err().unwrap().0;
    assert!(e.contains("canBeInstantiatedOnlyOncePerProcess"), "{e}");
    drop(a);
    f.create().unwrap();
}

fn worker_command() -> WorkerCommand {
    WorkerCommand {
        program: PathBuf::from(env!("CARGO_BIN_EXE_capsimo-fmi-worker")),
        args: vec![],
    }
}

#[test]
fn a_crashing_fmu_in_a_worker_is_an_error_not_the_end() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), GUID, false, "linux64") else {
        return;
    };
    let starts = vec![("fault_mode".to_string(), 3.0), ("fault_time".to_string(), 0.25)];
    let mut w = WorkerInstance::spawn(&path, &worker_command(), &starts).unwrap();
    let mut local = Fmu::open(&path).unwrap().instantiate(&opts(&[])).unwrap();
    let (x, u) = (sig(&w, "x"), sig(&w, "u"));
    for m in [&mut w as &mut dyn DynamicModel, &mut local as &mut dyn DynamicModel] {
        m.set(u, 2.0).unwrap();
        m.step(0.1).unwrap();
        m.step(0.1).unwrap();
    }
    // Values cross the pipe exactly.
    assert_eq!(w.get(x).unwrap(), local.get(x).unwrap());
    assert_eq!(w.time(), local.time());
    let e = w.step(0.1).unwrap_err().0;
    assert!(
        e.contains("FMU 'faulty': the worker process died (killed by signal 11, SIGSEGV)"),
        "{e}"
    );
    assert!(e.contains("during 'step 0.1' at t = 0.2 s"), "{e}");
    assert!(w.get(x).unwrap_err().0.contains("reset() starts a new one"));
    // This process lives on; reset starts a fresh worker.
    w.reset().unwrap();
    assert_eq!((w.time(), w.get(x).unwrap()), (0.0, 0.0));
    w.step(0.1).unwrap();
}

#[test]
fn worker_reports_open_errors() {
    let dir = tempfile::tempdir().unwrap();
    let Some(path) = faulty_fmu(dir.path(), "{not-the-binary-guid}", false, "linux64") else {
        return;
    };
    let e = WorkerInstance::spawn(&path, &worker_command(), &[])
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("FMU 'faulty': fmi2Instantiate returned NULL") && e.contains("wrong GUID"),
        "{e}"
    );
    assert_eq!(e.matches("FMU 'faulty'").count(), 1, "named once: {e}");
}
