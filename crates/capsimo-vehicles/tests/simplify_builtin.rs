//! Map generation on a real built-in vehicle (one gear, a small speed range at the
//! paper's 50 N force step): no holes inside the operating region, and maps that
//! obey the physics of an engine alone.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::model::Powertrain;
use capsimo::simplify::{generate, Job, Silent};
use capsimo::study::SimplifySettings;
use capsimo_vehicles::VehicleFactory;

#[test]
fn hev_fifth_gear_f_ice_has_no_holes_and_plausible_fuel() {
    let factory = VehicleFactory::new("parallel", None).unwrap();
    let settings = SimplifySettings {
        speed_max_mps: 16.0,
        speed_step_mps: 1.0,
        force_max_n: 5000.0,
        force_step_n: 50.0,
        gears: vec![5],
        max_refinements: 0,
        threads: 2,
        ..SimplifySettings::default()
    };
    let job = Job {
        factory: &factory,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: &settings,
        soc_window: (0.4, 0.6),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    let out = generate(&job, &Silent).unwrap();
    let r = out.report.maps.iter().find(|m| m.map.name() == "f_ice").unwrap();
    // 5th gear from 13 m/s, braking to −4 kN: these points once timed out one by one
    // (the detector fired while the driver still closed the last hundredths of m/s)
    assert_eq!(r.unsettled_points, 0, "holes inside the region");
    assert!(r.operational_points > 2000, "{} operational", r.operational_points);
    let m = &out.maps.get("f_ice").unwrap().map;
    let grid = m.grid();
    let (vs, fs) = (grid.axes()[1].values(), grid.axes()[2].values());
    for &v in vs {
        let mut prev: Option<f64> = None;
        for &f in fs {
            let y = m.interp(0, &[5.0, v, f]).unwrap_or(f64::NAN);
            if y.is_nan() {
                continue;
            }
            assert!((0.0..0.01).contains(&y), "v {v} F {f}: {y} kg/s");
            // more wheel force, more fuel (a 1e-7 kg/s slack for the detector's tolerance)
            if f > 0.0 {
                if let Some(p) = prev {
                    assert!(y >= p - 1e-7, "v {v}: fuel falls from {p} to {y} at F {f}");
                }
                prev = Some(y);
            }
        }
    }
}
