//! The hot paths of the map module and the steady-state detector allocate
//! nothing: checked with the counting global allocator of `allocation-counter`
//! (installed in this test binary only).

use capsimo::map::{Axis, ForceLimits, Grid, GridMap, MapMeta, OutputInfo, QuasiStaticMap};
use capsimo::quasistatic::{EmMap, SocMap};
use capsimo::simplify::steady::{DerivativeTest, SteadyParams, SteadyStateDetector};

fn allocations_during(f: impl FnOnce()) -> u64 {
    allocation_counter::measure(f).count_total
}

#[test]
fn interpolation_and_detection_do_not_allocate() {
    let grid = Grid::new(vec![
        Axis::discrete("gear", "-", vec![1.0, 2.0]).expect("axis"),
        Axis::regular("v_w", "m/s", 0.0, 1.0, 5).expect("axis"),
        Axis::regular("f_w", "N", -200.0, 100.0, 5).expect("axis"),
        Axis::regular("soc", "-", 0.4, 0.1, 3).expect("axis"),
    ])
    .expect("grid");
    let mut map = GridMap::new(grid, vec![OutputInfo::new("a", "-"), OutputInfo::new("b", "-")]).expect("map");
    let mut x = [0.0; 4];
    for p in 0..map.grid().len() {
        map.grid().coords(p, &mut x);
        if x[2] < 150.0 {
            map.set_point(p, &[x[1] * x[2], x[3]]).expect("set");
        }
    }
    let limits = ForceLimits::from_map(&map, 2, None).expect("limits");
    // the quasi-static model's f_EM evaluation (speed lines, extrapolation at the limits)
    let mut em_map = GridMap::new(map.grid().clone(), vec![OutputInfo::new("dsoc_dt", "1/s")]).expect("map");
    for p in 0..em_map.grid().len() {
        em_map.grid().coords(p, &mut x);
        // the top force shrinks with speed, so the speed-line path is taken between speeds
        if x[2] <= 100.0 - 75.0 * x[1] {
            em_map.set_point(p, &[1e-5 * x[1] * x[2] - x[3]]).expect("set");
        }
    }
    let q_em = QuasiStaticMap::new(MapMeta::new("f_em", None, "test"), em_map);
    let em = EmMap::new(&q_em).expect("f_em");
    let mut det = SteadyStateDetector::new(3, 0.1, &SteadyParams::default()).expect("detector");
    let mut naive = DerivativeTest::new(3, 0.1, &SteadyParams::default()).expect("test");
    let mut out = [0.0; 2];
    let mut acc = 0.0;
    let n = allocations_during(|| {
        for i in 0..1000 {
            let f = -200.0 + 0.37 * i as f64;
            let q = [1.0 + (i % 2) as f64, 0.004 * i as f64, f, 0.45];
            acc += map.interp(0, &q).unwrap_or(0.0);
            acc += map.interp_clamped(1, &q).unwrap_or(0.0);
            if map.interp_into(&q, &mut out) && out[1].is_finite() {
                acc += out[1];
            }
            map.interp_into_clamped(&q, &mut out);
            // f_EM's limits vary over (gear, v_w) and soc
            let lq = [q[0], q[1], q[3]];
            if let Some((lo, hi)) = limits.limits_at(&lq) {
                acc += hi - lo;
            }
            limits.limits_at_conservative(&lq);
            let e = em.soc_dot_per_s(q[0] as u32, q[1], q[2], q[3]);
            if e.is_finite() {
                acc += e;
            }
            let z = [f, 0.5 * f, 1.0];
            det.push(&z);
            naive.push(&z);
            acc += det.beta();
        }
        det.reset();
        naive.reset();
        for p in map.grid().points() {
            acc += p.multi()[0] as f64;
        }
    });
    assert_eq!(n, 0, "hot paths allocated {n} times");
    // The counter does count (so the assertion above can fail).
    assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 16]))) > 0);
    assert!(acc.is_finite());
}
