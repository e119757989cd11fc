//! `capsimo simulate` and `capsimo check-model` run as a binary on temporary folders.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::path::Path;
use std::process::{Command, Output};

fn capsimo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_capsimo"))
        .args(args)
        .output()
        .expect("run capsimo")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn repo(path: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
        .display()
        .to_string()
}

#[test]
fn speed_step_writes_a_plot_ready_trace_and_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("step");
    let cycle = repo("studies/vehicles/step_50_70.csv");
    let o = capsimo(&[
        "simulate",
        "--model",
        "builtin:conventional",
        "--cycle",
        &cycle,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let header = trace.lines().next().unwrap();
    for col in [
        "time_s",
        "speed_ref_kmh",
        "speed_kmh",
        "wheel_force_n",
        "gear",
        "engine_speed_rpm",
        "engine_torque_nm",
        "fuel_flow_g_s",
    ] {
        assert!(header.split(',').any(|c| c == col), "missing {col} in {header}");
    }
    // the step at 60 s is followed over seconds, not at once
    let speed_at = |t: f64| -> f64 {
        let line = trace
            .lines()
            .skip(1)
            .find(|l| l.split(',').next().unwrap().parse::<f64>().unwrap() >= t)
            .unwrap();
        line.split(',').nth(2).unwrap().parse().unwrap()
    };
    assert!((speed_at(59.5) - 50.0).abs() < 0.5);
    assert!(speed_at(61.0) < 62.0, "{}", speed_at(61.0));
    assert!((speed_at(90.0) - 70.0).abs() < 0.5);
    let s = summary(&out);
    for key in [
        "fuel_l_per_100km",
        "fuel_kg",
        "distance_km",
        "soc_initial",
        "soc_final",
        "speed_error_rms_kmh",
        "speed_error_max_kmh",
        "power_limited_s",
        "speed_error_rms_excl_power_limited_kmh",
        "energy_balance_error_rel",
        "realtime_factor",
        "fuel_density_kg_l",
        "fuel_lhv_mj_kg",
    ] {
        assert!(s.get(key).is_some(), "summary lacks {key}");
    }
    assert!(s["energy_balance_error_rel"].as_f64().unwrap().abs() < 0.01);
    assert!(out.join("vehicle.toml").is_file());
}

#[test]
fn nedc_conventional_and_hev() {
    let dir = tempfile::tempdir().unwrap();
    let mut fuel = Vec::new();
    for (model, solver) in [
        ("builtin:conventional", "rk4"),
        ("builtin:parallel", "rk4"),
        ("builtin:parallel", "dopri"),
    ] {
        let out = dir.path().join(format!("{}_{solver}", model.replace(':', "_")));
        let o = capsimo(&[
            "simulate",
            "--model",
            model,
            "--cycle",
            "nedc",
            "--solver",
            solver,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let s = summary(&out);
        let l = s["fuel_l_per_100km"].as_f64().unwrap();
        assert!((4.0..9.0).contains(&l), "{model}: {l}");
        assert!(s["speed_error_rms_excl_power_limited_kmh"].as_f64().unwrap() < 2.0);
        assert!(s["energy_balance_error_rel"].as_f64().unwrap().abs() < 0.01);
        if model == "builtin:parallel" {
            let (lo, hi) = (s["soc_min"].as_f64().unwrap(), s["soc_max"].as_f64().unwrap());
            assert!(lo >= 0.3 - 1e-9 && hi <= 0.8 + 1e-9, "soc left its window: {lo}..{hi}");
            fuel.push(s["fuel_soc_corrected_l_per_100km"].as_f64().unwrap());
        } else {
            assert!(s["soc_final"].is_null());
            assert!((6.0..9.0).contains(&l), "conventional NEDC {l}");
            fuel.push(l);
        }
    }
    assert!(
        fuel[1] < fuel[0] && fuel[2] < fuel[0],
        "HEV not better than the conventional car: {fuel:?}"
    );
    assert!((fuel[1] - fuel[2]).abs() < 0.05 * fuel[1], "solvers disagree: {fuel:?}");
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    let out = out.to_str().unwrap();
    let o = capsimo(&["simulate", "--model", "builtin:series", "--cycle", "nedc", "--out", out]);
    assert!(
        !o.status.success() && stderr(&o).contains("unknown built-in model"),
        "{}",
        stderr(&o)
    );

    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[body]\nmass_kg = -5.0\n").unwrap();
    let o = capsimo(&[
        "simulate",
        "--model",
        "builtin:conventional",
        "--vehicle",
        bad.to_str().unwrap(),
        "--cycle",
        "nedc",
        "--out",
        out,
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("body.mass_kg"),
        "{}",
        stderr(&o)
    );

    std::fs::write(&bad, "[battery]\nsoc_min = 0.9\n").unwrap();
    let o = capsimo(&[
        "simulate",
        "--model",
        "builtin:parallel",
        "--vehicle",
        bad.to_str().unwrap(),
        "--cycle",
        "nedc",
        "--out",
        out,
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("soc window inverted"),
        "{}",
        stderr(&o)
    );

    std::fs::write(&bad, "[body]\nmass_kg = 1500.0\nwings = 2\n").unwrap();
    let o = capsimo(&[
        "simulate",
        "--model",
        "builtin:conventional",
        "--vehicle",
        bad.to_str().unwrap(),
        "--cycle",
        "nedc",
        "--out",
        out,
    ]);
    assert!(!o.status.success() && stderr(&o).contains("wings"), "{}", stderr(&o));

    let o = capsimo(&[
        "simulate",
        "--model",
        "builtin:conventional",
        "--cycle",
        "no_such_cycle",
        "--out",
        out,
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("no_such_cycle"),
        "{}",
        stderr(&o)
    );

    let o = capsimo(&[
        "simulate",
        "--model",
        "builtin:conventional",
        "--cycle",
        "nedc",
        "--step",
        "0.05",
        "--out",
        out,
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("solver.step_s"),
        "{}",
        stderr(&o)
    );
    assert!(!stderr(&o).contains("panicked"));
}

#[test]
fn check_model_reports_requirements() {
    let o = capsimo(&["check-model", "builtin:parallel"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    for n in 1..=6 {
        assert!(text.contains(&format!("  {n}. ")), "{text}");
    }
    // the components, with the signals and roles each provides
    for c in ["engine", "clutch", "gearbox", "machine", "battery", "hev_controller"] {
        assert!(text.lines().any(|l| l.trim_start().starts_with(c)), "{c}: {text}");
    }
    assert!(
        text.contains("fuel_flow [fuel_flow]") && text.contains("soc [soc]"),
        "{text}"
    );
    let o = capsimo(&["check-model", "builtin:conventional"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // the conventional car lacks the electric roles a parallel HEV needs
    let o = capsimo(&["check-model", "builtin:conventional", "--powertrain", "parallel"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("soc_disturbance"));
    // a spec file that leaves a role out
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("map.toml");
    std::fs::write(
        &spec,
        "[roles]\nspeed_ref = \"speed_ref\"\nwheel_speed = \"wheel_speed\"\nwheel_force = \"wheel_force\"\nfuel_flow = \"fuel_flow\"\ngear = \"gear\"\ngear_request = \"gear_request\"\nbrake_enable = \"brake_enable\"\nwheel_load_force = \"wheel_load_force\"\n",
    )
    .unwrap();
    let o = capsimo(&["check-model", "builtin:conventional", "--map", spec.to_str().unwrap()]);
    assert!(!o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    let missing = text.lines().find(|l| l.contains("missing roles:")).unwrap_or_default();
    assert!(missing.contains("brakes_available"), "{text}");
    assert!(stderr(&o).contains("requirement(s) 2"), "{}", stderr(&o));
    // a spec file naming a signal the model lacks
    std::fs::write(&spec, "[roles]\nspeed_ref = \"vRef\"\n").unwrap();
    let o = capsimo(&["check-model", "builtin:conventional", "--map", spec.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("vRef"));
}

/// `simulate --out DIR` into a folder holding a `run`'s or `optimize`'s outputs
/// would replace them (the output folder removes what the previous run wrote
/// and this one did not): refused naming the folder and `--force`, which
/// replaces them as asked. On 6f16712 results.json was silently deleted.
#[test]
fn simulate_into_a_study_folder_is_refused_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let study = repo("studies/maps-from-elsewhere/study.toml");
    let o = capsimo(&["optimize", &study, "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("results.json").is_file());
    let cycle = repo("studies/vehicles/step_50_70.csv");
    let sim = |force: bool| {
        let mut a = vec![
            "simulate",
            "--model",
            "builtin:conventional",
            "--cycle",
            &cycle,
            "--out",
            out.to_str().unwrap(),
        ];
        if force {
            a.push("--force");
        }
        capsimo(&a)
    };
    let o = sim(false);
    assert!(!o.status.success(), "refused");
    let e = stderr(&o);
    assert!(
        e.contains("results.json") && e.contains("--force") && e.contains(out.to_str().unwrap()),
        "{e}"
    );
    assert!(out.join("results.json").is_file(), "the study's outputs are untouched");
    assert!(!out.join("summary.json").exists());
    // A simulate folder may be simulated into again, and --force replaces a study's outputs.
    let o = sim(true);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("summary.json").is_file() && !out.join("results.json").exists());
    let o = sim(false);
    assert!(o.status.success(), "{}", stderr(&o));
}
