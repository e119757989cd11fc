//! Map generation on the analytic toy model: values against the analytic
//! steady state, force limits against the analytic limits, thread-count
//! independence, validation fit.

use capsimo::cycle::DriveCycle;
use capsimo::model::Powertrain;
use capsimo::simplify::testmodel::{ToyFactory, ToyParams};
use capsimo::simplify::{generate, Job, Silent, SimplifyOutcome};
use capsimo::study::SimplifySettings;

fn settings(threads: usize, gears: Vec<u32>) -> SimplifySettings {
    SimplifySettings {
        speed_max_mps: 24.0,
        speed_step_mps: 4.0,
        force_max_n: 8000.0,
        force_step_n: 400.0,
        soc_levels: vec![0.4, 0.5, 0.6],
        gears,
        threads,
        max_refinements: 0,
        ..SimplifySettings::default()
    }
}

fn cycle() -> DriveCycle {
    let t: Vec<f64> = (0..=80).map(f64::from).collect();
    let v: Vec<f64> = t
        .iter()
        .map(|&t| {
            if t < 20.0 {
                t * 0.8
            } else if t < 50.0 {
                16.0
            } else if t < 70.0 {
                16.0 - (t - 50.0) * 0.8
            } else {
                0.0
            }
        })
        .collect();
    let n = t.len();
    DriveCycle::new("toy", t, v, vec![0.0; n]).expect("valid cycle")
}

fn run(s: &SimplifySettings, c: Option<&DriveCycle>) -> SimplifyOutcome {
    let f = ToyFactory::new(ToyParams::default());
    let job = Job {
        factory: &f,
        powertrain: Powertrain::Parallel,
        cycle: c,
        settings: s,
        soc_window: (0.4, 0.6),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    generate(&job, &Silent).expect("generation succeeds")
}

#[test]
fn maps_match_the_analytic_steady_state_and_limits() {
    let p = ToyParams::default();
    let s = settings(2, vec![1, 3, 5]);
    let out = run(&s, None);
    for kind in ["f_ice", "f_em"] {
        let m = out.maps.get(kind).unwrap();
        let grid = m.map.grid();
        let mut x = vec![0.0; grid.ndim()];
        let mut defined = 0;
        for pt in grid.points() {
            let got = m.map.get_at(pt.index, 0).unwrap();
            grid.coords(pt.index, &mut x);
            let (g, v_grid, f) = (x[0] as u32, x[1], x[2]);
            // the 0 m/s column is the launch limit, simulated at a creep speed
            let v = capsimo::simplify::chain::speed_reference(v_grid, s.speed_step_mps);
            let ice_max = p.ice_force_max(g, v);
            let em_max = p.em_force_max(g, v);
            if got.is_nan() {
                if ice_max == 0.0 {
                    continue; // above the top speed of this gear: the whole column is outside
                }
                // Pruned: only points the vehicle cannot hold (a step of slack at the analytic limit).
                if kind == "f_ice" {
                    assert!(
                        f > ice_max - s.force_step_n || v_grid == 0.0,
                        "{kind} {x:?} pruned inside the region"
                    );
                } else {
                    assert!(
                        f.abs() > em_max - s.force_step_n || v_grid == 0.0,
                        "{kind} {x:?} pruned inside"
                    );
                }
                continue;
            }
            defined += 1;
            if kind == "f_ice" {
                assert!(f <= ice_max + 1e-9, "{x:?} kept beyond the engine's limit {ice_max}");
                let want = p.fuel(g, v, f);
                assert!((got - want).abs() <= 0.01 * want, "{x:?}: {got} vs analytic {want}");
            } else {
                assert!(
                    f.abs() <= em_max + 1e-9,
                    "{x:?} kept beyond the machine's limit {em_max}"
                );
                let want = p.soc_dot(v, f, x[3]);
                // soc_dot scale at this speed: one force step of power
                let scale = p.soc_dot(v.max(1.0), s.force_step_n, 0.5).abs();
                assert!(
                    (got - want).abs() <= 0.02 * want.abs() + 0.02 * scale,
                    "{x:?}: {got} vs analytic {want}"
                );
            }
        }
        assert!(defined > 50, "{kind}: only {defined} points");
        // Limits (19a-19b): the top force is the last grid force under the analytic limit.
        let lim = m.limits.as_ref().unwrap();
        for (gi, g) in [1u32, 3, 5].iter().enumerate() {
            for vi in 1..grid.axes()[1].len() {
                let v = grid.axes()[1].values()[vi];
                let max = if kind == "f_ice" {
                    p.ice_force_max(*g, v)
                } else {
                    p.em_force_max(*g, v)
                };
                // f_EM's limits are stored per soc level, f_ICE's per (gear, speed).
                let ns = lim.trailing_len();
                assert_eq!(ns, if kind == "f_em" { 3 } else { 1 }, "{kind}");
                for si in 0..ns {
                    let k = (gi * grid.axes()[1].len() + vi) * ns + si;
                    let hi = lim.max()[k];
                    if max < p.road_n(v) {
                        assert!(hi.is_nan() || hi <= max, "{kind} g{g} v{v}: {hi}");
                        continue;
                    }
                    assert!(
                        hi <= max + 1e-9 && hi > max - 2.0 * s.force_step_n,
                        "{kind} g{g} v{v} soc #{si}: F_max {hi} vs {max}"
                    );
                    if kind == "f_em" {
                        let lo = lim.min()[k];
                        assert!(
                            lo >= -max - 1e-9 && lo < -max + 2.0 * s.force_step_n,
                            "{kind} g{g} v{v} soc #{si}: F_min {lo}"
                        );
                    }
                }
            }
        }
    }
    let r = &out.report.maps[1];
    assert!(r.operational_points < r.grid_points);
    assert!(r.simulated_points >= r.operational_points);
}

#[test]
fn maps_do_not_depend_on_the_thread_count() {
    let a = run(&settings(1, vec![2, 4]), None);
    let b = run(&settings(2, vec![2, 4]), None);
    for kind in ["f_ice", "f_em"] {
        let (ma, mb) = (a.maps.get(kind).unwrap(), b.maps.get(kind).unwrap());
        let bits = |m: &capsimo::map::QuasiStaticMap| m.map.data().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(ma), bits(mb), "{kind}");
        let lbits = |m: &capsimo::map::QuasiStaticMap| {
            let l = m.limits.as_ref().unwrap();
            l.min().iter().chain(l.max()).map(|x| x.to_bits()).collect::<Vec<_>>()
        };
        assert_eq!(lbits(ma), lbits(mb), "{kind} limits");
    }
}

#[test]
fn validation_fit_is_high_on_the_toy_model() {
    let out = run(&settings(2, Vec::new()), Some(&cycle()));
    assert_eq!(out.report.gears, vec![1, 2, 3, 4, 5]);
    // f_ICE once, f_EM at the lowest, middle and highest soc of the window.
    assert_eq!(out.validations.len(), 4);
    let holds: Vec<Option<f64>> = out.validations.iter().map(|v| v.soc_hold).collect();
    assert_eq!(holds, vec![None, Some(0.4), Some(0.5), Some(0.6)]);
    for v in &out.validations {
        assert!(v.fit_percent >= 85.0, "{:?}: fit {} %", v.map, v.fit_percent);
        assert!(v.coverage > 0.9, "{:?}: coverage {}", v.map, v.coverage);
        assert!(v.trace.to_csv_string().lines().count() == v.trace.time_s.len() + 1);
    }
}

#[test]
fn a_low_fit_halves_the_grid_and_simulates_only_new_points() {
    let mut s = settings(2, Vec::new());
    s.fit_lim_percent = 99.9;
    s.max_refinements = 1;
    let out = run(&s, Some(&cycle()));
    // f_aux is not validated and so never refined.
    for r in out
        .report
        .maps
        .iter()
        .filter(|r| r.map != capsimo::simplify::MapKind::Aux)
    {
        assert_eq!(r.rounds.len(), 2, "{:?}", r.map);
        let (r0, r1) = (&r.rounds[0], &r.rounds[1]);
        assert_eq!(r1.speed_step_mps, r0.speed_step_mps / 2.0);
        assert_eq!(r1.force_step_n, r0.force_step_n / 2.0);
        // Old operational points are reused, not simulated again.
        // Each simulated point is a new operational point, a region test or unsettled.
        assert!(
            r1.simulated_points
                <= r1.operational_points - r0.operational_points
                    + r1.region_tests
                    + r1.unsettled_points
                    + r1.unsettled_beyond_limit_points
        );
        // f_ICE: only the new speeds and forces are simulated, far fewer than all points.
        // (f_EM also gains soc levels, whose chains are simulated whole.)
        if r.map == capsimo::simplify::MapKind::Ice {
            assert!(
                r1.simulated_points < r1.operational_points,
                "{:?}: {} simulated of {}",
                r.map,
                r1.simulated_points,
                r1.operational_points
            );
        }
        assert!(
            r1.fit_percent.unwrap() > r0.fit_percent.unwrap(),
            "{:?}: {:?} -> {:?}",
            r.map,
            r0.fit_percent,
            r1.fit_percent
        );
        assert_eq!(r.refinement_rounds, 1);
    }
    // The soc levels were halved too: 0.4, 0.45, 0.5, 0.55, 0.6.
    let soc_axis = out.maps.get("f_em").unwrap().map.grid().axes()[3].values().to_vec();
    assert_eq!(soc_axis.len(), 5, "{soc_axis:?}");
    assert!((soc_axis[1] - 0.45).abs() < 1e-12 && soc_axis[2] == 0.5, "{soc_axis:?}");
    // Every old value is kept bit for bit in the refined map.
    let coarse = run(&settings(2, Vec::new()), None);
    for kind in ["f_ice", "f_em"] {
        let (c, f) = (coarse.maps.get(kind).unwrap(), out.maps.get(kind).unwrap());
        let mut x = vec![0.0; c.map.grid().ndim()];
        for pt in c.map.grid().points() {
            let a = c.map.get_at(pt.index, 0).unwrap();
            if a.is_nan() {
                continue;
            }
            c.map.grid().coords(pt.index, &mut x);
            assert_eq!(f.map.interp(0, &x).map(f64::to_bits), Some(a.to_bits()), "{kind} {x:?}");
        }
    }
}

/// A map that cannot replay part of the cycle (the cycle reaches 16 m/s, the
/// grid ends at 12 m/s) is scored over the whole cycle (a sample it cannot
/// replay counts as the mean, eq. 18 with z̃ := z̄), its coverage is reported
/// beside the fit, and it is refined: the fit over the replayed samples alone
/// would have passed fit_lim.
#[test]
fn a_map_that_misses_part_of_the_cycle_is_scored_over_the_whole_cycle_and_refined() {
    let mut s = settings(2, vec![1, 2, 3, 4, 5]);
    s.speed_max_mps = 12.0;
    s.max_refinements = 1;
    let out = run(&s, Some(&cycle()));
    let em = out
        .report
        .maps
        .iter()
        .find(|r| r.map == capsimo::simplify::MapKind::Em)
        .unwrap();
    let r0 = &em.rounds[0];
    let (fit, cov) = (r0.fit_percent.unwrap(), r0.coverage.unwrap());
    assert!(cov < 0.95, "coverage {cov}");
    // Over the replayed samples only, the toy's f_EM fits far better than fit_lim.
    let v = out
        .validations
        .iter()
        .find(|v| v.map == capsimo::simplify::MapKind::Em)
        .unwrap();
    let kept: Vec<(f64, f64)> = v
        .trace
        .dynamic
        .iter()
        .zip(&v.trace.quasi_static)
        .filter(|(_, q)| q.is_finite())
        .map(|(a, b)| (*a, *b))
        .collect();
    let (d, q): (Vec<f64>, Vec<f64>) = kept.into_iter().unzip();
    let fit_replayed_only = capsimo::simplify::fit_percent(&d, &q);
    assert!(fit_replayed_only > s.fit_lim_percent, "{fit_replayed_only}");
    assert!(
        fit < fit_replayed_only,
        "whole-cycle fit {fit} vs replayed-only {fit_replayed_only}"
    );
    assert_eq!(
        em.rounds.len(),
        2,
        "a round with coverage {cov} and fit {fit} must be refined"
    );
    assert!(em.coverage.values().all(|c| *c < 0.95), "{:?}", em.coverage);
}
