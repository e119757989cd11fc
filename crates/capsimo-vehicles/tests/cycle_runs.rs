//! Whole-cycle runs of the built-in vehicles through `capsimo::sim::run_cycle`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::cycle::DriveCycle;
use capsimo::model::BoundModel;
use capsimo::sim::{run_cycle, CycleRunOptions};

fn run(model: &str, cycle: &str) -> capsimo::sim::CycleRun {
    let m = capsimo_vehicles::builtin(model, None).unwrap();
    let spec = m.default_spec().unwrap();
    let mut b = BoundModel::new(m, &spec).unwrap();
    let c = DriveCycle::builtin(cycle).unwrap();
    let opts = CycleRunOptions {
        extra_signals: [
            "engine_speed",
            "engine_torque",
            "clutch_state",
            "power_limited",
            "accel_pedal",
            "brake_force",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        ..Default::default()
    };
    run_cycle(&mut b, &c, &opts).unwrap()
}

#[test]
fn conventional_nedc_fuel_is_plausible() {
    let r = run("conventional", "nedc");
    let km = r.distance_m() / 1000.0;
    let l100 = r.fuel_kg() / 0.749 / km * 100.0;
    let err: Vec<f64> = r.v_ref_mps.iter().zip(&r.v_w_mps).map(|(a, b)| (a - b) * 3.6).collect();
    let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
    eprintln!(
        "NEDC conventional: {l100:.2} l/100km, {km:.3} km, rms {rms:.2} km/h, wall {:.2}s",
        r.wall_s
    );
    if std::env::var("DUMP").is_ok() {
        let mut s = String::from("t,vr,vw,fw,gear,fuel,we,te,cl,pl,acc,brk\n");
        for i in 0..r.time_s.len() {
            s += &format!(
                "{},{:.3},{:.3},{:.1},{},{:.5},{:.1},{:.1},{},{},{:.3},{:.1}\n",
                r.time_s[i],
                r.v_ref_mps[i] * 3.6,
                r.v_w_mps[i] * 3.6,
                r.f_w_n[i],
                r.gear[i],
                r.fuel_flow_kg_s[i] * 1000.0,
                r.extra[0].1[i] * 30.0 / std::f64::consts::PI,
                r.extra[1].1[i],
                r.extra[2].1[i],
                r.extra[3].1[i],
                r.extra[4].1[i],
                r.extra[5].1[i]
            );
        }
        std::fs::write("/tmp/veh_dump.csv", s).unwrap();
    }
    assert!((5.5..9.5).contains(&l100), "{l100}");
    assert!(rms < 2.0, "rms {rms}");
}

/// Energy in (fuel + battery chemical) and out (losses, road work, aux, ΔKE) from the model's accumulators.
pub fn energy_balance(m: &dyn capsimo::model::DynamicModel) -> (f64, f64) {
    let g = |n: &str| m.signal_index(n).map(|i| m.get(i).unwrap()).unwrap_or(0.0);
    let e_in: f64 = capsimo_vehicles::ENERGY_IN_SIGNALS.iter().map(|n| g(n)).sum();
    let out: f64 = capsimo_vehicles::ENERGY_OUT_SIGNALS.iter().map(|n| g(n)).sum();
    (e_in, out)
}

#[test]
fn hev_nedc_runs_and_balances() {
    for model in ["conventional", "parallel"] {
        let m = capsimo_vehicles::builtin(model, None).unwrap();
        let spec = m.default_spec().unwrap();
        let mut b = BoundModel::new(m, &spec).unwrap();
        let c = DriveCycle::builtin("nedc").unwrap();
        let r = run_cycle(&mut b, &c, &CycleRunOptions::default()).unwrap();
        let km = r.distance_m() / 1000.0;
        let l100 = r.fuel_kg() / 0.749 / km * 100.0;
        let (ein, eout) = energy_balance(b.model());
        let soc = r.soc.as_ref().map(|s| (s[0], *s.last().unwrap()));
        eprintln!(
            "{model}: {l100:.2} l/100km, in {ein:.0} J out {eout:.0} J rel {:.2e}, soc {soc:?}",
            (ein - eout) / ein
        );
        assert!(((ein - eout) / ein).abs() < 0.01);
    }
}

/// Every vehicle file in studies/vehicles parses over its built-in, builds, and runs the first
/// ECE-15 of the NEDC balanced.
#[test]
fn every_study_vehicle_file_builds_and_runs() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies/vehicles");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let model = if name.starts_with("parallel") {
            "parallel"
        } else {
            "conventional"
        };
        let base = capsimo_vehicles::VehicleParams::defaults_for(model).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let p = capsimo_vehicles::VehicleParams::from_toml_over(&text, &name, &base)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let m = capsimo_vehicles::builtin(model, Some(&p)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let spec = m.default_spec().unwrap();
        let mut b = BoundModel::new(m, &spec).unwrap();
        let c = DriveCycle::builtin("nedc").unwrap();
        let opts = CycleRunOptions {
            max_time_s: Some(195.0),
            ..Default::default()
        };
        let r = run_cycle(&mut b, &c, &opts).unwrap();
        let (ein, eout) = energy_balance(b.model());
        assert!(((ein - eout) / ein).abs() < 1e-5, "{name}: balance");
        assert!(r.distance_m() > 900.0, "{name}: {} m", r.distance_m());
        n += 1;
    }
    assert!(n >= 5, "{n} vehicle files");
}
