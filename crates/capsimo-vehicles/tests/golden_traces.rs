//! Golden traces: both built-ins on NEDC and WLTC 3b, every signal at every 0.1 s step,
//! hashed bit for bit. The hashes were taken at commit 43b0493, the last one before the
//! vehicles were rebuilt from per-component modules (issue 13): that rebuild, and any later
//! change that does not mean to change the built-ins' behaviour, must leave them unchanged.
//! A deliberate behaviour change updates them, says so in its commit and bumps
//! `MODEL_VERSION`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::cycle::DriveCycle;
use sha2::{Digest, Sha256};

/// Every signal the built-ins had at 43b0493, in that order (a model without one, the
/// conventional car without the electric ones, skips it).
const SIGNALS: [&str; 52] = [
    "speed_ref",
    "slope_ref",
    "wheel_load_force",
    "gear_request",
    "ice_enable",
    "em_enable",
    "brake_enable",
    "soc_disturbance",
    "fuel_add",
    "split_command_enable",
    "split_em_force",
    "soc_initial",
    "wheel_speed",
    "wheel_force",
    "fuel_flow",
    "gear",
    "ice_on",
    "em_on",
    "brakes_available",
    "soc",
    "soc_dot",
    "engine_speed",
    "engine_torque",
    "machine_speed",
    "machine_torque",
    "battery_voltage",
    "battery_current",
    "battery_power",
    "brake_force",
    "accel_pedal",
    "brake_pedal",
    "clutch_slip",
    "clutch_state",
    "road_load_force",
    "power_limited",
    "fuel_mass",
    "distance",
    "energy_fuel",
    "energy_battery",
    "loss_engine",
    "loss_machine",
    "loss_battery",
    "loss_gearbox",
    "loss_clutch",
    "loss_brake",
    "work_aero",
    "work_rolling",
    "work_grade",
    "work_load",
    "energy_aux",
    "loss_starter",
    "kinetic_energy",
];

/// SHA-256 over the little-endian bits of every signal after every 0.1 s step, and the
/// number of values hashed.
fn trace_hash(model: &str, cycle: &str) -> (String, usize) {
    let mut m = capsimo_vehicles::builtin(model, None).unwrap();
    let idx: Vec<usize> = SIGNALS.iter().filter_map(|s| m.signal_index(s)).collect();
    let sr = m.signal_index("speed_ref").unwrap();
    let c = DriveCycle::builtin(cycle).unwrap();
    let n = (c.duration_s() / 0.1).round() as usize;
    let mut h = Sha256::new();
    let mut count = 0;
    for k in 1..=n {
        m.set(sr, c.speed_at(k as f64 * 0.1)).unwrap();
        m.step(0.1).unwrap();
        for &i in &idx {
            h.update(m.get(i).unwrap().to_le_bytes());
            count += 1;
        }
    }
    (h.finalize().iter().map(|b| format!("{b:02x}")).collect(), count)
}

fn check(model: &str, cycle: &str, want: &str) {
    let (got, count) = trace_hash(model, cycle);
    eprintln!("{model} {cycle}: {count} values, sha256 {got}");
    assert_eq!(got, want, "{model} on {cycle}: the trace changed");
}

#[test]
fn conventional_nedc_trace_is_unchanged() {
    check(
        "conventional",
        "nedc",
        "d1cb5449c987865b44e66f3d755a7e0ce51ed68547a755c0cacdeb39b31488da",
    );
}

#[test]
fn conventional_wltc_trace_is_unchanged() {
    check(
        "conventional",
        "wltc3b",
        "44f59c6dcb1528766341ae5f72be9085bed91f34e7eef73480d51d1196236dd3",
    );
}

#[test]
fn parallel_nedc_trace_is_unchanged() {
    check(
        "parallel",
        "nedc",
        "3edc08047dfa139822d4369eb26b1823f52fde5e9a4c3448403365640e913637",
    );
}

#[test]
fn parallel_wltc_trace_is_unchanged() {
    check(
        "parallel",
        "wltc3b",
        "5dc58d0409c9a9a05fe081f71378a8137439469b72eb93bc43d6ceb0c4b39cd2",
    );
}
