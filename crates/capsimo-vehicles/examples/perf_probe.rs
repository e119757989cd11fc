//! Performance and reproducibility probe for the built-in vehicles: drives each model on each
//! solver through NEDC and WLTC 3b at 0.1 s communication steps (as the throughput bench does),
//! prints the end-of-cycle fuel, soc and distance to full precision (to compare results across
//! code changes) and the simulated seconds per CPU second of this thread (load-independent,
//! unlike wall time on a shared machine).
//!
//! `cargo run --release -p capsimo-vehicles --example perf_probe -- [reps] [model/solver]`;
//! with a filter such as `parallel/rk4` it runs only that case (handy under callgrind).
#![allow(clippy::unwrap_used, clippy::expect_used)] // a probe: a failed unwrap is a failed run

use capsimo::cycle::DriveCycle;
use capsimo_vehicles::params::SolverKind;
use capsimo_vehicles::VehicleParams;

/// CPU time of the calling thread [s], from the scheduler's accounting (Linux).
fn thread_cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()))
        .map_or(f64::NAN, |ns| ns * 1e-9)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let reps: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(3);
    let filter = args.get(1).cloned();
    let dt = 0.1;
    for name in ["conventional", "parallel"] {
        for (solver, label) in [(SolverKind::Rk4, "rk4"), (SolverKind::Dopri, "dopri")] {
            let case = format!("{name}/{label}");
            if filter.as_ref().is_some_and(|f| f != &case) {
                continue;
            }
            let mut p = VehicleParams::defaults_for(name).unwrap();
            p.solver.method = solver;
            let mut m = capsimo_vehicles::builtin(name, Some(&p)).unwrap();
            let sr = m.signal_index("speed_ref").unwrap();
            let fuel = m.signal_index("fuel_mass").unwrap();
            let dist = m.signal_index("distance").unwrap();
            let soc = m.signal_index("soc");
            for cycle_name in ["nedc", "wltc3b"] {
                let cycle = DriveCycle::builtin(cycle_name).unwrap();
                let n = (cycle.duration_s() / dt) as usize;
                let refs: Vec<f64> = (1..=n).map(|k| cycle.speed_at(k as f64 * dt)).collect();
                let c0 = thread_cpu_s();
                for _ in 0..reps {
                    m.reset().unwrap();
                    for &v in &refs {
                        m.set(sr, v).unwrap();
                        m.step(dt).unwrap();
                    }
                }
                let cpu = thread_cpu_s() - c0;
                let soc_end = soc.map_or(f64::NAN, |i| m.get(i).unwrap());
                println!(
                    "{case:18} {cycle_name:7} fuel_kg {:.15e} soc {:.15e} dist_m {:.15e} sim_s_per_cpu_s {:.0}",
                    m.get(fuel).unwrap(),
                    soc_end,
                    m.get(dist).unwrap(),
                    reps as f64 * n as f64 * dt / cpu
                );
            }
        }
    }
}
