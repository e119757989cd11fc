//! The black-box boundary holds across FMI: map generation (the paper's model
//! simplification) on the parallel HEV exported as an FMU and imported again
//! gives exactly the maps of the built-in model, on a small grid.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::model::{ModelFactory, Powertrain};
use capsimo::simplify::{generate, Job, Silent, SimplifyOutcome};
use capsimo::study::SimplifySettings;
use capsimo_fmi::export::{export_fmu, locate_library, ExportOptions};
use capsimo_fmi::{Fmu, FmuFactory, InstanceOptions};

fn run(factory: &dyn ModelFactory, s: &SimplifySettings) -> SimplifyOutcome {
    let job = Job {
        factory,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: s,
        soc_window: (0.4, 0.6),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    generate(&job, &Silent).unwrap()
}

#[test]
fn maps_through_the_fmu_equal_the_builtin_maps() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("parallel.fmu");
    export_fmu(&ExportOptions {
        source: "builtin:parallel".into(),
        vehicle: None,
        library: locate_library().unwrap(),
        out: path.clone(),
    })
    .unwrap();
    let fmu = Fmu::open(&path).unwrap();
    let spec = fmu.default_spec().unwrap();
    let via_fmu = FmuFactory::new(fmu, InstanceOptions::default(), spec).unwrap();
    let builtin = capsimo_vehicles::VehicleFactory::new("parallel", None).unwrap();
    let s = SimplifySettings {
        speed_max_mps: 20.0,
        speed_step_mps: 10.0,
        force_max_n: 3000.0,
        force_step_n: 1500.0,
        soc_levels: vec![0.45, 0.55],
        gears: vec![3],
        threads: 2,
        max_refinements: 0,
        ..SimplifySettings::default()
    };
    let a = run(&via_fmu, &s);
    let b = run(&builtin, &s);
    for kind in ["f_ice", "f_em"] {
        let (ma, mb) = (&a.maps.get(kind).unwrap().map, &b.maps.get(kind).unwrap().map);
        assert_eq!(ma.grid().len(), mb.grid().len());
        let mut defined = 0;
        for p in 0..ma.grid().len() {
            for o in 0..ma.n_outputs() {
                let (x, y) = (ma.get_at(p, o).unwrap(), mb.get_at(p, o).unwrap());
                assert_eq!(
                    x.to_bits(),
                    y.to_bits(),
                    "{kind} point {p} output {o}: FMU {x}, built-in {y}"
                );
                defined += usize::from(!x.is_nan());
            }
        }
        assert!(defined > 0, "{kind} has defined points");
    }
}
