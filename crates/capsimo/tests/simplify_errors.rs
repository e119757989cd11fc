//! Bad input to map generation gives a clear error naming the culprit, and
//! chains finished before a failure stay in the journal.

use capsimo::model::{Powertrain, Role};
use capsimo::simplify::testmodel::{ToyFactory, ToyParams};
use capsimo::simplify::{generate, Job, Silent};
use capsimo::study::SimplifySettings;
use std::path::Path;

fn settings() -> SimplifySettings {
    SimplifySettings {
        speed_max_mps: 12.0,
        speed_step_mps: 4.0,
        force_max_n: 2000.0,
        force_step_n: 500.0,
        gears: vec![1, 2, 3],
        threads: 1,
        max_refinements: 0,
        ..SimplifySettings::default()
    }
}

fn run(f: &ToyFactory, s: &SimplifySettings, pt: Powertrain, cache: Option<&Path>) -> String {
    let job = Job {
        factory: f,
        powertrain: pt,
        cycle: None,
        settings: s,
        soc_window: (0.4, 0.6),
        cache_dir: cache,
        compare_fixed_stop: false,
    };
    match generate(&job, &Silent) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn empty_or_inverted_grids_name_the_field() {
    let f = ToyFactory::new(ToyParams::default());
    let mut s = settings();
    s.speed_max_mps = 0.5;
    let e = run(&f, &s, Powertrain::Conventional, None);
    assert!(e.contains("speed_max_mps") && e.contains("empty"), "{e}");
    let mut s = settings();
    s.force_max_n = -2000.0;
    let e = run(&f, &s, Powertrain::Conventional, None);
    assert!(e.contains("force_max_n"), "{e}");
    let mut s = settings();
    s.soc_levels = vec![0.6, 0.5];
    let e = run(&f, &s, Powertrain::Parallel, None);
    assert!(e.contains("soc_levels"), "{e}");
}

#[test]
fn a_missing_role_is_named_before_any_run() {
    let mut f = ToyFactory::new(ToyParams::default());
    f.spec.roles.remove(&Role::SocDisturbance);
    let e = run(&f, &settings(), Powertrain::Parallel, None);
    assert!(e.contains("soc_disturbance") && e.contains("f_em"), "{e}");
}

#[test]
fn a_nan_from_the_model_names_signal_and_chain_and_keeps_finished_chains() {
    let f = ToyFactory::new(ToyParams {
        nan_in_gear: Some(3),
        ..ToyParams::default()
    });
    let dir = tempfile::tempdir().unwrap();
    let e = run(&f, &settings(), Powertrain::Conventional, Some(dir.path()));
    assert!(
        e.contains("fuel_flow") && e.contains("gear 3") && e.contains("non-finite"),
        "{e}"
    );
    // Gears 1 and 2 ran before gear 3 (one worker, fixed order) and are journaled.
    let mut lines = 0;
    for d in std::fs::read_dir(dir.path()).unwrap() {
        for j in std::fs::read_dir(d.unwrap().path()).unwrap() {
            lines += std::fs::read_to_string(j.unwrap().path()).unwrap().lines().count();
        }
    }
    assert_eq!(lines, 2);
}

#[test]
fn the_combined_powertrain_is_refused_clearly() {
    let f = ToyFactory::new(ToyParams::default());
    let e = run(&f, &settings(), Powertrain::Combined, None);
    assert!(e.contains("combined"), "{e}");
}
