//! `capsimo optimize` with the engine as a DP state (`[optimize] states`, eq. 26): the shipped
//! maps-from-elsewhere example with a start cost, the multi-state optimum in results.json, and a
//! study key in the wrong place named in the error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn example() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies/maps-from-elsewhere")
}

fn capsimo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_capsimo")).args(args).output().unwrap()
}

/// The example's study with its `[optimize]` table replaced.
fn study(dir: &Path, optimize: &str) -> PathBuf {
    let ex = example();
    let text = format!(
        r#"[study]
name = "multi-state"
cycle = "nedc"

[[configurations]]
name = "conventional"
powertrain = "conventional"
maps = {{ f_ice = "{}" }}
trace = "{}"
baseline = true

[[configurations]]
name = "parallel"
powertrain = "parallel"
maps = {{ f_ice = "{}", f_em = "{}", f_aux = "{}" }}
trace = "{}"

[optimize]
soc_points = 81
control_points = 41
{optimize}
"#,
        ex.join("conventional/f_ice.csv").display(),
        ex.join("conventional/trace.csv").display(),
        ex.join("parallel/f_ice.json").display(),
        ex.join("parallel/f_em.json").display(),
        ex.join("parallel/f_aux.json").display(),
        ex.join("parallel/trace.csv").display(),
    );
    let p = dir.join("study.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn the_engine_state_with_a_start_cost_reaches_results_json() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let s = study(
        tmp.path(),
        "states = [\"soc\", \"engine\"]\nengine_start_kg = 5e-4\nfinal_state = \"window\"\nsoc_final_min = 0.49\nsoc_final_max = 0.51\n",
    );
    let o = capsimo(&["optimize", s.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("multi-state DP (2 modes)"), "{err}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let m = &r["extra"]["parallel"]["multi_state"];
    assert_eq!(m["modes"], 2, "{m}");
    let starts = m["starts"].as_u64().unwrap();
    let fuel = m["run"]["fuel_kg"].as_f64().unwrap();
    let criterion = m["criterion_kg"].as_f64().unwrap();
    assert!(starts >= 1 && fuel > 0.0, "{starts} starts, {fuel} kg");
    assert!(
        (criterion - fuel - 5e-4 * starts as f64).abs() < 1e-12,
        "criterion {criterion}"
    );
    let soc = m["run"]["soc"].as_array().unwrap();
    let end = soc.last().unwrap().as_f64().unwrap();
    assert!((0.49 - 1e-9..=0.51 + 1e-9).contains(&end), "final soc {end}");
}

#[test]
fn a_start_cost_without_the_engine_state_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let s = study(tmp.path(), "c1_kg = 2e-4\n");
    let o = capsimo(&[
        "optimize",
        s.to_str().unwrap(),
        "--out",
        tmp.path().join("out").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("optimize.states"), "{err}");
}
