//! The roles of the paper's Sections 3.1 and 4.1: what the tool needs to reach
//! inside a model, independent of the model's own signal names.

use super::Causality;
use serde::{Deserialize, Serialize};

/// A role a model signal can play for the tool (paper eq. 3 and 21).
///
/// Discrete values travel as reals: enables and flags are 0.0 / 1.0; the gear
/// request is 0.0 for "the model's own shift schedule" and k for "hold gear k".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    // -- input events u_dk (requirement 1)
    /// u_γ: 0 = model's own schedule, k = hold gear k.
    GearRequest,
    /// u_ICE: 1 = the engine may run, 0 = forced off (pure electric).
    IceEnable,
    /// u_EM (u_EM1): 1 = the machine may act, 0 = forced off (pure combustion).
    EmEnable,
    /// u_EM2: rear-axle machine enable (combined powertrain).
    Em2Enable,
    /// u_brk: 1 = friction brakes available, 0 = disabled.
    BrakeEnable,
    // -- discrete states x_dk (requirement 2)
    /// γ: engaged gear (0 = neutral).
    Gear,
    /// x_ICE: engine on (1) or off (0).
    IceOn,
    /// x_EM (x_EM1): machine on (1) or off (0).
    EmOn,
    /// x_EM2: rear machine on or off.
    Em2On,
    /// x_brk: friction brakes available.
    BrakesAvailable,
    // -- kept continuous states and derivatives (requirement 2)
    /// soc, state of charge [1].
    Soc,
    /// d soc/dt [1/s], without the disturbance ν.
    SocDot,
    /// T, engine coolant temperature [K].
    CoolantTemp,
    /// dT/dt [K/s].
    CoolantTempDot,
    /// ω_s, shaft speed between engine and clutch [rad/s].
    ShaftSpeed,
    /// dω_s/dt [rad/s²].
    ShaftSpeedDot,
    // -- state disturbances ν_ck (requirement 4)
    /// ν_soc [1/s], added to d soc/dt (eq. 10).
    SocDisturbance,
    /// ν_T [K/s], added to dT/dt.
    CoolantTempDisturbance,
    /// ν_ω [rad/s²], added to dω_s/dt.
    ShaftSpeedDisturbance,
    // -- external loads u_ck (requirement 5)
    /// F_load [N], external force at the wheels opposing motion when positive.
    WheelLoadForce,
    /// τ_load [N·m], external torque on the engine shaft.
    ShaftLoadTorque,
    // -- reference r
    /// v_r [m/s], reference speed for the model's driver.
    SpeedRef,
    /// α_r [rad], road slope, positive uphill.
    SlopeRef,
    // -- outputs y_k (requirement 3)
    /// ṁ_f [kg/s], fuel mass flow.
    FuelFlow,
    /// v_w [m/s], vehicle speed at the wheels.
    WheelSpeed,
    /// F_w [N], traction force at the wheels (all sources and brakes together).
    WheelForce,
    /// τ_s [N·m], shaft torque between engine and clutch.
    ShaftTorque,
    // -- requirement 6
    /// Extra fuel added to the tank [kg/s] (paper requirement 6).
    FuelAdd,
    // -- power-split command (to replay an optimal policy)
    /// 0 = the model's own split controller, 1 = follow the command below.
    SplitCommandEnable,
    /// EM share of the wheel force [N at the wheels]; the engine supplies the rest.
    SplitEmForce,
    /// Initial state of charge used at reset [1] (parameter).
    SocInitial,
    // -- the battery's usable window (read, to check a study's soc window against it)
    /// Lowest soc the pack may be used down to [1].
    SocMin,
    /// Highest soc the pack may be charged to [1].
    SocMax,
}

impl Role {
    /// Every role, in a stable order.
    pub const ALL: [Role; 33] = [
        Role::GearRequest,
        Role::IceEnable,
        Role::EmEnable,
        Role::Em2Enable,
        Role::BrakeEnable,
        Role::Gear,
        Role::IceOn,
        Role::EmOn,
        Role::Em2On,
        Role::BrakesAvailable,
        Role::Soc,
        Role::SocDot,
        Role::CoolantTemp,
        Role::CoolantTempDot,
        Role::ShaftSpeed,
        Role::ShaftSpeedDot,
        Role::SocDisturbance,
        Role::CoolantTempDisturbance,
        Role::ShaftSpeedDisturbance,
        Role::WheelLoadForce,
        Role::ShaftLoadTorque,
        Role::SpeedRef,
        Role::SlopeRef,
        Role::FuelFlow,
        Role::WheelSpeed,
        Role::WheelForce,
        Role::ShaftTorque,
        Role::FuelAdd,
        Role::SplitCommandEnable,
        Role::SplitEmForce,
        Role::SocInitial,
        Role::SocMin,
        Role::SocMax,
    ];

    /// Position in [`Role::ALL`].
    pub fn index(self) -> usize {
        Role::ALL.iter().position(|r| *r == self).unwrap_or(0)
    }

    /// The snake_case name used in spec files.
    pub fn key(self) -> &'static str {
        match self {
            Role::GearRequest => "gear_request",
            Role::IceEnable => "ice_enable",
            Role::EmEnable => "em_enable",
            Role::Em2Enable => "em2_enable",
            Role::BrakeEnable => "brake_enable",
            Role::Gear => "gear",
            Role::IceOn => "ice_on",
            Role::EmOn => "em_on",
            Role::Em2On => "em2_on",
            Role::BrakesAvailable => "brakes_available",
            Role::Soc => "soc",
            Role::SocDot => "soc_dot",
            Role::CoolantTemp => "coolant_temp",
            Role::CoolantTempDot => "coolant_temp_dot",
            Role::ShaftSpeed => "shaft_speed",
            Role::ShaftSpeedDot => "shaft_speed_dot",
            Role::SocDisturbance => "soc_disturbance",
            Role::CoolantTempDisturbance => "coolant_temp_disturbance",
            Role::ShaftSpeedDisturbance => "shaft_speed_disturbance",
            Role::WheelLoadForce => "wheel_load_force",
            Role::ShaftLoadTorque => "shaft_load_torque",
            Role::SpeedRef => "speed_ref",
            Role::SlopeRef => "slope_ref",
            Role::FuelFlow => "fuel_flow",
            Role::WheelSpeed => "wheel_speed",
            Role::WheelForce => "wheel_force",
            Role::ShaftTorque => "shaft_torque",
            Role::FuelAdd => "fuel_add",
            Role::SplitCommandEnable => "split_command_enable",
            Role::SplitEmForce => "split_em_force",
            Role::SocInitial => "soc_initial",
            Role::SocMin => "soc_min",
            Role::SocMax => "soc_max",
        }
    }

    /// Parse a spec-file key.
    pub fn from_key(key: &str) -> Option<Role> {
        Role::ALL.iter().copied().find(|r| r.key() == key)
    }

    /// The paper's symbol and a short description.
    pub fn describe(self) -> &'static str {
        match self {
            Role::GearRequest => "u_γ, gear request (0 = own schedule, k = hold gear k)",
            Role::IceEnable => "u_ICE, engine enable",
            Role::EmEnable => "u_EM, electric machine enable",
            Role::Em2Enable => "u_EM2, rear machine enable",
            Role::BrakeEnable => "u_brk, friction brake enable",
            Role::Gear => "γ, engaged gear",
            Role::IceOn => "x_ICE, engine on",
            Role::EmOn => "x_EM, machine on",
            Role::Em2On => "x_EM2, rear machine on",
            Role::BrakesAvailable => "x_brk, friction brakes available",
            Role::Soc => "soc, battery state of charge [1]",
            Role::SocDot => "d soc/dt [1/s]",
            Role::CoolantTemp => "T, coolant temperature [K]",
            Role::CoolantTempDot => "dT/dt [K/s]",
            Role::ShaftSpeed => "ω_s, shaft speed [rad/s]",
            Role::ShaftSpeedDot => "dω_s/dt [rad/s²]",
            Role::SocDisturbance => "ν_soc, disturbance added to d soc/dt [1/s]",
            Role::CoolantTempDisturbance => "ν_T, disturbance added to dT/dt [K/s]",
            Role::ShaftSpeedDisturbance => "ν_ω, disturbance added to dω_s/dt [rad/s²]",
            Role::WheelLoadForce => "F_load, external force at the wheels [N]",
            Role::ShaftLoadTorque => "τ_load, external shaft torque [N·m]",
            Role::SpeedRef => "v_r, reference speed [m/s]",
            Role::SlopeRef => "α_r, road slope [rad]",
            Role::FuelFlow => "ṁ_f, fuel flow [kg/s]",
            Role::WheelSpeed => "v_w, wheel speed [m/s]",
            Role::WheelForce => "F_w, traction force at the wheels [N]",
            Role::ShaftTorque => "τ_s, shaft torque [N·m]",
            Role::FuelAdd => "added fuel [kg/s]",
            Role::SplitCommandEnable => "power-split command enable",
            Role::SplitEmForce => "power-split command: EM force at the wheels [N]",
            Role::SocInitial => "initial state of charge [1]",
            Role::SocMin => "lowest usable soc of the pack [1]",
            Role::SocMax => "highest usable soc of the pack [1]",
        }
    }

    /// Whether the tool writes (true) or reads (false) a signal in this role.
    pub fn is_input(self) -> bool {
        !matches!(
            self,
            Role::Gear
                | Role::IceOn
                | Role::EmOn
                | Role::Em2On
                | Role::BrakesAvailable
                | Role::Soc
                | Role::SocDot
                | Role::CoolantTemp
                | Role::CoolantTempDot
                | Role::ShaftSpeed
                | Role::ShaftSpeedDot
                | Role::FuelFlow
                | Role::WheelSpeed
                | Role::WheelForce
                | Role::ShaftTorque
                | Role::SocMin
                | Role::SocMax
        )
    }

    /// Whether a signal of causality `c` can serve this role.
    pub fn accepts(self, c: Causality) -> bool {
        if self.is_input() {
            c.settable()
        } else {
            true
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_and_are_unique() {
        let mut seen = std::collections::HashSet::new();
        for (i, r) in Role::ALL.iter().enumerate() {
            assert_eq!(Role::from_key(r.key()), Some(*r));
            assert_eq!(r.index(), i);
            assert!(seen.insert(r.key()));
            // serde name equals the spec key
            let json = serde_json::to_string(r).unwrap();
            assert_eq!(json, format!("\"{}\"", r.key()));
        }
        assert_eq!(Role::from_key("no_such_role"), None);
    }
}
