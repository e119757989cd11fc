//! What an engine start, stop and gear shift cost in the built-in models, measured through the
//! black box (`capsimo::optimize::switching`, issue 12 item 2).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::model::BoundModel;
use capsimo::optimize::switching::{measure_switch_costs, SwitchMeasureSetup, MEASURED};
use capsimo::study::Study;

fn bound(name: &str) -> BoundModel {
    let m = capsimo_vehicles::builtin(name, None).unwrap();
    let spec = m.default_spec().unwrap();
    BoundModel::new(m, &spec).unwrap()
}

/// The parallel HEV at NEDC's median moving speed: a start burns fuel beyond the engine that was
/// already on and draws charge (the starter, and the machine while the engine cranks and its
/// clutch closes); the shift to the next gear is measured too. Physical bounds only: a start is
/// less than a second of the engine at full power (Saturn 1.9 l, 63 kW at ~0.25 kg/kWh: 4.4 g/s),
/// and the speed dip of the start is inside the cycle's ±2 km/h tolerance.
#[test]
fn the_parallel_hev_start_costs_fuel_and_charge() {
    let study = Study::default_study().unwrap();
    let setup = SwitchMeasureSetup::from_study(&study, &[1, 2, 3, 4, 5]);
    let mut m = bound("parallel");
    let r = measure_switch_costs(&mut m, &[14.0], &setup).unwrap();
    assert_eq!(r.method, MEASURED);
    let p = &r.points[0];
    assert!(p.start.gear >= 1, "{p:?}");
    assert!(p.start.soc < 0.0, "a start draws charge: {p:?}");
    assert!(p.start.fuel_kg > 0.0 && p.start.fuel_kg < 4.4e-3, "{p:?}");
    assert!(p.start.speed_dip_mps < 2.0 / 3.6, "{p:?}");
    assert!(p.start.duration_s > 0.0 && p.stop.duration_s > 0.0, "{p:?}");
    let sh = p.shift.expect("the built-in takes a gear request");
    assert!(sh.to_gear.is_some() && sh.to_gear != Some(sh.gear), "{sh:?}");
    assert!(r.notes.is_empty(), "{:?}", r.notes);
}

/// The conventional car cannot switch its engine off: refused naming the model, a role it lacks
/// (the first of soc, ice_enable and the split command the measurement needs) and what for.
#[test]
fn the_conventional_car_has_no_engine_start_to_measure() {
    let study = Study::default_study().unwrap();
    let setup = SwitchMeasureSetup::from_study(&study, &[1, 2, 3, 4, 5]);
    let mut m = bound("conventional");
    let e = measure_switch_costs(&mut m, &[14.0], &setup).unwrap_err().to_string();
    assert!(
        e.contains("builtin:conventional") && e.contains("is not bound") && e.contains("engine start"),
        "{e}"
    );
}
