//! The ideal launch device: FASTSim's assumption written as a component. FASTSim 3.1's
//! conventional vehicle (`ConventionalVehicle`: fuel converter, constant-efficiency
//! transmission, fuel storage) has no clutch or torque converter: at every step the engine
//! gives the tractive power divided by the driveline efficiency, at any vehicle speed, launch
//! included. Physically that is a lossless, continuously variable coupling between a running
//! engine and a gearbox input that may stand still (an ideal CVT at an unbounded ratio, or a
//! torque converter of efficiency 1): power in equals power out, T_pump·ω_engine =
//! T_turbine·ω_input, so pulling away from rest costs no more than F·v.
//!
//! Here, below idle speed at the gearbox input the device passes the torque the driver asks
//! for (none on the overrun: the brakes take it, as in FASTSim) while the idle governor holds
//! the engine at idle and takes from it exactly the power passed on; once the gearbox input
//! reaches idle speed the device locks (it is then a solid shaft) and it unlocks below 0.9 ×
//! idle. Its `loss_clutch` is zero up to rounding. Shifts are power shifts, as with the
//! torque converter. Not a device any car has: use it to compare with tools that assume it.

use serde::{Deserialize, Serialize};

/// The ideal launch device has no parameters: the TOML table `[ideal_launch]` selects it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct IdealLaunchParams {}

/// Torques [N·m] through the ideal device while it is not locked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdealTorques {
    /// Torque it takes from the engine.
    pub pump_nm: f64,
    /// Torque it would take from the engine for the whole demand (the engine's command).
    pub pump_wanted_nm: f64,
    /// Torque it gives the gearbox input.
    pub turbine_nm: f64,
}

/// The torques through the unlocked ideal device: the demanded input torque `t_req` (none
/// below zero), with the power through it conserved, and at most the torque `t_avail` the
/// engine has for it now (the caller gives its brake torque less accessories, less what the
/// idle governor needs to hold the speed, so a launch cannot stall the engine). `we` and
/// `w_in` are the engine and gearbox input speeds [rad/s].
#[inline(always)]
pub fn torques(t_req: f64, t_avail: f64, we: f64, w_in: f64) -> IdealTorques {
    let w_in = w_in.max(0.0);
    let mut turbine = t_req.max(0.0);
    if w_in == 0.0 {
        // at rest the device multiplies torque without taking power
        return IdealTorques {
            pump_nm: 0.0,
            pump_wanted_nm: 0.0,
            turbine_nm: turbine,
        };
    }
    if we <= 0.0 {
        return IdealTorques {
            pump_nm: 0.0,
            pump_wanted_nm: 0.0,
            turbine_nm: 0.0,
        };
    }
    let pump_wanted = turbine * w_in / we;
    let mut pump = pump_wanted;
    let avail = t_avail.max(0.0);
    if pump > avail {
        pump = avail;
        turbine = pump * we / w_in;
    }
    IdealTorques {
        pump_nm: pump,
        pump_wanted_nm: pump_wanted,
        turbine_nm: turbine,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn power_is_conserved_and_limited_by_the_engine() {
        // at rest the device multiplies torque without taking power
        let t = torques(300.0, 150.0, 73.3, 0.0);
        assert_eq!(t.turbine_nm, 300.0);
        assert_eq!(t.pump_nm, 0.0);
        // moving: pump power = turbine power
        let t = torques(100.0, 150.0, 73.3, 40.0);
        assert!((t.pump_nm * 73.3 - t.turbine_nm * 40.0).abs() < 1e-9);
        assert!(t.pump_nm < t.turbine_nm);
        // the engine's spare power bounds what passes
        let t = torques(500.0, 100.0, 73.3, 60.0);
        assert!((t.turbine_nm * 60.0 - 100.0 * 73.3).abs() < 1e-9);
        assert!((t.pump_nm - 100.0).abs() < 1e-9);
        assert!((t.pump_wanted_nm - 500.0 * 60.0 / 73.3).abs() < 1e-9);
        // nothing on the overrun
        let t = torques(-50.0, 100.0, 73.3, 60.0);
        assert_eq!((t.pump_nm, t.turbine_nm), (0.0, 0.0));
    }
}
