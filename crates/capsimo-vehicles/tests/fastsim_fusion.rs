//! Cross-check of the 2012 Ford Fusion against FASTSim 3.1.0 (NREL), run on the same cycles
//! in `.venv-fastsim` (`tests/fastsim/setup.sh`; `.ci/run` installs it). Without FASTSim the
//! test fails (`capsimo_testkit::require_tool`).
//!
//! * `studies/vehicles/ford_fusion_2012_fastsim.toml` is the Fusion given FASTSim's
//!   components: FASTSim's body, 1-D engine curve, constant driveline efficiency 0.875 and
//!   accessories, and what FASTSim 3.1's conventional vehicle assumes where it has no component:
//!   no launch device losses (`[ideal_launch]`), no rotating inertia besides the wheels and no
//!   torque lag (the least capsimo's engine-speed state admits, see the file). On UDDS and HWFET:
//!   aerodynamic and rolling energies and distance within 1 % of FASTSim's, compared at FASTSim's
//!   effective air density (it applies 0.977 × the density it reports: measured here on every
//!   cycle), and fuel within 2 % (the issue's acceptance). US06 and WLTC are printed beside.
//! * `studies/vehicles/ford_fusion_2012.toml` is the Fusion with capsimo's own engine data and
//!   a torque converter: its figures are printed beside FASTSim's, with the energy accounts
//!   that explain the difference.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::cycle::DriveCycle;
use capsimo::model::BoundModel;
use capsimo::sim::{run_cycle, CycleRunOptions};
use capsimo_vehicles::VehicleParams;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const CYCLES: [&str; 4] = ["udds", "hwfet", "us06", "wltc3b"];
/// Cycles on which the FASTSim-terms Fusion must agree (the issue's acceptance).
const CHECKED: [&str; 2] = ["udds", "hwfet"];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The venv's Python when FASTSim 3.1.0 imports in it.
fn fastsim_python() -> Option<PathBuf> {
    let py = root().join(".venv-fastsim/bin/python");
    let ok = Command::new(&py)
        .args(["-c", "import fastsim, sys; sys.exit(fastsim.__version__ != '3.1.0')"])
        .status()
        .is_ok_and(|s| s.success());
    ok.then_some(py)
}

/// One capsimo run's figures.
#[derive(Debug)]
struct Ours {
    fuel_j: f64,
    /// Engine brake work [J].
    engine_j: f64,
    clutch_j: f64,
    /// Fuel burnt standing still [J].
    standing_fuel_j: f64,
    distance_m: f64,
    aero_j: f64,
    rolling_j: f64,
    brake_j: f64,
    terms: Vec<(&'static str, f64)>,
    rms_kmh: f64,
    balance: f64,
    l_100km: f64,
}

fn params(file: &str) -> VehicleParams {
    let path = root().join("studies/vehicles").join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    VehicleParams::from_toml_over(&text, file, &VehicleParams::conventional()).unwrap()
}

fn ours(file: &str, cycle: &str) -> Ours {
    let p = params(file);
    let m = capsimo_vehicles::builtin("conventional", Some(&p)).unwrap();
    let spec = m.default_spec().unwrap();
    let mut b = BoundModel::new(m, &spec).unwrap();
    let c = DriveCycle::builtin(cycle).unwrap();
    let r = run_cycle(&mut b, &c, &CycleRunOptions::default()).unwrap();
    let m = b.model();
    let g = |n: &str| m.signal_index(n).map(|i| m.get(i).unwrap()).unwrap_or(0.0);
    let e_in: f64 = capsimo_vehicles::ENERGY_IN_SIGNALS.iter().map(|n| g(n)).sum();
    let e_out: f64 = capsimo_vehicles::ENERGY_OUT_SIGNALS.iter().map(|n| g(n)).sum();
    let n = r.v_ref_mps.len() as f64;
    let se: f64 = r
        .v_ref_mps
        .iter()
        .zip(&r.v_w_mps)
        .map(|(a, b)| ((a - b) * 3.6).powi(2))
        .sum();
    let terms = [
        "loss_engine",
        "loss_gearbox",
        "loss_clutch",
        "loss_brake",
        "energy_aux",
        "kinetic_energy",
    ]
    .iter()
    .map(|t| (*t, g(t)))
    .collect();
    let fuel_kg = g("fuel_mass");
    let lhv = p.engine.fuel_lhv_j_kg;
    let standing_fuel_j = (1..r.time_s.len())
        .filter(|&i| r.v_ref_mps[i] == 0.0 && r.v_ref_mps[i - 1] == 0.0)
        .map(|i| 0.5 * (r.fuel_flow_kg_s[i] + r.fuel_flow_kg_s[i - 1]) * (r.time_s[i] - r.time_s[i - 1]) * lhv)
        .sum();
    Ours {
        fuel_j: g("energy_fuel"),
        engine_j: g("energy_fuel") - g("loss_engine"),
        clutch_j: g("loss_clutch"),
        standing_fuel_j,
        distance_m: g("distance"),
        aero_j: g("work_aero"),
        rolling_j: g("work_rolling"),
        brake_j: g("loss_brake"),
        terms,
        rms_kmh: (se / n).sqrt(),
        balance: (e_in - e_out) / e_in,
        l_100km: fuel_kg / p.engine.fuel_density_kg_l / (g("distance") / 1e5),
    }
}

/// FASTSim's results for every cycle, run on capsimo's cycle data (1 Hz samples).
fn fastsim(py: &Path) -> serde_json::Value {
    let cycles: Vec<serde_json::Value> = CYCLES
        .iter()
        .map(|name| {
            let c = DriveCycle::builtin(name).unwrap();
            serde_json::json!({"name": name, "time_s": c.time_s, "speed_mps": c.speed_mps})
        })
        .collect();
    let mut child = Command::new(py)
        .arg(root().join("tests/fastsim/fusion.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let input = serde_json::json!({ "cycles": cycles }).to_string();
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "FASTSim run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b) / b
}

/// The FASTSim-terms file states FASTSim's own parameters.
fn check_file_is_fastsims(fs: &serde_json::Value, ratio: f64) {
    let v = &fs["vehicle"];
    let f = |k: &str| v[k].as_f64().unwrap();
    let p = params("ford_fusion_2012_fastsim.toml");
    let same = |what: &str, ours: f64, theirs: f64, tol: f64| {
        assert!(
            (ours - theirs).abs() <= tol * theirs.abs(),
            "{what}: ours {ours}, FASTSim {theirs}"
        );
    };
    same("mass", p.body.mass_kg, f("mass_kg"), 1e-5);
    same("c_d", p.body.cd, f("drag_coef"), 1e-12);
    same("A", p.body.frontal_area_m2, f("frontal_area_m2"), 1e-12);
    same("c_rr", p.body.crr, f("wheel_rr_coef"), 1e-12);
    same("r", p.body.wheel_radius_m, f("wheel_radius_m"), 1e-12);
    same(
        "wheel inertia",
        p.body.wheel_inertia_kg_m2,
        f("wheel_inertia_kg_m2_per_wheel") * f("num_wheels"),
        1e-12,
    );
    same("aux", p.accessories.power_w, f("aux_w"), 1e-12);
    same(
        "peak power",
        p.engine.peak_power_kw.unwrap() * 1e3,
        f("engine_peak_w"),
        1e-12,
    );
    same(
        "driveline η",
        p.gearbox.constant_efficiency,
        f("transmission_eff"),
        1e-12,
    );
    same("LHV", p.engine.fuel_lhv_j_kg, f("fuel_specific_energy_j_kg"), 1e-12);
    // FASTSim's conventional vehicle has no launch device, and no rotating inertia but the
    // wheels': the file's engine and gearbox input reflect < 1 % of the mass in first gear
    assert!(p.ideal_launch.is_some() && p.clutch.is_none() && p.torque_converter.is_none());
    let k1 = p.gearbox.ratios[0] * p.final_drive.ratio / p.body.wheel_radius_m;
    let j = p.engine.inertia_kg_m2 + p.gearbox.input_inertia_kg_m2;
    assert!(j * k1 * k1 <= 0.01 * p.body.mass_kg, "rotating inertia {j} kg·m²");
    assert_eq!(f("engine_idle_fuel_w"), 0.0);
    assert_eq!(v["dfco_enabled"].as_bool(), Some(p.engine.fuel_cut_off));
    // the effective density: FASTSim's parameter × the measured ratio
    same("effective ρ", p.body.air_density_kg_m3, 1.2 * ratio, 1e-4);
}

#[test]
fn fusion_agrees_with_fastsim_3_1_0() {
    let Some(py) = capsimo_testkit::require_tool(
        "fastsim",
        fastsim_python(),
        "Install it with `bash tests/fastsim/setup.sh` (FASTSim 3.1.0 into .venv-fastsim).",
    ) else {
        return;
    };
    let fs = fastsim(&py);
    assert_eq!(fs["fastsim_version"], "3.1.0");
    // FASTSim 3.1.0 behaves as if its air density were 0.977 × its parameter: measured on
    // every cycle as drag energy over ½·ρ·c_d·A·Σ v̄³·Δt with the ρ it reports
    let ratios: Vec<f64> = CYCLES
        .iter()
        .map(|c| fs["cycles"][c]["drag_over_nominal"].as_f64().unwrap())
        .collect();
    eprintln!("FASTSim drag / nominal drag at its reported density: {ratios:?}");
    for r in &ratios {
        assert!((r - ratios[0]).abs() < 1e-9 && (r - 0.977).abs() < 1e-3, "{ratios:?}");
    }
    check_file_is_fastsims(&fs, ratios[0]);

    let mut failures = Vec::new();
    eprintln!(
        "{:<7} {:>22} {:>10} {:>9} {:>9} {:>9} {:>9} {:>8} {:>9}",
        "cycle", "model", "fuel MJ", "l/100km", "aero MJ", "roll MJ", "brake MJ", "rms km/h", "balance"
    );
    for cycle in CYCLES {
        let f = &fs["cycles"][cycle];
        let g = |k: &str| f[k].as_f64().unwrap();
        let fs_l100 = g("fuel_j") / 43.2e6 / 0.749 / (g("distance_m") / 1e5);
        eprintln!(
            "{cycle:<7} {:>22} {:>10.3} {:>9.2} {:>9.3} {:>9.3} {:>9.3} {:>8.2} {:>9}   engine work {:.3} MJ, standing fuel {:.3} MJ, mean η {:.3}, its reported brake energy {:.3} MJ",
            "FASTSim 3.1.0",
            g("fuel_j") / 1e6,
            fs_l100,
            g("drag_j") / 1e6,
            g("rolling_j") / 1e6,
            g("brake_j") / 1e6,
            g("max_trace_miss_mps") * 3.6,
            "(max miss)",
            g("engine_out_j") / 1e6,
            g("standing_fuel_j") / 1e6,
            g("engine_out_j") / g("fuel_j"),
            g("brake_reported_j") / 1e6
        );
        for file in ["ford_fusion_2012_fastsim.toml", "ford_fusion_2012.toml"] {
            let o = ours(file, cycle);
            eprintln!(
                "{cycle:<7} {:>22} {:>10.3} {:>9.2} {:>9.3} {:>9.3} {:>9.3} {:>8.2} {:>9.1e}   fuel {:+.2} %, engine work {:.3} MJ (FASTSim {:.3}), standing fuel {:.3} MJ, mean η {:.3}, {:?}",
                if file.contains("fastsim") { "capsimo, FASTSim terms" } else { "capsimo, own data" },
                o.fuel_j / 1e6,
                o.l_100km,
                o.aero_j / 1e6,
                o.rolling_j / 1e6,
                o.brake_j / 1e6,
                o.rms_kmh,
                o.balance,
                100.0 * rel(o.fuel_j, g("fuel_j")),
                o.engine_j / 1e6,
                g("engine_out_j") / 1e6,
                o.standing_fuel_j / 1e6,
                o.engine_j / o.fuel_j,
                o.terms.iter().map(|(n, v)| format!("{n} {:.3} MJ", v / 1e6)).collect::<Vec<_>>()
            );
            if o.balance.abs() >= 1e-5 {
                failures.push(format!("{file} on {cycle}: energy balance {:e}", o.balance));
            }
            if o.rms_kmh.is_nan() || o.rms_kmh >= 2.0 {
                failures.push(format!("{file} on {cycle}: speed error RMS {:.2} km/h", o.rms_kmh));
            }
            if file.contains("fastsim") && CHECKED.contains(&cycle) {
                let d_fuel = rel(o.fuel_j, g("fuel_j"));
                let d_aero = rel(o.aero_j, g("drag_j"));
                let d_roll = rel(o.rolling_j, g("rolling_j"));
                let d_dist = rel(o.distance_m, g("distance_m"));
                // the ideal launch passes power without loss (the lock at idle speed closes a
                // residual slip of the idle governor: joules)
                if o.clutch_j.abs() > 1e-6 * o.fuel_j {
                    failures.push(format!("{cycle}: the ideal launch lost {:.1} J", o.clutch_j));
                }
                if d_fuel.abs() > 0.02 || d_aero.abs() > 0.01 || d_roll.abs() > 0.01 || d_dist.abs() > 0.01 {
                    failures.push(format!(
                        "{cycle}: fuel {:+.2} %, aero {:+.2} %, rolling {:+.2} %, distance {:+.2} % against FASTSim",
                        100.0 * d_fuel,
                        100.0 * d_aero,
                        100.0 * d_roll,
                        100.0 * d_dist
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
