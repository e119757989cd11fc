//! The multi-state DP of the parallel HEV (engine on/off and gear as states, paper eq. 26):
//! against exhaustive enumeration on small lattice problems (every transition on a grid node,
//! so the DP must be exact), against the one-state DP on the real maps when switching is free,
//! and its convergence as the soc grid is refined on a slice of the real problem.

use std::path::Path;

use capsimo::map::{read_json, QuasiStaticMap};
use capsimo::optimize::multistate::{optimize_modal, GearChoice, ModalProblem, ModalSetup, SwitchCosts, MAX_UPSHIFT};
use capsimo::optimize::{optimize_parallel, DpSetup, FinalSoc};
use capsimo::quasistatic::analytic::{LosslessBattery, QuadraticFuel};
use capsimo::quasistatic::{stages_from_trace, EmMap, FuelMap, IceMap, Stage, Trace};
use capsimo_dp::{backward_modes, CostStorage, ModeProblem, ModeTerminal, RegularGrid, Terminal};

/// A fuel map whose flow grows with the gear (so gears differ), otherwise `QuadraticFuel`.
struct Geared(QuadraticFuel);

impl FuelMap for Geared {
    fn fuel_kg_s(&self, gear: u32, v: f64, f: f64) -> f64 {
        self.0.fuel_kg_s(gear, v, f) * (1.0 + 0.15 * gear as f64 - 0.04 * (gear * gear) as f64)
    }
    fn ice_force_limits_n(&self, gear: u32, v: f64) -> Option<(f64, f64)> {
        self.0.ice_force_limits_n(gear, v)
    }
    fn idle_fuel_kg_s(&self) -> Option<f64> {
        Some(self.0.idle_kg_s)
    }
}

const FUEL: QuadraticFuel = QuadraticFuel {
    a_kg_per_j: 7.0e-8,
    b_kg_s_per_w2: 2.0e-12,
    f_max_n: 300.0,
    idle_kg_s: 1.5e-4,
};
/// d soc = −F_EM · 10 m/s · 1 s / 1e6 J = −1e-5 per N: a 100 N control step is one 0.001 soc node.
const BATT: LosslessBattery = LosslessBattery {
    energy_j: 1.0e6,
    f_max_n: 400.0,
};

/// Stages at 10 m/s (and one standstill) whose control sets (4 points each) are multiples of
/// 100 N: F_w = 200 → {−100, 0, 100, 200}; 300 → {0, 100, 200, 300}; −300 → {−300, ..., 0}.
fn lattice_stages(n: usize) -> Vec<Stage> {
    let f = [200.0, 300.0, -300.0, 0.0, 200.0, 300.0];
    (0..n)
        .map(|k| Stage {
            t_s: k as f64,
            dt_s: 1.0,
            v_mps: if f[k] == 0.0 { 0.0 } else { 10.0 },
            f_w_n: f[k],
            gear: 1,
        })
        .collect()
}

fn lattice_setup(gears: GearChoice, costs: SwitchCosts, final_soc: FinalSoc) -> ModalSetup {
    ModalSetup {
        dp: DpSetup {
            soc_initial: 0.5,
            soc_min: 0.49,
            soc_max: 0.51,
            soc_points: 21,
            control_points: 4,
            final_soc,
            electric_driving: true,
        },
        gears,
        costs,
        storage: CostStorage::F64,
    }
}

/// Switching cost from mode a to b, derived here independently of the library.
fn switch_cost(p: &ModalProblem<'_>, c: &SwitchCosts, a: usize, b: usize) -> Option<f64> {
    let (ga, gb) = (p.gears()[a / 2], p.gears()[b / 2]);
    if let (Some(x), Some(y)) = (ga, gb) {
        if y > x + MAX_UPSHIFT {
            return None;
        }
    }
    let (ea, eb) = (a % 2 == 1, b % 2 == 1);
    let mut cost = 0.0;
    if !ea && eb {
        cost += c.start_kg;
    }
    if ea && !eb {
        cost += c.stop_kg;
    }
    if ga != gb {
        cost += c.shift_kg;
    }
    Some(cost)
}

/// Every sequence of (mode, control) from engine off in the first slot at soc_0, the soc inside
/// [soc_min, soc_max] after each stage; the cheapest total with `fin(soc_N)` (None = not allowed).
#[allow(clippy::too_many_arguments)]
fn brute(
    p: &ModalProblem<'_>,
    c: &SwitchCosts,
    lo: f64,
    hi: f64,
    k: usize,
    m: usize,
    x: f64,
    fin: &dyn Fn(f64) -> Option<f64>,
    count: &mut u64,
) -> f64 {
    if k == p.stages.len() {
        *count += 1;
        return fin(x).unwrap_or(f64::INFINITY);
    }
    let mut best = f64::INFINITY;
    for to in 0..p.mode_count() {
        let Some(sc) = switch_cost(p, c, m, to) else {
            continue;
        };
        let fuel = p.fuel_kg(k, to);
        for (u, &f_em) in p.controls_n(k, to).iter().enumerate() {
            if !fuel[u].is_finite() {
                continue;
            }
            let (c2, next, _) = p.step(k, to, x, f_em);
            assert!((c2 - fuel[u]).abs() <= 1e-15, "step and table disagree at stage {k}");
            if !(next.is_finite() && next >= lo - 1e-12 && next <= hi + 1e-12) {
                continue;
            }
            let rest = brute(p, c, lo, hi, k + 1, to, next, fin, count);
            best = best.min(sc + fuel[u] + rest);
        }
    }
    best
}

fn check_lattice(n: usize, gears: GearChoice, costs: SwitchCosts, term: Terminal, fin: &dyn Fn(f64) -> Option<f64>) {
    let setup = lattice_setup(gears, costs, FinalSoc::Exact { soc_f: 0.5 });
    let st = lattice_stages(n);
    let fuel = Geared(FUEL);
    let grid = RegularGrid::new(setup.dp.soc_min, setup.dp.soc_max, setup.dp.soc_points)
        .expect("this small problem has a solution");
    let p = ModalProblem::new(st, &fuel, &BATT, &setup, &grid).expect("this small problem has a solution");
    assert!((0..p.mode_count()).all(|m| p.controls(m) <= 4), "at most 4 controls");
    let mut count = 0;
    let want = brute(&p, &costs, 0.49, 0.51, 0, 0, 0.5, fin, &mut count);
    assert!(
        want.is_finite() && count > 100,
        "brute force found {want} over {count} sequences"
    );
    let sol = backward_modes(&p, &grid, &ModeTerminal::new(term.clone()), CostStorage::F64)
        .expect("this small problem has a solution");
    let traj = sol.forward(&p, 0, 0.5).expect("this small problem has a solution");
    assert!(
        (traj.total_cost - want).abs() <= 1e-12,
        "{term:?}, {} modes: DP {} vs brute force {want} ({count} sequences)",
        p.mode_count(),
        traj.total_cost
    );
    assert!((sol.value(0, 0, 0.5) - want).abs() <= 1e-12);
}

fn costs() -> SwitchCosts {
    SwitchCosts {
        start_kg: 2.0e-4,
        stop_kg: 0.5e-4,
        shift_kg: 0.3e-4,
        start_soc: 0.0,
    }
}

#[test]
fn engine_state_equals_brute_force_with_exact_penalty_and_window_final_states() {
    let on_node = |x: f64, t: f64| (x - t).abs() < 1e-9;
    check_lattice(6, GearChoice::FromTrace, costs(), Terminal::exact(0.5), &|x| {
        on_node(x, 0.5).then_some(0.0)
    });
    check_lattice(
        6,
        GearChoice::FromTrace,
        costs(),
        Terminal::penalty(vec![0.5], vec![3.0]),
        &|x| Some(3.0 * (x - 0.5) * (x - 0.5)),
    );
    check_lattice(
        6,
        GearChoice::FromTrace,
        costs(),
        Terminal::window(0.497, 0.502),
        &|x| (0.497 - 1e-9..=0.502 + 1e-9).contains(&x).then_some(0.0),
    );
    // Free switching too (ties between engine states).
    check_lattice(
        6,
        GearChoice::FromTrace,
        SwitchCosts::default(),
        Terminal::exact(0.5),
        &|x| on_node(x, 0.5).then_some(0.0),
    );
}

#[test]
fn engine_and_gear_states_equal_brute_force_with_exact_penalty_and_window_final_states() {
    // Neutral and three gears: 0 → 3 is an upshift of three, not allowed in one stage.
    let g = || GearChoice::Optimize(vec![0, 1, 2, 3]);
    check_lattice(4, g(), costs(), Terminal::exact(0.5), &|x| {
        ((x - 0.5).abs() < 1e-9).then_some(0.0)
    });
    check_lattice(4, g(), costs(), Terminal::penalty(vec![0.5], vec![3.0]), &|x| {
        Some(3.0 * (x - 0.5) * (x - 0.5))
    });
    check_lattice(4, g(), costs(), Terminal::window(0.498, 0.503), &|x| {
        (0.498 - 1e-9..=0.503 + 1e-9).contains(&x).then_some(0.0)
    });
}

#[test]
fn a_start_charges_its_soc_and_upshifts_are_limited() {
    let setup = lattice_setup(
        GearChoice::Optimize(vec![0, 1, 2, 3]),
        costs(),
        FinalSoc::Exact { soc_f: 0.5 },
    );
    let fuel = Geared(FUEL);
    let grid = RegularGrid::new(0.49, 0.51, 21).expect("this small problem has a solution");
    let p =
        ModalProblem::new(lattice_stages(4), &fuel, &BATT, &setup, &grid).expect("this small problem has a solution");
    let mut out = Vec::new();
    p.switches(0, 0, &mut out);
    // From neutral, engine off: gears 0, 1, 2 (not 3), each engine state.
    let to: Vec<usize> = out.iter().map(|s| s.to).collect();
    assert_eq!(to, vec![0, 1, 2, 3, 4, 5]);
    out.clear();
    p.switches(0, 7, &mut out); // third gear, engine on: every downshift, stop costs
    assert_eq!(out.len(), 8);
    let stop_in_gear = out
        .iter()
        .find(|s| s.to == 6)
        .expect("this small problem has a solution");
    assert!((stop_in_gear.cost - costs().stop_kg).abs() < 1e-18);
    let start_and_shift = out
        .iter()
        .find(|s| s.to == 7)
        .expect("this small problem has a solution");
    assert_eq!(start_and_shift.cost, 0.0);
}

struct Real {
    ice: QuasiStaticMap,
    em: QuasiStaticMap,
    aux: Option<QuasiStaticMap>,
    stages: Vec<Stage>,
}

fn real() -> Real {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies/maps-from-elsewhere/parallel");
    let trace = Trace::from_csv_path(&dir.join("trace.csv")).expect("trace");
    Real {
        ice: read_json(&dir.join("f_ice.json")).expect("f_ice"),
        em: read_json(&dir.join("f_em.json")).expect("f_em"),
        aux: read_json(&dir.join("f_aux.json")).ok(),
        stages: stages_from_trace(&trace, 1.0).expect("stages"),
    }
}

fn real_setup(nx: usize, nu: usize, final_soc: FinalSoc) -> DpSetup {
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

#[test]
fn free_switching_with_gears_from_the_trace_equals_the_one_state_dp() {
    let r = real();
    let ice = IceMap::new(&r.ice).expect("this small problem has a solution");
    let em = EmMap::with_drain(&r.em, r.aux.as_ref()).expect("this small problem has a solution");
    for final_soc in [
        FinalSoc::Exact { soc_f: 0.5 },
        FinalSoc::Penalty {
            soc_f: 0.5,
            c_kg: 1000.0,
        },
        FinalSoc::Window {
            soc_f: 0.5,
            lo: 0.49,
            hi: 0.51,
        },
    ] {
        let dp = real_setup(201, 51, final_soc);
        let one = optimize_parallel(&r.stages, &ice, &em, &dp).expect("this small problem has a solution");
        for storage in [CostStorage::F64, CostStorage::F32] {
            let setup = ModalSetup {
                dp,
                gears: GearChoice::FromTrace,
                costs: SwitchCosts::default(),
                storage,
            };
            let two = optimize_modal(&r.stages, &ice, &em, &setup).expect("this small problem has a solution");
            // The optimum: the DP's predicted cost from soc_0 (the criterion both minimise).
            let pred = (two.predicted_cost_kg - one.predicted_cost_kg).abs() / one.predicted_cost_kg;
            assert!(
                pred < 5e-4,
                "{final_soc:?} {storage:?}: predicted {} kg vs one-state {} kg ({:.4} %)",
                two.predicted_cost_kg,
                one.predicted_cost_kg,
                100.0 * pred
            );
            // The run itself where no landing step follows (an exact final soc moves one stage's
            // force onto soc_f afterwards, and the two landings may pick different stages: the
            // multi-state one keeps the engine states the DP chose).
            if !matches!(final_soc, FinalSoc::Exact { .. }) {
                let rel = (two.run.fuel_kg - one.run.fuel_kg).abs() / one.run.fuel_kg;
                assert!(
                    rel < 5e-4,
                    "{final_soc:?} {storage:?}: two-mode {} kg vs one-state {} kg ({:.4} %)",
                    two.run.fuel_kg,
                    one.run.fuel_kg,
                    100.0 * rel
                );
                assert!((two.run.soc_final() - one.run.soc_final()).abs() < 1e-6);
            }
            if let FinalSoc::Exact { soc_f } = final_soc {
                assert!(
                    (two.run.soc_final() - soc_f).abs() < 1e-9,
                    "lands on {soc_f}: {}",
                    two.run.soc_final()
                );
            }
            // Free switching: the engine never idles at F_ICE = 0 when it could be off.
            for (k, sp) in two.run.split.iter().enumerate() {
                assert!(
                    !(two.engine_on[k] && sp.f_ice_n == 0.0),
                    "stage {k} idles with the engine on"
                );
            }
        }
    }
}

#[test]
fn start_costs_cut_the_starts_and_gear_choice_saves_fuel() {
    let r = real();
    let ice = IceMap::new(&r.ice).expect("this small problem has a solution");
    let em = EmMap::with_drain(&r.em, r.aux.as_ref()).expect("this small problem has a solution");
    let dp = real_setup(101, 31, FinalSoc::Exact { soc_f: 0.5 });
    let solve = |gears: GearChoice, costs: SwitchCosts| {
        optimize_modal(
            &r.stages,
            &ice,
            &em,
            &ModalSetup {
                dp,
                gears,
                costs,
                storage: CostStorage::F32,
            },
        )
        .expect("this small problem has a solution")
    };
    let free = solve(GearChoice::FromTrace, SwitchCosts::default());
    let start = SwitchCosts {
        start_kg: 1.0e-3,
        ..SwitchCosts::default()
    };
    let costly = solve(GearChoice::FromTrace, start);
    assert!(
        costly.starts < free.starts,
        "starts {} with a 1 g start cost vs {} free",
        costly.starts,
        free.starts
    );
    assert!(costly.run.fuel_kg >= free.run.fuel_kg - 1e-9);
    assert!(costly.criterion_kg >= costly.run.fuel_kg + costly.starts as f64 * 1.0e-3 - 1e-12);
    // Choosing among the gears (the trace's among them) cannot cost more fuel than the trace's
    // gears with the same switching costs and no shift cost, up to the grid's interpolation.
    let gears = solve(GearChoice::Optimize(vec![0, 1, 2, 3, 4, 5]), start);
    assert!(
        gears.predicted_cost_kg <= costly.predicted_cost_kg * (1.0 + 1e-3),
        "gear choice {} kg vs trace gears {} kg",
        gears.predicted_cost_kg,
        costly.predicted_cost_kg
    );
    assert!(gears
        .gear
        .iter()
        .zip(&gears.run.split)
        .all(|(&g, sp)| g > 0 || sp.f_em_n == 0.0));
    // Upshifts of at most two gears per stage.
    for w in gears.gear.windows(2) {
        assert!(w[1] <= w[0] + MAX_UPSHIFT, "upshift {w:?}");
    }
}

#[test]
fn a_slice_of_the_real_problem_converges_as_the_soc_grid_is_refined() {
    let r = real();
    let ice = IceMap::new(&r.ice).expect("this small problem has a solution");
    let em = EmMap::with_drain(&r.em, r.aux.as_ref()).expect("this small problem has a solution");
    // The 20 stages of the trace that need the most traction energy, the soc penalised towards
    // a target above soc_0 (so the engine must run and charge), with start and stop costs.
    let energy = |k: usize| -> f64 {
        r.stages[k..k + 20]
            .iter()
            .map(|s| (s.f_w_n * s.v_mps * s.dt_s).max(0.0))
            .sum()
    };
    let first = (0..r.stages.len() - 20)
        .max_by(|&a, &b| energy(a).total_cmp(&energy(b)))
        .expect("this small problem has a solution");
    let slice: Vec<Stage> = r.stages[first..first + 20].to_vec();
    let costs = SwitchCosts {
        start_kg: 2.0e-4,
        stop_kg: 2.0e-4,
        ..SwitchCosts::default()
    };
    let cost = |nx: usize| {
        let dp = DpSetup {
            soc_initial: 0.49,
            soc_min: 0.45,
            soc_max: 0.55,
            ..real_setup(
                nx,
                41,
                FinalSoc::Penalty {
                    soc_f: 0.51,
                    c_kg: 20.0,
                },
            )
        };
        let o = optimize_modal(
            &slice,
            &ice,
            &em,
            &ModalSetup {
                dp,
                gears: GearChoice::FromTrace,
                costs,
                storage: CostStorage::F64,
            },
        )
        .expect("this small problem has a solution");
        assert!(
            o.run.fuel_kg > 0.0 && o.starts >= 1,
            "the engine runs: {} kg, {} starts",
            o.run.fuel_kg,
            o.starts
        );
        o.predicted_cost_kg
    };
    let j: Vec<f64> = [26, 51, 101, 201, 401, 801].iter().map(|&n| cost(n)).collect();
    let fine = j[j.len() - 1];
    let err: Vec<f64> = j.iter().map(|c| (c - fine).abs()).collect();
    eprintln!("costs {j:?}, errors {err:?}");
    // The error against the finest grid shrinks by refinement (each halving of the step at
    // least does not grow it by more than round-off, and four halvings cut it).
    assert!(err[4] <= err[0] * 0.5 + 1e-12, "{err:?}");
    assert!(err[3] <= err[1] + 1e-12 && err[4] <= err[2] + 1e-12, "{err:?}");
    assert!(err[4] / fine < 1e-3, "{err:?}");
}

/// A gear the maps do not have is refused naming `optimize.gears`; an exact final soc the
/// landing cannot reach is said in the optimum's notes (restricted to one gear and neutral, the
/// plan may end a fraction of a soc step away), never passed over in silence.
#[test]
fn a_gear_the_maps_lack_is_refused_and_a_missed_exact_soc_is_noted() {
    use capsimo::optimize::multistate::evaluate_multi_state;
    use capsimo::study::{DpState, OptimizeSettings};
    let r = real();
    let ice = IceMap::new(&r.ice).expect("f_ICE");
    let em = EmMap::with_drain(&r.em, r.aux.as_ref()).expect("f_EM");
    let map_gears = [1, 2, 3, 4, 5];
    let o = OptimizeSettings {
        states: vec![DpState::Soc, DpState::Engine, DpState::Gear],
        gears: Some(vec![0, 1, 9]),
        soc_points: 51,
        control_points: 21,
        ..OptimizeSettings::default()
    };
    let e = evaluate_multi_state(&r.stages, &ice, &em, &o, &map_gears)
        .unwrap_err()
        .to_string();
    assert!(e.contains("optimize.gears") && e.contains('9'), "{e}");
    let mut solved = 0;
    for gears in [vec![0, 3], vec![0, 1, 2, 3, 4, 5]] {
        let o = OptimizeSettings {
            gears: Some(gears.clone()),
            ..o.clone()
        };
        let Ok(Some(m)) = evaluate_multi_state(&r.stages, &ice, &em, &o, &map_gears) else {
            continue; // one gear may not drive the whole trace: an error is a clear answer too
        };
        solved += 1;
        eprintln!("gears {gears:?}: soc_f {:.6}, notes {:?}", m.run.soc_final(), m.notes);
        let reached = (m.run.soc_final() - o.soc_final).abs() <= 1e-9;
        assert_eq!(
            reached,
            m.notes.is_empty(),
            "gears {gears:?}: soc_f {} vs {}, notes {:?}",
            m.run.soc_final(),
            o.soc_final,
            m.notes
        );
    }
    assert!(solved > 0, "no gear set solved: the note was never checked");
}
