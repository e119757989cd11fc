//! Issue 12's acceptance of the drivable optimum, measured on the default study (paper Example 1,
//! builtin:parallel, NEDC): what one engine start, stop and gear shift cost in the dynamic model
//! (measured through the black box), the multi-state DP (`states = ["soc", "engine"]`) with those
//! costs, and its replay in the dynamic model, with the four checks. The one-state optimum's
//! plan and the multi-state plan at zero switching cost are replayed beside it for comparison.
//!
//! `cargo run --release -p capsimo-vehicles --example replay_modal -- MAPS_DIR [gear]`
//! with MAPS_DIR the `parallel/` folder a `capsimo run` of the default study wrote (f_ice.json,
//! f_em.json, f_aux.json); `gear` also solves and replays `["soc", "engine", "gear"]` with a
//! measured c2.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)] // a probe

use std::path::PathBuf;

use capsimo::cycle::DriveCycle;
use capsimo::map::read_json;
use capsimo::model::BoundModel;
use capsimo::optimize::multistate::{evaluate_multi_state_with, ModalOptimum};
use capsimo::optimize::switching::{measure_switch_costs, measurement_speeds, SwitchMeasureSetup};
use capsimo::optimize::{evaluate_hybrid, replay_modal, trace_from_run, DpSetup, ModalReplaySettings, ReplayReport};
use capsimo::quasistatic::{EmMap, IceMap};
use capsimo::sim::{run_cycle, CycleRunOptions};
use capsimo::study::{DpState, Study, SwitchCost};

fn model() -> BoundModel {
    let m = capsimo_vehicles::builtin("parallel", None).unwrap();
    let spec = m.default_spec().unwrap();
    BoundModel::new(m, &spec).unwrap()
}

fn show(name: &str, r: &ReplayReport, lo: f64, hi: f64) {
    let a = r.acceptance(lo, hi);
    println!("--- replay: {name}");
    println!(
        "  fuel {:.2} g ({:.3} l/100 km), soc_final {:.4} (target {:.3}, error {:+.4}) [{}]",
        1e3 * r.fuel_kg,
        r.fuel_l_per_100km,
        r.soc_final,
        r.soc_target,
        r.soc_final_error,
        ok(a.soc_final_ok)
    );
    println!(
        "  soc range [{:.4} @ {:.0} s, {:.4} @ {:.0} s], below soc_min {:.1} s, above soc_max {:.1} s [{}]",
        r.soc_excursion.soc_min,
        r.soc_excursion.t_min_s,
        r.soc_excursion.soc_max,
        r.soc_excursion.t_max_s,
        r.soc_excursion.below_s,
        r.soc_excursion.above_s,
        ok(a.soc_window_ok)
    );
    println!(
        "  speed error RMS {:.3} km/h, worst deficit {:.2} km/h at {:.1} s [{}]; handed back {:.1} s in {} spells",
        r.speed_error_rms_kmh,
        r.worst_speed_deficit_kmh,
        r.worst_speed_deficit_t_s,
        ok(a.speed_rms_ok),
        r.handed_back_s,
        r.handed_back_count
    );
    println!(
        "  corrected fuel {} g vs plan criterion {:.2} g (plan fuel {:.2} g): {} % [{}]",
        r.corrected_fuel_kg.map_or("-".into(), |c| format!("{:.2}", 1e3 * c)),
        1e3 * r.plan_criterion_kg,
        1e3 * r.plan_fuel_kg,
        r.corrected_vs_plan_percent.map_or("-".into(), |p| format!("{p:+.2}")),
        a.fuel_ok.map_or("-", ok)
    );
    println!(
        "  engine starts planned {} / replayed {:?}; engine on where planned off {:?} s, off where planned on {:?} s; \
         gears commanded {}, gear differs {:?} s",
        r.planned_starts,
        r.replayed_starts,
        r.engine_on_planned_off_s,
        r.engine_off_planned_on_s,
        r.gears_commanded,
        r.gear_differs_s
    );
    for n in &r.notes {
        println!("  note: {n}");
    }
}

fn ok(b: bool) -> &'static str {
    if b {
        "pass"
    } else {
        "FAIL"
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(args.first().expect("MAPS_DIR (the parallel/ folder of a capsimo run)"));
    let with_gear = args.iter().any(|a| a == "gear");
    let study = Study::default_study().unwrap();
    let cycle = DriveCycle::builtin(&study.study.cycle).unwrap();
    let ice_q = read_json(&dir.join("f_ice.json")).unwrap();
    let em_q = read_json(&dir.join("f_em.json")).unwrap();
    let aux_q = read_json(&dir.join("f_aux.json")).unwrap();
    let ice = IceMap::with_launch(&ice_q, true).unwrap();
    let em = EmMap::with_drain(&em_q, Some(&aux_q)).unwrap();
    let gears: Vec<u32> = ice_q.map.axes()[0].values().iter().map(|&g| g as u32).collect();
    let o = &study.optimize;
    let comm = study.simplify.comm_step_s;

    // the trace: the model's own controller over the cycle (as `capsimo run`)
    let mut m = model();
    let own = run_cycle(
        &mut m,
        &cycle,
        &CycleRunOptions {
            comm_step_s: comm,
            soc_initial: Some(o.soc_initial),
            ..CycleRunOptions::default()
        },
    )
    .unwrap();
    let trace = trace_from_run(&own, "parallel (own controller)").unwrap();
    let setup = DpSetup::from_settings(o);
    let h = evaluate_hybrid(&trace, &ice, &em, &setup, o.dt_s, false, o.battery_energy_kwh).unwrap();
    let b = h.charge.kg_per_soc;
    println!(
        "one-state optimum: {:.2} g, {:.3} l/100 km; charge correction {:?} kg per unit soc",
        1e3 * h.optimum.run.fuel_kg,
        h.optimum.run.l_per_100km(),
        b
    );

    // what a start, a stop and a shift cost, measured through the model
    let speeds = measurement_speeds(&cycle, study.simplify.speed_step_mps).unwrap();
    let ms = SwitchMeasureSetup::from_study(&study, &gears);
    let t = std::time::Instant::now();
    let meas = measure_switch_costs(&mut m, &speeds, &ms).unwrap();
    println!(
        "switching costs {} at {:?} m/s ({:.1} s wall):",
        meas.method,
        speeds,
        t.elapsed().as_secs_f64()
    );
    for p in &meas.points {
        println!(
            "  {:5.1} m/s gear {}: start {:+.4} g {:+.3e} soc ({:.1} s, dip {:.2} km/h); stop {:+.4} g {:+.3e} soc ({:.1} s); \
             shift {}",
            p.speed_mps,
            p.start.gear,
            1e3 * p.start.fuel_kg,
            p.start.soc,
            p.start.duration_s,
            3.6 * p.start.speed_dip_mps,
            1e3 * p.stop.fuel_kg,
            p.stop.soc,
            p.stop.duration_s,
            p.shift.map_or("-".to_string(), |s| format!(
                "{}->{}: {:+.4} g {:+.3e} soc ({:.1} s)",
                s.gear,
                s.to_gear.unwrap_or(0),
                1e3 * s.fuel_kg,
                s.soc,
                s.duration_s
            ))
        );
    }
    println!(
        "  mean: start {:+.4} g {:+.3e} soc, stop {:+.4} g {:+.3e} soc, shift {:?}; notes {:?}",
        1e3 * meas.start.fuel_kg,
        meas.start.soc,
        1e3 * meas.stop.fuel_kg,
        meas.stop.soc,
        meas.shift,
        meas.notes
    );

    let settings = ModalReplaySettings {
        soc_initial: o.soc_initial,
        soc_target: o.soc_final,
        soc_min: o.soc_min,
        soc_max: o.soc_max,
        comm_step_s: comm,
        charge: Some(h.charge.clone()),
        // the example's plans are charged measured costs or none
        switching_physical: true,
    };
    let solve = |states: Vec<DpState>, start: SwitchCost, shift: Option<SwitchCost>| -> ModalOptimum {
        let mut oo = o.clone();
        oo.states = states;
        oo.engine_start_kg = Some(start);
        oo.engine_stop_kg = Some(start);
        oo.c2_kg = shift;
        let t = std::time::Instant::now();
        let opt = evaluate_multi_state_with(&h.stages, &ice, &em, &oo, &gears, Some(&meas), b)
            .unwrap()
            .unwrap();
        println!(
            "multi-state DP {:?}: {:.2} g fuel, criterion {:.2} g, {} starts, {} shifts, costs {:?} ({:.1} s); notes {:?}",
            oo.states,
            1e3 * opt.run.fuel_kg,
            1e3 * opt.criterion_kg,
            opt.starts,
            opt.shifts,
            opt.costs,
            t.elapsed().as_secs_f64(),
            opt.notes
        );
        opt
    };
    let engine = vec![DpState::Soc, DpState::Engine];
    let zero = solve(engine.clone(), SwitchCost::Kg(0.0), None);
    let r0 = replay_modal(&mut m, &cycle, &h.stages, &zero, &settings).unwrap();
    show(
        "soc × engine, no switching cost (the paper's assumption)",
        &r0.report,
        o.soc_min,
        o.soc_max,
    );
    let phys = solve(engine, SwitchCost::Measured, None);
    let r1 = replay_modal(&mut m, &cycle, &h.stages, &phys, &settings).unwrap();
    show(
        "soc × engine, measured start/stop costs",
        &r1.report,
        o.soc_min,
        o.soc_max,
    );
    if with_gear {
        let g = solve(
            vec![DpState::Soc, DpState::Engine, DpState::Gear],
            SwitchCost::Measured,
            Some(SwitchCost::Measured),
        );
        let r2 = replay_modal(&mut m, &cycle, &h.stages, &g, &settings).unwrap();
        show("soc × engine × gear, measured costs", &r2.report, o.soc_min, o.soc_max);
    }
}
