//! The results of a study built from its evaluated configurations: every
//! fuel figure with its final soc and charge-corrected value, the headline
//! against the baseline, the comparisons and notes of results.json, and the
//! trajectories table.

use crate::error::{Error, Result};
use crate::optimize::charge::{charge_depleting, soc_excursion, ChargeCorrection, ChargeMethod};
use crate::optimize::DpSetup;
use crate::quasistatic::{l_per_100km, Run};
use crate::study::{FinalState, Study};

use super::evaluate::{em_map, ConvergenceSweep, Evaluated};
use super::results::{ConfigurationResult, DpStats, FuelFigure, Results, Table};
use super::sanitize;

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
    if let Some(m) = &h.multi_state {
        let mut f = figure(
            study,
            c,
            "multi-state optimum (eq. 26)",
            "quasi-static",
            m.run.fuel_kg,
            m.run.distance_m,
            Some(m.run.soc_final()),
            run_trace(&m.run),
        );
        f.notes.push(format!(
            "{} engine starts, {} stops, {} gear shifts; fuel without the switching costs the DP charged",
            m.starts, m.stops, m.shifts
        ));
        f.notes.extend(m.notes.iter().cloned());
        out.push(f);
    }
    if let Some(r) = &e.modal_replay {
        let rep = &r.report;
        let mut f = figure(
            study,
            c,
            "multi-state optimum replayed",
            "dynamic",
            rep.fuel_kg,
            rep.distance_m,
            Some(rep.soc_final),
            r.run.soc.as_ref().map(|s| (r.run.time_s.as_slice(), s.as_slice())),
        );
        let x = &rep.soc_excursion;
        f.notes.push(format!(
            "follows the plan's engine state{}: speed error RMS {:.2} km/h (worst deficit {:.2} km/h at {:.0} s), \
             soc in [{:.4}, {:.4}], split handed back to the model for {:.1} s in {} spell(s) (lagging > 2 km/h), \
             {} of {} planned engine starts made",
            if rep.gears_commanded { " and gears" } else { "" },
            rep.speed_error_rms_kmh,
            rep.worst_speed_deficit_kmh,
            rep.worst_speed_deficit_t_s,
            x.soc_min,
            x.soc_max,
            rep.handed_back_s,
            rep.handed_back_count,
            rep.replayed_starts.map(|n| n.to_string()).unwrap_or_else(|| "?".into()),
            rep.planned_starts
        ));
        if let Some(p) = rep.corrected_vs_plan_percent {
            f.notes.push(format!(
                "charge-corrected fuel {p:+.2} % against the plan's prediction (its fuel corrected from its own \
                 final soc{})",
                if study.optimize.switching_costs_physical() {
                    ", plus the measured fuel of its switches"
                } else {
                    "; its switching costs are penalties, not fuel"
                }
            ));
        }
        f.notes.extend(rep.notes.iter().cloned());
        out.push(f);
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
    let idle_kg = crate::optimize::variants::idle_fuel_kg(&base.stages, &base.run);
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

/// A value of results.json's `extra`.
fn to_json<T: serde::Serialize>(v: T) -> Result<serde_json::Value> {
    serde_json::to_value(v).map_err(|e| Error::Serialize {
        what: "results.json".into(),
        message: e.to_string(),
    })
}

/// Two final socs closer than this are the same end point: the exact final
/// state lands on soc_f up to round-off (~1e-12), and a correction over 1e-9 soc
/// is below a microgram of fuel on any pack, far under the printed digits.
const SAME_SOC: f64 = 1e-9;

/// What the headline improvement of a hybrid is computed on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeadlineBasis {
    /// The fuel itself: the optimum ends at its initial soc (or the study is
    /// charge-depleting, whose electricity is reported apart).
    Fuel,
    /// The fuel corrected to net battery energy zero: the optimum ends elsewhere.
    ChargeCorrected,
    /// The optimum ends elsewhere and no correction could be made: no headline.
    NotCorrectable,
}

/// A hybrid's headline improvement over the baseline [%] and what it rests on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Headline {
    pub improvement_percent: Option<f64>,
    pub basis: HeadlineBasis,
}

/// The headline of one configuration's results: the raw fuel's improvement
/// when the optimum ends at its initial soc (the corrected figure is then the
/// same), else the charge-corrected one, since fuel saved by emptying the
/// battery is no saving (a window ending at soc 0.43 from 0.5 burns almost
/// nothing and would headline close to 100 %).
pub fn headline_of(study: &Study, c: &ConfigurationResult) -> Headline {
    let setup = DpSetup::from_settings(&study.optimize);
    let fuel = Headline {
        improvement_percent: c.improvement_percent,
        basis: HeadlineBasis::Fuel,
    };
    match c.soc_final {
        None => fuel,
        Some(sf) if (sf - study.optimize.soc_initial).abs() <= SAME_SOC || charge_depleting(&setup) => fuel,
        Some(_) => match c.improvement_charge_corrected_percent {
            Some(i) => Headline {
                improvement_percent: Some(i),
                basis: HeadlineBasis::ChargeCorrected,
            },
            None => Headline {
                improvement_percent: None,
                basis: HeadlineBasis::NotCorrectable,
            },
        },
    }
}

/// results.json and trajectories.csv of the evaluated configurations
/// (`convergence`: the sweep, when made).
pub fn build_results(
    study: &Study,
    evs: &[Evaluated],
    convergence: Option<&ConvergenceSweep>,
) -> Result<(Results, Table)> {
    let base_name = study.baseline().name.clone();
    let base = evs
        .iter()
        .find(|e| e.prepared.name == base_name)
        .ok_or_else(|| Error::NotEvaluated {
            configuration: base_name.clone(),
            what: "the baseline configuration".into(),
        })?;
    let base_l = base.run.l_per_100km();
    let improvement = |l: f64| (base_l > 0.0).then(|| 100.0 * (base_l - l) / base_l);

    let mut configs = Vec::new();
    let mut all_figures: Vec<(String, Vec<FuelFigure>)> = Vec::new();
    for e in evs {
        let distance_m = e.run.distance_m;
        let own_l = e
            .prepared
            .trace
            .fuel_kg()
            .map(|kg| l_per_100km(kg, e.prepared.trace.distance_m()));
        let own_soc = e.prepared.trace.soc.as_ref().and_then(|s| s.last().copied());
        let (rep_l, rep_kg, rep_soc) = match (&e.replay, e.hybrid.is_some()) {
            (Some(r), _) => (
                Some(l_per_100km(r.fuel_kg(), r.distance_m())),
                Some(r.fuel_kg()),
                r.soc.as_ref().and_then(|s| s.last().copied()),
            ),
            // The conventional car has no split: its dynamic run is the real thing.
            (None, false) => (own_l, e.prepared.trace.fuel_kg(), None),
            (None, true) => (None, None, None),
        };
        let figs = figures_of(study, e);
        let corrected_of = |what: &str| {
            figs.iter()
                .find(|f| f.what == what)
                .and_then(|f| f.charge_corrected_l_per_100km)
        };
        let cc = if e.hybrid.is_some() {
            corrected_of("optimum")
        } else {
            None
        };
        let is_base = e.prepared.name == base_name;
        configs.push(ConfigurationResult {
            name: e.prepared.name.clone(),
            powertrain: format!("{:?}", e.prepared.powertrain).to_lowercase(),
            fuel_l_per_100km: e.run.l_per_100km(),
            fuel_kg: e.run.fuel_kg,
            soc_final: e.hybrid.as_ref().map(|_| e.run.soc_final()),
            fuel_l_per_100km_replayed: rep_l,
            fuel_kg_replayed: rep_kg,
            soc_final_replayed: rep_soc,
            fuel_l_per_100km_own_controller: if e.hybrid.is_some() { own_l } else { None },
            soc_final_own_controller: if e.hybrid.is_some() { own_soc } else { None },
            distance_km: distance_m / 1000.0,
            improvement_percent: if is_base {
                None
            } else {
                improvement(e.run.l_per_100km())
            },
            fuel_l_per_100km_charge_corrected: cc,
            improvement_charge_corrected_percent: if is_base { None } else { cc.and_then(improvement) },
            figures: figs.clone(),
        });
        all_figures.push((e.prepared.name.clone(), figs));
    }
    let first_hybrid = evs.iter().find(|e| e.hybrid.is_some());
    let dp = first_hybrid.and_then(|e| e.hybrid.as_ref()).map(|h| DpStats {
        soc_points: h.optimum.soc_points,
        control_points: h.optimum.control_points,
        stages: h.optimum.stages,
        dt_s: study.optimize.dt_s,
        final_state: match study.optimize.final_state {
            FinalState::Exact => "exact".into(),
            FinalState::Penalty => "penalty".into(),
            FinalState::Window => "window".into(),
        },
        wall_s: h.optimum.wall_s,
        evaluations_per_s: h.optimum.evaluations_per_s(),
    });
    let mut extra = serde_json::Map::new();
    let mut notes = vec![
        "Quasi-static fuel: the hybrid's engine is off and burns nothing when it delivers no force (F_ICE = 0: braking, coasting, standstill), as in the paper; the conventional car cannot stop its engine, so its replay burns its own f_ICE value at every (gear, v_w, F_w) including F_w <= 0 (fuel cut-off or idling, as the map says) and the map's idle flow (F_w = 0 at v_w = 0) at standstill and in neutral, so the improvement includes what stop-start saves.".to_string(),
        "Conventional car: its own f_ICE replayed on its own dynamic trace (true v_w, F_w, gear); fuel_l_per_100km_replayed is its dynamic run itself, which idles at standstill.".to_string(),
        "Parallel HEV: fuel_l_per_100km_replayed is the dynamic model driven over the cycle with the optimal split commanded (split_command_enable, split_em_force, ice_enable); it tracks the optimal soc with a bounded EM-force correction but still ends elsewhere (dynamic engine starts, machine and battery losses): every figure therefore carries its final soc and a charge-corrected value (net battery energy zero; see the charge correction), which is what compares.".to_string(),
        "d soc/dt where the machine gives no force: f_EM at zero force where it has a value, else the no-traction drain f_aux (auxiliaries and the idle machine, measured through the model with the engine holding the speed).".to_string(),
    ];
    for e in evs {
        if let Some(h) = &e.hybrid {
            let mut obj = serde_json::Map::new();
            if let Some((name, o)) = &h.alternative {
                obj.insert(
                    "final_state_comparison".into(),
                    serde_json::json!({
                        "study_mode": study_final(study), "study_fuel_l_per_100km": e.run.l_per_100km(),
                        "study_soc_final": e.run.soc_final(),
                        "other_mode": name, "other_fuel_l_per_100km": o.run.l_per_100km(),
                        "other_soc_final": o.run.soc_final(), "other_wall_s": o.wall_s,
                    }),
                );
            }
            if let Some(rb) = &h.rule_based {
                obj.insert(
                    "rule_based".into(),
                    serde_json::json!({
                        "quasi_static_fuel_l_per_100km": rb.run.l_per_100km(),
                        "quasi_static_soc_final": rb.run.soc_final(),
                        "dynamic_fuel_l_per_100km": rb.dynamic_l_per_100km(),
                        "dynamic_soc_final": rb.dynamic_soc_final,
                        "electric_stages": rb.electric_stages,
                        "soc_window": [rb.soc_window.0, rb.soc_window.1],
                        "classes": rb.classes,
                    }),
                );
            }
            obj.insert("charge_correction".into(), to_json(&h.charge)?);
            obj.insert("dp_dj_dsoc0_kg".into(), serde_json::json!(h.optimum.dj_dsoc0_kg));
            if let Some(b) = &h.brute_force {
                obj.insert("dp_vs_brute_force".into(), to_json(b)?);
            }
            obj.insert("assumption_variants".into(), to_json(&h.variants)?);
            obj.insert("engine_use".into(), to_json(h.engine_use)?);
            if let Some(m) = &h.multi_state {
                obj.insert("multi_state".into(), to_json(m)?);
            }
            if let Some(r) = &e.modal_replay {
                let o = &study.optimize;
                obj.insert(
                    "multi_state_replay".into(),
                    serde_json::json!({
                        "report": to_json(&r.report)?,
                        "acceptance": to_json(r.report.acceptance(o.soc_min, o.soc_max))?,
                    }),
                );
            }
            if !h.switching_sweep.is_empty() {
                obj.insert("switching_sweep".into(), to_json(&h.switching_sweep)?);
            }
            extra.insert(e.prepared.name.clone(), serde_json::Value::Object(obj));
            for n in &h.notes {
                notes.push(format!("{}: {n}", e.prepared.name));
            }
        }
        if e.clamped_stages > 0 {
            notes.push(format!(
                "{}: {} stages needed slightly more than F_ICE,max of the map (within 2 %) and were clamped to it.",
                e.prepared.name, e.clamped_stages
            ));
        }
        if e.drain_unknown_stages > 0 {
            notes.push(format!(
                "{}: {} stages of the optimum have the machine at zero force where neither f_EM nor a drain map (maps.f_aux) has a value: d soc/dt is taken as 0 there (no accessory drain known).",
                e.prepared.name, e.drain_unknown_stages
            ));
        }
        let launching: Vec<String> = e
            .launch_speeds
            .iter()
            .filter_map(|(g, v)| v.filter(|v| *v > 0.0).map(|v| format!("gear {g} below {v} m/s")))
            .collect();
        if !launching.is_empty() {
            notes.push(format!(
                "{}: launch rule in use (f_ICE has no speed line below): {} run as on the lowest line, the clutch slipping at idle.",
                e.prepared.name,
                launching.join(", ")
            ));
        }
    }
    let mut fits = Vec::new();
    for e in evs {
        for v in &e.prepared.validations {
            fits.push(
                serde_json::json!({"configuration": e.prepared.name, "map": v.map.name(),
                "output": v.output, "soc_hold": v.soc_hold,
                "fit_percent": v.fit_percent.is_finite().then_some(v.fit_percent),
                "coverage": v.coverage}),
            );
        }
    }
    extra.insert("validation".into(), serde_json::Value::Array(fits));
    if let Some(c) = convergence {
        extra.insert("convergence".into(), c.to_json());
    }
    if let Some(e) = first_hybrid {
        if let Some(r) = &e.replay {
            let (pred, why) = match &e.predicted_at_replay_soc {
                Some(Ok(l)) => (Some(*l), None),
                Some(Err(w)) => (None, Some(w.clone())),
                None => (None, None),
            };
            extra.insert(
                "replay".into(),
                serde_json::json!({ "configuration": e.prepared.name,
                    "soc_final": r.soc.as_ref().and_then(|s| s.last().copied()),
                    "predicted_fuel_l_per_100km_at_replay_soc": pred,
                    "predicted_fuel_l_per_100km_at_replay_soc_missing_because": why,
                    "distance_km": r.distance_m() / 1000.0,
                    "max_speed_error_mps": r.v_ref_mps.iter().zip(&r.v_w_mps).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) }),
            );
        }
    }
    let hybrid_of = evs.iter().find(|e| e.hybrid.is_some() && e.prepared.name != base_name);
    // The headline: the charge-corrected improvement whenever the optimum does
    // not end at its initial soc (a window or penalty final state).
    let headline = hybrid_of
        .and_then(|e| configs.iter().find(|c| c.name == e.prepared.name))
        .map(|c| headline_of(study, c));
    let hybrid_improvement = headline.and_then(|h| h.improvement_percent);
    if let (Some(h), Some(e)) = (headline, hybrid_of) {
        match h.basis {
            HeadlineBasis::Fuel => {}
            HeadlineBasis::ChargeCorrected => notes.push(format!(
                "Headline improvement: {}'s optimum ends at soc {:.4}, not at its initial {:.4}, so the headline is its charge-corrected improvement (net battery energy zero); the raw fuel's is configurations[].improvement_percent.",
                e.prepared.name,
                e.run.soc_final(),
                study.optimize.soc_initial
            )),
            HeadlineBasis::NotCorrectable => notes.push(format!(
                "Headline improvement: none. {}'s optimum ends at soc {:.4}, not at its initial {:.4}, and its fuel could not be charge-corrected (see its figures' notes): the raw fuel's improvement (configurations[].improvement_percent) counts battery energy as free.",
                e.prepared.name,
                e.run.soc_final(),
                study.optimize.soc_initial
            )),
        }
    }
    let peak_kw = match hybrid_of {
        Some(e) => {
            let em = em_map(&e.prepared.maps)?;
            let mut gears: Vec<u32> = e.stages.iter().map(|s| s.gear).filter(|&g| g > 0).collect();
            gears.sort_unstable();
            gears.dedup();
            let v_max = e.stages.iter().map(|s| s.v_mps).fold(1.0, f64::max);
            crate::optimize::variants::machine_peak_power_w(&em, &gears, v_max, study.optimize.soc_initial) / 1000.0
        }
        None => f64::NAN,
    };
    let against = hybrid_of.and_then(|h| against_the_paper(study, base, h, peak_kw));
    if let Some(a) = &against {
        extra.insert("against_the_paper".into(), serde_json::json!(a));
    }
    let results = Results {
        study: study.study.name.clone(),
        cycle: study.study.cycle.clone(),
        baseline: base_name.clone(),
        configurations: configs,
        improvement_percent: hybrid_improvement,
        dp,
        extra,
        notes,
    };

    // Trajectories.
    let mut t = Table::default();
    let t_col: Vec<f64> = base.stages.iter().map(|s| s.t_s).collect();
    t.push("time_s", t_col);
    for e in evs {
        let n = sanitize(&e.prepared.name);
        t.push(&format!("{n}.v_w_mps"), e.stages.iter().map(|s| s.v_mps).collect());
        t.push(&format!("{n}.F_w_n"), e.stages.iter().map(|s| s.f_w_n).collect());
        t.push(&format!("{n}.gear"), e.stages.iter().map(|s| s.gear as f64).collect());
        t.push(&format!("{n}.F_ICE_n"), e.run.split.iter().map(|s| s.f_ice_n).collect());
        if e.hybrid.is_some() {
            t.push(&format!("{n}.F_EM_n"), e.run.split.iter().map(|s| s.f_em_n).collect());
            t.push(&format!("{n}.F_brk_n"), e.run.split.iter().map(|s| s.f_brk_n).collect());
            t.push(
                &format!("{n}.soc_start"),
                e.run.soc[..e.run.soc.len().saturating_sub(1)].to_vec(),
            );
        } else {
            t.push(&format!("{n}.F_brk_n"), e.run.split.iter().map(|s| s.f_brk_n).collect());
        }
        t.push(&format!("{n}.fuel_kg_s"), e.run.fuel_kg_s.clone());
        if let Some(r) = &e.replay {
            let at = |y: &[f64]| -> Vec<f64> { e.stages.iter().map(|s| sample(&r.time_s, y, s.t_s)).collect() };
            if let Some(soc) = &r.soc {
                t.push(&format!("{n}.replay_soc"), at(soc));
            }
            t.push(&format!("{n}.replay_fuel_kg_s"), at(&r.fuel_flow_kg_s));
            t.push(&format!("{n}.replay_v_w_mps"), at(&r.v_w_mps));
        }
    }

    Ok((results, t))
}

fn study_final(study: &Study) -> &'static str {
    match study.optimize.final_state {
        FinalState::Exact => "exact",
        FinalState::Penalty => "penalty",
        FinalState::Window => "window",
    }
}

/// Linear interpolation of (t, y) at x, held outside.
fn sample(t: &[f64], y: &[f64], x: f64) -> f64 {
    if t.is_empty() || y.len() != t.len() {
        return f64::NAN;
    }
    let i = t.partition_point(|&ti| ti <= x);
    if i == 0 {
        return y[0];
    }
    if i >= t.len() {
        return y[t.len() - 1];
    }
    let w = (x - t[i - 1]) / (t[i] - t[i - 1]);
    y[i - 1] + w * (y[i] - y[i - 1])
}
