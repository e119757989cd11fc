//! Vehicle parameters: the composition of the components' `Params` (serde/TOML), the
//! defaults of the two built-in vehicles, and validation that names the offending field.
//!
//! A vehicle file overrides any subset of the built-in defaults: its tables are merged over
//! the defaults of the chosen built-in model before deserializing, so unknown fields are
//! still rejected. The launch device is one of `[clutch]`, `[torque_converter]` and
//! `[ideal_launch]` (FASTSim's lossless launch): a file that gives one replaces the
//! built-in's.

use crate::check::Check;
pub use crate::components::accessories::AccessoriesParams;
pub use crate::components::battery::BatteryParams;
pub use crate::components::body::BodyParams;
pub use crate::components::clutch::ClutchParams;
pub use crate::components::driver::DriverParams;
pub use crate::components::engine::{ClosedThrottle, EngineModel, EngineParams, EngineThermal};
pub use crate::components::gearbox::{FinalDriveParams, GearboxEfficiency, GearboxParams};
pub use crate::components::hev::HevControlParams;
pub use crate::components::ideal_launch::IdealLaunchParams;
pub use crate::components::machine::MachineParams;
pub use crate::components::torque_converter::TorqueConverterParams;
use crate::Error;
use serde::{Deserialize, Serialize};

/// ODE solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolverKind {
    /// Fixed-step classical Runge–Kutta, step `step_s`.
    Rk4,
    /// Adaptive Dormand–Prince 5(4) with `rtol`/`atol`, steps ≤ `max_step_s`.
    Dopri,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverParams {
    pub method: SolverKind,
    /// RK4 step [s], ≤ 0.01.
    pub step_s: f64,
    pub rtol: f64,
    pub atol: f64,
    /// Largest adaptive step [s]; controller decisions are taken between steps.
    pub max_step_s: f64,
}

impl SolverParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        let c = Check::new(origin, "solver");
        c.closed("step_s", self.step_s, 1e-5, 0.01)?;
        c.open("rtol", self.rtol, 0.0, 0.1)?;
        c.open("atol", self.atol, 0.0, 0.1)?;
        c.open("max_step_s", self.max_step_s, 1e-4, 1.0)
    }
}

/// All parameters of a built-in vehicle, one table per component. Exactly one of `clutch`
/// (manual gearbox), `torque_converter` (automatic) and `ideal_launch` (FASTSim's lossless
/// launch, conventional car only) is present; `machine`, `battery` and
/// `hev` are present exactly for the parallel HEV.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    pub body: BodyParams,
    pub engine: EngineParams,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clutch: Option<ClutchParams>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torque_converter: Option<TorqueConverterParams>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ideal_launch: Option<IdealLaunchParams>,
    pub gearbox: GearboxParams,
    pub final_drive: FinalDriveParams,
    pub accessories: AccessoriesParams,
    pub driver: DriverParams,
    pub solver: SolverParams,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub machine: Option<MachineParams>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery: Option<BatteryParams>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hev: Option<HevControlParams>,
}

/// The built-ins' launch clutch.
pub fn default_clutch() -> ClutchParams {
    ClutchParams {
        max_torque_nm: 350.0,
        slip_gain_nm_s: 0.2,
        launch_rpm_above_idle: 1200.0,
        engage_s: 1.0,
    }
}

impl VehicleParams {
    /// The conventional car: ADVISOR mid-size body, Saturn 1.9 L SI engine and 5-speed manual.
    pub fn conventional() -> Self {
        VehicleParams {
            body: BodyParams {
                // ADV_MIDSIZE (VEH_midSizeCar): mass, Cd, A. It has no wheel file: radius, Crr
                // and wheel inertia are those of ADV_SMCAR (WH_SMCAR).
                mass_kg: 1480.0,
                cd: 0.33,
                frontal_area_m2: 2.0,
                crr: 0.009,
                wheel_radius_m: 0.282,
                wheel_inertia_kg_m2: 3.26391,
                air_density_kg_m3: 1.2,
            },
            engine: EngineParams {
                model: EngineModel::Map,
                fuel_map_csv: None,
                torque_limits_csv: None,
                torque_scale: 1.0,
                displacement_l: 1.9,
                map_displacement_l: 1.9,
                peak_power_kw: None,
                efficiency_csv: None,
                efficiency_column: "eff_SI_default_frac".into(),
                inertia_kg_m2: 0.1,
                idle_speed_rpm: 800.0,
                fuel_cut_off: true,
                fuel_cut_min_rpm: 1100.0,
                torque_lag_s: 0.15,
                closed_throttle: ClosedThrottle::HeywoodFmep,
                pumping_mep_bar: 0.8,
                fuel_density_kg_l: 0.749,
                fuel_lhv_j_kg: 42.6e6,
                thermal: EngineThermal::Hot,
            },
            clutch: Some(default_clutch()),
            torque_converter: None,
            ideal_launch: None,
            gearbox: GearboxParams {
                ratios: vec![3.25, 1.81, 1.21, 0.86, 0.64],
                efficiency: GearboxEfficiency::Map,
                efficiency_csv: None,
                mesh_efficiency: 0.974,
                input_drag_nm: 1.13,
                output_drag_nm: 3.1,
                drag_speed_rad_s: 36.0,
                constant_efficiency: 0.875,
                input_inertia_kg_m2: 0.02,
                upshift_rpm: [2200.0, 4500.0],
                downshift_rpm: [1100.0, 2400.0],
                min_shift_interval_s: 1.5,
            },
            final_drive: FinalDriveParams { ratio: 4.06 },
            accessories: AccessoriesParams { power_w: 700.0 },
            driver: DriverParams {
                kp_per_s: 1.0,
                ki_per_s2: 0.3,
                max_ff_accel_mps2: 3.0,
            },
            solver: SolverParams {
                method: SolverKind::Rk4,
                step_s: 0.01,
                rtol: 1e-4,
                atol: 1e-6,
                max_step_s: 0.05,
            },
            machine: None,
            battery: None,
            hev: None,
        }
    }

    /// The parallel HEV: the conventional car plus the Honda PM49 machine scaled to 0.6 in
    /// torque (≈ 29 kW) on the gearbox input, and an 80s1p pack of Saft 6 Ah Li-ion cells
    /// (≈ 290 V, 2.0 kWh); +80 kg for machine, pack and electronics.
    pub fn parallel() -> Self {
        let mut p = Self::conventional();
        p.body.mass_kg += 80.0;
        p.machine = Some(MachineParams {
            efficiency_csv: None,
            torque_limits_csv: None,
            torque_scale: 0.6,
            inertia_kg_m2: 0.03,
        });
        p.battery = Some(BatteryParams {
            cell_csv: None,
            temperature_c: 25.0,
            cells_series: 80,
            cells_parallel: 1,
            cell_current_max_a: 100.0,
            cell_voltage_min_v: 2.0,
            cell_voltage_max_v: 3.9,
            soc_min: 0.3,
            soc_max: 0.8,
            soc_initial: 0.55,
        });
        p.hev = Some(HevControlParams {
            ev_max_speed_kmh: 50.0,
            ev_max_power_kw: 8.0,
            soc_target: 0.55,
            charge_gain_kw: 60.0,
            min_engine_state_s: 2.0,
            starter_torque_nm: 80.0,
            starter_efficiency: 0.6,
        });
        p
    }

    /// Defaults of a built-in model by name (`conventional`, `parallel`).
    pub fn defaults_for(name: &str) -> Option<Self> {
        match name {
            "conventional" => Some(Self::conventional()),
            "parallel" => Some(Self::parallel()),
            _ => None,
        }
    }

    /// Parse a vehicle file over `base`: every table in the file overrides the
    /// corresponding defaults; unknown fields are errors naming the file.
    pub fn from_toml_over(text: &str, origin: &str, base: &VehicleParams) -> Result<Self, Error> {
        let err = |message: String| Error::Param {
            file: origin.to_string(),
            field: String::new(),
            message,
        };
        let user: toml::Table = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        let mut merged = toml::Table::try_from(base).map_err(|e| err(e.to_string()))?;
        // one launch device: the file's replaces the built-in's other
        const LAUNCH: [&str; 3] = ["clutch", "torque_converter", "ideal_launch"];
        if LAUNCH.iter().any(|k| user.contains_key(*k)) {
            for k in LAUNCH.iter().filter(|k| !user.contains_key(**k)) {
                merged.remove(*k);
            }
        }
        merge(&mut merged, user);
        let p: VehicleParams = toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| err(e.message().to_string()))?;
        p.validate(origin)?;
        Ok(p)
    }

    /// Check every component; the error names the field.
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        let top = Check::new(origin, "");
        self.body.validate(origin)?;
        self.engine.validate(origin)?;
        self.gearbox.validate(origin, self.engine.idle_speed_rpm)?;
        self.final_drive.validate(origin)?;
        self.accessories.validate(origin)?;
        self.driver.validate(origin)?;
        self.solver.validate(origin)?;
        match (&self.clutch, &self.torque_converter, &self.ideal_launch) {
            (Some(c), None, None) => c.validate(origin)?,
            (None, Some(tc), None) => tc.validate(origin, self.gearbox.ratios.len())?,
            (None, None, Some(_)) => {}
            (None, None, None) => {
                return Err(top.bad(
                    "clutch",
                    "needs a launch device: [clutch], [torque_converter] or [ideal_launch]",
                ))
            }
            (_, _, il) => {
                return Err(top.bad(
                    if il.is_some() { "ideal_launch" } else { "torque_converter" },
                    "give one launch device: [clutch] (manual), [torque_converter] (automatic) or [ideal_launch] (FASTSim's lossless launch)",
                ))
            }
        }
        self.check_rk4_stability(origin)?;
        let hev = [self.machine.is_some(), self.battery.is_some(), self.hev.is_some()];
        if hev.iter().any(|x| *x) && !hev.iter().all(|x| *x) {
            return Err(top.bad("machine", "machine, battery and hev must be given together"));
        }
        if self.machine.is_some() && self.torque_converter.is_some() {
            return Err(top.bad(
                "torque_converter",
                "the parallel HEV has a clutch between engine and machine; a torque converter with a machine is not modelled",
            ));
        }
        if self.machine.is_some() && self.ideal_launch.is_some() {
            return Err(top.bad(
                "ideal_launch",
                "the parallel HEV has a clutch between engine and machine; the ideal launch is for the conventional car",
            ));
        }
        if let Some(m) = &self.machine {
            m.validate(origin)?;
        }
        if let Some(b) = &self.battery {
            b.validate(origin)?;
        }
        if let (Some(h), Some(b)) = (&self.hev, &self.battery) {
            h.validate(origin, b.soc_min, b.soc_max)?;
        }
        Ok(())
    }
}

impl VehicleParams {
    /// A slipping clutch acts on the engine with the stiffness c = T_max/SLIP_FULL + slip gain
    /// [N·m/(rad/s)], so the engine speed has the eigenvalue −c/J_e; fixed-step RK4 is stable
    /// only for h·c/J_e < 2.78 (its real-axis stability limit). A lighter engine diverged
    /// silently (a 0.001 kg·m² engine "dissipated" 189 MJ in its clutch on UDDS).
    fn check_rk4_stability(&self, origin: &str) -> Result<(), Error> {
        let (Some(c), SolverKind::Rk4) = (&self.clutch, self.solver.method) else {
            return Ok(());
        };
        let stiffness = c.max_torque_nm / crate::components::clutch::SLIP_FULL + c.slip_gain_nm_s;
        let j_min = stiffness * self.solver.step_s / 2.78;
        if self.engine.inertia_kg_m2 < j_min {
            return Err(Check::new(origin, "engine").bad(
                "inertia_kg_m2",
                format!(
                    "{} kg·m² is below {j_min:.4} kg·m², the least the clutch's slip stiffness ({stiffness:.1} N·m per rad/s) allows RK4 at solver.step_s = {} s: give a smaller step or method = \"dopri\"",
                    self.engine.inertia_kg_m2, self.solver.step_s
                ),
            ));
        }
        Ok(())
    }
}

fn merge(base: &mut toml::Table, user: toml::Table) {
    for (k, v) in user {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(u)) => merge(b, u),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_round_trip() {
        for p in [VehicleParams::conventional(), VehicleParams::parallel()] {
            p.validate("defaults").unwrap();
            let text = toml::to_string(&p).unwrap();
            let q = VehicleParams::from_toml_over(&text, "x.toml", &VehicleParams::conventional()).unwrap();
            assert_eq!(p, q);
        }
    }

    #[test]
    fn bad_values_name_their_field() {
        let base = VehicleParams::parallel();
        let cases = [
            ("[body]\nmass_kg = 0.0\n", "body.mass_kg"),
            ("[body]\ncd = 2.5\n", "body.cd"),
            ("[battery]\nsoc_min = 0.8\nsoc_max = 0.3\n", "battery.soc_min"),
            ("[machine]\ntorque_scale = -1.0\n", "machine.torque_scale"),
            ("[engine]\ntorque_scale = 0.0\n", "engine.torque_scale"),
            ("[solver]\nstep_s = 0.02\n", "solver.step_s"),
            ("[gearbox]\nratios = [1.0, 2.0]\n", "gearbox.ratios"),
            (
                "[gearbox]\nratios = [3.0, 2.0, 1.5, 1.2, 1.0, 0.8]\n",
                "gearbox.efficiency",
            ),
            ("[engine]\nmodel = \"willans\"\n", "engine.peak_power_kw"),
            ("[engine]\npeak_power_kw = 100.0\n", "engine.peak_power_kw"),
            ("[clutch]\nengage_s = 0.0\n", "clutch.engage_s"),
            ("[torque_converter]\n", "torque_converter"),
            ("[ideal_launch]\n", "ideal_launch"),
            ("[ideal_launch]\nratio = 2.0\n", "ratio"),
            ("[accessories]\npower_w = -1.0\n", "accessories.power_w"),
            ("[engine]\ninertia_kg_m2 = 0.001\n", "engine.inertia_kg_m2"),
        ];
        for (text, field) in cases {
            let e = VehicleParams::from_toml_over(text, "v.toml", &base)
                .unwrap_err()
                .to_string();
            assert!(e.contains(field) && e.contains("v.toml"), "{text}: {e}");
        }
        let conv = VehicleParams::conventional();
        let e = VehicleParams::from_toml_over("[torque_converter]\nlockup_min_gear = 9\n", "v.toml", &conv)
            .unwrap_err()
            .to_string();
        assert!(e.contains("torque_converter.lockup_min_gear"), "{e}");
    }

    #[test]
    fn a_torque_converter_replaces_the_clutch() {
        let p =
            VehicleParams::from_toml_over("[torque_converter]\n", "v.toml", &VehicleParams::conventional()).unwrap();
        assert!(p.clutch.is_none());
        assert_eq!(p.torque_converter, Some(TorqueConverterParams::default()));
        let text = toml::to_string(&p).unwrap();
        let q = VehicleParams::from_toml_over(&text, "v.toml", &VehicleParams::conventional()).unwrap();
        assert_eq!(p, q);
    }

    #[test]
    fn an_ideal_launch_replaces_the_clutch() {
        let conv = VehicleParams::conventional();
        let p = VehicleParams::from_toml_over("[ideal_launch]\n", "v.toml", &conv).unwrap();
        assert!(p.clutch.is_none() && p.torque_converter.is_none());
        assert_eq!(p.ideal_launch, Some(IdealLaunchParams {}));
        let text = toml::to_string(&p).unwrap();
        let q = VehicleParams::from_toml_over(&text, "v.toml", &conv).unwrap();
        assert_eq!(p, q);
        // a partial [clutch] still merges over the built-in's clutch
        let c = VehicleParams::from_toml_over("[clutch]\nengage_s = 0.5\n", "v.toml", &conv).unwrap();
        assert_eq!(c.clutch.map(|c| c.engage_s), Some(0.5));
        let e = VehicleParams::from_toml_over("[ideal_launch]\n[clutch]\nengage_s = 0.5\n", "v.toml", &conv)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ideal_launch") && e.contains("one launch device"), "{e}");
    }

    #[test]
    fn unknown_field_is_rejected() {
        let e = VehicleParams::from_toml_over("[body]\nmass = 1200.0\n", "v.toml", &VehicleParams::conventional())
            .unwrap_err()
            .to_string();
        assert!(e.contains("mass") && e.contains("v.toml"), "{e}");
        let e = VehicleParams::from_toml_over("colour = \"red\"\n", "v.toml", &VehicleParams::conventional())
            .unwrap_err()
            .to_string();
        assert!(e.contains("colour"), "{e}");
    }
}
