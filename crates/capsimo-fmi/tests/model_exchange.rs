//! Model Exchange FMUs (FMI 2.0 and 3.0, written in C in
//! tests/fixtures/me_models.c and built here with the system C compiler),
//! integrated by capsimo, against FMPy 0.3.32's simulateME with CVode on the
//! same FMUs: a bouncing ball (state events) and a ticker (time events, an
//! input event). Both solvers run at a relative tolerance of 1e-9 (FMPy's
//! CVode: atol = rtol · nominal = 1e-9); the rows must match in number (a
//! row per communication point, two per event), and every value and time to
//! 1e-6 (relative, with 1e-6 as the absolute floor near zero): three orders
//! above the local tolerance, for the global error of two different solvers
//! over ten bounces whose times each carry the error of the ones before.
//! Also against the analytic solution, and the faults: an event iteration
//! that does not converge, a Discard the integrator cannot step around.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

#[path = "common/cfmu.rs"]
mod cfmu;

use capsimo_fmi::me::{simulate_me, MeSlave};
use capsimo_fmi::simulate::{Experiment, InputTable, Inputs, Interpolation, Run, RunEnd, ValueKind};
use capsimo_fmi::worker::{WorkerCommand, WorkerInstance, WorkerOptions};
use capsimo_fmi::{Fmu, Interface, MeInstance, OpenOptions, SolverKind, SolverOptions};
use cfmu::MeModel;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The relative tolerance both solvers run at, and what the comparison allows.
const RTOL: f64 = 1e-9;
const COMPARE: f64 = 1e-6;

use capsimo_testkit::{fmpy_python, repo_root};

fn tools() -> Option<(PathBuf, PathBuf)> {
    let py = capsimo_testkit::require_tool(
        "fmpy",
        fmpy_python(),
        "Make the venv with `bash tests/fmpy/setup.sh` (FMPy in .venv at the repository root); .ci/run does.",
    )?;
    Some((py, cfmu::cc()?))
}

struct Case<'a> {
    fmu: &'a Path,
    stop: f64,
    step: f64,
    input: Option<&'a str>,
    starts: &'a [(&'a str, f64)],
    record: &'a [&'a str],
}

fn fmpy_rows(py: &Path, dir: &Path, c: &Case<'_>) -> Vec<Vec<f64>> {
    let raw = dir.join("fmpy.f64");
    let mut cmd = Command::new(py);
    cmd.arg(repo_root().join("tests/fmpy/simulate.py"))
        .arg(c.fmu)
        .args(["--me", "--relative-tolerance", &format!("{RTOL:?}")])
        .args(["--start-time", "0", "--stop-time", &format!("{:?}", c.stop)])
        .args(["--step", &format!("{:?}", c.step)]);
    if let Some(text) = c.input {
        let p = dir.join("in.csv");
        std::fs::write(&p, text).unwrap();
        cmd.arg("--input").arg(p);
    }
    for (n, v) in c.starts {
        cmd.arg("--start").arg(format!("{n}={v:?}"));
    }
    cmd.arg("--variables").arg(c.record.join(",")).arg("--raw").arg(&raw);
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "FMPy failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&raw).unwrap();
    let vals: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect();
    vals.chunks(c.record.len() + 1).map(<[f64]>::to_vec).collect()
}

fn worker_command() -> WorkerCommand {
    WorkerCommand {
        program: PathBuf::from(env!("CARGO_BIN_EXE_capsimo-fmi-worker")),
        args: vec![],
    }
}

/// capsimo's run, as `capsimo fmu simulate --interface me` sets it up (in process or in a worker).
fn capsimo_run(c: &Case<'_>, solver: SolverOptions, worker: bool) -> Run {
    let fmu = Fmu::open_with(
        c.fmu,
        &OpenOptions {
            interface: Some(Interface::ModelExchange),
            ..Default::default()
        },
    )
    .unwrap();
    let md = fmu.description().clone();
    let table = c.input.map(|t| InputTable::parse_csv(t, "in.csv").unwrap());
    let mut starts: Vec<(String, f64)> = c.starts.iter().map(|(n, v)| (n.to_string(), *v)).collect();
    let (mut sigs, mut modes, mut discrete) = (Vec::new(), Vec::new(), Vec::new());
    if let Some(t) = &table {
        for (j, n) in t.names.iter().enumerate() {
            let v = md.variable(n).unwrap();
            sigs.push(fmu.signals().iter().position(|s| &s.name == n).unwrap());
            let m = if v.var_type.is_float() {
                Interpolation::Linear
            } else {
                Interpolation::Hold
            };
            modes.push(m);
            discrete.push(!v.var_type.is_float());
            starts.push((n.clone(), t.value(j, 0.0, m, false)));
        }
    }
    let opts = WorkerOptions {
        starts,
        start_time_s: Some(0.0),
        stop_time_s: Some(c.stop),
        interface: Some(Interface::ModelExchange),
        solver,
        ..Default::default()
    };
    let record: Vec<usize> = c
        .record
        .iter()
        .map(|n| fmu.signals().iter().position(|s| &s.name == n).unwrap())
        .collect();
    let kinds = c
        .record
        .iter()
        .map(|n| {
            if md.variable(n).unwrap().var_type.is_integer() {
                ValueKind::Integer
            } else {
                ValueKind::Real
            }
        })
        .collect();
    let exp = Experiment {
        start_s: 0.0,
        stop_s: c.stop,
        step_s: c.step,
        variable_steps: true,
        event_mode: false,
    };
    let inputs = table.as_ref().map(|t| Inputs {
        table: t,
        signals: &sigs,
        modes: &modes,
        discrete: &discrete,
    });
    let names = c.record.iter().map(|s| s.to_string()).collect();
    if worker {
        let mut w = WorkerInstance::spawn_with(c.fmu, &worker_command(), &opts).unwrap();
        simulate_me(&mut w as &mut dyn MeSlave, &exp, inputs, &record, names, kinds).unwrap()
    } else {
        let mut m = MeInstance::new(&fmu, &opts.instance_options()).unwrap();
        simulate_me(&mut m as &mut dyn MeSlave, &exp, inputs, &record, names, kinds).unwrap()
    }
}

/// Worst difference over every row and column, relative with an absolute floor of 1.
fn compare(ours: &[Vec<f64>], theirs: &[Vec<f64>], names: &[&str], what: &str) -> f64 {
    assert_eq!(
        ours.len(),
        theirs.len(),
        "{what}: number of rows (events located alike)"
    );
    let mut worst = 0.0f64;
    for (k, (a, b)) in ours.iter().zip(theirs).enumerate() {
        for (j, (x, y)) in a.iter().zip(b).enumerate() {
            let d = (x - y).abs() / x.abs().max(y.abs()).max(1.0);
            let name = if j == 0 { "time" } else { names[j - 1] };
            assert!(
                d <= COMPARE,
                "{what}: row {k} {name}: capsimo {x:?}, FMPy {y:?} ({d:e})"
            );
            worst = worst.max(d);
        }
    }
    worst
}

fn dopri() -> SolverOptions {
    SolverOptions {
        kind: SolverKind::Dopri5,
        rtol: Some(RTOL),
        step_s: None,
    }
}

#[test]
fn bouncing_ball_state_events_as_fmpy_locates_them() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let record = ["h", "v", "bounces"];
    for fmi3 in [false, true] {
        let fmu = cfmu::me_fmu(&cc, dir.path(), MeModel::Ball, fmi3, "", "");
        let case = Case {
            fmu: &fmu,
            stop: 3.0,
            step: 0.1,
            input: None,
            starts: &[],
            record: &record,
        };
        let theirs = fmpy_rows(&py, dir.path(), &case);
        let ours = capsimo_run(&case, dopri(), false);
        assert!(matches!(ours.end, RunEnd::Completed), "{:?}", ours.end);
        let worst = compare(
            &ours.trajectory.rows,
            &theirs,
            &record,
            &format!("ball FMI {}", 2 + fmi3 as u8),
        );
        let bounces = ours.trajectory.rows.last().unwrap()[3];
        assert!(bounces >= 10.0, "the ball bounced {bounces} times");
        // Analytic first bounce: t = sqrt(2 h0 / g), exit speed e·g·t.
        let t1 = (2.0f64 / 9.81).sqrt();
        let first = ours.trajectory.rows.iter().position(|r| r[3] == 1.0).unwrap();
        let (t, v) = (ours.trajectory.rows[first][0], ours.trajectory.rows[first][2]);
        assert!(
            (t - t1).abs() < 1e-9 && (v - 0.7 * 9.81 * t1).abs() < 1e-8,
            "first bounce at {t} s, {v} m/s"
        );
        println!(
            "ball FMI {}: {} rows, {bounces} bounces, worst difference to FMPy {worst:e}",
            2 + fmi3 as u8,
            theirs.len()
        );
        if fmi3 {
            // The same through a worker process, bit for bit.
            let w = capsimo_run(&case, dopri(), true);
            assert_eq!(w.trajectory.rows, ours.trajectory.rows, "worker vs in process");
        }
    }
}

#[test]
fn ticker_time_events_and_an_input_event_as_in_fmpy() {
    let Some((py, cc)) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let record = ["x", "s", "ticks"];
    let input = "time,u\n0,0\n0.45,0\n0.45,1\n3,1\n";
    for fmi3 in [false, true] {
        let fmu = cfmu::me_fmu(&cc, dir.path(), MeModel::Ticker, fmi3, "", "");
        let case = Case {
            fmu: &fmu,
            stop: 2.0,
            step: 0.25,
            input: Some(input),
            starts: &[],
            record: &record,
        };
        let theirs = fmpy_rows(&py, dir.path(), &case);
        let ours = capsimo_run(&case, dopri(), false);
        assert!(matches!(ours.end, RunEnd::Completed), "{:?}", ours.end);
        let worst = compare(&ours.trajectory.rows, &theirs, &record, "ticker");
        // Ticks at 0.3, 0.6, ..., 1.8: 6; x piecewise exponential toward s + u.
        let last = ours.trajectory.rows.last().unwrap();
        assert_eq!(last[3], 6.0);
        let mut x = 0.0f64;
        let mut t = 0.0;
        let mut s = 0.0;
        for te in [0.3, 0.45, 0.6, 0.9, 1.2, 1.5, 1.8, 2.0] {
            let u = if t >= 0.45 { 1.0 } else { 0.0 };
            x = (s + u) + (x - (s + u)) * (-2.0f64 * (te - t)).exp();
            if te != 0.45 && te != 2.0 {
                s = 1.0 - s;
            }
            t = te;
        }
        assert!((last[1] - x).abs() < 1e-8, "x(2) = {} vs analytic {x}", last[1]);
        println!(
            "ticker FMI {}: {} rows, worst difference to FMPy {worst:e}",
            2 + fmi3 as u8,
            theirs.len()
        );
    }
}

#[test]
fn step_events_after_integrator_steps_and_rk4() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    for fmi3 in [false, true] {
        let fmu = cfmu::me_fmu(&cc, dir.path(), MeModel::StepEvents, fmi3, "", "");
        let case = Case {
            fmu: &fmu,
            stop: 1.0,
            step: 0.5,
            input: None,
            starts: &[],
            record: &["x", "events"],
        };
        let rk4 = SolverOptions {
            kind: SolverKind::Rk4,
            rtol: None,
            step_s: Some(0.01),
        };
        let run = capsimo_run(&case, rk4, false);
        let last = run.trajectory.rows.last().unwrap();
        // x' = 1 integrates exactly; an event after the first step at which x
        // has grown by 0.1 since the last one: at 0.1, 0.2, ..., 1.0 (within round-off).
        assert!((last[1] - 1.0).abs() < 1e-12, "x(1) = {}", last[1]);
        assert!((9.0..=10.0).contains(&last[2]), "{} step events", last[2]);
        // each event adds two rows (before and after) to the three grid rows
        assert_eq!(run.trajectory.rows.len(), 3 + 2 * last[2] as usize);
    }
}

#[test]
fn an_event_iteration_that_does_not_converge_is_a_clear_error() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    for fmi3 in [false, true] {
        let fmu = cfmu::me_fmu(&cc, dir.path(), MeModel::Ball, fmi3, "", "");
        let case = Case {
            fmu: &fmu,
            stop: 3.0,
            step: 0.1,
            input: None,
            starts: &[("diverge", 1.0)],
            record: &["h", "v"],
        };
        for worker in [false, true] {
            let run = capsimo_run(&case, dopri(), worker);
            let RunEnd::Failed(e) = &run.end else {
                panic!("{:?}", run.end)
            };
            let e = e.to_string();
            let f = if fmi3 {
                "fmi3UpdateDiscreteStates"
            } else {
                "fmi2NewDiscreteStates"
            };
            assert!(
                e.contains("FMU 'ball'") && e.contains("does not converge") && e.contains(f) && e.contains("t = 0.45"),
                "{e}"
            );
            // the rows before the first bounce are kept
            assert_eq!(run.trajectory.rows.len(), 6);
        }
    }
}

#[test]
fn a_discard_the_integrator_cannot_step_around_names_fmu_and_states() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    for fmi3 in [false, true] {
        let fmu = cfmu::me_fmu(&cc, dir.path(), MeModel::Ball, fmi3, "", "");
        // No bounce (e < 0): the ball falls through the floor into the region the FMU refuses.
        let case = Case {
            fmu: &fmu,
            stop: 3.0,
            step: 0.1,
            input: None,
            starts: &[("e", -1.0), ("discard_below", -0.5)],
            record: &["h", "v"],
        };
        let run = capsimo_run(&case, dopri(), true);
        let RunEnd::Failed(e) = &run.end else {
            panic!("{:?}", run.end)
        };
        let e = e.to_string();
        let f = if fmi3 {
            "fmi3GetContinuousStateDerivatives"
        } else {
            "fmi2GetDerivatives"
        };
        let d = if fmi3 { "fmi3Discard" } else { "fmi2Discard" };
        assert!(
            e.contains("FMU 'ball'")
                && e.contains(f)
                && e.contains(d)
                && e.contains("h = -0.4999")
                && e.contains("v = -5.42"),
            "{e}"
        );
        assert!(e.contains("below discard_below"), "the FMU's message: {e}");
        // The ball reaches h = -0.5 at t = sqrt(3/9.81) = 0.553 s: the rows
        // before are kept (0 to 0.5 s, and two at the crossing of h = 0 at 0.4515 s).
        assert_eq!(run.trajectory.rows.len(), 8);
    }
}

/// A Model Exchange instance as a `DynamicModel`: save and restore through
/// FMU states, and by replay from reset when the FMU cannot save its state;
/// both continue exactly as the run that was not interrupted.
#[test]
fn saved_states_through_fmu_states_and_by_replay() {
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    for (fmi3, caps, tag) in [
        (false, "", ""),
        (true, "", ""),
        (false, "canGetAndSetFMUstate=\"false\"", "-nostate"),
    ] {
        let caps_attr = if caps.is_empty() {
            String::new()
        } else {
            caps.to_string()
        };
        let path = cfmu::me_fmu(&cc, dir.path(), MeModel::Ticker, fmi3, "", tag);
        let path = if caps_attr.is_empty() {
            path
        } else {
            // the same binary, described without FMU states
            let text =
                cfmu::me_description(MeModel::Ticker, fmi3, "").replace("canGetAndSetFMUstate=\"true\"", &caps_attr);
            let lib = dir.path().join("ticker-2.so");
            cfmu::pack(&dir.path().join("ticker-nostate.fmu"), &text, &lib, "ticker")
        };
        let fmu = Fmu::open(&path).unwrap();
        assert_eq!(fmu.interface(), Interface::ModelExchange, "an ME-only FMU opens for ME");
        let mut m = fmu.instantiate_model(&Default::default()).unwrap();
        let (x, u) = (m.signal_index("x").unwrap(), m.signal_index("u").unwrap());
        m.set(u, 0.5).unwrap();
        for _ in 0..7 {
            m.step(0.1).unwrap();
        }
        let snap = m.save_state().unwrap();
        let mut tail = Vec::new();
        for _ in 0..8 {
            m.step(0.1).unwrap();
            tail.push(m.get(x).unwrap());
        }
        m.restore_state(&snap).unwrap();
        assert!((m.time() - 0.7).abs() < 1e-12, "time restored: {}", m.time());
        let again: Vec<f64> = (0..8)
            .map(|_| {
                m.step(0.1).unwrap();
                m.get(x).unwrap()
            })
            .collect();
        assert_eq!(tail, again, "FMI 3 {fmi3}, {tag}: the continuation after restore");
    }
}

/// Map generation through a Model Exchange FMU: a vehicle on a dynamometer
/// whose steady state is known (v = speed_ref, F_w = the landed force, fuel
/// and d soc/dt algebraic in them) gives its analytic maps within the
/// solver's tolerance, every grid point of both maps (the dyno has no limits).
/// Its speed lag is fast (tau_v = 0.02 s), so that by the time the
/// steady-state detector fires the transient has died out to round-off and
/// the detector's own threshold does not show; what remains is the
/// integrator's error on v, up to rtol·(1 + v) per step, which reaches the
/// map through F_w = ... + m·(v_ref − v)/tau_v and through v itself:
/// |Δy| ≤ |∂y/∂P|·(v·(m/tau_v) + |F|)·rtol·(1 + v) (the tolerance below).
/// That same error is noise on y at every step, and the detector can only
/// fire where the noise is small against its floor of z_max
/// (`DEFAULT_Z_FLOOR`, 1e-9 in SI units; at F_w = 0 the value itself is 0,
/// so the floor is all there is): rtol is the largest power of ten that
/// keeps that noise at the fastest grid speed within the detector's
/// tolerance ε (1e-3) of the floor. (At rtol = 1e-8 the noise on F_w is
/// 6e-4 N, on d soc/dt 1.2e-10 at 4 m/s, and no zero-force point of f_EM
/// settled within the cap; at 1e-10, 2 % of the floor at 12 m/s, the 12 m/s
/// one did not.)
#[test]
fn map_generation_through_a_model_exchange_fmu_gives_the_analytic_maps() {
    use capsimo::model::{ModelFactory, Powertrain};
    use capsimo::simplify::chain::speed_reference;
    use capsimo::simplify::steady::DEFAULT_Z_FLOOR;
    use capsimo::simplify::{generate, Job, Silent};
    use capsimo::study::SimplifySettings;
    let Some(cc) = cfmu::cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = cfmu::me_fmu(&cc, dir.path(), MeModel::Dyno, true, "", "");
    let fmu = Fmu::open(&path).unwrap();
    assert_eq!(fmu.interface(), Interface::ModelExchange);
    let spec = fmu.default_spec().unwrap();
    // The dyno's parameters (me_models.c; tau_v set below).
    let (c0, c1, eta, energy, mass, tau_v) = (2e-4, 7.8e-8, 0.9, 1.8e7, 1200.0, 0.02);
    let v_max = 12.0;
    let dsoc_dp = 1.0 / (eta * energy);
    let noise_per_rtol = dsoc_dp * v_max * (mass / tau_v) * (1.0 + v_max);
    let epsilon = SimplifySettings::default().steady.tolerance;
    let rtol = 10f64.powf((epsilon * DEFAULT_Z_FLOOR / noise_per_rtol).log10().floor());
    assert!((1e-13..=1e-9).contains(&rtol), "rtol {rtol:e}");
    let opts = capsimo_fmi::InstanceOptions {
        starts: vec![("tau_v".into(), tau_v)],
        solver: SolverOptions {
            kind: SolverKind::Dopri5,
            rtol: Some(rtol),
            step_s: None,
        },
        ..Default::default()
    };
    let factory = capsimo_fmi::FmuFactory::new(fmu, opts, spec).unwrap();
    let s = SimplifySettings {
        speed_max_mps: v_max,
        speed_step_mps: 4.0,
        force_max_n: 1000.0,
        force_step_n: 500.0,
        soc_levels: vec![0.5, 0.6],
        gears: vec![1],
        threads: 2,
        max_refinements: 0,
        ..SimplifySettings::default()
    };
    let job = Job {
        factory: &factory as &dyn ModelFactory,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: &s,
        soc_window: (0.4, 0.7),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    let out = generate(&job, &Silent).unwrap();

    for kind in ["f_ice", "f_em"] {
        let map = &out.maps.get(kind).unwrap().map;
        let grid = map.grid();
        let mut worst = 0.0f64;
        let mut defined = 0;
        let mut values = Vec::new();
        for p in 0..grid.len() {
            let y = map.get_at(p, 0).unwrap();
            let mut at = vec![0.0; grid.ndim()];
            grid.coords(p, &mut at);
            // axes: gear, speed, force (, soc)
            let (v, f) = (speed_reference(at[1], s.speed_step_mps), at[2]);
            let power = f * v;
            let analytic = if kind == "f_ice" {
                c0 + c1 * power.max(0.0)
            } else {
                let pb = if power > 0.0 { power / eta } else { power * eta };
                -pb / energy
            };
            assert!(!y.is_nan(), "{kind}: point {at:?} is outside, the dyno has no limits");
            values.push((y, analytic, at));
            defined += 1;
        }
        let mut worst_share = 0.0f64;
        for (y, analytic, at) in values {
            let (v, f) = (speed_reference(at[1], s.speed_step_mps), at[2]);
            // |∂y/∂P| (the larger branch), P = F·v
            let dy_dp = if kind == "f_ice" { c1 } else { dsoc_dp };
            // The integrator keeps each step's error on v within atol + rtol·|v| = rtol·(1 + v).
            let dv = rtol * (1.0 + v);
            let tol = dy_dp * v * (mass / tau_v) * dv + dy_dp * f.abs() * dv + 1e-15 * analytic.abs();
            let d = (y - analytic).abs();
            assert!(
                d <= tol,
                "{kind} at {at:?}: map {y:e}, analytic {analytic:e} ({d:e} > {tol:e})"
            );
            // relative, absolute where the value is 0 (f_EM at F_w = 0)
            worst = worst.max(if analytic == 0.0 { d } else { d / analytic.abs() });
            worst_share = worst_share.max(d / tol);
        }
        println!(
            "{kind}: {defined} points, worst relative difference to the analytic map {worst:e} \
             ({:.0} % of the propagated solver tolerance at worst)",
            100.0 * worst_share
        );
    }
}
