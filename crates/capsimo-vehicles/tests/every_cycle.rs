//! Both built-in vehicles, and the Ford Fusion of `studies/vehicles` (an automatic with a
//! torque converter), on every bundled cycle: no panic, energy balance, speed error within
//! the regulatory trace tolerance except where the car is at full power (detected from the
//! trace and the engine's full-load curve, not assumed), and clutches that lock within about
//! 1.5 s as a driver's would.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::cycle::DriveCycle;
use capsimo::model::BoundModel;
use capsimo::sim::{run_cycle, CycleRun, CycleRunOptions};
use std::sync::OnceLock;

/// (label, built-in, vehicle file in studies/vehicles)
const MODELS: [(&str, &str, Option<&str>); 3] = [
    ("conventional", "conventional", None),
    ("parallel", "parallel", None),
    ("fusion", "conventional", Some("ford_fusion_2012.toml")),
];
const DT: f64 = 0.1;
/// Speed trace tolerance of UN R83 (NEDC) and GTR 15 (WLTP): ±2 km/h in speed and ±1 s in
/// time around the reference.
const TOL_KMH: f64 = 2.0;
const TOL_S: f64 = 1.0;
/// A clutch must lock within this time of the moment locking becomes possible (engine
/// running, gearbox input at or above 0.9 × idle, where the model may lock): a driver lets
/// the clutch in within a second or so; the 1.5 s of the issue.
const LOCK_WITHIN_S: f64 = 1.5;
/// Idle speed of both built-ins [rad/s] (800 rpm, `VehicleParams::conventional`).
const IDLE_RAD_S: f64 = 800.0 * std::f64::consts::PI / 30.0;

const SIGNALS: [&str; 5] = [
    "accel_pedal",
    "engine_speed",
    "engine_torque",
    "clutch_state",
    "clutch_slip",
];

struct Run {
    model: &'static str,
    /// Full-load torque over the bundled engine's [1] (the Fusion's is resized to its power).
    wot_scale: f64,
    /// The car launches on a clutch (not a converter).
    clutch: bool,
    cycle: String,
    run: CycleRun,
    /// (Σ in − Σ out) / Σ in over the energy accumulators.
    balance_rel: f64,
}

fn params(model: &str, file: Option<&str>) -> capsimo_vehicles::VehicleParams {
    let base = capsimo_vehicles::VehicleParams::defaults_for(model).unwrap();
    match file {
        None => base,
        Some(f) => {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../studies/vehicles")
                .join(f);
            capsimo_vehicles::VehicleParams::from_toml_over(&std::fs::read_to_string(path).unwrap(), f, &base).unwrap()
        }
    }
}

fn drive((label, model, file): (&'static str, &'static str, Option<&'static str>), cycle: &str) -> Run {
    let p = params(model, file);
    // the bundled map's peak power: 95.08 kW (SOURCES); a resized engine has its own
    let wot_scale = p.engine.peak_power_kw.map_or(1.0, |kw| kw / 95.08);
    let clutch = p.clutch.is_some();
    let m = capsimo_vehicles::builtin(model, Some(&p)).unwrap();
    let spec = m.default_spec().unwrap();
    let mut b = BoundModel::new(m, &spec).unwrap();
    let c = DriveCycle::builtin(cycle).unwrap();
    let opts = CycleRunOptions {
        comm_step_s: DT,
        extra_signals: SIGNALS.iter().map(|s| s.to_string()).collect(),
        ..Default::default()
    };
    let run = run_cycle(&mut b, &c, &opts).unwrap_or_else(|e| panic!("{label} on {cycle}: {e}"));
    let m = b.model();
    let g = |n: &str| m.signal_index(n).map(|i| m.get(i).unwrap()).unwrap_or(0.0);
    let e_in: f64 = capsimo_vehicles::ENERGY_IN_SIGNALS.iter().map(|n| g(n)).sum();
    let e_out: f64 = capsimo_vehicles::ENERGY_OUT_SIGNALS.iter().map(|n| g(n)).sum();
    Run {
        model: label,
        wot_scale,
        clutch,
        cycle: cycle.to_string(),
        run,
        balance_rel: (e_in - e_out) / e_in,
    }
}

/// Every (model, cycle) run once, cycles in parallel threads, shared by the tests below.
fn runs() -> &'static [Run] {
    static RUNS: OnceLock<Vec<Run>> = OnceLock::new();
    RUNS.get_or_init(|| {
        type Job = ((&'static str, &'static str, Option<&'static str>), &'static str);
        let jobs: Vec<Job> = MODELS
            .iter()
            .flat_map(|m| DriveCycle::builtin_names().iter().map(move |c| (*m, *c)))
            .collect();
        let workers = std::thread::available_parallelism()
            .map_or(2, |n| n.get())
            .min(jobs.len());
        let next = std::sync::atomic::AtomicUsize::new(0);
        let mut out: Vec<(usize, Run)> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..workers)
                .map(|_| {
                    s.spawn(|| {
                        let mut mine = Vec::new();
                        loop {
                            let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let Some(&(m, c)) = jobs.get(k) else { break };
                            mine.push((k, drive(m, c)));
                        }
                        mine
                    })
                })
                .collect();
            handles.into_iter().flat_map(|h| h.join().unwrap()).collect()
        });
        out.sort_by_key(|(k, _)| *k);
        out.into_iter().map(|(_, r)| r).collect()
    })
}

/// Full-load torque of the bundled engine [N·m] at `w` [rad/s] (both built-ins use it
/// unscaled), read here from the data file itself.
fn full_load_nm(w: f64) -> f64 {
    let text = include_str!("../data/engine_SI95_saturn19_torque_limits.csv");
    let mut pts: Vec<(f64, f64)> = Vec::new();
    for line in text.lines().skip(1) {
        let c: Vec<f64> = line.split(',').map(|x| x.trim().parse().unwrap()).collect();
        pts.push((c[1], c[2]));
    }
    if w <= pts[0].0 {
        return pts[0].1;
    }
    for p in pts.windows(2) {
        if w <= p[1].0 {
            return p[0].1 + (p[1].1 - p[0].1) * (w - p[0].0) / (p[1].0 - p[0].0);
        }
    }
    pts[pts.len() - 1].1
}

/// Top of the bundled engine's map [rad/s] (6000 rpm) and the band below it over which the
/// model's rev limiter cuts the torque.
const W_TOP: f64 = 628.3185;
const REV_BAND: f64 = 20.0;

/// Samples at which the car is at full power: the driver's pedal is at the floor and the
/// engine delivers its full-load torque (95 %; or it is on its rev limiter) to the wheels. A
/// pedal at the floor with the engine below full load (engine off, clutch slipping, a shift)
/// is not full power: the powertrain could give more.
fn full_power(r: &CycleRun, wot_scale: f64, clutch: bool) -> Vec<bool> {
    let pedal = r.extra("accel_pedal").unwrap();
    let we = r.extra("engine_speed").unwrap();
    let te = r.extra("engine_torque").unwrap();
    let cl = r.extra("clutch_state").unwrap();
    (0..r.time_s.len())
        .map(|i| {
            let at_limit = te[i] >= 0.95 * wot_scale * full_load_nm(we[i]) || we[i] > W_TOP - REV_BAND;
            // (a converter transmits the engine's torque unlocked too; a slipping clutch does not)
            pedal[i] >= 0.99 && (cl[i] == 2.0 || !clutch) && at_limit
        })
        .collect()
}

/// Distance [km/h] of the driven speed outside the tolerance band around the reference
/// (0 inside it): the band is [min − 2, max + 2] km/h of the reference within ±1 s.
fn outside_band(r: &CycleRun, i: usize) -> f64 {
    let w = (TOL_S / DT).round() as usize;
    let lo_i = i.saturating_sub(w);
    let hi_i = (i + w).min(r.time_s.len() - 1);
    let refs = &r.v_ref_mps[lo_i..=hi_i];
    let lo = refs.iter().cloned().fold(f64::INFINITY, f64::min) * 3.6 - TOL_KMH;
    let hi = refs.iter().cloned().fold(f64::NEG_INFINITY, f64::max) * 3.6 + TOL_KMH;
    let v = r.v_w_mps[i] * 3.6;
    (lo - v).max(v - hi).max(0.0)
}

#[test]
fn every_bundled_cycle_runs_balanced_on_both_builtins() {
    let mut failures = Vec::new();
    for r in runs() {
        let km = r.run.distance_m() / 1000.0;
        let l100 = r.run.fuel_kg() / 0.749 / km * 100.0;
        eprintln!(
            "{:>12} {:<22} {l100:5.2} l/100 km over {km:6.2} km, balance {:9.1e}",
            r.model, r.cycle, r.balance_rel
        );
        // the accumulators close to round-off; 1e-5 leaves three orders for the integrator
        if r.balance_rel.is_nan() || r.balance_rel.abs() >= 1e-5 {
            failures.push(format!(
                "{} on {}: energy balance {:e}",
                r.model, r.cycle, r.balance_rel
            ));
        }
        let cyc = DriveCycle::builtin(&r.cycle).unwrap();
        let want = cyc.distance_m() / 1000.0;
        if (km - want).abs() > 0.01 * want {
            failures.push(format!("{} on {}: {km:.3} km of {want:.3} km", r.model, r.cycle));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn speed_follows_the_trace_tolerance_except_at_full_power() {
    let mut failures = Vec::new();
    for r in runs() {
        let fp = full_power(&r.run, r.wot_scale, r.clutch);
        let n = r.run.time_s.len();
        // Exempt: full power, and after it the catch-up until the speed is back in the band
        // (the deficit built up at full power cannot be made up faster than full power).
        let mut exempt = vec![false; n];
        let mut catching_up = false;
        for i in 0..n {
            let out = outside_band(&r.run, i);
            if fp[i] {
                catching_up = true;
            } else if out == 0.0 {
                catching_up = false;
            }
            exempt[i] = fp[i] || (catching_up && out > 0.0);
        }
        let fp_s = fp.iter().filter(|x| **x).count() as f64 * DT;
        let ex_s = exempt.iter().filter(|x| **x).count() as f64 * DT;
        let (mut worst, mut at) = (0.0_f64, 0.0);
        let mut outside_s = 0.0;
        for (i, ex) in exempt.iter().enumerate() {
            let out = outside_band(&r.run, i);
            if !ex && out > 0.0 {
                outside_s += DT;
                if out > worst {
                    (worst, at) = (out, r.run.time_s[i]);
                }
            }
        }
        eprintln!(
            "{:>12} {:<22} full power {fp_s:5.1} s (exempt with catch-up {ex_s:5.1} s), outside the band elsewhere {outside_s:4.1} s, worst {worst:.2} km/h at {at:.1} s",
            r.model, r.cycle
        );
        if outside_s > 0.0 {
            failures.push(format!(
                "{} on {}: {outside_s:.1} s outside the ±{TOL_KMH} km/h, ±{TOL_S} s band while not at full power, worst {worst:.2} km/h beyond it at {at:.1} s",
                r.model, r.cycle
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn clutches_lock_within_a_drivers_time() {
    let mut failures = Vec::new();
    // (a converter slips by design; its lock-up is another matter)
    for r in runs().iter().filter(|r| r.clutch) {
        let we = r.run.extra("engine_speed").unwrap();
        let slip = r.run.extra("clutch_slip").unwrap();
        let cl = r.run.extra("clutch_state").unwrap();
        let mut since: Option<f64> = None; // when locking became possible in this slip episode
        let (mut worst, mut at, mut episodes) = (0.0_f64, 0.0, 0usize);
        let mut slip_at_lock = 0.0_f64; // largest slip in the sample before a lock [rad/s]
        for i in 0..r.run.time_s.len() {
            if i > 0 && cl[i] == 2.0 && cl[i - 1] == 1.0 {
                slip_at_lock = slip_at_lock.max(slip[i - 1].abs());
            }
            let t = r.run.time_s[i];
            let w_in = we[i] - slip[i];
            let lockable = cl[i] == 1.0 && we[i] > 0.0 && w_in >= 0.9 * IDLE_RAD_S;
            if lockable {
                let t0 = *since.get_or_insert_with(|| {
                    episodes += 1;
                    t
                });
                if t - t0 > worst {
                    (worst, at) = (t - t0, t0);
                }
            } else {
                since = None;
            }
        }
        eprintln!(
            "{:>12} {:<22} {episodes:3} lockable slip episodes, longest {worst:.1} s (from {at:.1} s), largest slip 0.1 s before a lock {slip_at_lock:.1} rad/s",
            r.model, r.cycle
        );
        if worst > LOCK_WITHIN_S {
            failures.push(format!(
                "{} on {}: the clutch slipped {worst:.1} s after it could lock, from {at:.1} s",
                r.model, r.cycle
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
