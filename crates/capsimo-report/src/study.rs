//! The report of a study: its figures (the paper's soc, split, engine-map,
//! histogram, cumulative-fuel and validation plots) and the sections of
//! report.html, drawn from the library's typed outcome
//! ([`capsimo::pipeline::StudyOutcome`]). Every number comes from the
//! library; this module only lays it out.

use std::path::{Path, PathBuf};

use capsimo::map::names;
use capsimo::optimize::charge::ChargeMethod;
use capsimo::optimize::HybridEvaluation;
use capsimo::pipeline::{headline_of, ice_map, sanitize, Evaluated, HeadlineBasis, StudyOutcome};
use capsimo::quasistatic::{IceMap, Run, Stage, FUEL_DENSITY_KG_PER_L};
use capsimo::study::Study;

use crate::{figures, Figure, FuelFigure, Report, Section, TextTable};

/// Writes the figures (plots/<id>.svg and .png) and report.html of a study
/// into `dir`, beside the data files the library writes
/// ([`StudyOutcome::write_data`]); returns the paths written.
pub fn write_study_report(study: &Study, outcome: &StudyOutcome, dir: &Path) -> crate::Result<Vec<PathBuf>> {
    let invalid = |e: capsimo::Error| crate::ReportError::Invalid(e.to_string());
    let figs = study_figures(study, &outcome.evaluated).map_err(invalid)?;
    let sections = study_sections(study, outcome);
    let report = Report {
        title: format!("capsimo — {}", study.study.name),
        subtitle: study.study.description.clone(),
        results: &outcome.results,
        sections,
        figures: figs,
        trajectories: &outcome.trajectories,
    };
    crate::write_page(dir, &report)
}

/// The figures of a study.
pub fn study_figures(study: &Study, evs: &[Evaluated]) -> capsimo::Result<Vec<Figure>> {
    let base_name = study.baseline().name.clone();
    let Some(base) = evs.iter().find(|e| e.prepared.name == base_name) else {
        return Err(capsimo::Error::NotEvaluated {
            configuration: base_name,
            what: "the baseline configuration".into(),
        });
    };
    let first_hybrid = evs.iter().find(|e| e.hybrid.is_some());
    // Figures.
    let mut figs: Vec<Figure> = Vec::new();
    let mut soc_runs: Vec<(String, Run)> = Vec::new();
    for e in evs {
        if let Some(h) = &e.hybrid {
            soc_runs.push((format!("{} optimum", e.prepared.name), h.optimum.run.clone()));
            if let Some(rb) = &h.rule_based {
                soc_runs.push((format!("{} own controller", e.prepared.name), rb.run.clone()));
            }
        }
    }
    if !soc_runs.is_empty() {
        let refs: Vec<(&str, &Run)> = soc_runs.iter().map(|(n, r)| (n.as_str(), r)).collect();
        let mut f = figures::soc(&refs, study.optimize.soc_min, study.optimize.soc_max);
        for e in evs {
            if let (Some(r), Some(soc)) = (&e.replay, e.replay.as_ref().and_then(|r| r.soc.clone())) {
                f.series.push(crate::Series::new(
                    format!("{} optimum replayed in the dynamic model", e.prepared.name),
                    r.time_s.clone(),
                    soc,
                    crate::Style::Dashed,
                ));
            }
            if let Some(soc) = &e.prepared.trace.soc {
                if e.hybrid.is_some() {
                    f.series.push(crate::Series::new(
                        format!("{} own controller, dynamic model", e.prepared.name),
                        e.prepared.trace.time_s.clone(),
                        soc.clone(),
                        crate::Style::Dashed,
                    ));
                }
            }
        }
        figs.push(f);
    }
    for e in evs {
        let id = format!("forces-{}", sanitize(&e.prepared.name));
        let title = if e.hybrid.is_some() {
            format!("Optimal split, {}", e.prepared.name)
        } else {
            format!("Forces, {}", e.prepared.name)
        };
        figs.push(figures::forces(&id, &title, &e.stages, &e.run));
    }
    let map_owner = first_hybrid.unwrap_or(base);
    let bg = ice_map(study, map_owner.prepared.maps.require(names::F_ICE)?)?;
    let all_runs: Vec<(&str, &[Stage], &Run)> = evs
        .iter()
        .map(|e| (e.prepared.name.as_str(), e.stages.as_slice(), &e.run))
        .collect();
    let v_max = evs
        .iter()
        .flat_map(|e| e.stages.iter().map(|s| s.v_mps))
        .fold(1.0, f64::max);
    let mut gears = Vec::new();
    for e in evs {
        for g in figures::gears_used(&e.stages, &[&e.run]) {
            if !gears.contains(&g) {
                gears.push(g);
            }
        }
    }
    gears.sort_unstable();
    for g in gears {
        let mut f = figures::ice_map(&bg, g, v_max * 1.05, &all_runs);
        f.caption
            .push_str(&format!(" Background map: f_ICE of '{}'.", map_owner.prepared.name));
        figs.push(f);
    }
    let ice_maps: Vec<IceMap> = evs
        .iter()
        .map(|e| e.prepared.maps.require(names::F_ICE).and_then(|q| ice_map(study, q)))
        .collect::<capsimo::Result<_>>()?;
    let hist_runs: Vec<(&str, &dyn capsimo::quasistatic::FuelMap, &[Stage], &Run)> = evs
        .iter()
        .zip(&ice_maps)
        .map(|(e, m)| {
            (
                e.prepared.name.as_str(),
                m as &dyn capsimo::quasistatic::FuelMap,
                e.stages.as_slice(),
                &e.run,
            )
        })
        .collect();
    figs.push(figures::ice_histogram(&hist_runs));
    figs.push(figures::cumulative_fuel(&all_runs));
    for e in evs {
        if let Some(h) = e.hybrid.as_ref().filter(|h| !h.switching_sweep.is_empty()) {
            figs.push(figures::switching_sweep(&e.prepared.name, &h.switching_sweep));
        }
    }
    for e in evs {
        for v in &e.prepared.validations {
            figs.push(figures::validation_of(&e.prepared.name, v));
        }
    }

    Ok(figs)
}

/// The sections of report.html.
pub fn study_sections(study: &Study, outcome: &StudyOutcome) -> Vec<Section> {
    let evs = &outcome.evaluated;
    let results = &outcome.results;
    let base_name = results.baseline.clone();
    let base_l = evs
        .iter()
        .find(|e| e.prepared.name == base_name)
        .map_or(f64::NAN, |b| b.run.l_per_100km());
    let hybrid_of = evs.iter().find(|e| e.hybrid.is_some() && e.prepared.name != base_name);
    let hybrid_improvement = results.improvement_percent;
    let against = results
        .extra
        .get("against_the_paper")
        .and_then(|v| v.as_str())
        .map(str::to_string);
    let conv_rows = results.extra.get("convergence");
    let notes = results.notes.clone();
    let all_figures: Vec<(String, Vec<FuelFigure>)> = results
        .configurations
        .iter()
        .map(|c| (c.name.clone(), c.figures.clone()))
        .collect();
    // Sections of the page.
    let mut sections = Vec::new();
    let header = vec![
        "configuration".to_string(),
        "fuel [l/100 km]".into(),
        "fuel [g]".into(),
        "final soc".into(),
        "charge-corrected [l/100 km]".into(),
        "improvement [%]".into(),
        "improvement, charge-corrected [%]".into(),
        "replayed in the dynamic model [l/100 km]".into(),
        "own controller (dynamic) [l/100 km]".into(),
        "distance [km]".into(),
    ];
    let rows = results
        .configurations
        .iter()
        .map(|c| {
            vec![
                c.name.clone(),
                format!("{:.3}", c.fuel_l_per_100km),
                format!("{:.1}", c.fuel_kg * 1000.0),
                fmt_opt(c.soc_final, 4),
                fmt_opt(c.fuel_l_per_100km_charge_corrected, 3),
                fmt_opt(c.improvement_percent, 1),
                fmt_opt(c.improvement_charge_corrected_percent, 1),
                fmt_opt(c.fuel_l_per_100km_replayed, 3),
                fmt_opt(c.fuel_l_per_100km_own_controller, 3),
                format!("{:.3}", c.distance_km),
            ]
        })
        .collect();
    let mut summary = vec![format!(
        "Study '{}' on cycle '{}', baseline '{}'.",
        study.study.name, study.study.cycle, base_name
    )];
    if let Some((e, c)) =
        hybrid_of.and_then(|e| Some((e, results.configurations.iter().find(|c| c.name == e.prepared.name)?)))
    {
        let corrected = c
            .fuel_l_per_100km_charge_corrected
            .zip(c.improvement_charge_corrected_percent);
        let raw_l = e.run.l_per_100km();
        let (sf, s0) = (e.run.soc_final(), study.optimize.soc_initial);
        match (headline_of(study, c).basis, hybrid_improvement, corrected) {
            (HeadlineBasis::Fuel, Some(i), _) => summary.push(format!(
                "The optimal power split of {} saves {i:.1} % fuel against the baseline on the quasi-static model ({raw_l:.3} against {base_l:.3} l/100 km, final soc {sf:.4} from {s0:.4}{}).",
                e.prepared.name,
                match corrected {
                    Some((l, ic)) => format!("; charge-corrected {l:.3} l/100 km, {ic:.1} %"),
                    None => "; not charge-corrected, see the figures' notes".to_string(),
                }
            )),
            (HeadlineBasis::ChargeCorrected, Some(i), Some((l, _))) => summary.push(format!(
                "The optimal power split of {} saves {i:.1} % fuel against the baseline on the quasi-static model, charge-corrected ({l:.3} against {base_l:.3} l/100 km at net battery energy zero). The optimum itself burns {raw_l:.3} l/100 km and ends at soc {sf:.4} from {s0:.4}: its raw {} % counts the battery energy it used as free.",
                e.prepared.name,
                fmt_opt(c.improvement_percent, 1)
            )),
            (HeadlineBasis::NotCorrectable, ..) => summary.push(format!(
                "The optimal power split of {} ends at soc {sf:.4} from {s0:.4} and could not be charge-corrected (see the figures' notes): no headline improvement. Its raw fuel, {raw_l:.3} against {base_l:.3} l/100 km, counts the battery energy it used as free.",
                e.prepared.name
            )),
            _ => {}
        }
    }
    if let Some(a) = &against {
        summary.push(a.clone());
    }
    for e in evs {
        summary.push(format!(
            "{}: maps and trace from {}.",
            e.prepared.name, e.prepared.source
        ));
    }
    sections.push(Section {
        title: "Fuel consumption".into(),
        paragraphs: summary,
        table: Some(TextTable { header, rows }),
    });
    sections.push(Section {
        title: "Every fuel figure, with its final soc".into(),
        paragraphs: vec![
            "A hybrid's fuel is meaningless without its final soc: each figure is given with it, with the fuel corrected to net battery energy zero, the soc range on the way, and why a value is missing.".into(),
        ],
        table: Some(figures_table(&all_figures)),
    });
    for e in evs {
        if let Some(h) = &e.hybrid {
            sections.push(charge_section(study, &e.prepared.name, h));
            sections.push(checks_section(&e.prepared.name, h));
        }
    }
    if let Some(d) = &results.dp {
        sections.push(Section {
            title: "Dynamic programming".into(),
            paragraphs: vec![format!(
                "{} soc points × up to {} EM forces × {} stages of {} s, final soc {}: {:.2} s wall time, {:.3e} evaluations/s.",
                d.soc_points, d.control_points, d.stages, d.dt_s, d.final_state, d.wall_s, d.evaluations_per_s
            )],
            table: None,
        });
    }
    if let Some(c) = &conv_rows {
        let rows = c["points"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|p| {
                        vec![
                            p["soc_points"].to_string(),
                            p["control_points"].to_string(),
                            format!("{:.4}", p["fuel_l_per_100km"].as_f64().unwrap_or(0.0)),
                            format!("{:.3}", p["relative_to_finest_percent"].as_f64().unwrap_or(0.0)),
                            format!("{:.2}", p["wall_s"].as_f64().unwrap_or(0.0)),
                        ]
                    })
                    .collect()
            })
            .unwrap_or_default();
        sections.push(Section {
            title: "Grid convergence".into(),
            paragraphs: vec![],
            table: Some(TextTable {
                header: vec![
                    "soc points".into(),
                    "control points".into(),
                    "l/100 km".into(),
                    "vs finest [%]".into(),
                    "wall [s]".into(),
                ],
                rows,
            }),
        });
    }
    let mut vrows = Vec::new();
    for e in evs {
        for v in &e.prepared.validations {
            vrows.push(vec![
                e.prepared.name.clone(),
                v.map.name().to_string(),
                v.output.clone(),
                v.soc_hold.map_or("–".to_string(), |s| format!("{s:.3}")),
                format!("{:.1}", v.fit_percent),
                format!("{:.1}", 100.0 * v.coverage),
            ]);
        }
    }
    if !vrows.is_empty() {
        sections.push(Section {
            title: "Validation of the quasi-static model (eq. 18)".into(),
            paragraphs: vec![format!(
                "fit_lim = {} %, coverage_lim = {} %: a map is refined while either is missed. The fit is eq. 18 over the whole cycle, a sample the map cannot replay counted as the dynamic signal's mean (so a map that replays nothing scores 0 %); f_EM is validated with soc held at the lowest, middle and highest soc of the window. The figures below compare the dynamic and quasi-static outputs over the cycle (paper Figure 7).",
                study.simplify.fit_lim_percent, study.simplify.coverage_lim_percent
            )],
            table: Some(TextTable {
                header: vec![
                    "configuration".into(),
                    "map".into(),
                    "output".into(),
                    "soc held".into(),
                    "fit [%]".into(),
                    "coverage [%]".into(),
                ],
                rows: vrows,
            }),
        });
    }
    sections.push(Section {
        title: "How to read the numbers".into(),
        paragraphs: notes,
        table: None,
    });
    sections
}

fn fmt_opt(x: Option<f64>, digits: usize) -> String {
    x.filter(|v| v.is_finite())
        .map_or("–".to_string(), |v| format!("{v:.digits$}"))
}

fn f3(x: Option<f64>) -> String {
    x.filter(|v| v.is_finite()).map_or("–".into(), |v| format!("{v:.3}"))
}
fn f4(x: Option<f64>) -> String {
    x.filter(|v| v.is_finite()).map_or("–".into(), |v| format!("{v:.4}"))
}

/// The table of every figure of every configuration.
pub fn figures_table(rows: &[(String, Vec<FuelFigure>)]) -> TextTable {
    let header = vec![
        "configuration".to_string(),
        "figure".into(),
        "model".into(),
        "fuel [l/100 km]".into(),
        "final soc".into(),
        "charge-corrected [l/100 km]".into(),
        "soc range".into(),
        "net battery [kWh]".into(),
        "notes".into(),
    ];
    let mut out = Vec::new();
    for (name, figs) in rows {
        for f in figs {
            let range = match (f.soc_min, f.soc_max) {
                (Some(a), Some(b)) => format!(
                    "{a:.3}–{b:.3}{}",
                    if f.leaves_soc_window == Some(true) {
                        " (leaves the window)"
                    } else {
                        ""
                    }
                ),
                _ => "–".into(),
            };
            let mut notes = f.notes.join("; ");
            if let Some(e) = f.electricity_kwh_per_100km {
                notes = format!("electricity {e:.2} kWh/100 km; {notes}");
            }
            out.push(vec![
                name.clone(),
                f.what.clone(),
                f.model.clone(),
                format!("{:.3}", f.fuel_l_per_100km),
                f4(f.soc_final),
                f3(f.charge_corrected_l_per_100km),
                range,
                f3(f.net_battery_kwh),
                notes,
            ]);
        }
    }
    TextTable { header, rows: out }
}

/// l/100 km per 0.01 soc of net charge for a fuel slope [kg per unit soc] over `distance_m`.
fn l_per_100km_per_centisoc(kg_per_soc: f64, distance_m: f64) -> f64 {
    0.01 * kg_per_soc / FUEL_DENSITY_KG_PER_L / (distance_m / 100_000.0)
}

/// The charge-correction section.
pub fn charge_section(study: &Study, name: &str, h: &HybridEvaluation) -> Section {
    let c = &h.charge;
    let d = h.optimum.run.distance_m;
    let mut p = Vec::new();
    match &c.method {
        ChargeMethod::Regression(r) => {
            let pts: Vec<String> = r
                .soc_final
                .iter()
                .zip(&r.fuel_kg)
                .map(|(s, f)| format!("{s:.3} → {:.1} g", 1000.0 * f))
                .collect();
            p.push(format!(
                "{name}: SAE J1711-style regression done natively: the DP solved at three final socs ({}) gives fuel against net battery energy with a slope of {:.3} kg per unit soc ({:.3} l/100 km per 0.01 soc{}). The DP's own marginal value of charge, −∂J*/∂soc at (t_0, soc_0), is {}: {} the slope within {:.3} kg per unit soc (the two secants' spread plus the slope's grid resolution).",
                pts.join(", "),
                r.slope_kg_per_soc,
                l_per_100km_per_centisoc(r.slope_kg_per_soc, d),
                c.battery_energy_kwh
                    .map(|e| format!(", {:.0} g/kWh", 1000.0 * r.slope_kg_per_soc / e))
                    .unwrap_or_default(),
                r.dp_marginal_kg_per_soc.map_or("not available".to_string(), |m| format!("{m:.3} kg per unit soc")),
                match r.consistent {
                    Some(true) => "it agrees with",
                    Some(false) => "it DISAGREES with",
                    None => "it cannot be set against",
                },
                r.tolerance_kg_per_soc
            ));
        }
        ChargeMethod::MeanEfficiency {
            eta_ice,
            regression_failed,
        } => p.push(format!(
            "{name}: the regression could not be made ({regression_failed}); fallback: the battery energy valued at the optimum's mean engine efficiency {:.1} %: {:.3} kg per unit soc.",
            100.0 * eta_ice,
            c.kg_per_soc.unwrap_or(f64::NAN)
        )),
        ChargeMethod::None { reason } => p.push(format!("{name}: no charge correction: {reason}.")),
    }
    p.push(format!(
        "A figure ending at soc s is corrected to net battery energy zero (soc {:.3}): fuel − slope·(s − {:.3}). Beyond the regression's span the correction is linear extrapolation (as J1711's). {}",
        c.soc_reference,
        c.soc_reference,
        match study.optimize.battery_energy_kwh {
            Some(e) => format!("Pack energy per unit soc: {e} kWh (optimize.battery_energy_kwh)."),
            None => "The pack energy per unit soc is not given (optimize.battery_energy_kwh), so net battery energy is stated in soc only.".to_string(),
        }
    ));
    Section {
        title: "Charge correction".into(),
        paragraphs: p,
        table: None,
    }
}

/// The checks of the optimum: penalty vs exact, DP vs brute force, the rule-based
/// controller on both levels.
pub fn checks_section(name: &str, h: &HybridEvaluation) -> Section {
    let mut p = Vec::new();
    if let Some(b) = &h.brute_force {
        p.push(format!(
            "{name}: DP against brute force on stages {}–{} of this problem (its maps, {} control sequences of {:?} EM forces, from soc {:.4}, terminal value of charge {:.3} kg per unit soc): brute force {:.4} g, DP {:.4} g ({} soc points) and {:.4} g ({}): {} (allowed {:.2e} g).",
            b.first_stage,
            b.first_stage + b.stages - 1,
            b.sequences,
            b.controls_per_stage,
            b.soc_start,
            b.lambda_kg_per_soc,
            1000.0 * b.brute_cost_kg,
            1000.0 * b.dp_cost_kg,
            b.soc_points,
            1000.0 * b.dp_cost_fine_kg,
            2 * b.soc_points - 1,
            if b.passed { "passed" } else { "FAILED" },
            1000.0 * b.tolerance_kg
        ));
    }
    let mut table = None;
    if let Some(rb) = &h.rule_based {
        let dyn_l = rb.dynamic_l_per_100km();
        let qs_l = rb.run.l_per_100km();
        p.push(format!(
            "{name}: the model's own controller recomputed on the quasi-static model burns {qs_l:.3} l/100 km (final soc {:.4}) against {dyn_l:.3} l/100 km (final soc {:.4}) in the dynamic model ({:+.1} %). Its split is recovered from the dynamic run: {} stages where the dynamic engine burnt nothing while the wheels needed traction are driven electrically (F_EM = F_w), the others by the EM force whose f_EM rate gives the recorded soc change. By stage, as the table shows, the remaining difference is where the engine ran in one model and not in the other, and the maps where it ran in both.",
            rb.run.soc_final(),
            rb.dynamic_soc_final,
            100.0 * (qs_l - dyn_l) / dyn_l,
            rb.electric_stages
        ));
        table = Some(TextTable {
            header: vec![
                "stages".into(),
                "count".into(),
                "dynamic fuel [g]".into(),
                "quasi-static fuel [g]".into(),
                "difference [g]".into(),
            ],
            rows: rb
                .classes
                .iter()
                .map(|c| {
                    vec![
                        c.name.clone(),
                        c.stages.to_string(),
                        format!("{:.1}", 1000.0 * c.dynamic_fuel_kg),
                        format!("{:.1}", 1000.0 * c.quasi_static_fuel_kg),
                        format!("{:+.1}", 1000.0 * (c.quasi_static_fuel_kg - c.dynamic_fuel_kg)),
                    ]
                })
                .collect(),
        });
    }
    if let Some((n, a)) = &h.alternative {
        p.push(format!(
            "{name}: the same problem with the {n} final-state handling: {:.3} l/100 km at final soc {:.4} (study: {:.3} at {:.4}).",
            a.run.l_per_100km(),
            a.run.soc_final(),
            h.optimum.run.l_per_100km(),
            h.optimum.run.soc_final()
        ));
    }
    Section {
        title: "Checks of the optimum".into(),
        paragraphs: p,
        table,
    }
}
