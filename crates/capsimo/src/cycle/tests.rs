//! Unit tests of the drive-cycle queries and the CSV import.

use super::*;

fn tri() -> DriveCycle {
    // 0 → 10 m/s in 10 s, back to 0 in 10 s: 100 m.
    DriveCycle::new("tri", vec![0.0, 10.0, 20.0], vec![0.0, 10.0, 0.0], vec![0.0, 0.1, 0.0]).unwrap()
}

fn parse(text: &str) -> Result<DriveCycle> {
    DriveCycle::from_csv_str(text, "user.csv", None)
}

/// The (line, message) of a parse error, failing the test on anything else.
fn parse_err(text: &str, units: Option<SpeedUnit>) -> (usize, String) {
    match DriveCycle::from_csv_str(text, "dir/user.csv", units) {
        Err(Error::Parse { file, line, message }) => {
            assert_eq!(file, Path::new("dir/user.csv"));
            let shown = Error::Parse {
                file,
                line,
                message: message.clone(),
            }
            .to_string();
            assert!(shown.starts_with(&format!("dir/user.csv:{line}: ")), "{shown}");
            (line, message)
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

#[test]
fn figures_of_a_triangle() {
    let c = tri();
    assert_eq!(c.duration_s(), 20.0);
    assert!((c.distance_m() - 100.0).abs() < 1e-12);
    assert_eq!(c.max_speed_mps(), 10.0);
    let i = c.info();
    assert_eq!(i.samples, 3);
    assert!((i.distance_km - 0.1).abs() < 1e-12);
    assert!((i.max_speed_kmh - 36.0).abs() < 1e-12);
    assert!((i.avg_speed_kmh - 18.0).abs() < 1e-12);
    let json = serde_json::to_string(&i).unwrap();
    assert!(json.contains("\"distance_km\""), "{json}");
}

#[test]
fn interpolation_is_linear_and_clamped() {
    let c = tri();
    assert_eq!(c.speed_at(-5.0), 0.0);
    assert!((c.speed_at(2.5) - 2.5).abs() < 1e-12);
    assert_eq!(c.speed_at(10.0), 10.0);
    assert!((c.speed_at(15.0) - 5.0).abs() < 1e-12);
    assert_eq!(c.speed_at(20.0), 0.0);
    assert_eq!(c.speed_at(1e9), 0.0);
    assert!(c.speed_at(f64::NAN).is_nan());
    assert!((c.slope_at(5.0) - 0.05).abs() < 1e-12);
    assert_eq!(c.slope_at(30.0), 0.0);
    assert_eq!(c.accel_at(-1.0), 0.0);
    assert_eq!(c.accel_at(0.0), 1.0);
    assert_eq!(c.accel_at(9.99), 1.0);
    assert_eq!(c.accel_at(10.0), -1.0);
    assert_eq!(c.accel_at(20.0), 0.0);
}

#[test]
fn interpolation_on_uneven_steps_matches_a_linear_scan() {
    let t = vec![0.0, 0.5, 3.0, 3.1, 7.0, 20.0];
    let v = vec![0.0, 1.0, 4.0, 2.0, 9.0, 0.0];
    let c = DriveCycle::new("uneven", t.clone(), v.clone(), vec![]).unwrap();
    for k in 0..=2100 {
        let x = f64::from(k) * 0.01;
        let want = match (0..t.len() - 1).find(|&i| t[i] <= x && x <= t[i + 1]) {
            Some(i) => v[i] + (v[i + 1] - v[i]) * (x - t[i]) / (t[i + 1] - t[i]),
            None => 0.0, // past the end: held at the last speed
        };
        assert!((c.speed_at(x) - want).abs() < 1e-12, "t = {x}");
    }
}

#[test]
fn queries_do_not_panic_on_broken_cycles() {
    let empty = DriveCycle {
        name: "e".into(),
        time_s: vec![],
        speed_mps: vec![],
        slope_rad: vec![],
    };
    assert!(empty.speed_at(1.0).is_nan());
    assert!(empty.accel_at(1.0).is_nan());
    assert_eq!(empty.duration_s(), 0.0);
    assert_eq!(empty.distance_m(), 0.0);
    assert_eq!(empty.info().avg_speed_kmh, 0.0);
    assert!(empty.validate().is_err());
    let one = DriveCycle {
        name: "one".into(),
        time_s: vec![0.0],
        speed_mps: vec![3.0],
        slope_rad: vec![],
    };
    assert_eq!(one.speed_at(5.0), 3.0);
    assert!(one.slope_at(5.0).is_nan());
    assert_eq!(one.accel_at(0.0), 0.0);
}

#[test]
fn new_rejects_broken_invariants() {
    let e = DriveCycle::new("x", vec![0.0, 1.0, 1.0], vec![0.0; 3], vec![]).unwrap_err();
    assert!(matches!(e, Error::InvalidCycle { index: 2, .. }), "{e}");
    let e = DriveCycle::new("x", vec![0.0, 1.0], vec![0.0, -1.0], vec![]).unwrap_err();
    assert!(e.to_string().contains("sample 1"), "{e}");
    assert!(DriveCycle::new("x", vec![1.0, 2.0], vec![0.0; 2], vec![]).is_err());
    assert!(DriveCycle::new("x", vec![0.0, 1.0], vec![0.0; 3], vec![]).is_err());
    assert!(DriveCycle::new("x", vec![0.0, 1.0], vec![0.0; 2], vec![0.0, 1.0]).is_err());
}

#[test]
fn csv_units_and_slopes_convert_to_si() {
    let c =
        parse("# a comment\ntime_s,speed_kmh,slope_percent\n\n0,0,0\n# mid comment\n1,36,100\r\n2,72,-10\n").unwrap();
    assert_eq!(c.name, "user");
    assert_eq!(c.time_s, vec![0.0, 1.0, 2.0]);
    assert!((c.speed_mps[1] - 10.0).abs() < 1e-12);
    assert!((c.speed_mps[2] - 20.0).abs() < 1e-12);
    assert!((c.slope_rad[1] - std::f64::consts::FRAC_PI_4).abs() < 1e-15);
    assert!((c.slope_rad[2] - (-0.1f64).atan()).abs() < 1e-15);

    let c = parse("Speed_MPH , TIME_S, slope_deg\n10,0,45\n0,1,-3").unwrap();
    assert!((c.speed_mps[0] - 4.4704).abs() < 1e-12);
    assert!((c.slope_rad[0] - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    assert!((c.slope_rad[1] + 3f64.to_radians()).abs() < 1e-15);

    let c = parse("\u{feff}\"time_s\",\"speed_mps\",\"slope_rad\"\n0,1.5,0.01\n1,2.5,0").unwrap();
    assert_eq!(c.speed_mps, vec![1.5, 2.5]);
    assert_eq!(c.slope_rad, vec![0.01, 0.0]);
    assert!(parse("time_s,speed_mps\n0,0\n1,1")
        .unwrap()
        .slope_rad
        .iter()
        .all(|&a| a == 0.0));
}

#[test]
fn csv_bare_speed_takes_the_given_unit() {
    let c = DriveCycle::from_csv_str("time_s,speed\n0,0\n1,36", "u.csv", Some(SpeedUnit::Kmh)).unwrap();
    assert!((c.speed_mps[1] - 10.0).abs() < 1e-12);
    // A unit that agrees with the header is fine.
    assert!(DriveCycle::from_csv_str("time_s,speed_kmh\n0,0\n1,36", "u.csv", Some(SpeedUnit::Kmh)).is_ok());
}

#[test]
fn csv_time_is_shifted_to_start_at_zero() {
    let c = parse("time_s,speed_mps\n100,0\n100.5,1\n102,0").unwrap();
    assert_eq!(c.time_s, vec![0.0, 0.5, 2.0]);
    assert!((c.speed_at(0.25) - 0.5).abs() < 1e-12);
}

#[test]
fn csv_error_negative_speed() {
    let (line, msg) = parse_err("time_s,speed_kmh\n0,0\n1,-3\n", None);
    assert_eq!(line, 3);
    assert!(msg.contains("'speed_kmh'") && msg.contains("negative"), "{msg}");
}

#[test]
fn csv_error_nan_and_infinity() {
    let (line, msg) = parse_err("time_s,speed_mps\n0,0\n1,NaN\n", None);
    assert_eq!(line, 3);
    assert!(msg.contains("'speed_mps'") && msg.contains("not a finite"), "{msg}");
    let (line, msg) = parse_err("time_s,speed_mps\n0,0\ninf,1\n", None);
    assert_eq!(line, 3);
    assert!(msg.contains("'time_s'"), "{msg}");
    let (_, msg) = parse_err("time_s,speed_mps,slope_rad\n0,0,0\n1,1,nan\n", None);
    assert!(msg.contains("'slope_rad'"), "{msg}");
}

#[test]
fn csv_error_non_increasing_time() {
    let (line, msg) = parse_err("time_s,speed_mps\n0,0\n1,1\n# c\n1,2\n", None);
    assert_eq!(line, 5);
    assert!(
        msg.contains("'time_s'") && msg.contains("does not increase") && msg.contains("line 3"),
        "{msg}"
    );
    let (line, _) = parse_err("time_s,speed_mps\n0,0\n2,1\n1,2\n", None);
    assert_eq!(line, 4);
}

#[test]
fn csv_error_unknown_column() {
    let (line, msg) = parse_err("# header follows\ntime_s,speed_mps,gear\n0,0,1\n1,1,1\n", None);
    assert_eq!(line, 2);
    assert!(
        msg.contains("unknown column 'gear'") && msg.contains("speed_kmh"),
        "{msg}"
    );
    let (_, msg) = parse_err("time_s,speed_mps,speed_kmh\n0,0,0\n1,1,1\n", None);
    assert!(msg.contains("second speed column"), "{msg}");
    let (_, msg) = parse_err("time_s,speed_mps,slope\n0,0,0\n1,1,1\n", None);
    assert!(msg.contains("'slope' has no unit"), "{msg}");
    let (_, msg) = parse_err("time;speed_kmh\n0;0\n1;1\n", None);
    assert!(msg.contains("separated by ','"), "{msg}");
}

#[test]
fn csv_error_missing_column() {
    let (line, msg) = parse_err("speed_mps\n0\n1\n", None);
    assert_eq!(line, 1);
    assert!(msg.contains("missing column 'time_s'"), "{msg}");
    let (_, msg) = parse_err("time_s,slope_rad\n0,0\n1,0\n", None);
    assert!(msg.contains("missing speed column"), "{msg}");
    let (_, msg) = parse_err("time,speed_mps\n0,0\n1,0\n", None);
    assert!(msg.contains("'time' has no unit"), "{msg}");
}

#[test]
fn csv_error_missing_unit() {
    let (line, msg) = parse_err("time_s,speed\n0,0\n1,1\n", None);
    assert_eq!(line, 1);
    assert!(msg.contains("'speed' has no unit"), "{msg}");
    let (_, msg) = parse_err("time_s,speed_mph\n0,0\n1,1\n", Some(SpeedUnit::Kmh));
    assert!(msg.contains("'speed_mph' is in mph") && msg.contains("kmh"), "{msg}");
}

#[test]
fn csv_error_empty_file_and_too_few_rows() {
    let (line, msg) = parse_err("", None);
    assert_eq!(line, 1);
    assert!(msg.contains("empty file"), "{msg}");
    let (_, msg) = parse_err("# only comments\n\n", None);
    assert!(msg.contains("empty file"), "{msg}");
    let (line, msg) = parse_err("time_s,speed_mps\n0,0\n", None);
    assert_eq!(line, 2);
    assert!(msg.contains("at least 2 data rows, found 1"), "{msg}");
    let (_, msg) = parse_err("time_s,speed_mps\n", None);
    assert!(msg.contains("found 0"), "{msg}");
}

#[test]
fn csv_error_bad_number_and_missing_cells() {
    let (line, msg) = parse_err("time_s,speed_mps\n0,0\n1,1O\n", None);
    assert_eq!(line, 3);
    assert!(msg.contains("column 'speed_mps': '1O' is not a number"), "{msg}");
    let (line, msg) = parse_err("time_s,speed_mps\n0,0\n1\n", None);
    assert_eq!(line, 3);
    assert!(msg.contains("no value for column 'speed_mps'"), "{msg}");
    let (_, msg) = parse_err("time_s,speed_mps\n0,0\n1,\n", None);
    assert!(msg.contains("column 'speed_mps': empty cell"), "{msg}");
    let (_, msg) = parse_err("time_s,speed_mps\n0,0,\n1,1\n", None);
    assert!(msg.contains("3 cells"), "{msg}");
}

#[test]
fn csv_error_slope_out_of_range() {
    let (line, msg) = parse_err("time_s,speed_mps,slope_percent\n0,0,0\n1,1,101\n", None);
    assert_eq!(line, 3);
    assert!(msg.contains("'slope_percent'") && msg.contains("45"), "{msg}");
    let (_, msg) = parse_err("time_s,speed_mps,slope_deg\n0,0,-46\n1,1,0\n", None);
    assert!(msg.contains("'slope_deg'"), "{msg}");
    let (_, msg) = parse_err("time_s,speed_mps,slope_rad\n0,0,0.8\n1,1,0\n", None);
    assert!(msg.contains("'slope_rad'"), "{msg}");
}

#[test]
fn from_csv_path_and_resolve() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hill.csv");
    std::fs::write(&path, "time_s,speed_kmh,slope_deg\n0,0,0\n10,36,2\n").unwrap();
    let c = DriveCycle::from_csv_path(&path, None).unwrap();
    assert_eq!(c.name, "hill");
    assert!((c.distance_m() - 50.0).abs() < 1e-9);
    let r = DriveCycle::resolve(path.to_str().unwrap()).unwrap();
    assert_eq!(r, c);
    assert_eq!(DriveCycle::resolve("WLTC").unwrap().name, "wltc3b");

    let missing = dir.path().join("nope.csv");
    let e = DriveCycle::from_csv_path(&missing, None).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    let e = DriveCycle::resolve(missing.to_str().unwrap()).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("nope.csv") && msg.contains("nedc") && msg.contains("CSV file"),
        "{msg}"
    );

    std::fs::write(&path, "time_s,speed_kmh\n0,0\n1,-1\n").unwrap();
    let msg = DriveCycle::resolve(path.to_str().unwrap()).unwrap_err().to_string();
    assert!(msg.contains("hill.csv:3:"), "{msg}");
}

#[test]
fn speed_unit_parses_and_serialises() {
    assert_eq!("km/h".parse::<SpeedUnit>().unwrap(), SpeedUnit::Kmh);
    assert_eq!("MPH".parse::<SpeedUnit>().unwrap(), SpeedUnit::Mph);
    assert!("knots".parse::<SpeedUnit>().is_err());
    assert_eq!(serde_json::to_string(&SpeedUnit::Mps).unwrap(), "\"mps\"");
    assert_eq!(serde_json::from_str::<SpeedUnit>("\"kmh\"").unwrap(), SpeedUnit::Kmh);
}

#[test]
fn nedc_is_the_builtin_nedc() {
    assert_eq!(DriveCycle::nedc(), DriveCycle::builtin("nedc").unwrap());
    assert_eq!(DriveCycle::builtin_names().len(), 10);
}

#[test]
fn resample_keeps_the_shape_and_the_end() {
    let c = tri();
    let r = c.resample(0.5).unwrap();
    assert_eq!(r.len(), 41);
    assert_eq!(r.duration_s(), 20.0);
    assert!((r.distance_m() - 100.0).abs() < 1e-9);
    assert!((r.slope_at(5.0) - 0.05).abs() < 1e-12);
    let r = c.resample(3.0).unwrap();
    assert_eq!(r.time_s, vec![0.0, 3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 20.0]);
    assert!((r.speed_mps[4] - 8.0).abs() < 1e-12);
    let n = DriveCycle::nedc().resample(0.1).unwrap();
    assert_eq!(n.len(), 11801);
    assert_eq!(n.duration_s(), 1180.0);
    assert!((n.distance_m() - DriveCycle::nedc().distance_m()).abs() < 1e-6);
    assert!(c.resample(0.0).is_err());
    assert!(c.resample(f64::NAN).is_err());
}
