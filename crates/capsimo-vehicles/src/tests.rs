//! Physics sanity tests of the built-in vehicles through the black-box boundary.

use super::*;
use crate::build::{ENGINE_LIM, ENGINE_MAP, GEARBOX, MOTOR_LIM, MOTOR_MAP};
use crate::tables::{Csv, EngineTables, GearboxTables, MachineTables};
use capsimo::model::DynamicModel;

fn idx(m: &dyn DynamicModel, name: &str) -> usize {
    m.signal_index(name).unwrap_or_else(|| panic!("no signal {name}"))
}

fn get(m: &dyn DynamicModel, name: &str) -> f64 {
    m.get(idx(m, name)).unwrap()
}

fn set(m: &mut dyn DynamicModel, name: &str, v: f64) {
    let i = idx(m, name);
    m.set(i, v).unwrap();
}

fn run_for(m: &mut dyn DynamicModel, t: f64) {
    let n = (t / 0.1).round() as usize;
    for _ in 0..n {
        m.step(0.1).unwrap();
    }
}

/// Drive at constant reference `v` for `t` seconds.
fn cruise(name: &str, v: f64, t: f64) -> Box<dyn DynamicModel> {
    let mut m = builtin(name, None).unwrap();
    set(m.as_mut(), "speed_ref", v);
    run_for(m.as_mut(), t);
    m
}

fn balance_rel(m: &dyn DynamicModel) -> f64 {
    let g = |n: &str| m.signal_index(n).map(|i| m.get(i).unwrap()).unwrap_or(0.0);
    let e_in: f64 = ENERGY_IN_SIGNALS.iter().map(|n| g(n)).sum();
    let out: f64 = ENERGY_OUT_SIGNALS.iter().map(|n| g(n)).sum();
    (e_in - out) / e_in
}

#[test]
fn default_ratios_are_the_saturn_rows_of_the_bundled_table() {
    let (r, fd) = tables::gear_ratios(GEAR_RATIOS_CSV, "ratios", "ADV_TX_5SPD_SI_SATURN").unwrap();
    let p = VehicleParams::conventional();
    assert_eq!(r, p.gearbox.ratios);
    assert_eq!(fd, p.final_drive.ratio);
}

#[test]
fn steady_speed_consumption_is_plausible() {
    // SOURCES: the smaller ADV_SMCAR gives 4.0 / 5.1 / 6.3 l/100 km quasi-statically; the
    // mid-size body is heavier, so somewhat higher values are expected.
    for (kmh, lo, hi) in [(50.0, 3.5, 6.5), (90.0, 4.5, 7.5), (120.0, 5.5, 9.5)] {
        let m = cruise("conventional", kmh / 3.6, 70.0);
        let v = get(m.as_ref(), "wheel_speed");
        assert!((v * 3.6 - kmh).abs() < 0.3, "{kmh}: v = {}", v * 3.6);
        let l100 = get(m.as_ref(), "fuel_flow") / v / 0.749 * 1e5;
        eprintln!("{kmh} km/h: {l100:.2} l/100 km in gear {}", get(m.as_ref(), "gear"));
        assert!((lo..hi).contains(&l100), "{kmh} km/h: {l100}");
        // at steady state the wheel force equals the road load
        let fw = get(m.as_ref(), "wheel_force");
        let fr = get(m.as_ref(), "road_load_force");
        assert!((fw - fr).abs() < 0.02 * fr + 5.0, "F_w {fw} vs road load {fr}");
    }
}

#[test]
fn component_efficiencies_are_below_one() {
    let p = VehicleParams::parallel();
    let m = build("parallel", Some(&p)).unwrap();
    let _ = m;
    let eng = EngineTables::parse(
        &Csv::parse(ENGINE_MAP, "e").unwrap(),
        &Csv::parse(ENGINE_LIM, "l").unwrap(),
        1.0,
    )
    .unwrap();
    let mut best: f64 = 0.0;
    for i in 1..60 {
        let w = 52.36 + i as f64 * 10.0;
        for j in 1..20 {
            let t = j as f64 * 8.0;
            if t > eng.max_torque_nm.eval(w) {
                continue;
            }
            let eta = t * w / (eng.fuel_kg_s.eval(w, t) * 42.6e6);
            assert!(eta > 0.0 && eta < 0.4, "engine η {eta} at {w} rad/s, {t} N·m");
            best = best.max(eta);
        }
    }
    assert!(best > 0.3, "peak engine efficiency {best}");
    let mc = MachineTables::parse(
        &Csv::parse(MOTOR_MAP, "m").unwrap(),
        &Csv::parse(MOTOR_LIM, "l").unwrap(),
        1.0,
    )
    .unwrap();
    for i in 0..90 {
        let w = i as f64 * 10.0;
        for j in -20..=30 {
            let t = j as f64 * 9.0;
            let loss = mc.loss_w.eval(w, t);
            assert!(loss >= 0.0, "machine loss {loss} at {w}, {t}");
            if w > 50.0 && t.abs() > 20.0 && t <= mc.max_torque_nm.eval(w) && t >= mc.min_torque_nm.eval(w) {
                let p = t * w;
                let eta = if p > 0.0 { p / (p + loss) } else { (-p - loss) / -p };
                assert!(eta < 0.975, "machine η {eta} at {w}, {t}");
            }
        }
    }
    let gb = GearboxTables::parse(&Csv::parse(GEARBOX, "g").unwrap(), 5).unwrap();
    for g in 0..5 {
        // below 10 rad/s the source holds placeholder efficiencies of 1 at light load
        for w in [10.0, 50.0, 150.0] {
            let (c0, c1) = (gb.c0_nm[g].eval(w), gb.c1[g].eval(w));
            assert!(c0 >= 0.0 && c1 > 0.0 && c1 < 0.1, "gear {g} at {w}: c0 {c0} c1 {c1}");
            if w < 50.0 {
                continue;
            }
            // efficiency at 200 N·m output within the SOURCES range 0.78–0.97
            let eta = 200.0 / (200.0 + c0 + c1 * 200.0);
            assert!((0.78..0.97).contains(&eta), "gear {} η {eta}", g + 1);
        }
    }
}

#[test]
fn speed_step_gives_a_real_transient() {
    let mut m = cruise("conventional", 50.0 / 3.6, 40.0);
    set(m.as_mut(), "speed_ref", 70.0 / 3.6);
    let mut trace = String::from("t_s,v_ref_kmh,v_kmh,wheel_force_n,gear,engine_speed_rad_s\n");
    let mut v = Vec::new();
    for k in 0..300 {
        m.step(0.1).unwrap();
        let vk = get(m.as_ref(), "wheel_speed") * 3.6;
        v.push(vk);
        trace += &format!(
            "{:.1},70,{vk:.3},{:.1},{},{:.1}\n",
            (k + 1) as f64 * 0.1,
            get(m.as_ref(), "wheel_force"),
            get(m.as_ref(), "gear"),
            get(m.as_ref(), "engine_speed")
        );
    }
    let out = std::env::temp_dir().join("capsimo_step_50_70.csv");
    std::fs::write(&out, trace).unwrap();
    // not instantaneous: after 1 s still well below 70 km/h
    assert!(v[9] < 62.0, "v(1 s) = {}", v[9]);
    // rising over seconds, settled within 25 s, little overshoot
    assert!(v[29] > v[9] + 3.0, "v(3 s) = {}", v[29]);
    let peak = v.iter().cloned().fold(0.0, f64::max);
    assert!(peak < 72.5, "overshoot to {peak}");
    let first_in_band = v.iter().position(|x| (x - 70.0).abs() < 0.5).unwrap();
    assert!(
        first_in_band > 30,
        "settled within {} s: too fast to be real",
        first_in_band as f64 * 0.1
    );
    assert!(
        v[250..].iter().all(|x| (x - 70.0).abs() < 0.5),
        "not settled after 25 s"
    );
}

#[test]
fn rolls_backwards_when_the_load_exceeds_the_powertrain() {
    for name in ["conventional", "parallel"] {
        let mut m = cruise(name, 10.0, 30.0);
        set(m.as_mut(), "gear_request", 3.0);
        set(m.as_mut(), "wheel_load_force", 12_000.0);
        run_for(m.as_mut(), 30.0);
        let v = get(m.as_ref(), "wheel_speed");
        assert!(v < -0.5, "{name}: v = {v}");
        assert!(get(m.as_ref(), "power_limited") == 1.0);
        assert!(balance_rel(m.as_ref()).abs() < 1e-4);
    }
}

#[test]
fn save_restore_reproduces_the_run() {
    let mut m = cruise("parallel", 15.0, 20.0);
    let s = m.save_state().unwrap();
    set(m.as_mut(), "speed_ref", 25.0);
    run_for(m.as_mut(), 10.0);
    let (v1, soc1, t1) = (get(m.as_ref(), "wheel_speed"), get(m.as_ref(), "soc"), m.time());
    m.restore_state(&s).unwrap();
    assert!((m.time() - 20.0).abs() < 1e-9);
    set(m.as_mut(), "speed_ref", 25.0);
    run_for(m.as_mut(), 10.0);
    assert_eq!(
        (v1, soc1, t1),
        (get(m.as_ref(), "wheel_speed"), get(m.as_ref(), "soc"), m.time())
    );
}

#[test]
fn hev_inputs_do_what_the_tool_needs() {
    // ice_enable = 0: pure electric, no fuel, engine off
    let mut m = builtin("parallel", None).unwrap();
    set(m.as_mut(), "ice_enable", 0.0);
    set(m.as_mut(), "speed_ref", 25.0);
    set(m.as_mut(), "gear_request", 4.0);
    run_for(m.as_mut(), 40.0);
    assert_eq!(get(m.as_ref(), "ice_on"), 0.0);
    assert_eq!(get(m.as_ref(), "fuel_flow"), 0.0);
    assert!((get(m.as_ref(), "wheel_speed") - 25.0).abs() < 0.2);
    // soc held by the disturbance (paper eq. 11)
    let sd = get(m.as_ref(), "soc_dot");
    assert!(sd < 0.0);
    set(m.as_mut(), "soc_disturbance", -sd);
    let s0 = get(m.as_ref(), "soc");
    run_for(m.as_mut(), 5.0);
    // the residual drift is what soc_dot itself still changes by (the driver is not exactly steady)
    assert!((get(m.as_ref(), "soc") - s0).abs() < 0.1 * sd.abs() * 5.0);
    // brakes disabled, negative load: the machine brakes alone (regenerating)
    set(m.as_mut(), "soc_disturbance", 0.0);
    set(m.as_mut(), "brake_enable", 0.0);
    set(m.as_mut(), "wheel_load_force", -1500.0);
    run_for(m.as_mut(), 20.0);
    assert_eq!(get(m.as_ref(), "brake_force"), 0.0);
    assert!(get(m.as_ref(), "machine_torque") < 0.0);
    assert!(get(m.as_ref(), "soc_dot") > 0.0);
    assert_eq!(get(m.as_ref(), "brakes_available"), 0.0);

    // em_enable = 0: engine only, the machine gives nothing
    let mut m = builtin("parallel", None).unwrap();
    set(m.as_mut(), "em_enable", 0.0);
    set(m.as_mut(), "speed_ref", 20.0);
    run_for(m.as_mut(), 40.0);
    assert_eq!(get(m.as_ref(), "ice_on"), 1.0);
    assert_eq!(get(m.as_ref(), "em_on"), 0.0);
    assert_eq!(get(m.as_ref(), "machine_torque"), 0.0);
    assert!(get(m.as_ref(), "fuel_flow") > 0.0);
    assert!((get(m.as_ref(), "wheel_speed") - 20.0).abs() < 0.2);

    // split command: the machine delivers the commanded wheel force, the engine the rest
    let mut m = builtin("parallel", None).unwrap();
    set(m.as_mut(), "speed_ref", 20.0);
    set(m.as_mut(), "split_command_enable", 1.0);
    set(m.as_mut(), "split_em_force", 150.0);
    run_for(m.as_mut(), 40.0);
    let gear = get(m.as_ref(), "gear") as usize;
    let k = [3.25, 1.81, 1.21, 0.86, 0.64][gear - 1] * 4.06 / 0.282;
    let f_em = get(m.as_ref(), "machine_torque") * k;
    assert!(
        (f_em - 150.0).abs() < 1.0,
        "machine wheel force {f_em}, clutch {}, soc {}",
        get(m.as_ref(), "clutch_state"),
        get(m.as_ref(), "soc")
    );
    assert_eq!(get(m.as_ref(), "ice_on"), 1.0);
    assert!((get(m.as_ref(), "wheel_speed") - 20.0).abs() < 0.2);
}

#[test]
fn bad_inputs_are_errors() {
    let mut m = builtin("conventional", None).unwrap();
    let g = idx(m.as_ref(), "gear_request");
    assert!(m.set(g, 7.0).unwrap_err().0.contains("gear_request"));
    assert!(m.set(g, 1.5).is_err());
    let be = idx(m.as_ref(), "brake_enable");
    assert!(m.set(be, 0.5).unwrap_err().0.contains("brake_enable"));
    let ws = idx(m.as_ref(), "wheel_speed");
    assert!(m.set(ws, 1.0).unwrap_err().0.contains("wheel_speed"));
    let sr = idx(m.as_ref(), "speed_ref");
    assert!(m.set(sr, f64::NAN).is_err());
    assert!(m.step(0.0).is_err());
    assert!(m.get(10_000).is_err());
    assert!(
        m.signal_index("soc").is_none(),
        "the conventional car has no electric roles"
    );
    assert!(matches!(builtin("series", None), Err(Error::UnknownModel(_))));
    let mut p = VehicleParams::conventional();
    p.body.mass_kg = -1.0;
    let e = builtin("conventional", Some(&p)).err().unwrap().to_string();
    assert!(e.contains("body.mass_kg"), "{e}");
    let e = builtin("conventional", Some(&VehicleParams::parallel()))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("machine"), "{e}");
}

#[test]
fn identity_fingerprints_the_parameters() {
    let a = builtin("parallel", None).unwrap().identity();
    let b = builtin("parallel", None).unwrap().identity();
    assert_eq!(a, b);
    let mut p = VehicleParams::parallel();
    p.battery.as_mut().unwrap().cells_series = 84;
    let c = builtin("parallel", Some(&p)).unwrap().identity();
    assert_ne!(a.fingerprint, c.fingerprint);
    assert_eq!(c.name, "builtin:parallel");
}

#[test]
fn default_spec_binds_all_roles_the_requirements_need() {
    use capsimo::model::{check_requirements, Powertrain};
    for (name, pt) in [
        ("conventional", Powertrain::Conventional),
        ("parallel", Powertrain::Parallel),
    ] {
        let m = builtin(name, None).unwrap();
        let spec = m.default_spec().unwrap();
        let rep = check_requirements(pt, name, m.signals(), &spec);
        assert!(rep.ok, "{rep:?}");
        assert!(rep.requirements.iter().all(|r| r.met), "{rep:?}");
    }
}

#[test]
fn dopri_agrees_with_rk4() {
    let mut res = Vec::new();
    for solver in [params::SolverKind::Rk4, params::SolverKind::Dopri] {
        let mut p = VehicleParams::parallel();
        p.solver.method = solver;
        let mut m = builtin("parallel", Some(&p)).unwrap();
        for k in 0..600 {
            // a small urban pattern: accelerate, cruise, brake, stand
            let t = k as f64 * 0.1;
            let v = if t < 10.0 {
                t * 1.2
            } else if t < 35.0 {
                12.0
            } else if t < 45.0 {
                12.0 - (t - 35.0) * 1.2
            } else {
                0.0
            };
            set(m.as_mut(), "speed_ref", v);
            m.step(0.1).unwrap();
        }
        assert!(balance_rel(m.as_ref()).abs() < 1e-4);
        res.push((
            get(m.as_ref(), "fuel_mass"),
            get(m.as_ref(), "soc"),
            get(m.as_ref(), "distance"),
        ));
    }
    let (a, b) = (res[0], res[1]);
    assert!((a.2 - b.2).abs() < 0.005 * a.2, "{a:?} {b:?}");
    assert!((a.1 - b.1).abs() < 2e-3, "{a:?} {b:?}");
    assert!((a.0 - b.0).abs() < 0.05 * a.0.max(1e-3), "{a:?} {b:?}");
}

/// Engine alone at a small negative wheel force (between zero and the engine's
/// drag): the engine must settle on the Willans line with a small, steady fuel
/// flow, not limit-cycle between fuel on and fuel cut. Map generation needs
/// those points stationary (paper Section 3.5).
#[test]
fn small_overrun_loads_settle_engine_alone() {
    let mut m = builtin("conventional", None).unwrap();
    set(m.as_mut(), "gear_request", 3.0);
    set(m.as_mut(), "speed_ref", 15.0);
    run_for(m.as_mut(), 40.0);
    let road = get(m.as_ref(), "road_load_force");
    // ask for 150 N of net braking from the powertrain: well inside the engine's drag in 3rd
    set(m.as_mut(), "wheel_load_force", -road - 150.0);
    run_for(m.as_mut(), 30.0);
    let (mut f_lo, mut f_hi, mut v_lo, mut v_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for _ in 0..50 {
        m.step(0.1).unwrap();
        let f = get(m.as_ref(), "fuel_flow");
        let v = get(m.as_ref(), "wheel_speed");
        (f_lo, f_hi, v_lo, v_hi) = (f_lo.min(f), f_hi.max(f), v_lo.min(v), v_hi.max(v));
    }
    let fw = get(m.as_ref(), "wheel_force");
    assert!(
        (fw + 150.0).abs() < 5.0,
        "force not held: F_w = {fw} N (road {road} N), v {v_lo}..{v_hi}, fuel {f_lo}..{f_hi}"
    );
    assert!(
        v_hi - v_lo < 0.01 && (v_lo - 15.0).abs() < 0.05,
        "speed not steady: {v_lo}..{v_hi}"
    );
    assert!(
        f_lo > 0.0,
        "fuel cut engaged at a load the engine can meet with fuel on"
    );
    assert!(f_hi - f_lo < 1e-3 * f_hi, "fuel flow not steady: {f_lo}..{f_hi} kg/s");
}

/// One 0.1 s sample of an NEDC run.
struct Sample {
    gear: f64,
    clutch: f64,
    fuel_kg_s: f64,
    pedal: f64,
    v_mps: f64,
    engine_rpm: f64,
}

/// NEDC at 0.1 s steps through the boundary.
fn nedc_trace(name: &str) -> Vec<Sample> {
    let cycle = capsimo::cycle::DriveCycle::builtin("nedc").unwrap();
    let mut m = builtin(name, None).unwrap();
    let n = (cycle.duration_s() / 0.1) as usize;
    (1..=n)
        .map(|k| {
            set(m.as_mut(), "speed_ref", cycle.speed_at(k as f64 * 0.1));
            m.step(0.1).unwrap();
            let g = |s: &str| get(m.as_ref(), s);
            Sample {
                gear: g("gear"),
                clutch: g("clutch_state"),
                fuel_kg_s: g("fuel_flow"),
                pedal: g("accel_pedal"),
                v_mps: g("wheel_speed"),
                engine_rpm: g("engine_speed") * 60.0 / std::f64::consts::TAU,
            }
        })
        .collect()
}

#[test]
fn nedc_gear_use_follows_r83_practice() {
    let tr = nedc_trace("conventional");
    let mut shifts = Vec::new(); // (sample, from, to)
    for k in 1..tr.len() {
        if tr[k].gear != tr[k - 1].gear {
            shifts.push((k, tr[k - 1].gear, tr[k].gear));
        }
    }
    // Into first only at a crawl with the clutch already open (car about to stop or launching),
    // never as a braking downshift from second at speed.
    for &(k, from, to) in &shifts {
        if from == 2.0 && to == 1.0 {
            assert!(
                tr[k].v_mps < 1.5 && tr[k - 1].clutch == 0.0,
                "2->1 at {} s, v = {} m/s",
                k as f64 * 0.1,
                tr[k].v_mps
            );
        }
    }
    // No hunting: an upshift is not undone within 5 s while the driver is still on the pedal.
    for w in shifts.windows(2) {
        let ((k0, f0, t0), (k1, f1, t1)) = (w[0], w[1]);
        let hunted = t0 > f0 && t1 < f1 && t1 == f0 && (k1 - k0) < 50 && tr[k1 - 1].pedal > 0.0;
        assert!(
            !hunted,
            "{f0}->{t0} at {} s undone at {} s",
            k0 as f64 * 0.1,
            k1 as f64 * 0.1
        );
    }
    // R83 prescribes 4 + 4·... shifts; a sane schedule stays well under one shift per 20 s
    assert!(shifts.len() < 60, "{} shifts on NEDC", shifts.len());
}

#[test]
fn overrun_downshifts_do_not_blip_the_throttle() {
    for name in ["conventional", "parallel"] {
        let tr = nedc_trace(name);
        let idle_fuel_kg_s = 0.25e-3; // the bundled map's idle is ≈ 0.19 g/s at 800 rpm
        let mut checked = 0;
        for k in 1..tr.len() {
            // a downshift with the pedal released: the clutch slips until the engine is pulled up
            if tr[k].gear < tr[k - 1].gear && tr[k - 1].pedal == 0.0 && tr[k].v_mps > 3.0 {
                let mut j = k;
                while j < tr.len() && tr[j].clutch == 1.0 {
                    assert!(
                        tr[j].fuel_kg_s <= idle_fuel_kg_s,
                        "{name}: {} g/s at {} s",
                        tr[j].fuel_kg_s * 1e3,
                        j as f64 * 0.1
                    );
                    j += 1;
                }
                checked += 1;
            }
        }
        if name == "conventional" {
            assert!(checked >= 4, "{name}: only {checked} overrun downshifts on NEDC");
        }
    }
}

#[test]
fn the_engine_does_not_bog_below_idle_when_coasting_to_a_stop() {
    // dragged toward 0.9·idle with the clutch closed, the idle controller fuels the engine
    // before the clutch opens (it fell to 470 rpm when it did not)
    let tr = nedc_trace("conventional");
    let min_rpm = tr
        .windows(2)
        .filter(|w| w[1].pedal == 0.0 && w[1].v_mps > 0.2 && w[1].v_mps < w[0].v_mps)
        .map(|w| w[1].engine_rpm)
        .fold(f64::MAX, f64::min);
    assert!(min_rpm > 0.85 * 800.0, "engine at {min_rpm} rpm while coasting");
}

#[test]
fn creeping_in_first_is_steady() {
    // 1 m/s in first is below idle at the gearbox input: the clutch slips and transmits the
    // demand; no braking against it, no chatter between slip and open.
    let mut m = builtin("conventional", None).unwrap();
    set(m.as_mut(), "gear_request", 1.0);
    set(m.as_mut(), "speed_ref", 1.0);
    run_for(m.as_mut(), 20.0);
    let mut f = Vec::new();
    for _ in 0..100 {
        m.step(0.1).unwrap();
        assert_eq!(get(m.as_ref(), "clutch_state"), 1.0);
        assert_eq!(get(m.as_ref(), "brake_force"), 0.0);
        f.push(get(m.as_ref(), "wheel_force"));
    }
    let (lo, hi) = f.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    assert!(hi - lo < 1.0, "F_w between {lo} and {hi} N");
    assert!((get(m.as_ref(), "wheel_speed") - 1.0).abs() < 0.01);
}

#[test]
fn the_rev_limiter_holds_the_engine_below_the_top_of_its_map() {
    // 20 m/s in first would be ≈ 8900 rpm; the map (and the engine) ends at 6000 rpm
    for name in ["conventional", "parallel"] {
        let mut m = builtin(name, None).unwrap();
        if m.signal_index("em_enable").is_some() {
            set(m.as_mut(), "em_enable", 0.0); // engine alone
        }
        set(m.as_mut(), "gear_request", 1.0);
        set(m.as_mut(), "speed_ref", 20.0);
        run_for(m.as_mut(), 40.0);
        let rpm = get(m.as_ref(), "engine_speed") * 60.0 / std::f64::consts::TAU;
        assert!(rpm <= 6000.0 && rpm > 5700.0, "{name}: {rpm} rpm");
        assert!(
            get(m.as_ref(), "wheel_speed") < 13.5,
            "{name}: {} m/s",
            get(m.as_ref(), "wheel_speed")
        );
        assert_eq!(
            get(m.as_ref(), "accel_pedal"),
            1.0,
            "{name}: the driver is on full pedal"
        );
        let bal = balance_rel(m.as_ref());
        assert!(bal.abs() < 1e-5, "{name}: energy balance {bal}");
    }
}

#[test]
fn ramps_to_150_kmh_end_in_top_gear_without_shifting_past_it() {
    // At full load near the top of the schedule in top gear, the "saturated" upshift once
    // asked for a sixth gear of the five (index out of bounds: issue 10, item 1). Ramps of
    // 20, 40 and 50 s from standstill to 150 km/h hit it with the conventional car.
    for name in ["conventional", "parallel"] {
        for ramp_s in [20.0, 30.0, 40.0, 50.0, 60.0] {
            let mut m = builtin(name, None).unwrap();
            let mut top = 0.0_f64;
            for k in 1..=((ramp_s + 60.0) * 10.0) as usize {
                let t = k as f64 * 0.1;
                set(m.as_mut(), "speed_ref", (t / ramp_s * 150.0).min(150.0) / 3.6);
                m.step(0.1).unwrap();
                top = top.max(get(m.as_ref(), "gear"));
            }
            assert_eq!(top, 5.0, "{name}, {ramp_s} s");
            assert_eq!(get(m.as_ref(), "gear"), 5.0, "{name}, {ramp_s} s");
            let v = get(m.as_ref(), "wheel_speed") * 3.6;
            assert!((v - 150.0).abs() < 1.0, "{name}, {ramp_s} s: {v} km/h");
            assert!(balance_rel(m.as_ref()).abs() < 1e-5, "{name}, {ramp_s} s");
        }
    }
}

// ---- the components a vehicle file can now describe (issue 13) ----

use crate::build::CONVERTER;
use crate::components::gearbox::GearboxLosses;
use crate::components::torque_converter::TorqueConverter;
use crate::params::{EngineModel, GearboxEfficiency, TorqueConverterParams};

fn engine_tables(fuel_scale: Option<(f64, f64)>) -> EngineTables {
    let map = Csv::parse(ENGINE_MAP, "e").unwrap();
    let lim = Csv::parse(ENGINE_LIM, "l").unwrap();
    match fuel_scale {
        None => EngineTables::parse(&map, &lim, 1.0).unwrap(),
        Some((s, p)) => EngineTables::parse_sized(&map, &lim, s, p).unwrap(),
    }
}

#[test]
fn willans_sizing_scales_friction_with_displacement_and_full_load_with_power() {
    let reference = engine_tables(None);
    let p_ref = 95.08e3; // the bundled map's peak power (SOURCES: 95.08 kW at 6000 rpm)
                         // the reference engine sized to itself is the reference map
    let same = engine_tables(Some((1.0, p_ref)));
    for w in [80.0, 200.0, 400.0, 600.0] {
        for t in [0.0, 20.0, 80.0, 150.0] {
            let (a, b) = (same.fuel_kg_s.eval(w, t), reference.fuel_kg_s.eval(w, t));
            assert!((a - b).abs() <= 1e-12 + 1e-9 * b, "{w} rad/s {t} N·m: {a} vs {b}");
        }
        let (a, b) = (same.max_torque_nm.eval(w), reference.max_torque_nm.eval(w));
        assert!((a - b).abs() < 0.01 * b, "WOT at {w}: {a} vs {b}");
    }
    // twice the peak power at the same displacement: the zero-load (friction, idle) fuel is
    // unchanged, the full load doubles
    let strong = engine_tables(Some((1.0, 2.0 * p_ref)));
    let idle = 800.0 * std::f64::consts::PI / 30.0;
    assert!((strong.fuel_kg_s.eval(idle, 0.0) - reference.fuel_kg_s.eval(idle, 0.0)).abs() < 1e-12);
    assert!((strong.peak_torque_nm - 2.0 * reference.peak_torque_nm).abs() < 0.02 * reference.peak_torque_nm);
    // beyond the map's top torque the fuel rises along the Willans line, not clamped
    let top = strong.peak_torque_nm;
    assert!(strong.fuel_kg_s.eval(400.0, top) > 1.5 * reference.fuel_kg_s.eval(400.0, 170.0));
    // 2.5/1.9 the displacement: zero-load fuel × 2.5/1.9; equal fuel at equal bmep
    let s = 2.5 / 1.9;
    let big = engine_tables(Some((s, 130.5e3)));
    for w in [100.0, 300.0, 500.0] {
        let z = big.fuel_kg_s.eval(w, 0.0) / reference.fuel_kg_s.eval(w, 0.0);
        assert!((z - s).abs() < 1e-9, "zero-load fuel ratio {z} at {w} rad/s");
        let r = big.fuel_kg_s.eval(w, 60.0 * s) / reference.fuel_kg_s.eval(w, 60.0);
        assert!((r - s).abs() < 1e-9, "equal-bmep fuel ratio {r}");
    }
    // a Willans engine of the reference size runs the reference car bit-close
    let mut p = VehicleParams::conventional();
    p.engine.model = EngineModel::Willans;
    p.engine.peak_power_kw = Some(p_ref / 1e3);
    let m = cruise_with(&p, 25.0, 60.0);
    let f = get(m.as_ref(), "fuel_flow");
    let f0 = get(cruise("conventional", 25.0, 60.0).as_ref(), "fuel_flow");
    assert!((f - f0).abs() < 0.01 * f0, "{f} vs {f0}");
}

fn cruise_with(p: &VehicleParams, v: f64, t: f64) -> Box<dyn DynamicModel> {
    let mut m = builtin("conventional", Some(p)).unwrap();
    set(m.as_mut(), "speed_ref", v);
    run_for(m.as_mut(), t);
    m
}

#[test]
fn the_fastsim_engine_burns_power_over_its_curves_efficiency() {
    let mut p = VehicleParams::conventional();
    p.engine.model = EngineModel::Fastsim1d;
    p.engine.peak_power_kw = Some(130.5);
    p.engine.fuel_lhv_j_kg = 43.2e6;
    let m = cruise_with(&p, 25.0, 60.0);
    let we = get(m.as_ref(), "engine_speed");
    let te = get(m.as_ref(), "engine_torque");
    let pw = te * we;
    // FASTSim's default SI curve, interpolated linearly as FASTSim does
    let frac = pw / 130.5e3;
    let curve = Csv::parse(crate::build::ENGINE_1D, "c").unwrap();
    let (xs, ys) = (
        curve.col("power_out_frac_of_max").unwrap(),
        curve.col("eff_SI_default_frac").unwrap(),
    );
    assert!(frac > 0.02 && frac < 0.3, "power fraction {frac}");
    let eta = crate::tables::pwl(&xs, &ys, frac);
    let want = pw / eta / 43.2e6;
    let got = get(m.as_ref(), "fuel_flow");
    assert!((got - want).abs() < 1e-9 * want, "{got} vs {want} kg/s");
    assert!(
        balance_rel(m.as_ref()).abs() < 1e-5,
        "balance {}",
        balance_rel(m.as_ref())
    );
}

#[test]
fn the_default_gearbox_loss_model_reproduces_the_map_it_was_fitted_to() {
    let p = VehicleParams::conventional();
    let mut g = p.gearbox.clone();
    g.efficiency = GearboxEfficiency::MeshDrag;
    let overall: Vec<f64> = g.ratios.iter().map(|r| r * p.final_drive.ratio).collect();
    let model = GearboxLosses::mesh_drag(&g, &overall, 628.3);
    let map = Csv::parse(GEARBOX, "g").unwrap();
    let (gear, w, t, e) = (
        map.col("gear").unwrap(),
        map.col("output_speed_rad_per_s").unwrap(),
        map.col("output_torque_Nm").unwrap(),
        map.col("efficiency_frac").unwrap(),
    );
    let (mut n, mut se, mut worst) = (0.0, 0.0, 0.0_f64);
    for k in 0..gear.len() {
        let gi = gear[k] as usize - 1;
        let ig = overall[gi];
        // the working range: above 50 N·m and 20 rad/s, within the engine's speed and torque
        if t[k] < 50.0 || w[k] < 20.0 || w[k] * ig > 628.3 || t[k] > 170.0 * ig || !(e[k] > 0.05 && e[k] < 1.0) {
            continue;
        }
        // driven with t_nom = t_out + L and L = c0 + c1·t_nom
        let c1 = model.c1[gi].eval(w[k]);
        let loss = (model.c0_nm[gi].eval(w[k]) + c1 * t[k]) / (1.0 - c1);
        let err = t[k] / (t[k] + loss) - e[k];
        n += 1.0;
        se += err * err;
        worst = worst.max(err.abs());
    }
    let rms = (se / n).sqrt();
    eprintln!("mesh_drag vs the ADVISOR map over {n} points: RMS {rms:.4}, worst {worst:.4}");
    assert!(n > 500.0 && rms < 0.012 && worst < 0.03, "RMS {rms}, worst {worst}");
    // constant efficiency: driven with i·T_in = 200 N·m, the output is η·200 N·m exactly
    let c = GearboxLosses::constant(0.875, 6);
    let l = c.c0_nm[3].eval(50.0) + c.c1[3].eval(50.0) * 200.0;
    assert!(((200.0 - l) / 200.0 - 0.875).abs() < 1e-12);
}

#[test]
fn the_converter_multiplies_torque_at_stall_and_couples_at_unit_speed_ratio() {
    let tc = TorqueConverter::parse(&Csv::parse(CONVERTER, "tc").unwrap(), &TorqueConverterParams::default()).unwrap();
    // stall: TR 2.0, K 15.12 rad/s/√(N·m) → at 800 rpm the pump takes (83.8/15.12)² N·m
    let w = 800.0 * std::f64::consts::PI / 30.0;
    let s = tc.torques(w, 0.0);
    assert!((s.ratio - 2.0).abs() < 1e-12 && (s.turbine_nm - 2.0 * s.pump_nm).abs() < 1e-9);
    assert!(
        (s.pump_nm - (w / 15.1215).powi(2)).abs() < 1e-3 * s.pump_nm,
        "{}",
        s.pump_nm
    );
    // coupling: nothing at equal speeds, continuous across, and the turbine drives the pump beyond
    assert_eq!(tc.torques(300.0, 300.0).pump_nm, 0.0);
    assert!(tc.torques(300.0, 299.0).pump_nm > 0.0 && tc.torques(300.0, 301.0).pump_nm < 0.0);
    // (about 5.9 N·m per rad/s of slip at 300 rad/s: C falls linearly to 0 from SR 0.95)
    assert!(tc.torques(300.0, 299.9).pump_nm.abs() < 1.0 && tc.torques(300.0, 300.1).pump_nm.abs() < 1.0);
    // efficiency TR·SR below 1 everywhere in drive
    for k in 1..100 {
        let sr = k as f64 / 100.0;
        let c = tc.torques(300.0, 300.0 * sr);
        assert!(c.turbine_nm * 300.0 * sr <= c.pump_nm * 300.0 + 1e-9, "SR {sr}");
    }
}

/// The conventional car with a six-speed automatic behind the bundled converter.
fn automatic() -> VehicleParams {
    let text = "[torque_converter]\n[gearbox]\nratios = [4.584, 2.964, 1.912, 1.446, 1.0, 0.746]\nefficiency = \"mesh_drag\"\nupshift_rpm = [1800.0, 5800.0]\ndownshift_rpm = [1100.0, 3000.0]\n[final_drive]\nratio = 3.39\n";
    VehicleParams::from_toml_over(text, "automatic.toml", &VehicleParams::conventional()).unwrap()
}

#[test]
fn an_automatic_creeps_launches_on_its_converter_and_locks_up_in_top_gear() {
    let p = automatic();
    let mut m = builtin("conventional", Some(&p)).unwrap();
    // standing with the brakes held: the engine idles against the stalled converter
    run_for(m.as_mut(), 5.0);
    assert_eq!(get(m.as_ref(), "clutch_state"), 1.0);
    // (the brakes, like rolling resistance, fade out below V_EPS = 0.05 m/s: a smooth sign)
    assert!(
        get(m.as_ref(), "wheel_speed").abs() < 0.05,
        "{}",
        get(m.as_ref(), "wheel_speed")
    );
    let rpm = get(m.as_ref(), "engine_speed") * 30.0 / std::f64::consts::PI;
    assert!((rpm - 800.0).abs() < 40.0, "idle against the converter at {rpm} rpm");
    // launch and cruise at 90 km/h: top gear, lock-up closed, on the reference
    set(m.as_mut(), "speed_ref", 25.0);
    let mut max_slip_gear1 = 0.0_f64;
    for _ in 0..600 {
        m.step(0.1).unwrap();
        if get(m.as_ref(), "gear") == 1.0 {
            max_slip_gear1 = max_slip_gear1.max(get(m.as_ref(), "clutch_slip"));
        }
    }
    assert!(
        max_slip_gear1 > 20.0,
        "the launch slips the converter ({max_slip_gear1} rad/s)"
    );
    assert_eq!(get(m.as_ref(), "gear"), 6.0);
    assert_eq!(get(m.as_ref(), "clutch_state"), 2.0, "lock-up closed at cruise");
    assert!((get(m.as_ref(), "wheel_speed") - 25.0).abs() < 0.1);
    assert!(get(m.as_ref(), "loss_clutch") > 0.0);
    assert!(
        balance_rel(m.as_ref()).abs() < 1e-6,
        "balance {}",
        balance_rel(m.as_ref())
    );
    // released, with the brakes off, it creeps
    let mut m = builtin("conventional", Some(&p)).unwrap();
    set(m.as_mut(), "brake_enable", 0.0);
    run_for(m.as_mut(), 20.0);
    let v = get(m.as_ref(), "wheel_speed") * 3.6;
    assert!(v > 2.0 && v < 25.0, "creep at {v} km/h");
}

#[test]
fn any_number_of_gears_runs_a_cycle() {
    for n in [3usize, 6, 8] {
        let mut p = VehicleParams::conventional();
        // geometric ratios from 4.5 to 0.7
        p.gearbox.ratios = (0..n)
            .map(|k| 4.5 * (0.7_f64 / 4.5).powf(k as f64 / (n - 1) as f64))
            .collect();
        p.gearbox.efficiency = GearboxEfficiency::MeshDrag;
        p.final_drive.ratio = 3.5;
        let step = p.gearbox.ratios[1] / p.gearbox.ratios[0];
        p.gearbox.downshift_rpm = [
            p.gearbox.upshift_rpm[0] * step * 0.9,
            p.gearbox.upshift_rpm[1] * step * 0.9,
        ];
        let mut m = builtin("conventional", Some(&p)).unwrap_or_else(|e| panic!("{n} gears: {e}"));
        let cycle = capsimo::cycle::DriveCycle::builtin("hwfet").unwrap();
        let mut top = 0.0_f64;
        for k in 1..=(cycle.duration_s() / 0.1) as usize {
            set(m.as_mut(), "speed_ref", cycle.speed_at(k as f64 * 0.1));
            m.step(0.1).unwrap();
            top = top.max(get(m.as_ref(), "gear"));
        }
        assert_eq!(top, n as f64, "{n} gears");
        assert!(balance_rel(m.as_ref()).abs() < 1e-5, "{n} gears");
    }
}

#[test]
fn fuel_cut_off_can_be_switched_off() {
    for cut in [true, false] {
        let mut p = VehicleParams::conventional();
        p.engine.fuel_cut_off = cut;
        let mut m = cruise_with(&p, 25.0, 40.0);
        // lift off at 90 km/h: overrun
        set(m.as_mut(), "speed_ref", 15.0);
        let mut min_fuel = f64::MAX;
        for _ in 0..30 {
            m.step(0.1).unwrap();
            min_fuel = min_fuel.min(get(m.as_ref(), "fuel_flow"));
        }
        if cut {
            assert_eq!(min_fuel, 0.0, "fuel cut on overrun");
        } else {
            // fuelled at closed throttle: about the idle air per cycle
            assert!(min_fuel > 0.1e-3, "fuel {min_fuel} kg/s with the cut-off off");
        }
        assert!(balance_rel(m.as_ref()).abs() < 1e-5);
    }
}

#[test]
fn the_ideal_launch_pulls_away_at_idle_without_loss_and_locks() {
    let conv = VehicleParams::conventional();
    let ideal = VehicleParams::from_toml_over("[ideal_launch]\n", "ideal.toml", &conv).unwrap();
    let w_idle = ideal.engine.idle_speed_rpm * std::f64::consts::PI / 30.0;
    let mut losses = Vec::new();
    for p in [&conv, &ideal] {
        let mut m = builtin("conventional", Some(p)).unwrap();
        run_for(m.as_mut(), 3.0);
        set(m.as_mut(), "speed_ref", 20.0);
        let mut locked_at = None;
        for k in 0..400 {
            m.step(0.1).unwrap();
            let we = get(m.as_ref(), "engine_speed");
            let w_in = we - get(m.as_ref(), "clutch_slip");
            if p.ideal_launch.is_some() && get(m.as_ref(), "clutch_state") == 1.0 {
                // slipping, the engine is held at idle: it never bogs or stalls
                assert!((we - w_idle).abs() < 0.1 * w_idle, "engine at {we} rad/s, step {k}");
                assert!(w_in < 1.05 * w_idle, "slipping with the input at {w_in} rad/s");
            }
            if locked_at.is_none() && get(m.as_ref(), "clutch_state") == 2.0 {
                locked_at = Some(w_in);
            }
        }
        assert!((get(m.as_ref(), "wheel_speed") - 20.0).abs() < 0.2);
        assert_eq!(get(m.as_ref(), "clutch_state"), 2.0);
        if p.ideal_launch.is_some() {
            let w = locked_at.unwrap();
            assert!(w >= w_idle && w < 1.1 * w_idle, "locked at {w} rad/s");
        }
        let ideal_launch = p.ideal_launch.is_some();
        assert!(
            balance_rel(m.as_ref()).abs() < 1e-5,
            "balance {} ({ideal_launch})",
            balance_rel(m.as_ref())
        );
        losses.push(get(m.as_ref(), "loss_clutch"));
    }
    // the clutch's launch slip costs kilojoules, the ideal device nothing but the lock's joule
    assert!(losses[0] > 5e3, "clutch {} J", losses[0]);
    assert!(losses[1].abs() < 1.0, "ideal launch {} J", losses[1]);
}

// ---- check-model's component table (review finding: the pack's soc window had no component) ----

/// Every role a built-in binds is listed under the component that provides it, so that
/// `capsimo check-model` shows where each role of the paper lives (the battery's soc_min and
/// soc_max were bound but listed under no component).
#[test]
fn every_bound_role_is_listed_under_a_component() {
    for name in ["conventional", "parallel"] {
        let p = VehicleParams::defaults_for(name).unwrap();
        let m = build(name, Some(&p)).unwrap();
        let listed: Vec<String> = components_of(&p, &m)
            .into_iter()
            .flat_map(|c| {
                c.signals
                    .into_iter()
                    .filter_map(|(_, r)| r.map(|r| r.key().to_string()))
            })
            .collect();
        for role in crate::vehicle::roles(p.machine.is_some()) {
            assert!(
                listed.iter().any(|k| k == role.key()),
                "{name}: role {} is bound but listed under no component",
                role.key()
            );
        }
    }
}
