//! FMUs end to end through the CLI: the built-in parallel HEV exported with
//! `capsimo fmu export`, then `capsimo simplify` and `capsimo run` on a study
//! whose vehicle is that FMU give bit for bit the maps, validation traces and
//! fuel figures of the same study with the built-in model, in worker
//! processes (the default) and in process, FMI 2.0 and FMI 3.0 exports
//! alike; and a worker killed mid-generation (what a crashing
//! FMU looks like from outside) fails the call with a clear error, keeps every
//! finished chain, and a rerun resumes from the journal to the same maps.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn capsimo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_capsimo")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Export builtin:parallel into `dir` (libcapsimo_fmu.so must be beside the
/// capsimo executable: `cargo test --workspace` builds it, alone `cargo build -p capsimo-fmu`).
fn export_parallel(dir: &Path) -> PathBuf {
    let out = dir.join("parallel.fmu");
    let o = capsimo(&["fmu", "export", "builtin:parallel", "-o", out.to_str().unwrap()]);
    assert!(
        o.status.success(),
        "export failed (build the FMU library first: cargo build -p capsimo-fmu): {}",
        stderr(&o)
    );
    out
}

/// Export builtin:parallel as an FMI 3.0 co-simulation FMU into `dir`.
fn export_parallel_fmi3(dir: &Path) -> PathBuf {
    let out = dir.join("parallel3.fmu");
    let o = capsimo(&[
        "fmu",
        "export",
        "builtin:parallel",
        "--fmi-version",
        "3",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "FMI 3.0 export failed: {}", stderr(&o));
    let info = capsimo(&["fmu", "info", out.to_str().unwrap()]);
    assert!(info.status.success(), "fmu info: {}", stderr(&info));
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(text.contains("FMI version  3.0"), "fmu info names FMI 3.0: {text}");
    out
}

/// A 50 s cycle: launch to 10 m/s, cruise, stop.
fn write_cycle(dir: &Path) {
    let mut cyc = String::from("time_s,speed_mps\n");
    for t in 0..=50 {
        let v = match t {
            0..=2 => 0.0,
            3..=12 => (t - 2) as f64,
            13..=30 => 10.0,
            31..=40 => (40 - t) as f64,
            _ => 0.0,
        };
        cyc.push_str(&format!("{t},{v}\n"));
    }
    std::fs::write(dir.join("cycle.csv"), cyc).unwrap();
}

/// A one-configuration study named `parallel` in `dir` whose model line is `model`.
fn write_study(dir: &Path, file: &str, model: &str, grid: &str) -> PathBuf {
    write_study_soc(dir, file, model, grid, 0.5)
}

/// Like [`write_study`] with `soc` as optimize.soc_initial and soc_final.
fn write_study_soc(dir: &Path, file: &str, model: &str, grid: &str, soc: f64) -> PathBuf {
    let path = dir.join(file);
    std::fs::write(
        &path,
        format!(
            r#"[study]
name = "fmu-e2e"
cycle = "cycle.csv"

[[configurations]]
name = "parallel"
powertrain = "parallel"
{model}

[simplify]
{grid}

[optimize]
soc_points = 41
control_points = 21
soc_initial = {soc:?}
soc_final = {soc:?}
"#
        ),
    )
    .unwrap();
    path
}

const SMALL_GRID: &str = "speed_max_mps = 12.0
speed_step_mps = 4.0
force_max_n = 3000.0
force_step_n = 500.0
soc_level_count = 2
max_refinements = 0
gears = [1, 2, 3]
threads = 2";

fn simplify(study: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut a = vec!["simplify", study.to_str().unwrap(), "--out", out.to_str().unwrap()];
    a.extend_from_slice(extra);
    capsimo(&a)
}

/// The map and validation files a simplify run wrote into `dir`, by name:
/// the three maps and every `validation_*.csv` (f_EM is validated with soc
/// held at the lowest, middle and highest soc of the window within the grid's
/// levels, so their names depend on the grid).
fn map_files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".csv") && (n.starts_with("validation_") || n.starts_with("f_")))
        .collect();
    names.sort();
    names
}

fn assert_same_files(a: &Path, b: &Path, what: &str) {
    let names = map_files(a);
    assert_eq!(names, map_files(b), "{what}: the two runs wrote different map files");
    for f in ["f_ice.csv", "f_em.csv", "f_aux.csv"] {
        assert!(names.iter().any(|n| n == f), "{what}: {f} missing in {}", a.display());
    }
    assert!(
        names.iter().filter(|n| n.starts_with("validation_f_em")).count() >= 2,
        "{what}: f_EM validated at fewer than two soc levels: {names:?}"
    );
    for f in &names {
        let (x, y) = (
            std::fs::read_to_string(a.join(f)).unwrap(),
            std::fs::read_to_string(b.join(f)).unwrap(),
        );
        assert!(x.lines().count() > 2, "{f} has rows");
        // Numbers are written in shortest round-trip form: equal text is equal bits.
        assert!(
            x == y,
            "{what}: {f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// `capsimo run` on `study` with the maps cached in `cache`: the first configuration of results.json.
fn run_study(study: &Path, out: &Path, cache: &Path) -> serde_json::Value {
    let r = capsimo(&[
        "run",
        study.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--cache-dir",
        cache.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "run {}: {}", study.display(), stderr(&r));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    v["configurations"][0].clone()
}

const FUEL_KEYS: [&str; 3] = [
    "fuel_l_per_100km",
    "fuel_l_per_100km_replayed",
    "fuel_l_per_100km_own_controller",
];

fn fuel(c: &serde_json::Value, key: &str) -> f64 {
    let x = c[key].as_f64().unwrap_or_else(|| panic!("{key} missing in {c}"));
    assert!(x > 0.0 && x.is_finite(), "{key} = {x}");
    x
}

#[test]
fn simplify_and_run_through_the_fmu_equal_the_builtin_model() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    export_parallel(dir);
    write_cycle(dir);
    // The study starts at the vehicle's own initial soc (battery.soc_initial = 0.55).
    let map = repo().join("studies/fmu-parallel-map.toml");
    let fmu_model = format!("model = \"parallel.fmu\"\nsignal_map = \"{}\"", map.display());
    let s_fmu = write_study_soc(dir, "fmu.toml", &fmu_model, SMALL_GRID, 0.55);
    let s_own = write_study_soc(dir, "fmu-own-spec.toml", "model = \"parallel.fmu\"", SMALL_GRID, 0.55);
    let s_builtin = write_study_soc(dir, "builtin.toml", "model = \"builtin:parallel\"", SMALL_GRID, 0.55);
    let (o_fmu, o_own, o_builtin) = (dir.join("s-fmu"), dir.join("s-own"), dir.join("s-builtin"));
    for (s, o) in [(&s_fmu, &o_fmu), (&s_own, &o_own), (&s_builtin, &o_builtin)] {
        let r = simplify(s, o, &[]);
        assert!(r.status.success(), "{}: {}", s.display(), stderr(&r));
    }
    assert_same_files(&o_fmu.join("parallel"), &o_builtin.join("parallel"), "FMU vs built-in");
    assert_same_files(
        &o_own.join("parallel"),
        &o_builtin.join("parallel"),
        "FMU own spec vs built-in",
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(o_fmu.join("simplify.json")).unwrap()).unwrap();
    let model = &report["configurations"][0]["model"]["name"];
    assert!(model.as_str().unwrap().contains("parallel"), "{model}");
    // Figure 7 of each map, as SVG and PNG
    for m in ["f_ice", "f_em-soc0.40", "f_em-soc0.50", "f_em-soc0.60"] {
        let svg = std::fs::read_to_string(o_fmu.join(format!("parallel/validation_{m}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("quasi-static model"), "{m}.svg");
        let png = std::fs::read(o_fmu.join(format!("parallel/validation_{m}.png"))).unwrap();
        assert!(png.starts_with(b"\x89PNG") && png.len() > 1000, "{m}.png");
    }

    // capsimo run: maps from the cache of the runs above, the own-controller
    // trace, the optimum and its replay in the dynamic model.
    let a = run_study(&s_fmu, &o_fmu.join("run"), &o_fmu.join("cache"));
    let b = run_study(&s_builtin, &o_builtin.join("run"), &o_builtin.join("cache"));
    for key in FUEL_KEYS {
        let (x, y) = (fuel(&a, key), fuel(&b, key));
        assert_eq!(x.to_bits(), y.to_bits(), "{key}: FMU {x}, built-in {y}");
    }
    let trace = |o: &Path| std::fs::read_to_string(o.join("run/parallel/trace.csv")).unwrap();
    assert!(trace(&o_fmu) == trace(&o_builtin), "own-controller traces differ");
}

/// A study soc_initial other than the FMU's own default (issue 11, item 4):
/// the cycle runs of `capsimo run` start there (the FMU takes the fixed
/// parameter soc_initial set after each reset at once, as the built-in model
/// does), and the maps equal the built-in model's bit for bit, on two grids,
/// one of them the 2 m/s × 250 N grid where 3,454 f_EM values used to differ
/// (the FMU instances then got the study's soc_initial as a start value, so
/// map generation started its chains from 0.5 where the built-in model starts
/// from its own 0.55).
#[test]
fn run_starts_an_fmu_at_the_study_soc() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    export_parallel(dir);
    write_cycle(dir);
    let grid2 = "speed_max_mps = 4.0
speed_step_mps = 2.0
force_max_n = 1500.0
force_step_n = 250.0
soc_levels = [0.5, 0.55]
max_refinements = 0
gears = [1]
threads = 2";
    for (g, grid) in [("a", SMALL_GRID), ("b", grid2)] {
        let s_fmu = write_study_soc(dir, &format!("fmu-{g}.toml"), "model = \"parallel.fmu\"", grid, 0.5);
        let s_builtin = write_study_soc(
            dir,
            &format!("builtin-{g}.toml"),
            "model = \"builtin:parallel\"",
            grid,
            0.5,
        );
        let (o_fmu, o_builtin) = (dir.join(format!("s-fmu-{g}")), dir.join(format!("s-builtin-{g}")));
        for (s, o) in [(&s_fmu, &o_fmu), (&s_builtin, &o_builtin)] {
            let r = simplify(s, o, &[]);
            assert!(r.status.success(), "{}: {}", s.display(), stderr(&r));
        }
        assert_same_files(
            &o_fmu.join("parallel"),
            &o_builtin.join("parallel"),
            &format!("grid {g}: FMU vs built-in"),
        );
        if g == "b" {
            continue;
        }
        let a = run_study(&s_fmu, &dir.join("r-fmu"), &o_fmu.join("cache"));
        let b = run_study(&s_builtin, &dir.join("r-builtin"), &o_builtin.join("cache"));
        let trace = |o: &str| std::fs::read_to_string(dir.join(o).join("parallel/trace.csv")).unwrap();
        assert!(trace("r-fmu") == trace("r-builtin"), "own-controller traces differ");
        for key in FUEL_KEYS {
            let (x, y) = (fuel(&a, key), fuel(&b, key));
            assert_eq!(x.to_bits(), y.to_bits(), "{key}: FMU {x}, built-in {y}");
        }
    }
}

/// FMUs run in worker processes by default (the test above); loaded into
/// capsimo itself with `--in-process-fmu`, they give the same maps.
#[test]
fn in_process_fmus_give_the_same_maps() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    export_parallel(dir);
    write_cycle(dir);
    let grid = SMALL_GRID.replace("gears = [1, 2, 3]", "gears = [2]");
    let s_fmu = write_study_soc(dir, "fmu.toml", "model = \"parallel.fmu\"", &grid, 0.55);
    let s_builtin = write_study_soc(dir, "builtin.toml", "model = \"builtin:parallel\"", &grid, 0.55);
    let (o_iso, o_builtin) = (dir.join("s-in-process"), dir.join("s-builtin"));
    let r = simplify(&s_fmu, &o_iso, &["--in-process-fmu"]);
    assert!(r.status.success(), "{}", stderr(&r));
    let r = simplify(&s_builtin, &o_builtin, &[]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert_same_files(
        &o_iso.join("parallel"),
        &o_builtin.join("parallel"),
        "in-process FMU vs built-in",
    );
}

/// Issue 17: `capsimo run` through an FMI 3.0 co-simulation export of
/// builtin:parallel gives the built-in model's maps (every map file `run`
/// writes), own-controller trace and fuel figures bit for bit, in worker
/// processes (the default) and in process alike. The full-size figure (the
/// default study) is in CHANGELOG.md; this is its small-grid check.
#[test]
fn run_through_an_fmi3_export_equals_the_builtin_model() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    export_parallel_fmi3(dir);
    write_cycle(dir);
    let s_fmu = write_study_soc(dir, "fmu3.toml", "model = \"parallel3.fmu\"", SMALL_GRID, 0.55);
    let s_builtin = write_study_soc(dir, "builtin.toml", "model = \"builtin:parallel\"", SMALL_GRID, 0.55);
    let run = |study: &Path, out: &str, extra: &[&str]| {
        let out = dir.join(out);
        let mut a = vec![
            "run",
            study.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--cache-dir",
        ];
        let cache = out.join("cache");
        let cache = cache.to_str().unwrap().to_string();
        a.push(&cache);
        a.extend_from_slice(extra);
        let r = capsimo(&a);
        assert!(r.status.success(), "run {}: {}", study.display(), stderr(&r));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
        (out, v["configurations"][0].clone())
    };
    let (o_builtin, b) = run(&s_builtin, "r-builtin", &[]);
    for (tag, extra) in [("isolated", &[][..]), ("in process", &["--in-process-fmu"][..])] {
        let (o_fmu, a) = run(&s_fmu, &format!("r-fmu3-{}", tag.replace(' ', "-")), extra);
        let files: Vec<String> = std::fs::read_dir(o_builtin.join("parallel"))
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".csv"))
            .collect();
        assert!(
            files.iter().any(|f| f == "f_em.csv") && files.iter().any(|f| f == "trace.csv"),
            "{files:?}"
        );
        for f in &files {
            let (x, y) = (
                std::fs::read_to_string(o_fmu.join("parallel").join(f)).unwrap(),
                std::fs::read_to_string(o_builtin.join("parallel").join(f)).unwrap(),
            );
            assert!(x.lines().count() > 2, "{f} has rows");
            // shortest round-trip text: equal text is equal bits
            assert!(x == y, "FMI 3.0 export ({tag}) vs built-in: {f} differs");
        }
        for key in FUEL_KEYS {
            let (x, y) = (fuel(&a, key), fuel(&b, key));
            assert_eq!(x.to_bits(), y.to_bits(), "{tag} {key}: FMU {x}, built-in {y}");
        }
    }
}

/// Process ids of the children of `pid` (all its threads' children).
fn children(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for t in tasks.flatten() {
        if let Ok(text) = std::fs::read_to_string(t.path().join("children")) {
            out.extend(text.split_whitespace().filter_map(|s| s.parse::<u32>().ok()));
        }
    }
    out
}

fn journal_lines(cache: &Path) -> usize {
    let mut n = 0;
    let Ok(keys) = std::fs::read_dir(cache) else { return 0 };
    for k in keys.flatten() {
        for f in std::fs::read_dir(k.path()).into_iter().flatten().flatten() {
            if f.path().extension().is_some_and(|e| e == "jsonl") {
                n += std::fs::read_to_string(f.path()).unwrap_or_default().lines().count();
            }
        }
    }
    n
}

#[test]
fn a_worker_that_dies_mid_generation_loses_no_finished_chain() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    export_parallel(dir);
    write_cycle(dir);
    let grid = SMALL_GRID.replace("speed_step_mps = 4.0", "speed_step_mps = 2.0");
    let study = write_study(dir, "fmu.toml", "model = \"parallel.fmu\"", &grid);
    let out = dir.join("out");
    let cache = dir.join("cache");
    let mut child = Command::new(env!("CARGO_BIN_EXE_capsimo"))
        .args(["simplify", study.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(["--cache-dir", cache.to_str().unwrap(), "--isolate-fmu"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first finished chain, then kill the workers as a crash
    // would (again while the run goes on: one may have been on its way out).
    let t0 = Instant::now();
    let mut killed = None;
    while t0.elapsed() < Duration::from_secs(120) {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        let done = journal_lines(&cache);
        if done >= 1 {
            for w in children(child.id()) {
                // The worker may have ended by now; that is no failure here.
                let _ = Command::new("kill").args(["-9", &w.to_string()]).status();
                killed.get_or_insert(done);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let first = child.wait_with_output().unwrap();
    let done_before = killed.expect("the run finished before a worker could be killed; grid too small");
    let e = stderr(&first);
    assert!(!first.status.success(), "the crash is an error: {e}");
    assert!(
        e.contains("worker process died") && e.contains("signal 9") && e.contains("the same command resumes"),
        "{e}"
    );
    let kept = journal_lines(&cache);
    assert!(kept >= done_before, "finished chains kept: {kept} >= {done_before}");
    // Resume: the journal's chains are not simulated again, and the maps are
    // those of an uninterrupted in-process run.
    let again = simplify(&study, &out, &["--cache-dir", cache.to_str().unwrap(), "--isolate-fmu"]);
    assert!(again.status.success(), "{}", stderr(&again));
    let reference = dir.join("reference");
    let cache2 = dir.join("cache2");
    let r = simplify(&study, &reference, &["--cache-dir", cache2.to_str().unwrap()]);
    assert!(r.status.success(), "{}", stderr(&r));
    // Each chain is journaled once: the resumed run appended only the chains
    // that were missing (re-simulating the kept ones would duplicate lines).
    assert_eq!(
        journal_lines(&cache),
        journal_lines(&cache2),
        "chains journaled once each"
    );
    assert_same_files(
        &out.join("parallel"),
        &reference.join("parallel"),
        "resumed vs uninterrupted",
    );
}

/// `parallel.fmu` rebuilt as if another tool had made it (generationTool
/// changed), so that capsimo must not guess its roles.
fn foreign_copy(fmu: &Path, dir: &Path) -> PathBuf {
    use capsimo_fmi::archive::{extract, list, write, Entry};
    let x = dir.join("x");
    extract(fmu, &x).unwrap();
    let mut entries = Vec::new();
    for name in list(fmu).unwrap() {
        let p = x.join(&name);
        if !p.is_file() {
            continue;
        }
        if name == "modelDescription.xml" {
            let text = std::fs::read_to_string(&p).unwrap();
            assert!(text.contains("generationTool=\"capsimo"));
            let data = text
                .replace("generationTool=\"capsimo", "generationTool=\"othertool")
                .into_bytes();
            entries.push(Entry::Bytes { name, data });
        } else {
            entries.push(Entry::File { name, path: p });
        }
    }
    let out = dir.join("foreign.fmu");
    write(&out, &entries).unwrap();
    out
}

fn assert_fails(o: &Output, wants: &[&str]) {
    assert!(!o.status.success(), "expected a failure");
    let e = stderr(o);
    for w in wants {
        assert!(e.contains(w), "'{w}' not named in: {e}");
    }
    assert!(!e.contains("panicked"), "{e}");
}

#[test]
fn fmu_configuration_errors_name_configuration_and_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let fmu = export_parallel(dir);
    write_cycle(dir);
    let out = dir.join("out");
    let check = |file: &str, model: &str, wants: &[&str]| {
        let s = write_study(dir, file, model, SMALL_GRID);
        for iso in [false, true] {
            let extra: &[&str] = if iso { &[] } else { &["--in-process-fmu"] };
            assert_fails(&simplify(&s, &out, extra), wants);
        }
    };
    // A missing FMU file.
    check(
        "missing.toml",
        "model = \"nowhere.fmu\"",
        &["'parallel'", "nowhere.fmu"],
    );
    // An FMU from another tool without a signal map.
    foreign_copy(&fmu, dir);
    check(
        "foreign.toml",
        "model = \"foreign.fmu\"",
        &["'parallel'", "signal_map", "foreign.fmu"],
    );
    // ... whose signal map names a variable the FMU does not have.
    std::fs::write(dir.join("bad-var.toml"), "[roles]\nspeed_ref = \"v_ref_kmh\"\n").unwrap();
    check(
        "foreign-map.toml",
        "model = \"foreign.fmu\"\nsignal_map = \"bad-var.toml\"",
        &["'parallel'", "v_ref_kmh"],
    );
    // A signal map with a key that is no role, and one that does not exist.
    std::fs::write(dir.join("bad-role.toml"), "[roles]\nspeedref = \"speed_ref\"\n").unwrap();
    check(
        "bad-role.toml.study",
        "model = \"parallel.fmu\"\nsignal_map = \"bad-role.toml\"",
        &["bad-role.toml", "speedref"],
    );
    check(
        "no-map.toml",
        "model = \"parallel.fmu\"\nsignal_map = \"no-such-map.toml\"",
        &["'parallel'", "no-such-map.toml"],
    );
    // A model that is neither built in nor an FMU.
    check(
        "odd.toml",
        "model = \"parallel.zip\"",
        &["configurations[0].model", "parallel.zip", ".fmu"],
    );
}
