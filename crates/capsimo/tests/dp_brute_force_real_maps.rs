//! The DP against brute force on slices of a real problem: the maps and trace
//! capsimo made from the built-in parallel HEV (studies/maps-from-elsewhere),
//! its stages and control sets, every control sequence of a slice enumerated.
//! A check that can fail (unlike "the DP is no worse than a policy of the same
//! model", which cannot).

use std::path::Path;

use capsimo::map::read_json;
use capsimo::optimize::checks::{brute_force_slice, brute_force_slice_at, SLICE_STAGES};
use capsimo::optimize::{optimize_parallel, DpSetup, FinalSoc};
use capsimo::quasistatic::{stages_from_trace, EmMap, IceMap, Trace};

#[test]
fn dp_equals_brute_force_on_slices_of_the_real_problem() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies/maps-from-elsewhere/parallel");
    let ice_q = read_json(&dir.join("f_ice.json")).expect("f_ice");
    let em_q = read_json(&dir.join("f_em.json")).expect("f_em");
    let aux_q = read_json(&dir.join("f_aux.json")).ok();
    let ice = IceMap::new(&ice_q).expect("f_ice");
    let em = EmMap::with_drain(&em_q, aux_q.as_ref()).expect("f_em");
    let trace = Trace::from_csv_path(&dir.join("trace.csv")).expect("trace");
    let stages = stages_from_trace(&trace, 1.0).expect("stages");
    let setup = DpSetup {
        soc_initial: 0.5,
        soc_min: 0.4,
        soc_max: 0.6,
        soc_points: 201,
        control_points: 101,
        final_soc: FinalSoc::Exact { soc_f: 0.5 },
        electric_driving: true,
    };
    let o = optimize_parallel(&stages, &ice, &em, &setup).expect("optimum");
    let mut checked = vec![brute_force_slice(&stages, &ice, &em, &o, (0.4, 0.6)).expect("slice")];
    // and slices in an acceleration (with a gear change), a cruise and a braking
    for first in [55, 70, 155] {
        let moving = stages[first..first + SLICE_STAGES]
            .iter()
            .all(|s| !s.standstill() && s.gear > 0);
        assert!(moving, "stage {first}: {:?}", &stages[first..first + SLICE_STAGES]);
        checked.push(brute_force_slice_at(&stages, &ice, &em, &o, (0.4, 0.6), first).expect("slice"));
    }
    for b in &checked {
        assert!(b.passed, "{b:?}");
        assert!(b.sequences >= 2u64.pow(SLICE_STAGES as u32), "{b:?}");
        assert!(b.dp_cost_fine_kg >= b.brute_cost_kg - 1e-15, "{b:?}");
    }
}
