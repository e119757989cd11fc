//! Export the reference model as an FMU with this crate's shared library,
//! import it again and check it behaves exactly like the model itself.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::model::DynamicModel;
use capsimo_fmi::export::{export_fmu, locate_library, ExportOptions};
use capsimo_fmi::testmodel::{sig, FirstOrderVehicle};
use capsimo_fmi::{Fmu, FmuFactory, InstanceOptions};
use std::path::PathBuf;

fn export(dir: &std::path::Path, source: &str) -> PathBuf {
    let library = locate_library().expect("libcapsimo_fmu.so next to the test binary");
    let out = dir.join("m.fmu");
    let summary = export_fmu(&ExportOptions {
        source: source.into(),
        vehicle: None,
        library,
        out: out.clone(),
        version: capsimo_fmi::FmiVersion::V2,
    })
    .unwrap();
    assert_eq!(summary.model_identifier, "capsimo_first_order");
    out
}

#[test]
fn exported_fmu_matches_the_model_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let fmu = Fmu::open(export(dir.path(), "test:first-order")).unwrap();
    assert!(fmu.capabilities().can_get_and_set_fmu_state);
    let mut a = fmu.instantiate(&InstanceOptions::default()).unwrap();
    let mut b = FirstOrderVehicle::new();
    assert_eq!(a.signals().len(), b.signals().len());
    for (x, y) in a.signals().iter().zip(b.signals()) {
        assert_eq!((&x.name, x.causality, &x.unit), (&y.name, y.causality, &y.unit));
    }
    for k in 0..300 {
        let vr = 20.0 * (k as f64 * 0.02).sin().abs();
        for m in [&mut a as &mut dyn DynamicModel, &mut b as &mut dyn DynamicModel] {
            m.set(sig::SPEED_REF, vr).unwrap();
            m.set(sig::ICE_ENABLE, if k % 50 < 25 { 1.0 } else { 0.0 }).unwrap();
            m.step(0.1).unwrap();
        }
        for s in [sig::WHEEL_SPEED, sig::WHEEL_FORCE, sig::FUEL_FLOW, sig::SOC, sig::GEAR] {
            assert_eq!(a.get(s).unwrap(), b.get(s).unwrap(), "signal {s} at step {k}");
        }
    }
    // k·h communication points, not a running sum.
    assert_eq!(a.time(), 300.0 * 0.1);

    // save / restore returns to the same state, time included.
    let t = a.time();
    let snap = a.save_state().unwrap();
    let v = a.get(sig::WHEEL_SPEED).unwrap();
    a.step(1.0).unwrap();
    assert_ne!(a.get(sig::WHEEL_SPEED).unwrap(), v);
    a.restore_state(&snap).unwrap();
    assert_eq!((a.time(), a.get(sig::WHEEL_SPEED).unwrap()), (t, v));

    // reset returns to t = 0 and the start values.
    a.reset().unwrap();
    assert_eq!(
        (
            a.time(),
            a.get(sig::WHEEL_SPEED).unwrap(),
            a.get(sig::SPEED_REF).unwrap()
        ),
        (0.0, 0.0, 0.0)
    );
}

#[test]
fn start_values_and_fixed_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let fmu = Fmu::open(export(dir.path(), "test:first-order")).unwrap();
    let opts = InstanceOptions {
        starts: vec![("soc_initial".into(), 0.4), ("speed_ref".into(), 5.0)],
        ..Default::default()
    };
    let mut a = fmu.instantiate(&opts).unwrap();
    // Start values change behaviour, so they change the identity (map caches key on it).
    let plain = fmu.instantiate(&InstanceOptions::default()).unwrap();
    assert_eq!(plain.identity(), fmu.identity());
    assert_ne!(a.identity().fingerprint, plain.identity().fingerprint);
    assert_eq!(a.identity().name, "test:first-order");
    assert_eq!(a.get(sig::SOC).unwrap(), 0.4);
    assert_eq!(a.get(sig::SPEED_REF).unwrap(), 5.0);
    // A fixed parameter set at the initial point (no step since the reset)
    // takes effect at once, as in a built-in model: the FMU is initialized
    // again with it, and the inputs set since keep their values.
    a.set(sig::SPEED_REF, 6.0).unwrap();
    a.set(sig::SOC_INITIAL, 0.45).unwrap();
    assert_eq!((a.get(sig::SOC).unwrap(), a.get(sig::SPEED_REF).unwrap()), (0.45, 6.0));
    // Set while stepping, it takes effect at the next reset.
    a.step(0.1).unwrap();
    a.set(sig::SOC_INITIAL, 0.7).unwrap();
    a.step(0.1).unwrap();
    assert!((a.get(sig::SOC).unwrap() - 0.45).abs() < 1e-3);
    a.reset().unwrap();
    assert_eq!(a.get(sig::SOC).unwrap(), 0.7);
    // Outputs cannot be set; unknown start names are named.
    assert!(a.set(sig::WHEEL_SPEED, 1.0).unwrap_err().0.contains("wheel_speed"));
    let bad = InstanceOptions {
        starts: vec![("nope".into(), 1.0)],
        ..Default::default()
    };
    let e = fmu.instantiate(&bad).err().unwrap().to_string();
    assert!(e.contains("no variable named 'nope'"), "{e}");
}

#[test]
fn injected_step_error_names_fmu_function_time_and_message() {
    let dir = tempfile::tempdir().unwrap();
    let fmu = Fmu::open(export(dir.path(), "test:first-order")).unwrap();
    let logs = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let l2 = logs.clone();
    let opts = InstanceOptions {
        starts: vec![("fault_time_s".into(), 0.25)],
        log: Some(std::sync::Arc::new(move |r: &capsimo_fmi::LogRecord| {
            l2.lock().unwrap().push(r.message.clone())
        })),
        ..Default::default()
    };
    let mut a = fmu.instantiate(&opts).unwrap();
    a.step(0.1).unwrap();
    a.step(0.1).unwrap();
    let e = a.step(0.1).unwrap_err().0;
    assert!(
        e.contains("test:first-order") && e.contains("fmi2DoStep") && e.contains("fmi2Error"),
        "{e}"
    );
    assert!(e.contains("t = 0.2") && e.contains("injected fault"), "{e}");
    assert!(logs.lock().unwrap().iter().any(|m| m.contains("injected fault")));
    // After fmi2Error only reset is allowed ...
    assert!(a.step(0.1).unwrap_err().0.contains("unusable"));
    // ... and it works.
    a.reset().unwrap();
    a.step(0.1).unwrap();
}

#[test]
fn wrong_guid_is_refused_by_the_fmu() {
    let dir = tempfile::tempdir().unwrap();
    let fmu = Fmu::open(export(dir.path(), "test:first-order")).unwrap();
    let e = fmu
        .instantiate_with_guid(
            &InstanceOptions::default(),
            Some("{00000000-0000-0000-0000-000000000000}"),
        )
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("fmi2Instantiate") && e.contains("GUID mismatch"), "{e}");
}

#[test]
fn factory_instances_run_in_parallel_and_agree() {
    use capsimo::model::ModelFactory;
    let dir = tempfile::tempdir().unwrap();
    let fmu = Fmu::open(export(dir.path(), "test:first-order")).unwrap();
    let spec = capsimo::model::InterfaceSpec::from_toml(
        "[roles]\nspeed_ref = \"speed_ref\"\nwheel_speed = \"wheel_speed\"\nfuel_flow = { signal = \"fuel_flow\", scale = 1.0 }\n",
        "map.toml",
    )
    .unwrap();
    let factory = FmuFactory::new(fmu.clone(), InstanceOptions::default(), spec).unwrap();
    assert_eq!(factory.max_instances(), usize::MAX);
    let results: Vec<f64> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..4)
            .map(|i| {
                let f = &factory;
                s.spawn(move || {
                    let mut m = f.create().unwrap();
                    m.set(sig::SPEED_REF, 5.0 + i as f64).unwrap();
                    for _ in 0..100 {
                        m.step(0.1).unwrap();
                    }
                    m.get(sig::WHEEL_SPEED).unwrap()
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (i, v) in results.iter().enumerate() {
        let mut b = FirstOrderVehicle::new();
        b.set(sig::SPEED_REF, 5.0 + i as f64).unwrap();
        for _ in 0..100 {
            b.step(0.1).unwrap();
        }
        assert_eq!(*v, b.get(sig::WHEEL_SPEED).unwrap());
    }
    // A signal map naming a variable the FMU lacks is refused up front.
    let bad = capsimo::model::InterfaceSpec::from_toml("[roles]\nwheel_force = \"Fw\"\n", "map.toml").unwrap();
    let e = FmuFactory::new(fmu, InstanceOptions::default(), bad)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("no signal named 'Fw'"), "{e}");
}

#[test]
fn exported_parallel_hev_matches_the_builtin_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("parallel.fmu");
    export_fmu(&ExportOptions {
        source: "builtin:parallel".into(),
        vehicle: None,
        library: locate_library().unwrap(),
        out: out.clone(),
        version: capsimo_fmi::FmiVersion::V2,
    })
    .unwrap();
    let fmu = Fmu::open(&out).unwrap();
    let mut a = fmu.instantiate(&InstanceOptions::default()).unwrap();
    let mut b = capsimo_vehicles::builtin("parallel", None).unwrap();
    b.reset().unwrap();
    let names: Vec<String> = b.signals().iter().map(|s| s.name.clone()).collect();
    assert_eq!(a.signals().iter().map(|s| s.name.clone()).collect::<Vec<_>>(), names);
    let vr = a.signal_index("speed_ref").unwrap();
    for k in 0..400 {
        let v = 15.0 * (k as f64 * 0.01).sin().abs();
        a.set(vr, v).unwrap();
        b.set(vr, v).unwrap();
        a.step(0.1).unwrap();
        b.step(0.1).unwrap();
        for (i, n) in names.iter().enumerate() {
            assert_eq!(
                a.get(i).unwrap().to_bits(),
                b.get(i).unwrap().to_bits(),
                "{n} at step {k}"
            );
        }
    }
    // fmi2GetFMUstate / fmi2SetFMUstate replay the same trajectory exactly.
    assert!(fmu.capabilities().can_get_and_set_fmu_state);
    let snap = a.save_state().unwrap();
    let run = |a: &mut capsimo_fmi::FmuInstance| -> Vec<u64> {
        (0..20)
            .flat_map(|k| {
                a.set(vr, 8.0 + k as f64 * 0.2).unwrap();
                a.step(0.1).unwrap();
                (0..names.len())
                    .map(|i| a.get(i).unwrap().to_bits())
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let first = run(&mut a);
    a.restore_state(&snap).unwrap();
    assert_eq!(run(&mut a), first);
}

#[test]
fn the_fmu_study_and_its_signal_map_fit_the_exported_fmu() {
    let studies = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies");
    let study = capsimo::study::Study::load(&studies.join("fmu-parallel.toml")).unwrap();
    let cfg = study.configurations.iter().find(|c| c.name == "parallel-fmu").unwrap();
    let map = study.resolve(cfg.signal_map.as_ref().unwrap());
    let spec = capsimo::model::InterfaceSpec::from_toml(&std::fs::read_to_string(&map).unwrap(), "map").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("parallel.fmu");
    export_fmu(&ExportOptions {
        source: "builtin:parallel".into(),
        vehicle: None,
        library: locate_library().unwrap(),
        out: out.clone(),
        version: capsimo_fmi::FmiVersion::V2,
    })
    .unwrap();
    let fmu = Fmu::open(&out).unwrap();
    // Every binding resolves, and the map equals what the FMU suggests itself.
    FmuFactory::new(fmu.clone(), InstanceOptions::default(), spec.clone()).unwrap();
    assert_eq!(Some(spec), fmu.default_spec());
}

#[test]
fn vehicle_parameters_travel_in_the_fmu_resources() {
    let dir = tempfile::tempdir().unwrap();
    let vehicle = dir.path().join("heavy.toml");
    std::fs::write(&vehicle, "[body]\nmass_kg = 1900.0\n").unwrap();
    let export = |veh: Option<PathBuf>, name: &str| {
        let out = dir.path().join(name);
        let s = export_fmu(&ExportOptions {
            source: "builtin:parallel".into(),
            vehicle: veh,
            library: locate_library().unwrap(),
            out: out.clone(),
            version: capsimo_fmi::FmiVersion::V2,
        })
        .unwrap();
        (out, s.guid)
    };
    let (heavy, g_heavy) = export(Some(vehicle.clone()), "heavy.fmu");
    let (_, g_default) = export(None, "default.fmu");
    assert_ne!(g_heavy, g_default, "the GUID follows the parameters");
    let mut a = Fmu::open(&heavy)
        .unwrap()
        .instantiate(&InstanceOptions::default())
        .unwrap();
    let base = capsimo_vehicles::VehicleParams::defaults_for("parallel").unwrap();
    let p = capsimo_vehicles::VehicleParams::from_toml_over("[body]\nmass_kg = 1900.0\n", "heavy.toml", &base).unwrap();
    let mut b = capsimo_vehicles::builtin("parallel", Some(&p)).unwrap();
    b.reset().unwrap();
    let (vr, v) = (
        a.signal_index("speed_ref").unwrap(),
        a.signal_index("wheel_speed").unwrap(),
    );
    for _ in 0..50 {
        a.set(vr, 10.0).unwrap();
        b.set(vr, 10.0).unwrap();
        a.step(0.1).unwrap();
        b.step(0.1).unwrap();
    }
    assert_eq!(a.get(v).unwrap(), b.get(v).unwrap());
    // A bad vehicle file is refused at export, naming the file.
    std::fs::write(&vehicle, "[body]\nmass_kg = -1.0\n").unwrap();
    let e = export_fmu(&ExportOptions {
        source: "builtin:parallel".into(),
        vehicle: Some(vehicle),
        library: locate_library().unwrap(),
        out: dir.path().join("bad.fmu"),
        version: capsimo_fmi::FmiVersion::V2,
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("heavy.toml") && e.contains("mass_kg"), "{e}");
}
