//! Robustness as a user meets it: absurd sizes end in an error naming the
//! field before anything is allocated; physically absurd inputs and wrong
//! units are refused naming file, line and column; results are written
//! atomically into a locked folder whose previous outputs are replaced as a
//! whole; a closed pipe ends the output quietly; quoted input stays short;
//! an unimplemented powertrain is refused when the study is read.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn example() -> PathBuf {
    repo().join("studies/maps-from-elsewhere")
}

/// The binary under test; `CAPSIMO_BIN` may name another build (e.g. an older
/// commit's, to see these tests fail there).
fn bin() -> PathBuf {
    std::env::var_os("CAPSIMO_BIN").map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_capsimo")), PathBuf::from)
}

fn capsimo(args: &[&str]) -> Output {
    Command::new(bin()).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A refused run: non-zero exit, no panic, an error line that says `want` (all of them).
fn assert_refused(o: &Output, want: &[&str]) -> String {
    let e = stderr(o);
    assert!(!o.status.success(), "should fail: {e}");
    assert_eq!(o.status.code(), Some(1), "a clean error exit, not a crash: {e}");
    assert!(!e.contains("panicked"), "{e}");
    for w in want {
        assert!(e.contains(w), "'{w}' missing in: {e}");
    }
    e
}

/// The default study (paper Example 1) with one line replaced, a small memory
/// limit so the outcome does not depend on the machine, and `cycle` if given.
fn default_with(dir: &Path, from: &str, to: &str, cycle: Option<&str>) -> PathBuf {
    let mut text = std::fs::read_to_string(repo().join("studies/paper-example-1.toml")).unwrap();
    assert!(text.contains(from), "{from}");
    text = text.replacen(from, to, 1);
    if let Some(c) = cycle {
        text = text.replacen("cycle = \"nedc\"", &format!("cycle = \"{c}\""), 1);
    }
    text.push_str("\n[limits]\nmemory_gb = 4.0\n");
    let p = dir.join(format!("s{}.toml", text.len()));
    std::fs::write(&p, text).unwrap();
    p
}

/// soc_points/control_points of 1e8, dt_s = 1e-6, force_step_n = 1e-4,
/// speed_max_mps = 1e6 and a 2-row cycle spanning 1e9 s: each is refused with
/// its field named within seconds (on 23b97d8 they allocated until the
/// process aborted).
#[test]
fn absurd_sizes_are_refused_naming_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::write(d.join("long.csv"), "time_s,speed_kmh\n0,0\n1e9,0\n").unwrap();
    for (from, to, cycle, field) in [
        (
            "soc_points = 401",
            "soc_points = 100000000",
            None,
            "optimize.soc_points",
        ),
        (
            "control_points = 201",
            "control_points = 100000000",
            None,
            "optimize.control_points",
        ),
        ("dt_s = 1.0", "dt_s = 1e-6", None, "optimize.dt_s"),
        (
            "force_step_n = 50.0",
            "force_step_n = 1e-4",
            None,
            "simplify.force_step_n",
        ),
        (
            "speed_max_mps = 70.0",
            "speed_max_mps = 1e6",
            None,
            "simplify.speed_max_mps",
        ),
        ("dt_s = 1.0", "dt_s = 1.0", Some("long.csv"), "study.cycle"),
    ] {
        let s = default_with(d, from, to, cycle);
        let t0 = Instant::now();
        let o = capsimo(&["run", s.to_str().unwrap(), "--out", d.join("o").to_str().unwrap()]);
        assert_refused(&o, &[field]);
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "{field}: refused only after {:?}",
            t0.elapsed()
        );
        assert!(!d.join("o/results.json").exists());
    }
    // The dynamic run of `simulate` over it: refused before it records 1e10 samples.
    let o = capsimo(&[
        "simulate",
        "--model",
        "builtin:conventional",
        "--cycle",
        d.join("long.csv").to_str().unwrap(),
        "--out",
        d.join("sim").to_str().unwrap(),
    ]);
    assert_refused(&o, &["samples", "memory"]);
}

/// The example's study with its conventional f_ICE (a long CSV) replaced by `f_ice`.
fn example_with_f_ice(dir: &Path, f_ice: &str) -> PathBuf {
    let ex = example();
    std::fs::write(dir.join("f_ice.csv"), f_ice).unwrap();
    let text = std::fs::read_to_string(ex.join("study.toml"))
        .unwrap()
        .replace("\"conventional/f_ice.csv\"", &format!("{:?}", dir.join("f_ice.csv")))
        .replace("\"conventional/", &format!("\"{}/conventional/", ex.display()))
        .replace("\"parallel/", &format!("\"{}/parallel/", ex.display()))
        .replace("\"ece15.csv\"", &format!("\"{}/ece15.csv\"", ex.display()));
    let p = dir.join("study.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn optimize(study: &Path, out: &Path) -> Output {
    capsimo(&["optimize", study.to_str().unwrap(), "--out", out.to_str().unwrap()])
}

/// A 27 KB long CSV with 1,200 distinct values on each axis (gear included)
/// spans a grid of 1,200³ = 1.7e9 points: a clear error at once (on 23b97d8 the
/// grid was allocated before the rows were checked, 27 GB). Here the gear
/// column is the first implausible thing; the reader's size check before it
/// allocates is tested in `capsimo::map::csv_long`.
#[test]
fn a_long_csv_with_too_many_distinct_values_is_refused_before_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    let mut text = String::from("gear_-,v_w_m/s,f_w_N,mdot_f_kg/s\n");
    for i in 0..1200 {
        text.push_str(&format!(
            "{},{},{},0.01\n",
            1 + i,
            0.05 * i as f64,
            -3000.0 + 5.0 * i as f64
        ));
    }
    assert!(text.len() > 25_000, "{}", text.len());
    let s = example_with_f_ice(tmp.path(), &text);
    let t0 = Instant::now();
    let o = optimize(&s, &tmp.path().join("o"));
    assert_refused(&o, &["f_ice.csv:", "gear"]);
    assert!(t0.elapsed() < Duration::from_secs(10), "{:?}", t0.elapsed());
    // With the gears in range, 1,200 distinct speeds and forces over 5 gears: 7.2e6 points for 1,200 rows.
    let mut text = String::from("gear_-,v_w_m/s,f_w_N,mdot_f_kg/s\n");
    for i in 0..1200 {
        text.push_str(&format!(
            "{},{},{},0.01\n",
            1 + i % 5,
            0.05 * i as f64,
            -3000.0 + 5.0 * i as f64
        ));
    }
    let s = example_with_f_ice(tmp.path(), &text);
    let o = optimize(&s, &tmp.path().join("o"));
    assert_refused(&o, &["f_ice.csv:1201", "do not fill the grid", "first missing point"]);
}

/// Absurd values and units that are not the column's: refused naming file, line and column.
#[test]
fn silent_garbage_is_refused_with_file_line_and_column() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let good = std::fs::read_to_string(example().join("conventional/f_ice.csv")).unwrap();
    let mut lines: Vec<String> = good.lines().map(str::to_string).collect();
    // A row with a positive wheel force and speed (line numbers are 1-based, the header is line 1).
    let k = lines
        .iter()
        .position(|l| {
            let c: Vec<f64> = l.split(',').filter_map(|x| x.parse().ok()).collect();
            c.len() == 4 && c[1] > 5.0 && c[2] > 500.0 && c[3].is_finite()
        })
        .unwrap();
    let with_value = |v: &str| {
        let mut l = lines.clone();
        let mut cells: Vec<&str> = l[k].split(',').collect();
        cells[3] = v;
        l[k] = cells.join(",");
        l.join("\n") + "\n"
    };
    let line = format!("f_ice.csv:{}", k + 1);
    for (value, want) in [
        ("-0.001", "not plausible"),
        ("1e30", "not plausible"),
        // 1 µg/s at a positive wheel power: an engine of efficiency far above 1.
        ("1e-9", "efficiency above 1"),
    ] {
        let s = example_with_f_ice(d, &with_value(value));
        let o = optimize(&s, &d.join("o"));
        assert_refused(&o, &[&line, "column 4", "mdot_f", want]);
    }
    // A speed column in km/h where the map takes m/s.
    lines[0] = lines[0].replace("v_w_m/s", "v_w_km/h");
    let s = example_with_f_ice(d, &(lines.join("\n") + "\n"));
    let o = optimize(&s, &d.join("o"));
    assert_refused(&o, &["f_ice.csv:1", "column 2", "km/h", "m/s"]);

    // A cycle at 1e9 km/h.
    std::fs::write(d.join("fast.csv"), "time_s,speed_kmh\n0,0\n10,1e9\n20,0\n").unwrap();
    let o = capsimo(&["cycles", d.join("fast.csv").to_str().unwrap()]);
    assert_refused(&o, &["fast.csv:3", "speed_kmh", "faster than sound"]);
    // A trace at a supersonic speed.
    std::fs::write(
        d.join("trace.csv"),
        "time_s,v_w_mps,F_w_n,gear\n0,0,0,1\n1,400,0,1\n2,0,0,1\n",
    )
    .unwrap();
    let text = std::fs::read_to_string(example().join("study.toml"))
        .unwrap()
        .replace("\"conventional/trace.csv\"", &format!("{:?}", d.join("trace.csv")))
        .replace("\"conventional/", &format!("\"{}/conventional/", example().display()))
        .replace("\"parallel/", &format!("\"{}/parallel/", example().display()));
    std::fs::write(d.join("t.toml"), text).unwrap();
    let o = optimize(&d.join("t.toml"), &d.join("o"));
    assert_refused(&o, &["trace.csv:3", "v_w_mps", "not plausible"]);
}

/// A study soc window beyond the built-in pack's usable window (0.3–0.8) is
/// refused naming the field, before any map is made.
#[test]
fn a_soc_window_beyond_the_pack_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let s = default_with(d, "soc_min = 0.4", "soc_min = 0.1", None);
    let t0 = Instant::now();
    let o = capsimo(&["run", s.to_str().unwrap(), "--out", d.join("o").to_str().unwrap()]);
    assert_refused(&o, &["optimize.soc_min", "0.1", "[0.3, 0.8]"]);
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());
}

/// `powertrain = "combined"` is refused when the study is read.
#[test]
fn the_combined_powertrain_is_refused_when_the_study_is_read() {
    let tmp = tempfile::tempdir().unwrap();
    let s = default_with(
        tmp.path(),
        "powertrain = \"parallel\"",
        "powertrain = \"combined\"",
        None,
    );
    let o = capsimo(&[
        "run",
        s.to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    let e = assert_refused(&o, &["configurations[1].powertrain", "not implemented"]);
    assert!(!e.contains("simplifying"), "refused before any work: {e}");
}

/// A 50 MB cycle file of NUL bytes: a short error naming the file, not the file echoed.
#[test]
fn quoted_input_is_cut_short() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("nul.csv");
    std::fs::write(&p, vec![0u8; 50_000_000]).unwrap();
    let o = capsimo(&["cycles", p.to_str().unwrap()]);
    let e = assert_refused(&o, &["nul.csv:1", "\\0\\0", "50000000 bytes in all"]);
    assert!(e.len() < 2_000, "{} bytes of error", e.len());
}

/// A reader that closes the pipe (`| head -2`) ends the output quietly: exit
/// 0, no panic message; `run` still writes all its files.
#[test]
fn a_closed_pipe_ends_the_output_quietly() {
    let tmp = tempfile::tempdir().unwrap();
    let closed = || {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader); // every write to `writer` now fails with EPIPE
        Stdio::from(writer)
    };
    let run = |args: &[&str]| {
        Command::new(bin())
            .args(args)
            .stdout(closed())
            .stderr(Stdio::piped())
            .output()
            .unwrap()
    };
    for args in [
        vec!["cycles"],
        vec!["cycles", "--json"],
        vec!["check-model", "builtin:parallel"],
    ] {
        let o = run(&args);
        let e = stderr(&o);
        assert!(
            o.status.success() && !e.contains("panicked"),
            "{args:?}: {:?} {e}",
            o.status
        );
    }
    let out = tmp.path().join("o");
    let study = example().join("study.toml");
    let o = run(&["optimize", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success() && !stderr(&o).contains("panicked"), "{}", stderr(&o));
    assert!(out.join("report.html").is_file() && out.join("results.json").is_file());
}

fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    fn walk(base: &Path, d: &Path, out: &mut Vec<(PathBuf, Vec<u8>)>) {
        for e in std::fs::read_dir(d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.push((p.strip_prefix(base).unwrap().to_path_buf(), std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.retain(|(p, _)| !p.to_string_lossy().starts_with('.'));
    out.sort();
    out
}

/// A run that dies while it writes (here: the file-size limit a full disk
/// imposes, SIGXFSZ) leaves the previous run's outputs exactly as they were,
/// never a truncated report beside a complete results.json.
#[test]
fn a_run_that_dies_while_writing_leaves_the_previous_outputs_whole() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    let study = example().join("study.toml");
    let o = optimize(&study, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = files(&out);
    let largest = before.iter().map(|(_, b)| b.len()).max().unwrap();
    assert!(largest > 20_000, "{largest}");
    // ulimit -f counts 1024-byte blocks: half the largest file.
    let blocks = largest / 2 / 1024;
    let o = Command::new("bash")
        .arg("-c")
        .arg(format!("ulimit -f {blocks}; exec \"$0\" \"$@\""))
        .arg(bin())
        .args(["optimize", study.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success(), "the limited run must die while writing");
    let after = files(&out);
    assert_eq!(before.len(), after.len(), "same files");
    for ((p, a), (q, b)) in before.iter().zip(&after) {
        assert_eq!(p, q);
        assert!(a == b, "{} changed ({} -> {} bytes)", p.display(), a.len(), b.len());
    }
    // The next run clears the dead run's staging folder and succeeds.
    let o = optimize(&study, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let hidden: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".capsimo-staging"))
        .collect();
    assert!(hidden.is_empty());
}

/// Two runs into one folder: the second is refused while the first holds it.
#[test]
fn a_second_run_into_a_busy_folder_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    std::fs::create_dir_all(&out).unwrap();
    // What a running capsimo holds: the lock on OUT/.capsimo.lock.
    let held = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(out.join(".capsimo.lock"))
        .unwrap();
    held.lock().unwrap();
    let study = example().join("study.toml");
    let o = optimize(&study, &out);
    assert_refused(&o, &["another capsimo run", "o"]);
    assert!(!out.join("results.json").exists());
    held.unlock().unwrap();
    let o = optimize(&study, &out);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// A second study into the same folder replaces the first study's outputs as a
/// whole: nothing of the first is left mixed in; the user's own files stay.
#[test]
fn a_second_study_replaces_the_first_studys_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("my-notes.txt"), "mine").unwrap();
    let o = optimize(&example().join("study.toml"), &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("plots/forces-parallel.svg").is_file());
    // The same maps under another configuration name.
    let ex = example();
    let text = std::fs::read_to_string(ex.join("study.toml"))
        .unwrap()
        .replace("name = \"parallel\"", "name = \"hev\"")
        .replace("\"conventional/", &format!("\"{}/conventional/", ex.display()))
        .replace("\"parallel/", &format!("\"{}/parallel/", ex.display()));
    let s2 = tmp.path().join("second.toml");
    std::fs::write(&s2, text).unwrap();
    let o = optimize(&s2, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("plots/forces-hev.svg").is_file());
    assert!(
        !out.join("plots/forces-parallel.svg").exists(),
        "a file of the first study is left"
    );
    assert_eq!(std::fs::read_to_string(out.join("my-notes.txt")).unwrap(), "mine");
    assert!(stderr(&o).contains("removed"), "{}", stderr(&o));
}

/// A 2-row trace from elsewhere spanning 1e9 s: 1e9 DP stages, refused at once
/// naming the configuration's trace (on 23b97d8 the stages were allocated).
#[test]
fn a_trace_of_a_billion_seconds_is_refused_naming_it() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::write(d.join("long.csv"), "time_s,v_w_mps,F_w_n,gear\n0,0,0,1\n1e9,0,0,1\n").unwrap();
    let ex = example();
    let text = std::fs::read_to_string(ex.join("study.toml"))
        .unwrap()
        .replace("\"parallel/trace.csv\"", &format!("{:?}", d.join("long.csv")))
        .replace("\"conventional/", &format!("\"{}/conventional/", ex.display()))
        .replace("\"parallel/", &format!("\"{}/parallel/", ex.display()))
        + "\n[limits]\nmemory_gb = 4.0\n";
    std::fs::write(d.join("t.toml"), text).unwrap();
    let t0 = Instant::now();
    let o = optimize(&d.join("t.toml"), &d.join("o"));
    assert_refused(&o, &["configurations[1].trace", "memory", "DP"]);
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());
    assert!(!d.join("o/results.json").exists());
}
