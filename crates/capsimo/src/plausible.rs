//! Physical plausibility bounds on the quantities capsimo reads from files and
//! study settings, each derived from physics or a stated record, so that a value
//! in the wrong unit or a corrupt file is refused with the place named instead
//! of producing a silently wrong number. The bounds are deliberately wide: they
//! refuse what no road vehicle can do, not what an unusual one might.

/// Highest speed accepted anywhere [m/s]: the speed of sound in air at 20 °C
/// (343 m/s). The fastest any wheeled vehicle has gone (ThrustSSC, 1997,
/// 341 m/s) stays just below it; a speed above it is a unit error (e.g. km/h
/// or mm/s read as m/s) or a corrupt file.
pub const MAX_SPEED_MPS: f64 = 343.0;

/// Largest wheel force accepted [N]: tyre–road friction bounds the force at the
/// wheels by μ·m·g, and μ ≤ 1 on a dry road for any tyre that is not a racing
/// slick; the heaviest road vehicles (road trains) weigh about 300 t:
/// 1 × 300,000 kg × 9.81 m/s² ≈ 3 MN.
pub const MAX_WHEEL_FORCE_N: f64 = 3.0e6;

/// Lowest lower heating value of a road fuel [J/kg]: methanol, 19.9 MJ/kg
/// (ethanol 26.8, gasoline 42.6–43.4, diesel 42.8, hydrogen 120).
pub const MIN_FUEL_LHV_J_KG: f64 = 19.9e6;

/// Highest lower heating value of any fuel [J/kg]: hydrogen, 120 MJ/kg.
pub const MAX_FUEL_LHV_J_KG: f64 = 120.0e6;

/// Highest fuel power accepted [W]: 2 MW of engine output (more than any road
/// vehicle's engine, the strongest hypercars and haul-truck engines included)
/// at 10 % efficiency (below any engine's efficiency at full load).
pub const MAX_FUEL_POWER_W: f64 = 2.0e6 / 0.10;

/// Highest fuel mass flow accepted [kg/s]: [`MAX_FUEL_POWER_W`] burnt as the
/// fuel with the lowest heating value, [`MIN_FUEL_LHV_J_KG`] (≈ 1.0 kg/s). A
/// value above it is g/s, kg/h or a corrupt file read as kg/s.
pub const MAX_FUEL_FLOW_KG_S: f64 = MAX_FUEL_POWER_W / MIN_FUEL_LHV_J_KG;

/// Highest rate of change of soc accepted [1/s]: 100 C (a full pack in 36 s),
/// twice the peak rate of the most powerful traction cells (lithium-titanate
/// and high-power NMC, about 50 C); a value above it is %/s read as 1/s or a
/// corrupt file.
pub const MAX_SOC_RATE_PER_S: f64 = 100.0 / 3600.0;

/// Largest traction battery accepted [kWh]: ten times the packs of the largest
/// battery-electric road vehicles (heavy trucks and mining dumpers carry about
/// 0.6–1 MWh); a value above it is Wh read as kWh or a corrupt file.
pub const MAX_PACK_ENERGY_KWH: f64 = 10_000.0;

/// A quantity of a map (axis or output) that capsimo knows by name: its unit
/// and the interval its values must lie in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantity {
    pub name: &'static str,
    /// The unit the file must give (as written in the CSV header `name_unit` and the other formats).
    pub unit: &'static str,
    pub min: f64,
    pub max: f64,
    /// Where the bounds come from, for the message.
    pub why: &'static str,
}

const QUANTITIES: [Quantity; 6] = [
    Quantity {
        name: "gear",
        unit: "-",
        min: 0.0,
        max: 64.0,
        why: "a gear number",
    },
    Quantity {
        name: "v_w",
        unit: "m/s",
        min: 0.0,
        max: MAX_SPEED_MPS,
        why: "a wheel speed ≥ 0 below the speed of sound, 343 m/s",
    },
    Quantity {
        name: "f_w",
        unit: "N",
        min: -MAX_WHEEL_FORCE_N,
        max: MAX_WHEEL_FORCE_N,
        why: "a wheel force within ±3 MN (μ = 1 × a 300 t road train × g)",
    },
    Quantity {
        name: "soc",
        unit: "-",
        min: 0.0,
        max: 1.0,
        why: "a state of charge as a fraction 0..1",
    },
    Quantity {
        name: "mdot_f",
        unit: "kg/s",
        min: 0.0,
        max: MAX_FUEL_FLOW_KG_S,
        why: "a fuel flow ≥ 0 and ≤ 1.0 kg/s (20 MW of fuel power at the 19.9 MJ/kg of methanol)",
    },
    Quantity {
        name: "dsoc_dt",
        unit: "1/s",
        min: -MAX_SOC_RATE_PER_S,
        max: MAX_SOC_RATE_PER_S,
        why: "a soc rate within ±100 C (±0.0278 1/s)",
    },
];

/// The known quantity of this name, if any.
pub fn quantity(name: &str) -> Option<&'static Quantity> {
    QUANTITIES.iter().find(|q| q.name == name)
}

/// Checks the unit of a named map column; `Err` says what is wrong.
pub fn check_unit(name: &str, unit: &str) -> Result<(), String> {
    match quantity(name) {
        Some(q) if q.unit != unit => Err(format!(
            "'{name}' is given in '{}', but capsimo maps take {name} in {} (SI); convert the column and name it {name}_{}",
            crate::error::quote(unit),
            q.unit,
            q.unit
        )),
        _ => Ok(()),
    }
}

/// Checks one value of a named map column (NaN passes: outside the region).
pub fn check_value(name: &str, v: f64) -> Result<(), String> {
    match quantity(name) {
        Some(q) if !v.is_nan() && !(q.min..=q.max).contains(&v) => Err(format!(
            "{name} = {v:e} {} is not plausible: expected {} ({} ..= {})",
            q.unit, q.why, q.min, q.max
        )),
        _ => Ok(()),
    }
}

/// The energy check of a point where the wheels deliver power: a fuel flow
/// whose heating value (at the highest of any fuel, hydrogen's 120 MJ/kg) is
/// below the wheel power F_w·v_w would be an engine of efficiency above 1, and
/// a machine that drives the wheels cannot charge its battery.
pub fn check_point(v_w_mps: f64, f_w_n: f64, output: &str, y: f64) -> Result<(), String> {
    let p_w = v_w_mps * f_w_n;
    if p_w.is_nan() || p_w <= 0.0 || y.is_nan() {
        return Ok(());
    }
    match output {
        "mdot_f" if y * MAX_FUEL_LHV_J_KG < p_w => Err(format!(
            "mdot_f = {y:e} kg/s at v_w = {v_w_mps} m/s, f_w = {f_w_n} N: {:.0} W of wheel power from at most {:.0} W of fuel power \
             (at hydrogen's 120 MJ/kg) is an efficiency above 1; is the flow in kg/s?",
            p_w,
            y * MAX_FUEL_LHV_J_KG
        )),
        "dsoc_dt" if y > 0.0 => Err(format!(
            "dsoc_dt = {y:e} 1/s at v_w = {v_w_mps} m/s, f_w = {f_w_n} N: the machine drives the wheels ({p_w:.0} W) \
             and charges its battery at the same time; is the sign convention d soc/dt (negative when discharging)?"
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_follow_from_their_derivations() {
        assert!((MAX_FUEL_FLOW_KG_S - 1.005).abs() < 0.01, "{MAX_FUEL_FLOW_KG_S}");
        assert!((MAX_SOC_RATE_PER_S - 0.02778).abs() < 1e-4);
        // The built-in car at full power: 90 kW at 25 % from gasoline is 8.4 g/s, far inside.
        check_value("mdot_f", 90e3 / 0.25 / 42.6e6).unwrap();
        assert!(check_value("mdot_f", 1e30).is_err());
        assert!(check_value("mdot_f", -1e-3).is_err());
        assert!(check_value("v_w", 1e9 / 3.6).is_err());
        assert!(check_value("mdot_f", f64::NAN).is_ok());
        assert!(check_unit("v_w", "km/h").unwrap_err().contains("m/s"));
        check_unit("v_w", "m/s").unwrap();
        check_unit("nox", "g/s").unwrap();
        // 20 kW at the wheels from 0.1 g/s (4.3 kW of gasoline) is an efficiency of 4.7.
        assert!(check_point(20.0, 1000.0, "mdot_f", 1e-4).is_err());
        check_point(20.0, 1000.0, "mdot_f", 2e-3).unwrap();
        check_point(20.0, -1000.0, "mdot_f", 0.0).unwrap();
        assert!(check_point(20.0, 1000.0, "dsoc_dt", 1e-5).is_err());
        check_point(20.0, -1000.0, "dsoc_dt", 1e-5).unwrap();
    }
}
