//! The figures of a study report built from capsimo's results: optimal soc,
//! forces of the split, ICE operating points over the ICE efficiency map and
//! their histogram (paper Figure 9), cumulative fuel, and the validation of
//! the quasi-static model against the dynamic one (paper Figure 7).

use capsimo::quasistatic::{FuelMap, Run, Stage, FUEL_LHV_J_PER_KG};

use crate::plot::{Bars, Figure, Heat, Rgb, Series, Style};

/// soc over time for each named run.
pub fn soc(runs: &[(&str, &Run)], soc_min: f64, soc_max: f64) -> Figure {
    let mut f = Figure::new("soc", "State of charge", "time [s]", "soc [-]");
    for (name, r) in runs {
        if !r.soc.is_empty() {
            f.series
                .push(Series::new(*name, r.time_s.clone(), r.soc.clone(), Style::Line));
        }
    }
    if let Some(t_end) = runs
        .iter()
        .filter_map(|(_, r)| r.time_s.last().copied())
        .reduce(f64::max)
    {
        for (name, v) in [("soc window", soc_min), ("", soc_max)] {
            f.series.push(Series {
                name: name.to_string(),
                x: vec![0.0, t_end],
                y: vec![v, v],
                style: Style::Dashed,
                color: Some(Rgb(150, 150, 150)),
            });
        }
    }
    f.caption = "Optimal soc trajectory over the cycle (dashed: the soc window of the study).".into();
    f
}

/// Wheel, engine, machine and brake forces of a run.
pub fn forces(id: &str, title: &str, stages: &[Stage], r: &Run) -> Figure {
    let mut f = Figure::new(id, title, "time [s]", "force at the wheels [N]");
    let t: Vec<f64> = stages.iter().map(|s| s.t_s).collect();
    let col = |g: fn(&capsimo::quasistatic::Split) -> f64| r.split.iter().map(g).collect::<Vec<_>>();
    f.series.push(Series {
        name: "F_w (demand)".into(),
        x: t.clone(),
        y: stages.iter().map(|s| s.f_w_n).collect(),
        style: Style::Step,
        color: Some(Rgb(120, 120, 120)),
    });
    f.series
        .push(Series::new("F_ICE", t.clone(), col(|s| s.f_ice_n), Style::Step));
    f.series
        .push(Series::new("F_EM", t.clone(), col(|s| s.f_em_n), Style::Step));
    f.series.push(Series::new("F_brk", t, col(|s| s.f_brk_n), Style::Step));
    f.caption = format!("{title}: the power balance (4) F_ICE + F_EM + F_brk = F_w at every stage.");
    f
}

/// Engine efficiency η = F·v / (ṁ_f·LHV) where the engine runs.
pub fn efficiency(fuel: &dyn FuelMap, gear: u32, v: f64, f: f64) -> f64 {
    if !(v > 0.0 && f > 0.0) {
        return f64::NAN;
    }
    let m = fuel.fuel_kg_s(gear, v, f);
    if m.is_finite() && m > 0.0 {
        (f * v / (m * FUEL_LHV_J_PER_KG)).clamp(0.0, 1.0)
    } else {
        f64::NAN
    }
}

/// The gears the engine runs in, most used first (by time).
pub fn gears_used(stages: &[Stage], runs: &[&Run]) -> Vec<u32> {
    let mut time: Vec<(u32, f64)> = Vec::new();
    for r in runs {
        for (s, sp) in stages.iter().zip(&r.split) {
            if sp.f_ice_n > 0.0 && s.gear > 0 {
                match time.iter_mut().find(|x| x.0 == s.gear) {
                    Some(x) => x.1 += s.dt_s,
                    None => time.push((s.gear, s.dt_s)),
                }
            }
        }
    }
    time.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    time.into_iter().map(|x| x.0).collect()
}

/// One gear's ICE efficiency map over (v_w, F_ICE) with the operating points
/// of each run in that gear on top (the paper's Figure 9, in wheel coordinates:
/// the black-box boundary gives no engine speed or torque).
pub fn ice_map(fuel: &dyn FuelMap, gear: u32, v_max: f64, runs: &[(&str, &[Stage], &Run)]) -> Figure {
    let mut f = Figure::new(
        &format!("ice-map-gear{gear}"),
        &format!("ICE operating points on the efficiency map, gear {gear}"),
        "wheel speed v_w [m/s]",
        "engine force at the wheels F_ICE [N]",
    );
    let nv = 60;
    let nf = 50;
    let v_hi = v_max.max(1.0);
    let mut f_hi: f64 = 0.0;
    for i in 0..=nv {
        let v = v_hi * i as f64 / nv as f64;
        if let Some((_, hi)) = fuel.ice_force_limits_n(gear, v) {
            if hi.is_finite() {
                f_hi = f_hi.max(hi);
            }
        }
    }
    if f_hi <= 0.0 {
        f_hi = 1.0;
    }
    let xs: Vec<f64> = (0..=nv).map(|i| v_hi * i as f64 / nv as f64).collect();
    let ys: Vec<f64> = (0..=nf).map(|j| f_hi * j as f64 / nf as f64).collect();
    let mut z = Vec::with_capacity(xs.len() * ys.len());
    for &y in &ys {
        for &x in &xs {
            z.push(efficiency(fuel, gear, x, y));
        }
    }
    f.heat = Some(Heat {
        x: xs,
        y: ys,
        z,
        label: "η_ICE".into(),
    });
    let marks = [Rgb(230, 30, 30), Rgb(0, 0, 0), Rgb(255, 255, 255)];
    for (i, (name, stages, r)) in runs.iter().enumerate() {
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for (s, sp) in stages.iter().zip(&r.split) {
            if s.gear == gear && sp.f_ice_n > 0.0 {
                x.push(s.v_mps);
                y.push(sp.f_ice_n);
            }
        }
        f.series.push(Series {
            name: (*name).to_string(),
            x,
            y,
            style: Style::Points,
            color: Some(marks[i % marks.len()]),
        });
    }
    f.caption = format!(
        "Engine efficiency η = F·v/(ṁ_f·LHV) from f_ICE in gear {gear}, with the stages in which the engine runs (one dot per DP stage)."
    );
    f
}

/// Histogram of the time the engine runs at each efficiency, per run.
/// Each run comes with its own f_ICE.
pub fn ice_histogram(runs: &[(&str, &dyn FuelMap, &[Stage], &Run)]) -> Figure {
    let mut f = Figure::new(
        "ice-histogram",
        "Time share of the ICE operating points by efficiency",
        "engine efficiency η [-]",
        "share of engine-on time [%]",
    );
    let nb = 20;
    let (lo, hi) = (0.0, 0.40);
    let edges: Vec<f64> = (0..=nb).map(|i| lo + (hi - lo) * i as f64 / nb as f64).collect();
    let mut groups = Vec::new();
    for (name, fuel, stages, r) in runs {
        let mut h = vec![0.0; nb];
        let mut total = 0.0;
        for (s, sp) in stages.iter().zip(&r.split) {
            let e = efficiency(*fuel, s.gear, s.v_mps, sp.f_ice_n);
            if e.is_finite() {
                let b = (((e - lo) / (hi - lo) * nb as f64).floor().max(0.0) as usize).min(nb - 1);
                h[b] += s.dt_s;
                total += s.dt_s;
            }
        }
        if total > 0.0 {
            for x in &mut h {
                *x *= 100.0 / total;
            }
        }
        groups.push(((*name).to_string(), h));
    }
    f.bars = Some(Bars { edges, groups });
    f.caption = "Where the engine works: share of engine-on time in each efficiency bin (efficiencies above 0.40 fall in the last bin).".into();
    f
}

/// Cumulative fuel [g] over time for each run.
pub fn cumulative_fuel(runs: &[(&str, &[Stage], &Run)]) -> Figure {
    let mut f = Figure::new("fuel", "Cumulative fuel", "time [s]", "fuel [g]");
    for (name, stages, r) in runs {
        let mut x = vec![stages.first().map_or(0.0, |s| s.t_s)];
        let mut y = vec![0.0];
        let mut acc = 0.0;
        for (s, m) in stages.iter().zip(&r.fuel_kg_s) {
            acc += m * s.dt_s * 1000.0;
            x.push(s.t_s + s.dt_s);
            y.push(acc);
        }
        f.series.push(Series::new(*name, x, y, Style::Line));
    }
    f.caption = "Fuel burnt since the start of the cycle on the quasi-static model.".into();
    f
}

/// Dynamic vs quasi-static output over the cycle (paper Figure 7).
pub fn validation(id: &str, title: &str, y_label: &str, t: &[f64], dynamic: &[f64], quasi_static: &[f64]) -> Figure {
    let mut f = Figure::new(id, title, "time [s]", y_label);
    f.series
        .push(Series::new("dynamic model", t.to_vec(), dynamic.to_vec(), Style::Line));
    f.series.push(Series::new(
        "quasi-static model",
        t.to_vec(),
        quasi_static.to_vec(),
        Style::Dashed,
    ));
    f.caption =
        format!("{title}: the dynamic model against the quasi-static maps replayed on its true v_w, F_w and gear.");
    f
}

/// Figure 7 for one validated map of configuration `config`: fuel flow in g/s, d soc/dt
/// in 1/s, the fit and the share of the cycle the maps could replay in the caption.
pub fn validation_of(config: &str, v: &capsimo::simplify::Validation) -> Figure {
    let (label, scale) = if v.output == capsimo::map::names::MDOT_F {
        ("fuel flow [g/s]", 1000.0)
    } else {
        ("d soc/dt [1/s]", 1.0)
    };
    let d: Vec<f64> = v.trace.dynamic.iter().map(|x| x * scale).collect();
    let q: Vec<f64> = v.trace.quasi_static.iter().map(|x| x * scale).collect();
    let id: String = format!("validation-{config}-{}", v.label())
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let mut f = validation(
        &id,
        &format!(
            "Validation of {} ({config}{}), fit {:.1} %",
            v.map.name(),
            v.soc_hold.map(|s| format!(", soc held at {s:.2}")).unwrap_or_default(),
            v.fit_percent
        ),
        label,
        &v.trace.time_s,
        &d,
        &q,
    );
    f.caption.push_str(&format!(
        " Coverage {:.1} % (eq. 18 over the whole cycle: a sample the map cannot replay counts as the mean).",
        100.0 * v.coverage
    ));
    f
}

/// Engine starts against fuel over a sweep of eq. 26's start cost c1 (issue 12 item 7): one
/// point per c1, the charge-corrected figure where the study has a correction (the plans end at
/// different socs, so their raw fuel is not comparable), the raw figure otherwise.
pub fn switching_sweep(config: &str, points: &[capsimo::optimize::c1_sweep::SwitchingSweepPoint]) -> Figure {
    let corrected = points.iter().all(|p| p.corrected_l_per_100km.is_some());
    let y_label = if corrected {
        "fuel, charge-corrected [l/100 km]"
    } else {
        "fuel [l/100 km]"
    };
    let mut f = Figure::new(
        &capsimo::pipeline::sanitize(&format!("switching_sweep_{config}")),
        &format!("{config}: engine starts against fuel"),
        "engine starts over the cycle [-]",
        y_label,
    );
    let x: Vec<f64> = points.iter().map(|p| p.starts as f64).collect();
    let y: Vec<f64> = points
        .iter()
        .map(|p| p.corrected_l_per_100km.filter(|_| corrected).unwrap_or(p.l_per_100km))
        .collect();
    f.series.push(Series::new("c1 sweep", x, y, Style::Line));
    let c1: Vec<String> = points.iter().map(|p| format!("{:.2} g", 1e3 * p.c1_kg)).collect();
    f.caption = format!(
        "The multi-state optimum (paper eq. 26) for start costs c1 = {} (one point each, from the \
         right: free switching starts most); {}.",
        c1.join(", "),
        if corrected {
            "fuel corrected to the study's reference soc"
        } else {
            "raw fuel: the study has no charge correction"
        }
    );
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use capsimo::quasistatic::analytic::QuadraticFuel;
    use capsimo::quasistatic::simulate_conventional;

    #[test]
    fn efficiency_figures_from_an_analytic_map() {
        let fuel = QuadraticFuel {
            a_kg_per_j: 1.0 / (0.31 * FUEL_LHV_J_PER_KG),
            b_kg_s_per_w2: 0.0,
            f_max_n: 1000.0,
            idle_kg_s: 0.0,
        };
        assert!((efficiency(&fuel, 1, 10.0, 500.0) - 0.31).abs() < 1e-12);
        let stages: Vec<Stage> = (0..5)
            .map(|k| Stage {
                t_s: k as f64,
                dt_s: 1.0,
                v_mps: 10.0,
                f_w_n: 100.0 * k as f64,
                gear: 1,
            })
            .collect();
        let (run, _) = simulate_conventional(&stages, &fuel, 0.0).unwrap();
        let fig = ice_map(&fuel, 1, 20.0, &[("conv", &stages, &run)]);
        assert_eq!(fig.series[0].x.len(), 4);
        let h = ice_histogram(&[("conv", &fuel, &stages, &run)]);
        let b = h.bars.unwrap();
        let total: f64 = b.groups[0].1.iter().sum();
        assert!((total - 100.0).abs() < 1e-9);
        assert!(b.groups[0].1[15] > 99.0, "η = 0.31 falls in bin 15");
        assert_eq!(gears_used(&stages, &[&run]), vec![1]);
    }

    #[test]
    fn the_switching_sweep_plots_corrected_fuel_only_when_every_point_has_it() {
        use capsimo::optimize::c1_sweep::{EngineOnTimes, SwitchingSweepPoint};
        let p = |c1: f64, starts: usize, raw: f64, corr: Option<f64>| SwitchingSweepPoint {
            c1_kg: c1,
            fuel_kg: 0.3,
            l_per_100km: raw,
            soc_final: 0.5,
            corrected_l_per_100km: corr,
            criterion_kg: 0.3,
            starts,
            stops: starts,
            shifts: 0,
            engine_on: EngineOnTimes {
                intervals: starts,
                min_s: Some(3.0),
                mean_s: Some(10.0),
                total_s: 10.0 * starts as f64,
            },
            notes: vec![],
        };
        let f = switching_sweep("hev", &[p(0.0, 30, 4.0, Some(4.1)), p(1e-3, 5, 4.3, Some(4.2))]);
        // a configuration name with a space or a dot still gives a valid figure id (file stem)
        let named = switching_sweep("parallel HEV v1.2", &[p(0.0, 30, 4.0, None)]);
        assert_eq!(named.id, "switching_sweep_parallel_HEV_v1_2");
        assert_eq!(f.series[0].x, vec![30.0, 5.0]);
        assert_eq!(f.series[0].y, vec![4.1, 4.2]);
        assert!(f.y_label.contains("corrected") && f.caption.contains("1.00 g"), "{f:?}");
        let g = switching_sweep("hev", &[p(0.0, 30, 4.0, Some(4.1)), p(1e-3, 5, 4.3, None)]);
        assert_eq!(g.series[0].y, vec![4.0, 4.3]);
        assert!(!g.y_label.contains("corrected"));
    }
}
