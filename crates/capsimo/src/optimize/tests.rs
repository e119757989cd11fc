//! Tests of the parallel-HEV optimum against analytic answers and brute force.

use super::*;
use crate::quasistatic::analytic::{LosslessBattery, QuadraticFuel};
use crate::quasistatic::{simulate_conventional, Stage};

fn stages(v: f64, f: &[f64]) -> Vec<Stage> {
    f.iter()
        .enumerate()
        .map(|(k, &f)| Stage {
            t_s: k as f64,
            dt_s: 1.0,
            v_mps: v,
            f_w_n: f,
            gear: 1,
        })
        .collect()
}

fn setup(nx: usize, nu: usize, final_soc: FinalSoc) -> DpSetup {
    DpSetup {
        soc_initial: 0.5,
        soc_min: 0.4,
        soc_max: 0.6,
        soc_points: nx,
        control_points: nu,
        final_soc,
        electric_driving: true,
    }
}

const FUEL: QuadraticFuel = QuadraticFuel {
    a_kg_per_j: 7e-8,
    b_kg_s_per_w2: 7e-12,
    f_max_n: 2000.0,
    idle_kg_s: 0.0,
};
const BATT: LosslessBattery = LosslessBattery {
    energy_j: 1e6,
    f_max_n: 1000.0,
};

/// Convex fuel in power, lossless battery, charge sustaining: the optimum
/// runs the engine at the mean power in every stage (equal marginal cost).
#[test]
fn convex_problem_levels_the_engine_power() {
    let f: Vec<f64> = (0..20).map(|k| if k % 2 == 0 { 200.0 } else { 1800.0 }).collect();
    let st = stages(10.0, &f);
    let o = optimize_parallel(&st, &FUEL, &BATT, &setup(201, 201, FinalSoc::Exact { soc_f: 0.5 })).unwrap();
    let p_mean = 10_000.0;
    let best = 20.0 * (FUEL.a_kg_per_j * p_mean + FUEL.b_kg_s_per_w2 * p_mean * p_mean);
    let (conv, _) = simulate_conventional(&st, &FUEL, 0.0).unwrap();
    assert!(conv.fuel_kg > best * 1.2, "the test must separate the two");
    assert!(
        o.run.fuel_kg >= best * (1.0 - 1e-9),
        "{} < analytic {}",
        o.run.fuel_kg,
        best
    );
    assert!(o.run.fuel_kg <= best * 1.002, "{} vs analytic {}", o.run.fuel_kg, best);
    assert!((o.run.soc_final() - 0.5).abs() < 1e-6, "{}", o.run.soc_final());
    let powers: Vec<f64> = o.run.split.iter().map(|sp| sp.f_ice_n * 10.0).collect();
    for p in &powers[..powers.len() - 1] {
        assert!((p - p_mean).abs() < 500.0, "engine powers {powers:?}");
    }
    assert!(o.evaluations > 0 && o.evaluations_per_s() > 0.0);
}

/// Brute force over every control sequence of a tiny problem whose soc steps
/// land on grid nodes, with an idle fuel term (engine on/off is non-convex).
#[test]
fn tiny_problem_matches_brute_force() {
    let fuel = QuadraticFuel {
        idle_kg_s: 2e-4,
        ..FUEL
    };
    let batt = LosslessBattery {
        energy_j: 1e6,
        f_max_n: 500.0,
    };
    let f = [500.0, 300.0, -400.0, 700.0];
    let st = stages(10.0, &f);
    // soc step 0.001 = 100 N at 10 m/s over 1 s; each stage's range is a multiple of 100 N.
    let s = DpSetup {
        soc_min: 0.49,
        soc_max: 0.51,
        ..setup(21, 11, FinalSoc::Exact { soc_f: 0.5 })
    };
    let o = optimize_parallel(&st, &fuel, &batt, &s).unwrap();
    let p = ParallelProblem::new(st.clone(), &fuel, &batt, 11, 0.49, 0.51).unwrap();
    let mut best = f64::INFINITY;
    let n: Vec<usize> = (0..4).map(|k| p.controls_n(k).len()).collect();
    for a in 0..n[0] {
        for b in 0..n[1] {
            for c in 0..n[2] {
                for d in 0..n[3] {
                    let idx = [a, b, c, d];
                    let mut soc = 0.5;
                    let mut cost = 0.0;
                    let mut ok = true;
                    for (k, &i) in idx.iter().enumerate() {
                        cost += p.fuel_kg(k)[i];
                        soc = p.soc_next(k, soc, p.controls_n(k)[i]);
                        ok &= (0.49 - 1e-12..=0.51 + 1e-12).contains(&soc);
                    }
                    if ok && (soc - 0.5).abs() < 1e-9 && cost < best {
                        best = cost;
                    }
                }
            }
        }
    }
    assert!(best.is_finite());
    assert!(
        (o.run.fuel_kg - best).abs() <= 1e-12 + 1e-9 * best,
        "dp {} vs brute {}",
        o.run.fuel_kg,
        best
    );
    assert!((o.run.soc_final() - 0.5).abs() < 1e-9);
}

#[test]
fn penalty_and_exact_agree_closely() {
    let f: Vec<f64> = (0..30).map(|k| [300.0, 1500.0, -600.0][k % 3]).collect();
    let st = stages(12.0, &f);
    let ex = optimize_parallel(&st, &FUEL, &BATT, &setup(201, 101, FinalSoc::Exact { soc_f: 0.5 })).unwrap();
    let pe = optimize_parallel(
        &st,
        &FUEL,
        &BATT,
        &setup(201, 101, FinalSoc::Penalty { soc_f: 0.5, c_kg: 1e3 }),
    )
    .unwrap();
    assert!((pe.run.soc_final() - 0.5).abs() < 2e-3, "{}", pe.run.soc_final());
    // What the penalty run gains in fuel it pays back in soc; at the marginal
    // fuel value of soc both runs are worth the same within grid accuracy.
    let rel = (pe.run.fuel_kg - ex.run.fuel_kg).abs() / ex.run.fuel_kg;
    assert!(rel < 0.02, "penalty {} exact {}", pe.run.fuel_kg, ex.run.fuel_kg);
}

#[test]
fn unreachable_final_soc_names_the_constraint() {
    let st = stages(10.0, &[100.0, 100.0, 100.0]);
    let s = DpSetup {
        soc_initial: 0.4,
        ..setup(101, 51, FinalSoc::Exact { soc_f: 0.6 })
    };
    let e = optimize_parallel(&st, &FUEL, &BATT, &s).unwrap_err().to_string();
    assert!(e.contains("19e") && e.contains("step"), "{e}");
    let s = DpSetup {
        soc_min: 0.6,
        soc_max: 0.6,
        ..setup(101, 51, FinalSoc::Exact { soc_f: 0.6 })
    };
    let e = optimize_parallel(&st, &FUEL, &BATT, &s).unwrap_err().to_string();
    assert!(e.contains("optimize.soc_min") && e.contains("empty"), "{e}");
}

#[test]
fn recovered_policy_reproduces_soc_and_dp_beats_it() {
    let f: Vec<f64> = (0..24).map(|k| [300.0, 1500.0, -600.0, 900.0][k % 4]).collect();
    let st = stages(12.0, &f);
    let p = ParallelProblem::new(st.clone(), &FUEL, &BATT, 101, 0.4, 0.6).unwrap();
    // A simple rule: EM takes 30 % of positive demand, regenerates all it can.
    let rule: Vec<f64> = st
        .iter()
        .map(|s| {
            if s.f_w_n > 0.0 {
                0.3 * s.f_w_n
            } else {
                s.f_w_n.max(-1000.0)
            }
        })
        .collect();
    let rb = p.simulate(0.5, &rule).unwrap();
    let back = recover_em_policy(&p, &rb.soc).unwrap();
    for (a, b) in rule.iter().zip(&back) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    let s = setup(201, 101, FinalSoc::Exact { soc_f: rb.soc_final() });
    let o = optimize_parallel(&st, &FUEL, &BATT, &s).unwrap();
    assert!(
        o.run.fuel_kg <= rb.fuel_kg * (1.0 + 1e-9),
        "dp {} rule {}",
        o.run.fuel_kg,
        rb.fuel_kg
    );
}

#[test]
fn convergence_sweep_tightens() {
    let f: Vec<f64> = (0..20).map(|k| if k % 2 == 0 { 200.0 } else { 1800.0 }).collect();
    let st = stages(10.0, &f);
    let pts = convergence(
        &st,
        &FUEL,
        &BATT,
        &setup(51, 21, FinalSoc::Exact { soc_f: 0.5 }),
        &[(21, 11), (101, 51), (401, 201)],
    )
    .unwrap();
    assert_eq!(pts.len(), 3);
    let fine = pts[2].fuel_kg;
    assert!((pts[1].fuel_kg - fine).abs() <= (pts[0].fuel_kg - fine).abs() + 1e-12);
}

/// f_EM held beyond a soc window inside its axis: the grid table still equals
/// the point-by-point rates (window edges off the breakpoints, clamped socs).
#[test]
fn held_map_table_equals_point_by_point_rates() {
    use crate::quasistatic::soc_table_tests::{assert_table_matches, synthetic_em_map, test_socs};
    let q = synthetic_em_map();
    let em = crate::quasistatic::EmMap::new(&q).unwrap();
    let held = SocHeld::new(&em, 0.3, 0.62);
    assert_eq!(held.soc_breakpoints(), Some(&[0.3, 0.35, 0.5, 0.62][..]));
    let (nan, fin) = assert_table_matches(&held, &test_socs());
    assert!(nan > 0 && fin > nan);
    // A window beyond the axis is not linear between declared levels: point by point.
    assert!(SocHeld::new(&em, 0.1, 0.6).soc_breakpoints().is_none());
}

/// The DP kernel's table fill with the breakpoint table equals its
/// point-by-point fill on every stage (and the padding stays infeasible).
#[test]
fn kernel_fill_uses_the_table_and_matches_point_by_point() {
    use crate::quasistatic::soc_table_tests::synthetic_em_map;
    let q = synthetic_em_map();
    let em = crate::quasistatic::EmMap::new(&q).unwrap();
    let fuel = QuadraticFuel {
        f_max_n: 3000.0,
        ..FUEL
    };
    let st: Vec<Stage> = [
        (1.3, 300.0, 1),
        (2.0, -700.0, 2),
        (0.01, 0.0, 1),
        (0.8, -50.0, 0),
        (2.5, 900.0, 2),
    ]
    .iter()
    .enumerate()
    .map(|(k, &(v, f, g))| Stage {
        t_s: k as f64,
        dt_s: 0.5,
        v_mps: v,
        f_w_n: f,
        gear: g,
    })
    .collect();
    let p = ParallelProblem::new(st, &fuel, &em, 31, 0.2, 0.8).unwrap();
    let grid = RegularGrid::new(0.2, 0.8, 41).unwrap();
    let fast = Kernel::new(&p, &grid);
    assert!(fast.rates.is_some());
    let slow = Kernel {
        rates: None,
        ..Kernel::new(&p, &grid)
    };
    let (mut nan, mut fin) = (0, 0);
    for k in 0..p.len() {
        let mut a = StageTables::new(grid.len(), fast.nu, CostLayout::PerControl);
        let mut b = StageTables::new(grid.len(), fast.nu, CostLayout::PerControl);
        fast.fill(k, &grid, &mut a).unwrap();
        slow.fill(k, &grid, &mut b).unwrap();
        assert_eq!(a.cost(), b.cost());
        for (x, y) in a.dx().iter().zip(b.dx()) {
            if y.is_nan() {
                assert!(x.is_nan());
                nan += 1;
            } else if y.is_infinite() {
                assert_eq!(x, y);
            } else {
                assert!((x - y).abs() <= 1e-12 * y.abs().max(1e-3 * 0.5), "{x} vs {y}");
                fin += 1;
            }
        }
    }
    assert!(fin > 0, "{nan} NaN, {fin} finite");
}

/// The model's own controller recomputed on the quasi-static model must give
/// what the controller burnt, when the "dynamic" run is itself the quasi-static
/// model driven by a known rule: pure electric below 400 N, the engine with
/// 200 N of machine assist above, full regeneration. Recovering the split from
/// soc alone leaves F_EM a round-off short of F_w in the electric stages, and
/// an f_ICE that is finite at F = 0 then charges its idle flow there (on NEDC
/// that was 92 g of the 6.42 against 5.345 l/100 km); the stages where the
/// dynamic engine burnt nothing are electric instead.
#[test]
fn own_controller_recomputed_on_the_quasi_static_model_burns_what_it_burnt() {
    let fuel = QuadraticFuel {
        idle_kg_s: 3e-4,
        ..FUEL
    };
    let f_w: Vec<f64> = (0..30)
        .map(|k| [150.0, 380.0, 1200.0, 900.0, -700.0, 250.0, 1500.0, -400.0, 333.3, 720.0][k % 10] + k as f64)
        .collect();
    let v = 12.0;
    let rule = |f: f64| -> f64 {
        if f <= 400.0 {
            f.max(-BATT.f_max_n)
        } else {
            200.0
        }
    };
    // The "dynamic" run: the rule on the quasi-static model, recorded twice per
    // stage so that the trace is constant within each 1 s stage.
    let (mut t, mut vs, mut fs, mut gear, mut fl, mut soc) = (vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut s = 0.5;
    let mut dyn_fuel = 0.0;
    for (k, &f) in f_w.iter().enumerate() {
        let u = rule(f);
        let f_ice = (f - u).max(0.0);
        let m = if f_ice > 0.0 { fuel.fuel_kg_s(1, v, f_ice) } else { 0.0 };
        let s_next = s - u * v / BATT.energy_j;
        for (dt, x) in [(1e-6, s), (1.0 - 1e-6, s_next)] {
            t.push(k as f64 + dt);
            vs.push(v);
            fs.push(f);
            gear.push(1);
            fl.push(m);
            soc.push(x);
        }
        dyn_fuel += m;
        s = s_next;
    }
    let trace = Trace {
        name: "rule".into(),
        time_s: t,
        v_w_mps: vs,
        f_w_n: fs,
        gear,
        fuel_kg_s: Some(fl),
        soc: Some(soc),
    };
    let stages: Vec<Stage> = f_w
        .iter()
        .enumerate()
        .map(|(k, &f)| Stage {
            t_s: k as f64,
            dt_s: 1.0,
            v_mps: v,
            f_w_n: f,
            gear: 1,
        })
        .collect();
    let setup = setup(201, 101, FinalSoc::Exact { soc_f: 0.5 });
    let rb = checks::rule_based_check(&stages, &fuel, &BATT, &setup, &trace).unwrap();
    assert!(
        (rb.run.fuel_kg - dyn_fuel).abs() <= 1e-5 * dyn_fuel,
        "quasi-static {} kg vs the rule's own {dyn_fuel} kg",
        rb.run.fuel_kg
    );
    assert!((rb.dynamic_fuel_kg - dyn_fuel).abs() <= 1e-5 * dyn_fuel);
    assert!((rb.run.soc_final() - s).abs() < 1e-6, "{} vs {s}", rb.run.soc_final());
    let only_qs = rb
        .classes
        .iter()
        .find(|c| c.name.contains("quasi-static model only"))
        .unwrap();
    assert_eq!(only_qs.stages, 0, "{:?}", rb.classes);
    assert!(rb.electric_stages >= 9, "{}", rb.electric_stages);
}
