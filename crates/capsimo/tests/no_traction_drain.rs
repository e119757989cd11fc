//! The accessories drain the battery wherever the machine gives no force: the
//! drain is measured through the model (F_w = 0, machine idle, the engine
//! holding the speed, per gear, speed and soc level) as the map f_aux, and
//! used where f_EM has no value (a speed the machine cannot hold at that soc)
//! and in neutral, instead of d soc/dt = 0 (free accessories).

use capsimo::model::Powertrain;
use capsimo::quasistatic::{soc_rate_per_s, EmMap, SocMap, Stage};
use capsimo::simplify::testmodel::{ToyFactory, ToyParams};
use capsimo::simplify::{generate, Job, Silent};
use capsimo::study::SimplifySettings;

fn params() -> ToyParams {
    ToyParams {
        aux_power_w: 500.0,
        discharge_soc_span: Some((0.3, 0.6)),
        ..ToyParams::default()
    }
}

#[test]
fn the_drain_is_measured_and_used_where_the_machine_gives_no_force() {
    let p = params();
    let f = ToyFactory::new(p.clone());
    let s = SimplifySettings {
        speed_max_mps: 24.0,
        speed_step_mps: 4.0,
        force_max_n: 6000.0,
        force_step_n: 400.0,
        soc_levels: vec![0.4, 0.5, 0.6],
        gears: vec![2, 4],
        threads: 2,
        max_refinements: 0,
        ..SimplifySettings::default()
    };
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
    let aux = out.maps.get("f_aux").expect("the drain map is made for a hybrid");
    let names: Vec<&str> = aux.map.axes().iter().map(|a| a.name()).collect();
    assert_eq!(names, ["gear", "v_w", "soc"]);
    let want = p.soc_dot_idle();
    assert!(want < 0.0);
    let mut defined = 0;
    for (i, &y) in aux.map.data().iter().enumerate() {
        if y.is_finite() {
            defined += 1;
            assert!((y - want).abs() <= 0.01 * want.abs(), "point {i}: {y} vs {want}");
        }
    }
    // the engine holds every speed of the grid in 4th gear, and 0 m/s (creep) in 2nd
    assert!(defined >= 7 * 3, "{defined} drain points");

    let em = EmMap::with_drain(out.maps.get("f_em").unwrap(), Some(aux)).unwrap();
    let stage = |v: f64, f: f64, gear: u32| Stage {
        t_s: 0.0,
        dt_s: 1.0,
        v_mps: v,
        f_w_n: f,
        gear,
    };
    // At 22 m/s in 4th the machine cannot drive at soc 0.4 (its pack gives too little
    // power): f_EM has no value there, yet the accessories still drain the battery.
    assert!(em.soc_dot_per_s(4, 22.0, 400.0, 0.4).is_nan());
    let r = soc_rate_per_s(&em, &stage(22.0, 400.0, 4), 0.0, 0.4);
    assert!((r - want).abs() <= 0.02 * want.abs(), "{r} vs {want}");
    // In neutral the drain at rest.
    let r = soc_rate_per_s(&em, &stage(8.0, 0.0, 0), 0.0, 0.5);
    assert!((r - want).abs() <= 0.02 * want.abs(), "neutral: {r} vs {want}");
    // At standstill the machine gives no force: the drain (here f_EM's own zero-force point).
    let r = soc_rate_per_s(&em, &stage(0.0, 0.0, 2), 0.0, 0.5);
    assert!((r - want).abs() <= 0.02 * want.abs(), "standstill: {r} vs {want}");
}
