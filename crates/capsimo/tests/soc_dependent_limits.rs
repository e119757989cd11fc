//! f_EM's force limits are functions of soc (paper eq. 19b): on a model whose
//! battery cannot give full power at low soc, each soc level keeps the range
//! its own chain measured (a speed the low level cannot hold is infeasible at
//! that level only), and the optimizer reaches every final soc of the window.

use capsimo::cycle::DriveCycle;
use capsimo::model::{BoundModel, ModelFactory, Powertrain};
use capsimo::optimize::{optimize_parallel, trace_from_run, DpSetup, FinalSoc};
use capsimo::quasistatic::{stages_from_trace, EmMap, IceMap, SocMap};
use capsimo::sim::{run_cycle, CycleRunOptions};
use capsimo::simplify::testmodel::{ToyFactory, ToyParams};
use capsimo::simplify::{generate, Job, Silent};
use capsimo::study::SimplifySettings;

/// The toy HEV with a pack whose discharge power fades below soc 0.6 (a third of
/// 20 kW left at soc 0.4) and 300 W of accessories on the battery.
fn params() -> ToyParams {
    ToyParams {
        discharge_soc_span: Some((0.3, 0.6)),
        aux_power_w: 300.0,
        ..ToyParams::default()
    }
}

fn settings() -> SimplifySettings {
    SimplifySettings {
        speed_max_mps: 24.0,
        speed_step_mps: 4.0,
        force_max_n: 6000.0,
        force_step_n: 400.0,
        soc_levels: vec![0.4, 0.5, 0.6],
        gears: vec![1, 2, 3, 4, 5],
        threads: 2,
        max_refinements: 0,
        ..SimplifySettings::default()
    }
}

/// Up to 12 m/s and a long cruise there (where every soc level can drive the
/// machine: 250 s of about 2.5 kW of traction, 0.12 of soc), then a cruise at
/// 22 m/s, above what the machine can hold at soc 0.4 (9 kW at 24 m/s against
/// 6.4 kW allowed), a stop with regeneration, and standstill.
fn cycle() -> DriveCycle {
    let mut t = Vec::new();
    let mut v = Vec::new();
    for k in 0..=440 {
        let x = f64::from(k);
        let s = match k {
            0..=14 => 0.8 * x,
            15..=265 => 12.0,
            266..=278 => 12.0 + 0.8 * (x - 265.0),
            279..=380 => 22.0,
            381..=408 => (22.0 - 0.8 * (x - 380.0)).max(0.0),
            _ => 0.0,
        };
        t.push(x);
        v.push(s);
    }
    let n = t.len();
    DriveCycle::new("soc-limits", t, v, vec![0.0; n]).expect("valid cycle")
}

#[test]
fn limits_are_per_soc_level_and_every_final_soc_of_the_window_is_reached() {
    let f = ToyFactory::new(params());
    let s = settings();
    let job = Job {
        factory: &f,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: &s,
        soc_window: (0.4, 0.6),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    let out = generate(&job, &Silent).expect("maps");
    let em_q = out.maps.get("f_em").expect("f_em");
    let ice_q = out.maps.get("f_ice").expect("f_ice");
    let em = EmMap::with_drain(em_q, out.maps.get("f_aux")).expect("f_em");
    // 24 m/s in 4th gear: the machine cannot hold it at soc 0.4, it can at 0.5 and 0.6.
    assert_eq!(
        em.em_force_limits_n(4, 24.0, 0.4),
        None,
        "soc 0.4 borrowed another level's range"
    );
    let (lo5, hi5) = em.em_force_limits_n(4, 24.0, 0.5).expect("soc 0.5 holds 24 m/s");
    assert!(hi5 > 0.0 && lo5 < 0.0);
    // ... and the drain holds there at every level: the machine at zero force still
    // feeds the accessories (−300 W of 5.4 MJ).
    let drain = -300.0 / params().battery_energy_j;
    for soc in [0.4, 0.45, 0.6] {
        let r = capsimo::quasistatic::soc_rate_per_s(
            &em,
            &capsimo::quasistatic::Stage {
                t_s: 0.0,
                dt_s: 1.0,
                v_mps: 22.0,
                f_w_n: 300.0,
                gear: 4,
            },
            0.0,
            soc,
        );
        assert!((r - drain).abs() < 0.05 * drain.abs(), "soc {soc}: {r} vs {drain}");
    }

    // The model's own trace over the cycle.
    let mut m = BoundModel::new(f.create().expect("model"), &f.spec()).expect("bound");
    let run = run_cycle(&mut m, &cycle(), &CycleRunOptions::default()).expect("cycle run");
    let trace = trace_from_run(&run, "toy").expect("trace");
    let stages = stages_from_trace(&trace, 1.0).expect("stages");
    assert!(
        stages.iter().any(|s| s.v_mps > 21.0 && s.gear == 4),
        "the cruise is above 20 m/s in 4th"
    );
    let ice = IceMap::new(ice_q).expect("f_ice");
    let setup = |soc_f: f64| DpSetup {
        soc_initial: 0.5,
        soc_min: 0.4,
        soc_max: 0.6,
        soc_points: 201,
        control_points: 41,
        final_soc: FinalSoc::Exact { soc_f },
        electric_driving: true,
    };
    // What the model itself can reach: anything down to soc_min (the low-speed
    // cruise can take 0.12 of soc electrically, the drain more), and up to what
    // the last 30 s at standstill leave after the last regeneration: the
    // accessories drain 300 W · 30 s = 0.0017 of soc there, so 0.6 itself is out
    // of reach and must be refused naming the window, and 0.59 is not.
    for soc_f in [0.40, 0.42, 0.45, 0.50, 0.55, 0.59] {
        let o = optimize_parallel(&stages, &ice, &em, &setup(soc_f)).unwrap_or_else(|e| panic!("soc_f {soc_f}: {e}"));
        assert!(
            (o.run.soc_final() - soc_f).abs() < 1e-6,
            "soc_f {soc_f}: {}",
            o.run.soc_final()
        );
        assert!(o.run.soc.iter().all(|&x| (0.4 - 1e-9..=0.6 + 1e-9).contains(&x)));
    }
    let e = optimize_parallel(&stages, &ice, &em, &setup(0.6))
        .unwrap_err()
        .to_string();
    assert!(e.contains("19f") || e.contains("19e"), "{e}");
}
