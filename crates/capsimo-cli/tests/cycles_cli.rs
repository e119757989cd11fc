//! Runs `capsimo cycles` and checks its figures against known values and
//! against the figures table in crates/capsimo/data/cycles/SOURCES.md.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_capsimo"))
        .args(args)
        .output()
        .expect("the capsimo binary runs")
}

fn cycles_json() -> Vec<Value> {
    let out = run(&["cycles", "--json"]);
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("valid JSON");
    v.as_array().expect("a JSON array").clone()
}

fn by_name<'a>(all: &'a [Value], name: &str) -> &'a Value {
    all.iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("cycle {name} is listed"))
}

fn num(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} is a number in {v}"))
}

#[test]
fn json_lists_all_cycles_with_their_figures() {
    let all = cycles_json();
    let names: Vec<&str> = all.iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "nedc",
            "wltc3b",
            "udds",
            "ftp75",
            "hwfet",
            "us06",
            "artemis_urban",
            "artemis_rural",
            "artemis_motorway_130",
            "artemis_motorway_150"
        ]
    );
    for c in &all {
        for key in ["duration_s", "distance_km", "max_speed_kmh", "avg_speed_kmh", "samples"] {
            num(c, key);
        }
    }
    let nedc = by_name(&all, "nedc");
    assert!((num(nedc, "distance_km") - 11.01).abs() < 0.005);
    assert_eq!(num(nedc, "duration_s"), 1180.0);
    assert!((num(nedc, "max_speed_kmh") - 120.0).abs() < 1e-9);
    let wltc = by_name(&all, "wltc3b");
    assert!((num(wltc, "distance_km") - 23.27).abs() < 0.005);
    assert_eq!(num(wltc, "duration_s"), 1800.0);
    assert_eq!(num(wltc, "samples"), 1801.0);
    // Average speed includes the stops: distance over duration.
    let avg = num(wltc, "distance_km") / (num(wltc, "duration_s") / 3600.0);
    assert!((num(wltc, "avg_speed_kmh") - avg).abs() < 1e-9);
}

/// Half a unit of the last written digit of a decimal figure.
fn half_ulp(text: &str) -> f64 {
    let decimals = text.split_once('.').map_or(0, |(_, d)| d.len());
    0.5 * 10f64.powi(-(decimals as i32))
}

#[test]
fn published_figures_in_sources_md_hold_for_every_bundled_cycle() {
    let sources = Path::new(env!("CARGO_MANIFEST_DIR")).join("../capsimo/data/cycles/SOURCES.md");
    let text = std::fs::read_to_string(&sources).expect("SOURCES.md is readable");
    let section = text
        .split("## Figures of the bundled cycles")
        .nth(1)
        .expect("SOURCES.md has the figures section");
    let rows: Vec<Vec<&str>> = section
        .lines()
        .filter(|l| l.starts_with('|'))
        .map(|l| l.trim_matches('|').split('|').map(str::trim).collect())
        .take_while(|r: &Vec<&str>| r.len() == 7)
        .collect();
    assert_eq!(rows[0][0], "name");
    let rows = &rows[2..]; // skip the header and the |---| line
    let all = cycles_json();
    assert_eq!(rows.len(), all.len(), "one row per bundled cycle");
    for r in rows {
        let c = by_name(&all, r[0]);
        let f = |i: usize| -> f64 { r[i].parse().unwrap_or_else(|_| panic!("number in {r:?}")) };
        assert_eq!(num(c, "samples"), f(1), "{}: samples", r[0]);
        assert_eq!(num(c, "duration_s"), f(2), "{}: duration", r[0]);
        let d = num(c, "distance_km");
        assert!((d - f(3)).abs() <= 0.001, "{}: distance {d} vs {}", r[0], r[3]);
        let v = num(c, "max_speed_kmh");
        assert!((v - f(4)).abs() <= 0.05, "{}: v_max {v} vs {}", r[0], r[4]);
        assert!(
            (d - f(5)).abs() <= half_ulp(r[5]) + 1e-9,
            "{}: distance {d} vs published {}",
            r[0],
            r[5]
        );
    }
}

#[test]
fn table_output_is_aligned() {
    let out = run(&["cycles"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 11, "{text}");
    assert!(
        lines[0].contains("duration s") && lines[0].contains("distance km"),
        "{text}"
    );
    assert!(lines.iter().all(|l| l.len() == lines[0].len()), "{text}");
    let wltc = lines.iter().find(|l| l.starts_with("wltc3b ")).expect("wltc3b row");
    assert!(wltc.contains("1800") && wltc.contains("23.266"), "{wltc}");
}

#[test]
fn user_csv_files_are_checked_and_summarised() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("hill.csv");
    std::fs::write(
        &good,
        "# my cycle\ntime_s,speed,slope_percent\n0,0,0\n10,36,2\n20,0,2\n",
    )
    .unwrap();
    let out = run(&["cycles", "--json", "--units", "kmh", good.to_str().unwrap(), "NEDC"]);
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    let v: Vec<Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v.len(), 2);
    assert_eq!(v[0]["name"], "hill");
    assert!((num(&v[0], "distance_km") - 0.1).abs() < 1e-12);
    assert_eq!(v[1]["name"], "nedc");

    // Without the unit, the bare speed column is refused.
    let out = run(&["cycles", good.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("hill.csv:2:") && err.contains("'speed' has no unit"),
        "{err}"
    );

    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "time_s,speed_kmh\n0,0\n1,-3\n").unwrap();
    let out = run(&["cycles", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.csv:3:") && err.contains("'speed_kmh'") && err.contains("negative"),
        "{err}"
    );

    let out = run(&["cycles", "jc08"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("'jc08'") && err.contains("wltc3b"), "{err}");
}
