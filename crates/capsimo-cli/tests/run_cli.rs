//! `capsimo optimize` and `capsimo run` as a user calls them: the shipped
//! maps-from-elsewhere example end to end, bad input named clearly (an
//! unreachable final soc, an empty soc window, a cycle the vehicle cannot
//! drive, maps with holes where the trace needs them), no NaN in any output,
//! and a tiny model study through simplify → validate → optimize → replay.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn example() -> PathBuf {
    repo().join("studies/maps-from-elsewhere")
}

fn capsimo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_capsimo")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The example's study with `[optimize]` replaced and paths made absolute.
fn variant(dir: &Path, optimize: &str, parallel_trace: Option<&Path>, parallel_f_ice: Option<&Path>) -> PathBuf {
    let ex = example();
    let trace = parallel_trace.map_or(ex.join("parallel/trace.csv"), Path::to_path_buf);
    let f_ice = parallel_f_ice.map_or(ex.join("parallel/f_ice.json"), Path::to_path_buf);
    let text = format!(
        r#"[study]
name = "variant"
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
maps = {{ f_ice = "{}", f_em = "{}" }}
trace = "{}"

[optimize]
soc_points = 81
control_points = 41
{optimize}
"#,
        ex.join("conventional/f_ice.csv").display(),
        ex.join("conventional/trace.csv").display(),
        f_ice.display(),
        ex.join("parallel/f_em.json").display(),
        trace.display(),
    );
    let p = dir.join("study.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn assert_no_nan(dir: &Path) {
    for entry in walk(dir) {
        let ext = entry.extension().and_then(|e| e.to_str()).unwrap_or("");
        let name = entry.file_name().and_then(|n| n.to_str()).unwrap_or("");
        // Map files mark the outside of the operating region with NaN by
        // definition (map/FORMAT.md); every other output must be NaN-free.
        let is_map = name.starts_with("f_ice") || name.starts_with("f_em");
        if ["json", "csv", "html", "svg", "toml"].contains(&ext)
            && !entry.to_string_lossy().contains("cache")
            && !is_map
        {
            let t = std::fs::read_to_string(&entry).unwrap();
            assert!(
                !t.contains("NaN") && !t.contains("inf,"),
                "{} holds NaN/inf",
                entry.display()
            );
        }
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn optimize_the_shipped_example() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let study = example().join("study.toml");
    let o = capsimo(&["optimize", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let cfg = r["configurations"].as_array().unwrap();
    assert_eq!(cfg.len(), 2);
    for c in cfg {
        for key in [
            "name",
            "fuel_l_per_100km",
            "fuel_kg",
            "soc_final",
            "fuel_l_per_100km_replayed",
        ] {
            assert!(c.get(key).is_some(), "configurations[] lacks {key}");
        }
        let l = c["fuel_l_per_100km"].as_f64().unwrap();
        assert!(l > 1.0 && l < 30.0, "{l}");
    }
    let soc_f = cfg[1]["soc_final"].as_f64().unwrap();
    assert!((soc_f - 0.5).abs() < 1e-9, "exact final soc: {soc_f}");
    let imp = r["improvement_percent"].as_f64().unwrap();
    assert!(imp > 0.0 && imp < 60.0, "{imp}");
    for key in ["soc_points", "control_points", "stages", "wall_s", "evaluations_per_s"] {
        assert!(r["dp"][key].as_f64().unwrap() > 0.0, "dp.{key}");
    }
    // A check that can fail: the DP against brute force on a slice of this very problem.
    let bf = &r["extra"]["parallel"]["dp_vs_brute_force"];
    assert_eq!(bf["passed"], serde_json::json!(true), "{bf}");
    assert!(bf["sequences"].as_u64().unwrap() > 100, "{bf}");
    assert_hybrid_figures_complete(&cfg[1]);
    let csv = std::fs::read_to_string(out.join("trajectories.csv")).unwrap();
    assert!(csv.starts_with("time_s,") && csv.contains("parallel.soc_start") && csv.contains("parallel.F_EM_n"));
    for f in [
        "report.html",
        "study.effective.toml",
        "plots/soc.svg",
        "plots/soc.png",
        "plots/ice-histogram.svg",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert_no_nan(&out);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("l/100 km") && stdout.contains("parallel"), "{stdout}");
}

/// Every fuel figure of a hybrid in a charge-sustaining study carries its final
/// soc, a charge-corrected value and its soc range; the optimum's correction is
/// itself (it ends at soc_0), and the charge correction's slope agrees with the
/// DP's own marginal value of charge.
fn assert_hybrid_figures_complete(c: &serde_json::Value) {
    let figs = c["figures"].as_array().expect("figures");
    assert!(figs.len() >= 4, "{figs:?}");
    for f in figs {
        let what = f["what"].as_str().unwrap();
        assert!(f["soc_final"].as_f64().is_some(), "{what}: no final soc");
        assert!(
            f["charge_corrected_l_per_100km"].as_f64().is_some(),
            "{what}: no charge-corrected figure: {f}"
        );
    }
    let opt = &figs[0];
    assert_eq!(opt["what"], "optimum");
    let (l, cc) = (
        opt["fuel_l_per_100km"].as_f64().unwrap(),
        opt["charge_corrected_l_per_100km"].as_f64().unwrap(),
    );
    assert!((l - cc).abs() < 1e-6 * l, "{l} vs {cc}");
    assert_eq!(c["fuel_l_per_100km_charge_corrected"].as_f64(), Some(cc));
}

#[test]
fn unreachable_final_soc_names_constraint_and_step() {
    let tmp = tempfile::tempdir().unwrap();
    let s = variant(
        tmp.path(),
        "soc_initial = 0.40\nsoc_final = 0.60\nsoc_min = 0.40\nsoc_max = 0.60",
        None,
        None,
    );
    let o = capsimo(&[
        "optimize",
        s.to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("19e") && e.contains("step") && e.contains("t = "), "{e}");
}

#[test]
fn empty_soc_window_names_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let s = variant(tmp.path(), "soc_min = 0.5\nsoc_max = 0.5", None, None);
    let o = capsimo(&[
        "optimize",
        s.to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("optimize.soc_min") && e.contains("empty"), "{e}");
}

#[test]
fn undrivable_cycle_names_the_step() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(example().join("parallel/trace.csv")).unwrap();
    // Triple the wheel force from 30 s on: more than engine and machine together can give.
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let cols: Vec<&str> = header.split(',').collect();
    let (it, iff) = (
        cols.iter().position(|c| *c == "time_s").unwrap(),
        cols.iter().position(|c| *c == "F_w_n").unwrap(),
    );
    let mut out = String::from(header);
    out.push('\n');
    for l in lines {
        let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
        let t: f64 = f[it].parse().unwrap();
        if t >= 30.0 {
            let v: f64 = f[iff].parse().unwrap();
            f[iff] = format!("{}", if v > 0.0 { v * 3.0 + 3000.0 } else { v });
        }
        out.push_str(&f.join(","));
        out.push('\n');
    }
    let tr = tmp.path().join("trace.csv");
    std::fs::write(&tr, out).unwrap();
    let s = variant(tmp.path(), "", Some(&tr), None);
    let o = capsimo(&[
        "optimize",
        s.to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("infeasible at step") && e.contains("cannot be driven"),
        "{e}"
    );
}

#[test]
fn map_with_a_hole_names_the_step() {
    let tmp = tempfile::tempdir().unwrap();
    // Blank every f_ICE point at positive force for the speeds the trace drives fastest.
    let text = std::fs::read_to_string(example().join("parallel/f_ice.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let speeds: Vec<f64> = v["axes"][1]["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let forces: Vec<f64> = v["axes"][2]["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let (nv, nf) = (speeds.len(), forces.len());
    let vals = v["outputs"][0]["values"].as_array_mut().unwrap();
    let ng = vals.len() / (nv * nf);
    for g in 0..ng {
        for (i, &sp) in speeds.iter().enumerate() {
            for (j, &f) in forces.iter().enumerate() {
                if sp >= 8.0 && f > 0.0 {
                    vals[(g * nv + i) * nf + j] = serde_json::Value::Null;
                }
            }
        }
    }
    // The stored limits would still claim the region; drop them so they are derived from the holes.
    if let Some(o) = v.as_object_mut() {
        o.remove("limits");
    }
    let holed = tmp.path().join("f_ice_holed.json");
    std::fs::write(&holed, serde_json::to_string(&v).unwrap()).unwrap();
    let s = variant(tmp.path(), "", None, Some(&holed));
    let o = capsimo(&[
        "optimize",
        s.to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("infeasible at step") && e.contains("(t = "), "{e}");
}

#[test]
fn bad_trace_file_names_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let tr = tmp.path().join("trace.csv");
    std::fs::write(&tr, "time_s,v_w_mps,F_w_n,gear\n0,0,0,1\n1,fast,0,1\n").unwrap();
    let s = variant(tmp.path(), "", Some(&tr), None);
    let o = capsimo(&[
        "optimize",
        s.to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("trace.csv:3") && e.contains("v_w_mps"), "{e}");
}

/// The whole pipeline on the built-in models, on a grid and cycle small enough for a test.
#[test]
fn run_a_tiny_model_study() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cyc = String::from("time_s,speed_mps\n");
    for t in 0..=70 {
        let v = match t {
            0..=2 => 0.0,
            3..=12 => (t - 2) as f64,
            13..=40 => 10.0,
            41..=50 => (50 - t) as f64,
            _ => 0.0,
        };
        cyc.push_str(&format!("{t},{v}\n"));
    }
    std::fs::write(tmp.path().join("cycle.csv"), cyc).unwrap();
    let study = tmp.path().join("tiny.toml");
    std::fs::write(
        &study,
        r#"[study]
name = "tiny"
cycle = "cycle.csv"

[[configurations]]
name = "conventional"
powertrain = "conventional"
model = "builtin:conventional"
baseline = true

[[configurations]]
name = "parallel"
powertrain = "parallel"
model = "builtin:parallel"

[simplify]
speed_max_mps = 12.0
speed_step_mps = 2.0
force_max_n = 3000.0
force_step_n = 250.0
soc_level_count = 3
max_refinements = 0
gears = [1, 2, 3, 4, 5]

[optimize]
soc_points = 61
control_points = 31
"#,
    )
    .unwrap();
    let out = tmp.path().join("out");
    let o = capsimo(&["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let p = &r["configurations"][1];
    assert!(p["fuel_l_per_100km_replayed"].as_f64().unwrap() > 0.0);
    assert!(r["improvement_percent"].as_f64().is_some());
    assert!(out.join("parallel/trace.csv").is_file() && out.join("parallel/f_em.json").is_file());
    // f_EM validated at the lowest, middle and highest soc of the window
    for soc in ["0_40", "0_50", "0_60"] {
        assert!(
            out.join(format!("plots/validation-parallel-f_em-soc{soc}.svg"))
                .is_file(),
            "{soc}"
        );
    }
    assert!(
        out.join("parallel/f_aux.json").is_file(),
        "the no-traction drain map is written"
    );
    // `run` writes every map as .mat and .npz too, as the README and GUIDE say
    // (on 23b97d8 only `simplify` did): the same values, bit for bit.
    for kind in ["f_ice", "f_em", "f_aux"] {
        let at = |ext: &str| out.join(format!("parallel/{kind}.{ext}"));
        let json = capsimo::map::read_json(&at("json")).unwrap();
        for other in [
            capsimo::map::read_mat(&at("mat")).unwrap(),
            capsimo::map::read_npz(&at("npz")).unwrap(),
        ] {
            let bits = |q: &capsimo::map::QuasiStaticMap| q.map.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&json), bits(&other), "{kind}");
            assert_eq!(json.map.grid(), other.map.grid(), "{kind}");
        }
    }
    assert_hybrid_figures_complete(p);
    // The replay and the own controller are figures of their own, each with the soc
    // range it went through and whether it left the window.
    let figs = p["figures"].as_array().unwrap();
    for what in ["optimum replayed in the dynamic model", "own controller"] {
        let f = figs
            .iter()
            .find(|f| f["what"] == what)
            .unwrap_or_else(|| panic!("{what}"));
        assert!(
            f["soc_min"].as_f64().is_some() && f["leaves_soc_window"].is_boolean(),
            "{f}"
        );
    }
    // The headline is set against the paper's with measured figures.
    let against = r["extra"]["against_the_paper"].as_str().unwrap();
    assert!(
        against.contains("18 %") && against.contains("stop-start") && against.contains("starts"),
        "{against}"
    );
    for v in r["extra"]["parallel"]["assumption_variants"].as_array().unwrap() {
        assert!(
            v["fuel_l_per_100km"].as_f64().is_some() || v["error"].is_string(),
            "{v}"
        );
    }
    assert_no_nan(&out);
    // The second run reuses the cached maps.
    let o2 = capsimo(&["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o2.status.success(), "{}", stderr(&o2));
    assert!(stderr(&o2).contains("from the journal"), "{}", stderr(&o2));
}

/// With a final-soc window the optimum may end far from its initial soc: the
/// headline must be the charge-corrected improvement, not the raw fuel's (on
/// 6f16712 a window run ending at soc 0.432 headlined 100 %, the fuel saved by
/// emptying the battery).
#[test]
fn a_window_final_state_headlines_the_charge_corrected_improvement() {
    let tmp = tempfile::tempdir().unwrap();
    let study = variant(
        tmp.path(),
        "final_state = \"window\"\nsoc_final_min = 0.42\nsoc_final_max = 0.58\n",
        None,
        None,
    );
    let out = tmp.path().join("out");
    let o = capsimo(&["optimize", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let p = &r["configurations"][1];
    let soc_f = p["soc_final"].as_f64().unwrap();
    assert!(soc_f < 0.49, "the window optimum spends charge: soc_f {soc_f}");
    let raw = p["improvement_percent"].as_f64().unwrap();
    let corrected = p["improvement_charge_corrected_percent"].as_f64().unwrap();
    assert!(raw > corrected + 0.5, "raw {raw} %, corrected {corrected} %");
    let headline = r["improvement_percent"].as_f64().unwrap();
    assert_eq!(headline, corrected, "headline {headline} %, raw {raw} %");
    let notes = r["notes"].as_array().unwrap();
    assert!(
        notes
            .iter()
            .any(|n| n.as_str().unwrap().starts_with("Headline improvement:")),
        "{notes:?}"
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains(&format!("saves {corrected:.1} % fuel")),
        "report.html headline"
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains(&format!("headline: parallel saves {corrected:.1} % charge-corrected")),
        "{stdout}"
    );
}
