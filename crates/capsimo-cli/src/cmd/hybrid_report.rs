//! The report content of a hybrid: every fuel figure with its final soc and a
//! charge-corrected figure (or why there is none), soc excursions, the charge
//! correction itself, the checks of the optimum and the paragraph that sets
//! the headline against the paper's. Rendering only: every number comes from
//! `capsimo::optimize`.

use capsimo::optimize::charge::{charge_depleting, soc_excursion, ChargeCorrection, ChargeMethod};
use capsimo::optimize::{DpSetup, HybridEvaluation};
use capsimo::quasistatic::{l_per_100km, Run, FUEL_DENSITY_KG_PER_L};
use capsimo::study::Study;
use capsimo_report::{FuelFigure, Section, TextTable};

use super::optimize::Evaluated;

/// A soc trace: (time, soc).
pub type SocTrace<'a> = Option<(&'a [f64], &'a [f64])>;

/// One figure with its soc, charge correction, excursion and electricity.
#[allow(clippy::too_many_arguments)]
pub fn figure(
    study: &Study,
    charge: Option<&ChargeCorrection>,
    what: &str,
    model: &str,
    fuel_kg: f64,
    distance_m: f64,
    soc_final: Option<f64>,
    soc: SocTrace<'_>,
) -> FuelFigure {
    let o = &study.optimize;
    let setup = DpSetup::from_settings(o);
    let mut notes = Vec::new();
    let (mut corrected, mut net, mut elec) = (None, None, None);
    if let (Some(c), Some(sf)) = (charge, soc_final) {
        if charge_depleting(&setup) {
            notes
                .push("charge-depleting by design: fuel and electricity are reported apart, not corrected".to_string());
        } else {
            match c.corrected_kg(fuel_kg, sf) {
                Some(kg) => {
                    corrected = Some(l_per_100km(kg, distance_m));
                    if let Some((lo, hi)) = c.regression_span().filter(|&(lo, hi)| sf < lo - 1e-9 || sf > hi + 1e-9) {
                        notes.push(format!(
                            "charge correction extrapolated: soc_f {sf:.4} lies outside the final socs the regression \
                             solved [{lo:.4}, {hi:.4}]; the slope is measured only there, so the corrected figure \
                             is less certain the further soc_f is from them"
                        ));
                    }
                }
                None => notes.push(match &c.method {
                    ChargeMethod::None { reason } => format!("not charge-corrected: {reason}"),
                    _ => "not charge-corrected".to_string(),
                }),
            }
        }
        net = c.net_battery_kwh(sf);
        if net.is_none() {
            notes.push(
                "net battery energy in soc only: the pack energy per unit soc (optimize.battery_energy_kwh) is not given"
                    .to_string(),
            );
        }
        if charge_depleting(&setup) && distance_m > 0.0 {
            elec = net.map(|n| -n / (distance_m / 100_000.0));
        }
    }
    let ex = soc.map(|(t, s)| soc_excursion(t, s, o.soc_min, o.soc_max));
    if let Some(e) = ex.filter(|e| e.outside()) {
        notes.push(format!(
            "soc leaves the window [{}, {}]: lowest {:.4} at t = {:.0} s, highest {:.4} at t = {:.0} s ({:.0} s below, {:.0} s above)",
            o.soc_min, o.soc_max, e.soc_min, e.t_min_s, e.soc_max, e.t_max_s, e.below_s, e.above_s
        ));
    }
    FuelFigure {
        what: what.to_string(),
        model: model.to_string(),
        fuel_l_per_100km: l_per_100km(fuel_kg, distance_m),
        fuel_kg,
        soc_final,
        charge_corrected_l_per_100km: corrected,
        net_battery_kwh: net,
        electricity_kwh_per_100km: elec,
        soc_min: ex.map(|e| e.soc_min),
        soc_max: ex.map(|e| e.soc_max),
        leaves_soc_window: ex.map(|e| e.outside()),
        notes,
    }
}

fn run_trace(r: &Run) -> SocTrace<'_> {
    (!r.soc.is_empty()).then_some((r.time_s.as_slice(), r.soc.as_slice()))
}

/// Every fuel figure of one configuration.
pub fn figures_of(study: &Study, e: &Evaluated) -> Vec<FuelFigure> {
    let mut out = Vec::new();
    let Some(h) = &e.hybrid else {
        let no_battery = "no traction battery: no final soc, nothing to charge-correct".to_string();
        let mut f = figure(
            study,
            None,
            "own f_ICE on its own trace",
            "quasi-static",
            e.run.fuel_kg,
            e.run.distance_m,
            None,
            None,
        );
        f.notes.push(no_battery.clone());
        out.push(f);
        match e.prepared.trace.fuel_kg() {
            Some(kg) => {
                let mut f = figure(
                    study,
                    None,
                    "dynamic run",
                    "dynamic",
                    kg,
                    e.prepared.trace.distance_m(),
                    None,
                    None,
                );
                f.notes.push(no_battery);
                out.push(f);
            }
            None => {
                // (a trace from elsewhere without a fuel_kg_s column)
                if let Some(first) = out.first_mut() {
                    first
                        .notes
                        .push("the trace records no fuel flow: no dynamic-run figure".to_string());
                }
            }
        }
        return out;
    };
    let c = Some(&h.charge);
    let o = &h.optimum.run;
    out.push(figure(
        study,
        c,
        "optimum",
        "quasi-static",
        o.fuel_kg,
        o.distance_m,
        Some(o.soc_final()),
        run_trace(o),
    ));
    if let Some((name, a)) = &h.alternative {
        out.push(figure(
            study,
            c,
            &format!("optimum, {name} final soc"),
            "quasi-static",
            a.run.fuel_kg,
            a.run.distance_m,
            Some(a.run.soc_final()),
            run_trace(&a.run),
        ));
    }
    if let Some(r) = &e.replay {
        let soc_f = r.soc.as_ref().and_then(|s| s.last().copied());
        let mut f = figure(
            study,
            c,
            "optimum replayed in the dynamic model",
            "dynamic",
            r.fuel_kg(),
            r.distance_m(),
            soc_f,
            r.soc.as_ref().map(|s| (r.time_s.as_slice(), s.as_slice())),
        );
        match &e.predicted_at_replay_soc {
            Some(Ok(l)) => f.notes.push(format!(
                "the quasi-static optimum ending at the replay's final soc predicts {l:.3} l/100 km"
            )),
            Some(Err(why)) => f.notes.push(why.clone()),
            None => {}
        }
        out.push(f);
    }
    let t = &e.prepared.trace;
    if t.fuel_kg().is_none() || t.soc.is_none() {
        if let Some(first) = out.first_mut() {
            first.notes.push(
                "the trace records no fuel flow or no soc: the own controller's figures are not shown (its fuel means nothing without its soc)"
                    .to_string(),
            );
        }
    }
    if let (Some(kg), Some(soc)) = (t.fuel_kg(), &t.soc) {
        out.push(figure(
            study,
            c,
            "own controller",
            "dynamic",
            kg,
            t.distance_m(),
            soc.last().copied(),
            Some((t.time_s.as_slice(), soc.as_slice())),
        ));
    }
    if let Some(rb) = &h.rule_based {
        out.push(figure(
            study,
            c,
            "own controller recomputed on the quasi-static model",
            "quasi-static",
            rb.run.fuel_kg,
            rb.run.distance_m,
            Some(rb.run.soc_final()),
            run_trace(&rb.run),
        ));
    }
    for v in &h.variants {
        if let (Some(kg), Some(sf)) = (v.fuel_kg, v.soc_final) {
            out.push(figure(
                study,
                c,
                &format!("optimum, {}", v.description),
                "quasi-static",
                kg,
                o.distance_m,
                Some(sf),
                None,
            ));
        }
    }
    out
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

fn pct(base_l: f64, l: f64) -> f64 {
    100.0 * (base_l - l) / base_l
}

/// The paragraph setting the headline against the paper's 18 %, with the figure
/// that moves when each assumption changes.
pub fn against_the_paper(study: &Study, base: &Evaluated, hyb: &Evaluated, peak_kw: f64) -> Option<String> {
    let h = hyb.hybrid.as_ref()?;
    let base_l = base.run.l_per_100km();
    if base_l.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let hyb_l = h.optimum.run.l_per_100km();
    let idle_kg = capsimo::optimize::variants::idle_fuel_kg(&base.stages, &base.run);
    let ss_l = l_per_100km(base.run.fuel_kg - idle_kg, base.run.distance_m);
    let variant = |name: &str| -> String {
        match h.variants.iter().find(|v| v.name == name) {
            Some(v) => match v.fuel_l_per_100km {
                Some(l) => format!("{:.1} % ({l:.3} l/100 km)", pct(base_l, l)),
                None => format!("not solvable ({})", v.error.clone().unwrap_or_default()),
            },
            None => "not computed".to_string(),
        }
    };
    let pack = match study.optimize.battery_energy_kwh {
        Some(e) => format!(
            "a usable {:.2} kWh (the soc window {:.2} of {e} kWh per unit soc)",
            e * (study.optimize.soc_max - study.optimize.soc_min),
            study.optimize.soc_max - study.optimize.soc_min
        ),
        None => format!(
            "the soc window {:.2} (pack energy not given)",
            study.optimize.soc_max - study.optimize.soc_min
        ),
    };
    Some(format!(
        "Against the paper: Example 1 reports about 18 % (6.1 l/100 km against about 7.4). This study's {:.1} % ({hyb_l:.3} against {base_l:.3} l/100 km) rests on assumptions the paper's Section 6.1 names as optimistic, each measured here by changing it alone. \
         (1) The conventional car idles at every stop and in neutral: {:.0} g of its {:.0} g ({:.1} %); against a stop-start car ({ss_l:.3} l/100 km) the hybrid saves {:.1} %. \
         (2) The engine switches on and off instantly and for free: {} starts, {:.0} % of the traction distance electric; with the engine running whenever the wheels need traction (stop-start and regeneration kept) the saving is {}. \
         (3) Machine and pack: about {peak_kw:.0} kW of machine at the wheels and {pack}; with half the machine force the saving is {}, with half the soc window {}. \
         The paper's vehicles, machine and pack are not given in enough detail to attribute the rest.",
        pct(base_l, hyb_l),
        1000.0 * idle_kg,
        1000.0 * base.run.fuel_kg,
        100.0 * idle_kg / base.run.fuel_kg.max(f64::MIN_POSITIVE),
        pct(ss_l, hyb_l),
        h.engine_use.starts,
        100.0 * h.engine_use.electric_traction_share,
        variant("no_electric_driving"),
        variant("half_machine"),
        variant("half_soc_window"),
    ))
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
