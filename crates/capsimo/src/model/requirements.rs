//! The requirement check of the paper's Section 3.1 (requirements 1–6), per
//! powertrain kind: which roles a model binds, which it lacks, before any long run.

use super::{InterfaceSpec, Role, SignalInfo};
use serde::{Deserialize, Serialize};

/// Powertrain kinds the tool knows how to simplify and optimize.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Powertrain {
    /// Engine only: only f_ICE is generated.
    Conventional,
    /// Parallel HEV (paper Section 3).
    Parallel,
    /// Parallel-series (combined) HEV (paper Section 4).
    Combined,
}

/// One of the paper's requirements, with the roles it needs.
#[derive(Debug, Clone, Serialize)]
pub struct Requirement {
    /// 1..=6 as numbered in Section 3.1.
    pub number: u8,
    pub title: &'static str,
    /// Every role listed here must be bound...
    pub all_of: Vec<Role>,
    /// ...and at least one of these, when non-empty.
    pub any_of: Vec<Role>,
    /// Requirement 6 is optional for the methods implemented.
    pub optional: bool,
}

/// How a requirement fares for one model.
#[derive(Debug, Clone, Serialize)]
pub struct RequirementStatus {
    pub number: u8,
    pub title: &'static str,
    pub met: bool,
    pub optional: bool,
    pub missing: Vec<Role>,
}

/// The full report of `capsimo check-model`.
#[derive(Debug, Clone, Serialize)]
pub struct RequirementReport {
    pub powertrain: Powertrain,
    pub requirements: Vec<RequirementStatus>,
    /// Bindings whose signal is unknown or has the wrong causality.
    pub binding_errors: Vec<String>,
    /// True when every non-optional requirement is met and no binding is wrong.
    pub ok: bool,
}

/// The requirements for a powertrain kind.
pub fn requirements(pt: Powertrain) -> Vec<Requirement> {
    use Role::*;
    type Roles = Vec<Role>;
    let (events, states, outputs, disturbances, loads): (Roles, Roles, Roles, Roles, Roles) = match pt {
        Powertrain::Conventional => (
            vec![GearRequest, BrakeEnable],
            vec![Gear, BrakesAvailable],
            vec![FuelFlow, WheelSpeed, WheelForce],
            vec![],
            vec![],
        ),
        Powertrain::Parallel => (
            vec![GearRequest, IceEnable, EmEnable, BrakeEnable],
            vec![Gear, IceOn, EmOn, BrakesAvailable, Soc, SocDot],
            vec![FuelFlow, WheelSpeed, WheelForce],
            vec![SocDisturbance],
            vec![],
        ),
        Powertrain::Combined => (
            vec![GearRequest, IceEnable, EmEnable, Em2Enable, BrakeEnable],
            vec![
                Gear,
                IceOn,
                EmOn,
                Em2On,
                BrakesAvailable,
                Soc,
                SocDot,
                CoolantTemp,
                CoolantTempDot,
                ShaftSpeed,
                ShaftSpeedDot,
            ],
            vec![FuelFlow, WheelSpeed, WheelForce, ShaftTorque],
            vec![SocDisturbance],
            vec![ShaftLoadTorque],
        ),
    };
    let mut outputs = outputs;
    outputs.insert(0, SpeedRef); // the reference is the driver's input; needed for every map
    vec![
        Requirement {
            number: 1,
            title: "access to the input events u_dk",
            all_of: events,
            any_of: vec![],
            optional: false,
        },
        Requirement {
            number: 2,
            title: "access to the discrete states x_dk and the derivatives of the kept continuous states",
            all_of: states,
            any_of: vec![],
            optional: false,
        },
        Requirement {
            number: 3,
            title: "access to the outputs y_k (and the reference v_r)",
            all_of: outputs,
            any_of: vec![],
            optional: false,
        },
        Requirement {
            number: 4,
            title: "a disturbance ν_ck can be added to the kept continuous states",
            all_of: disturbances,
            any_of: vec![],
            optional: false,
        },
        Requirement {
            number: 5,
            title: "an external load at the wheels (F_load, or the road slope)",
            all_of: loads,
            any_of: vec![WheelLoadForce, SlopeRef],
            optional: false,
        },
        Requirement {
            number: 6,
            title: "fuel can be added",
            all_of: vec![FuelAdd],
            any_of: vec![],
            optional: true,
        },
    ]
}

/// Check a spec against a model's signals for a powertrain kind.
pub fn check_requirements(
    pt: Powertrain,
    model_name: &str,
    signals: &[SignalInfo],
    spec: &InterfaceSpec,
) -> RequirementReport {
    let binding_errors: Vec<String> = spec
        .validate(model_name, signals)
        .iter()
        .map(|e| e.to_string())
        .collect();
    let bad: Vec<Role> = spec
        .roles
        .iter()
        .filter(|(r, b)| {
            signals
                .iter()
                .find(|s| s.name == b.signal)
                .is_none_or(|s| !r.accepts(s.causality))
        })
        .map(|(r, _)| *r)
        .collect();
    let bound = |r: &Role| spec.roles.contains_key(r) && !bad.contains(r);
    let requirements: Vec<RequirementStatus> = requirements(pt)
        .into_iter()
        .map(|req| {
            let mut missing: Vec<Role> = req.all_of.iter().copied().filter(|r| !bound(r)).collect();
            if !req.any_of.is_empty() && !req.any_of.iter().any(bound) {
                missing.extend(req.any_of.iter().copied());
            }
            RequirementStatus {
                number: req.number,
                title: req.title,
                met: missing.is_empty(),
                optional: req.optional,
                missing,
            }
        })
        .collect();
    let ok = binding_errors.is_empty() && requirements.iter().all(|r| r.met || r.optional);
    RequirementReport {
        powertrain: pt,
        requirements,
        binding_errors,
        ok,
    }
}

/// Checks a study's soc window (and explicit f_EM soc levels) against the
/// pack's usable window when the model tells it through the roles `soc_min`
/// and `soc_max`: outside it the model's own protection acts (the controller
/// stops charging or discharging, the pack's limits bind), so maps and an
/// optimum there describe no pack the model has. The error names the study
/// field (`optimize.soc_min`, `optimize.soc_max` or `simplify.soc_levels`) of
/// the study file `origin`.
pub fn check_soc_window(
    model: &super::BoundModel,
    window: (f64, f64),
    levels: &[f64],
    origin: &str,
) -> crate::Result<()> {
    if !(model.has(Role::SocMin) && model.has(Role::SocMax)) {
        return Ok(());
    }
    let (lo, hi) = (model.get(Role::SocMin)?, model.get(Role::SocMax)?);
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Ok(());
    }
    let bad = |field: &str, what: String| {
        crate::Error::config(
            origin,
            field,
            format!(
                "{what} lies outside the usable window [{lo}, {hi}] of the pack of model '{}' (roles soc_min, soc_max); \
                 choose a soc window inside it",
                model.name()
            ),
        )
    };
    // A relative tolerance of 1e-9: a window given as the pack's own bounds passes.
    let tol = 1e-9;
    if window.0 < lo - tol {
        return Err(bad("optimize.soc_min", format!("soc_min = {}", window.0)));
    }
    if window.1 > hi + tol {
        return Err(bad("optimize.soc_max", format!("soc_max = {}", window.1)));
    }
    if let Some(x) = levels.iter().find(|&&x| x < lo - tol || x > hi + tol) {
        return Err(bad("simplify.soc_levels", format!("the soc level {x}")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Binding, Causality};

    fn sigs(names: &[(&str, Causality)]) -> Vec<SignalInfo> {
        names.iter().map(|(n, c)| SignalInfo::new(n, *c, "", "")).collect()
    }

    #[test]
    fn full_parallel_spec_passes_and_missing_roles_are_listed() {
        let roles: Vec<Role> = requirements(Powertrain::Parallel)
            .iter()
            .flat_map(|r| r.all_of.iter().chain(r.any_of.iter()).copied().collect::<Vec<_>>())
            .collect();
        let signals: Vec<SignalInfo> = roles
            .iter()
            .map(|r| {
                SignalInfo::new(
                    r.key(),
                    if r.is_input() {
                        Causality::Input
                    } else {
                        Causality::Output
                    },
                    "",
                    "",
                )
            })
            .collect();
        let spec = InterfaceSpec::identity(&roles);
        let rep = check_requirements(Powertrain::Parallel, "m", &signals, &spec);
        assert!(rep.ok, "{rep:?}");

        let mut partial = spec.clone();
        partial.roles.remove(&Role::SocDisturbance);
        partial.roles.remove(&Role::WheelLoadForce);
        partial.roles.remove(&Role::SlopeRef);
        let rep = check_requirements(Powertrain::Parallel, "m", &signals, &partial);
        assert!(!rep.ok);
        let r4 = &rep.requirements[3];
        assert!(!r4.met && r4.missing == vec![Role::SocDisturbance]);
        assert!(!rep.requirements[4].met);
    }

    #[test]
    fn wrong_causality_counts_as_missing() {
        let signals = sigs(&[("vr", Causality::Output)]);
        let spec = InterfaceSpec::default().with(Role::SpeedRef, Binding::new("vr"));
        let rep = check_requirements(Powertrain::Conventional, "m", &signals, &spec);
        assert_eq!(rep.binding_errors.len(), 1);
        assert!(rep.requirements[2].missing.contains(&Role::SpeedRef));
    }
}
