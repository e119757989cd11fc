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
    let b = run(&builtin, &s);
    // FMI 2.0 and FMI 3.0 co-simulation exports alike.
    for version in [capsimo_fmi::FmiVersion::V2, capsimo_fmi::FmiVersion::V3] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("parallel.fmu");
        export_fmu(&ExportOptions {
            source: "builtin:parallel".into(),
            vehicle: None,
            library: locate_library().unwrap(),
            out: path.clone(),
            version,
        })
        .unwrap();
        let fmu = Fmu::open(&path).unwrap();
        assert_eq!(fmu.description().version, version);
        let spec = fmu.default_spec().unwrap();
        let via_fmu = FmuFactory::new(fmu, InstanceOptions::default(), spec).unwrap();
        let a = run(&via_fmu, &s);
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
                        "{version:?} {kind} point {p} output {o}: FMU {x}, built-in {y}"
                    );
                    defined += usize::from(!x.is_nan());
                }
            }
            assert!(defined > 0, "{kind} has defined points");
        }
    }
}

/// Item 4 of issue 11: `capsimo run` sets the study's initial soc after each
/// reset. A fixed parameter of an FMU used to take effect only at the next
/// reset, so the CLI gave every FMU instance the study's soc_initial as a
/// start value, and map generation then started its chains from 0.5 where
/// the built-in model starts from its own 0.55: the soc hold's transient at
/// the first speed (0 m/s) differed, up to 8e-4 in f_EM. Now the FMU takes
/// the value at once when it is set at the initial point, as the built-in
/// model does, and a cycle run from another initial soc is bit for bit the
/// built-in model's.
#[test]
fn a_cycle_run_from_another_initial_soc_equals_the_builtin() {
    use capsimo::model::BoundModel;
    use capsimo::sim::{run_cycle, CycleRunOptions};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("parallel.fmu");
    export_fmu(&ExportOptions {
        source: "builtin:parallel".into(),
        vehicle: None,
        library: locate_library().unwrap(),
        out: path.clone(),
        version: capsimo_fmi::FmiVersion::V2,
    })
    .unwrap();
    let fmu = Fmu::open(&path).unwrap();
    let spec = fmu.default_spec().unwrap();
    let via_fmu = FmuFactory::new(fmu, InstanceOptions::default(), spec).unwrap();
    let builtin = capsimo_vehicles::VehicleFactory::new("parallel", None).unwrap();
    let t: Vec<f64> = (0..=40).map(f64::from).collect();
    let v: Vec<f64> = t
        .iter()
        .map(|&t| if t < 20.0 { 0.6 * t } else { 12.0 - 0.6 * (t - 20.0) })
        .collect();
    let cycle = capsimo::cycle::DriveCycle::new("ramp", t.clone(), v, vec![0.0; t.len()]).unwrap();
    let opts = CycleRunOptions {
        soc_initial: Some(0.45),
        ..CycleRunOptions::default()
    };
    let mut runs = Vec::new();
    for f in [&via_fmu as &dyn ModelFactory, &builtin] {
        let mut m = BoundModel::new(f.create().unwrap(), &f.spec()).unwrap();
        // Twice on one instance: the second run starts from a reset after a first run.
        run_cycle(&mut m, &cycle, &opts).unwrap();
        runs.push(run_cycle(&mut m, &cycle, &opts).unwrap());
    }
    let (a, b) = (&runs[0], &runs[1]);
    let (sa, sb) = (a.soc.as_ref().unwrap(), b.soc.as_ref().unwrap());
    assert_eq!(sb[0], 0.45, "the built-in model starts at the soc it was given");
    for k in 0..a.time_s.len() {
        assert_eq!(
            sa[k].to_bits(),
            sb[k].to_bits(),
            "soc at {} s: FMU {}, built-in {}",
            a.time_s[k],
            sa[k],
            sb[k]
        );
        assert_eq!(a.f_w_n[k].to_bits(), b.f_w_n[k].to_bits(), "F_w at {} s", a.time_s[k]);
        assert_eq!(
            a.fuel_flow_kg_s[k].to_bits(),
            b.fuel_flow_kg_s[k].to_bits(),
            "fuel at {} s",
            a.time_s[k]
        );
    }
}

/// The grid of the finding (2 m/s × 250 N, soc levels 0.5 and 0.55
/// where the differences were), on its first speeds, through the FMU and the
/// built-in model alike.
#[test]
fn maps_through_the_fmu_equal_the_builtin_maps_on_a_second_grid() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("parallel.fmu");
    export_fmu(&ExportOptions {
        source: "builtin:parallel".into(),
        vehicle: None,
        library: locate_library().unwrap(),
        out: path.clone(),
        version: capsimo_fmi::FmiVersion::V2,
    })
    .unwrap();
    let fmu = Fmu::open(&path).unwrap();
    let spec = fmu.default_spec().unwrap();
    let via_fmu = FmuFactory::new(fmu, InstanceOptions::default(), spec).unwrap();
    let builtin = capsimo_vehicles::VehicleFactory::new("parallel", None).unwrap();
    let s = SimplifySettings {
        speed_max_mps: 2.0,
        speed_step_mps: 2.0,
        force_max_n: 2000.0,
        force_step_n: 250.0,
        soc_levels: vec![0.5, 0.55],
        gears: vec![1],
        threads: 2,
        max_refinements: 0,
        ..SimplifySettings::default()
    };
    let a = run(&via_fmu, &s);
    let b = run(&builtin, &s);
    for kind in ["f_ice", "f_em"] {
        let (ma, mb) = (&a.maps.get(kind).unwrap().map, &b.maps.get(kind).unwrap().map);
        let mut defined = 0;
        for p in 0..ma.grid().len() {
            let (x, y) = (ma.get_at(p, 0).unwrap(), mb.get_at(p, 0).unwrap());
            assert_eq!(x.to_bits(), y.to_bits(), "{kind} point {p}: FMU {x}, built-in {y}");
            defined += usize::from(!x.is_nan());
        }
        assert!(defined > 10, "{kind}: {defined} defined points");
    }
}
