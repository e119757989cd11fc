//! The New European Driving Cycle (NEDC) built from its regulatory definition
//! (UNECE R83 Annex 4a Appendix 1; Directive 70/220/EEC as amended by 98/69/EC):
//! four ECE-15 elementary urban cycles (195 s each) followed by the
//! extra-urban EUDC (400 s), piecewise linear, sampled at 1 Hz.
//!
//! Timing follows the regulation's operation tables: the first acceleration
//! starts at t = 11 s and the cycle ends at t = 1180 s, so there are 1181
//! samples (t = 0…1180) and the duration is exactly the regulation's 1180 s.
//! The widely used `wltp` table (kept as `data/cycles/reference/nedc.csv`)
//! drops the first idle second (1180 samples, t = 0…1179); its sample k equals
//! our sample k + 1. Distance is the same, 11.013 km.

use super::DriveCycle;

/// One operation of a regulation table: it lasts `duration_s` and takes the
/// speed linearly from where the previous operation left it to `end_kmh`.
#[derive(Clone, Copy)]
struct Op {
    duration_s: u32,
    end_kmh: f64,
}

const fn op(duration_s: u32, end_kmh: f64) -> Op {
    Op { duration_s, end_kmh }
}

/// ECE-15 elementary urban cycle, 195 s, one entry per row of the
/// regulation's table (idle, acceleration, steady speed, deceleration, gear change).
const ECE15: [Op; 25] = [
    op(11, 0.0),  // 1 idle
    op(4, 15.0),  // 2 accel 1.04 m/s²
    op(8, 15.0),  // 3 steady 15 km/h
    op(2, 10.0),  // 4 decel −0.69 m/s²
    op(3, 0.0),   // 5 decel, clutch disengaged −0.92 m/s²
    op(21, 0.0),  // 6 idle
    op(5, 15.0),  // 7 accel 0.83 m/s²
    op(2, 15.0),  // 8 gear change
    op(5, 32.0),  // 9 accel 0.94 m/s²
    op(24, 32.0), // 10 steady 32 km/h
    op(8, 10.0),  // 11 decel −0.75 m/s²
    op(3, 0.0),   // 12 decel, clutch disengaged −0.92 m/s²
    op(21, 0.0),  // 13 idle
    op(5, 15.0),  // 14 accel 0.83 m/s²
    op(2, 15.0),  // 15 gear change
    op(9, 35.0),  // 16 accel 0.62 m/s²
    op(2, 35.0),  // 17 gear change
    op(8, 50.0),  // 18 accel 0.52 m/s²
    op(12, 50.0), // 19 steady 50 km/h
    op(8, 35.0),  // 20 decel −0.52 m/s²
    op(13, 35.0), // 21 steady 35 km/h
    op(2, 32.0),  // 22 gear change (the car coasts from 35 to 32 km/h)
    op(7, 10.0),  // 23 decel −0.86 m/s²
    op(3, 0.0),   // 24 decel, clutch disengaged −0.92 m/s²
    op(7, 0.0),   // 25 idle
];

/// Extra-urban driving cycle (EUDC), 400 s, up to 120 km/h.
const EUDC: [Op; 21] = [
    op(20, 0.0),   // 1 idle
    op(5, 15.0),   // 2 accel 0.83 m/s²
    op(2, 15.0),   // 3 gear change
    op(9, 35.0),   // 4 accel 0.62 m/s²
    op(2, 35.0),   // 5 gear change
    op(8, 50.0),   // 6 accel 0.52 m/s²
    op(2, 50.0),   // 7 gear change
    op(13, 70.0),  // 8 accel 0.43 m/s²
    op(50, 70.0),  // 9 steady 70 km/h
    op(8, 50.0),   // 10 decel −0.69 m/s²
    op(69, 50.0),  // 11 steady 50 km/h
    op(13, 70.0),  // 12 accel 0.43 m/s²
    op(50, 70.0),  // 13 steady 70 km/h
    op(35, 100.0), // 14 accel 0.24 m/s²
    op(30, 100.0), // 15 steady 100 km/h
    op(20, 120.0), // 16 accel 0.28 m/s²
    op(10, 120.0), // 17 steady 120 km/h
    op(16, 80.0),  // 18 decel −0.69 m/s²
    op(8, 50.0),   // 19 decel −1.04 m/s²
    op(10, 0.0),   // 20 decel, clutch disengaged −1.39 m/s²
    op(20, 0.0),   // 21 idle
];

/// Number of ECE-15 repetitions before the EUDC.
const ECE15_REPEATS: usize = 4;

/// Builds the NEDC: 1181 samples at t = 0…1180 s, speeds in m/s, flat road.
pub(super) fn build() -> DriveCycle {
    let ops = (0..ECE15_REPEATS).flat_map(|_| ECE15.iter()).chain(EUDC.iter());
    let mut speed_kmh = vec![0.0];
    let mut v0 = 0.0;
    for o in ops {
        let d = f64::from(o.duration_s);
        // Integer durations put every breakpoint on a sample, so sampling the
        // piecewise-linear definition at 1 Hz is exact.
        for k in 1..=o.duration_s {
            speed_kmh.push(v0 + (o.end_kmh - v0) * f64::from(k) / d);
        }
        v0 = o.end_kmh;
    }
    let n = speed_kmh.len();
    DriveCycle {
        name: "nedc".to_string(),
        time_s: (0..n).map(|i| i as f64).collect(),
        speed_mps: speed_kmh.iter().map(|v| v / 3.6).collect(),
        slope_rad: vec![0.0; n],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phase_tables_have_the_regulation_durations() {
        let sum = |ops: &[Op]| ops.iter().map(|o| o.duration_s).sum::<u32>();
        assert_eq!(sum(&ECE15), 195);
        assert_eq!(sum(&EUDC), 400);
    }

    #[test]
    fn figures_match_the_regulation() {
        let c = build();
        c.validate().unwrap();
        assert_eq!(c.len(), 1181);
        assert_eq!(c.duration_s(), 1180.0);
        assert!((c.distance_m() / 1000.0 - 11.013).abs() < 0.005, "{}", c.distance_m());
        assert!((c.max_speed_mps() * 3.6 - 120.0).abs() < 1e-9);
        // Breakpoints straight from the tables (cumulative times).
        let kmh = |t: f64| c.speed_at(t) * 3.6;
        assert_eq!(kmh(11.0), 0.0);
        assert!((kmh(15.0) - 15.0).abs() < 1e-9);
        assert!((kmh(61.0) - 32.0).abs() < 1e-9);
        assert!((kmh(178.0) - 32.0).abs() < 1e-9);
        assert!((kmh(4.0 * 195.0 + 61.0) - 70.0).abs() < 1e-9);
        assert!((kmh(4.0 * 195.0 + 336.0) - 120.0).abs() < 1e-9);
        assert!((kmh(4.0 * 195.0 + 341.5) - 120.0).abs() < 1e-9);
        assert_eq!(kmh(4.0 * 195.0 + 380.0), 0.0);
        // Published part distances: ECE-15 1.013 km (ours 1.0146: R83 quotes a
        // rounded theoretical figure), EUDC 6.955 km.
        let km = |a: usize, b: usize| (a..b).map(|i| 0.5 * (c.speed_mps[i] + c.speed_mps[i + 1])).sum::<f64>() / 1000.0;
        assert!((km(0, 195) - 1.013).abs() < 0.002, "ECE-15 {} km", km(0, 195));
        assert!((km(780, 1180) - 6.955).abs() < 0.0005, "EUDC {} km", km(780, 1180));
        // The four urban cycles are identical.
        for k in 0..195 {
            for r in 1..4 {
                assert_eq!(c.speed_mps[k], c.speed_mps[k + 195 * r]);
            }
        }
    }

    #[test]
    fn matches_the_reference_table_sample_by_sample() {
        let reference = super::super::DriveCycle::from_csv_str(
            include_str!("../../data/cycles/reference/nedc.csv"),
            "reference/nedc.csv",
            None,
        )
        .unwrap();
        let c = build();
        assert_eq!(reference.len(), 1180);
        assert_eq!(c.len(), reference.len() + 1);
        // The reference drops our first idle second: its sample k is our k + 1.
        assert_eq!(c.speed_mps[0], 0.0);
        let max_diff = reference
            .speed_mps
            .iter()
            .zip(&c.speed_mps[1..])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // The reference rounds to 6 decimals, and writes 10/3 km/h as 3.333 km/h.
        assert!(max_diff < 1e-4, "max |diff| = {max_diff} m/s");
        assert!((reference.distance_m() - c.distance_m()).abs() < 0.05);
    }
}
