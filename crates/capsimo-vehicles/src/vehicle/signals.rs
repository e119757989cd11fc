//! The signal table of the built-in vehicles (names, causality, units, start values), the
//! roles they bind, and their `DynamicModel` implementation.

use super::state::AccField;
use super::{St, Vehicle};
use crate::components::clutch::CouplingMode;
use crate::components::engine::EngineMode;
use capsimo::model::{
    Causality, DynamicModel, InterfaceSpec, ModelError, ModelIdentity, ModelResult, Role, SavedState, SignalInfo,
};

/// Which signal an index refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Sig {
    SpeedRef,
    SlopeRef,
    WheelLoad,
    GearReq,
    IceEn,
    EmEn,
    BrkEn,
    SocDist,
    FuelAdd,
    SplitEn,
    SplitF,
    SocInit,
    WheelSpeed,
    WheelForce,
    FuelFlow,
    Gear,
    IceOn,
    EmOn,
    BrakesAvail,
    Soc,
    SocDot,
    EngineSpeed,
    EngineTorque,
    MachineSpeed,
    MachineTorque,
    BattV,
    BattI,
    BattP,
    BrakeForce,
    Accel,
    BrakePedal,
    ClutchSlip,
    ClutchState,
    RoadLoad,
    PowerLimited,
    FuelMass,
    Acc(AccField),
    KineticEnergy,
}

impl Vehicle {
    pub(super) fn value(&self, s: Sig) -> f64 {
        let st = &self.st;
        let o = &st.out;
        let x = &st.x;
        let b = |c: bool| if c { 1.0 } else { 0.0 };
        match s {
            Sig::SpeedRef => st.inp.speed_ref,
            Sig::SlopeRef => st.inp.slope,
            Sig::WheelLoad => st.inp.f_load,
            Sig::GearReq => st.inp.gear_req,
            Sig::IceEn => b(st.inp.ice_en),
            Sig::EmEn => b(st.inp.em_en),
            Sig::BrkEn => b(st.inp.brk_en),
            Sig::SocDist => st.inp.soc_dist,
            Sig::FuelAdd => st.inp.fuel_add,
            Sig::SplitEn => b(st.inp.split_en),
            Sig::SplitF => st.inp.split_f,
            Sig::SocInit => st.inp.soc_initial,
            Sig::WheelSpeed => x.dy.v_mps,
            Sig::WheelForce => o.f_w,
            Sig::FuelFlow => o.fuel,
            Sig::Gear => st.d.gearbox.gear as f64,
            Sig::IceOn => b(st.d.engine.mode == EngineMode::Run),
            Sig::EmOn => b(st.inp.em_en),
            Sig::BrakesAvail => b(st.inp.brk_en),
            Sig::Soc => x.dy.soc,
            Sig::SocDot => o.soc_dot,
            Sig::EngineSpeed => x.dy.engine_rad_s,
            Sig::EngineTorque => o.te,
            Sig::MachineSpeed => o.w_in,
            Sig::MachineTorque => o.tm,
            Sig::BattV => o.v_batt,
            Sig::BattI => o.i_batt,
            Sig::BattP => o.p_bus,
            Sig::BrakeForce => o.f_brk,
            Sig::Accel => o.accel,
            Sig::BrakePedal => o.brake_pedal,
            Sig::ClutchSlip => o.slip,
            Sig::ClutchState => match st.d.coupling.mode {
                CouplingMode::Open => 0.0,
                CouplingMode::Slip => 1.0,
                CouplingMode::Locked => 2.0,
            },
            Sig::RoadLoad => o.f_road,
            Sig::PowerLimited => b(o.power_limited),
            Sig::FuelMass => x.acc.fuel_kg - x.acc.fuel_added_kg,
            Sig::Acc(f) => x.acc.get(f),
            Sig::KineticEnergy => self.kinetic(x, &st.d) - st.ke0,
        }
    }
}

/// A signal's start value.
#[derive(Debug, Clone, Copy)]
enum Start {
    None,
    Value(f64),
    /// The battery's initial soc.
    SocInitial,
}

/// One entry of the signal table.
struct SigDef {
    name: &'static str,
    causality: Causality,
    unit: &'static str,
    description: &'static str,
    signal: Sig,
    start: Start,
    /// Only the HEV has it.
    hev_only: bool,
}

use Causality::{Input, Local, Output, Parameter};

/// The signals before the energy accounts, in the order the models list them.
const SIGNALS: &[SigDef] = &[
    SigDef {
        name: "speed_ref",
        causality: Input,
        unit: "m/s",
        description: "reference speed v_r",
        signal: Sig::SpeedRef,
        start: Start::Value(0.0),
        hev_only: false,
    },
    SigDef {
        name: "slope_ref",
        causality: Input,
        unit: "rad",
        description: "road slope α_r, positive uphill",
        signal: Sig::SlopeRef,
        start: Start::Value(0.0),
        hev_only: false,
    },
    SigDef {
        name: "wheel_load_force",
        causality: Input,
        unit: "N",
        description: "external load F_load at the wheels, positive opposes motion",
        signal: Sig::WheelLoad,
        start: Start::Value(0.0),
        hev_only: false,
    },
    SigDef {
        name: "gear_request",
        causality: Input,
        unit: "1",
        description: "u_γ: 0 = own shift schedule, k = hold gear k",
        signal: Sig::GearReq,
        start: Start::Value(0.0),
        hev_only: false,
    },
    SigDef {
        name: "ice_enable",
        causality: Input,
        unit: "1",
        description: "u_ICE: 1 = engine may run, 0 = engine off",
        signal: Sig::IceEn,
        start: Start::Value(1.0),
        hev_only: true,
    },
    SigDef {
        name: "em_enable",
        causality: Input,
        unit: "1",
        description: "u_EM: 1 = machine may act, 0 = machine off",
        signal: Sig::EmEn,
        start: Start::Value(1.0),
        hev_only: true,
    },
    SigDef {
        name: "brake_enable",
        causality: Input,
        unit: "1",
        description: "u_brk: 1 = friction brakes available",
        signal: Sig::BrkEn,
        start: Start::Value(1.0),
        hev_only: false,
    },
    SigDef {
        name: "soc_disturbance",
        causality: Input,
        unit: "1/s",
        description: "ν_soc added to d soc/dt",
        signal: Sig::SocDist,
        start: Start::Value(0.0),
        hev_only: true,
    },
    SigDef {
        name: "fuel_add",
        causality: Input,
        unit: "kg/s",
        description: "fuel added to the tank (subtracted from fuel_mass)",
        signal: Sig::FuelAdd,
        start: Start::Value(0.0),
        hev_only: false,
    },
    SigDef {
        name: "split_command_enable",
        causality: Input,
        unit: "1",
        description: "1 = follow split_em_force instead of the own split",
        signal: Sig::SplitEn,
        start: Start::Value(0.0),
        hev_only: true,
    },
    SigDef {
        name: "split_em_force",
        causality: Input,
        unit: "N",
        description: "commanded machine share of the wheel force",
        signal: Sig::SplitF,
        start: Start::Value(0.0),
        hev_only: true,
    },
    SigDef {
        name: "soc_initial",
        causality: Parameter,
        unit: "1",
        description: "soc at reset (setting it at t = 0 also sets soc)",
        signal: Sig::SocInit,
        start: Start::SocInitial,
        hev_only: true,
    },
    SigDef {
        name: "wheel_speed",
        causality: Output,
        unit: "m/s",
        description: "v_w",
        signal: Sig::WheelSpeed,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "wheel_force",
        causality: Output,
        unit: "N",
        description: "F_w: traction force at the wheels, powertrain and brakes",
        signal: Sig::WheelForce,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "fuel_flow",
        causality: Output,
        unit: "kg/s",
        description: "ṁ_f",
        signal: Sig::FuelFlow,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "gear",
        causality: Output,
        unit: "1",
        description: "γ, engaged gear",
        signal: Sig::Gear,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "ice_on",
        causality: Output,
        unit: "1",
        description: "x_ICE, engine running",
        signal: Sig::IceOn,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "em_on",
        causality: Output,
        unit: "1",
        description: "x_EM, machine on",
        signal: Sig::EmOn,
        start: Start::None,
        hev_only: true,
    },
    SigDef {
        name: "brakes_available",
        causality: Output,
        unit: "1",
        description: "x_brk",
        signal: Sig::BrakesAvail,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "soc",
        causality: Output,
        unit: "1",
        description: "battery state of charge",
        signal: Sig::Soc,
        start: Start::None,
        hev_only: true,
    },
    SigDef {
        name: "soc_dot",
        causality: Output,
        unit: "1/s",
        description: "d soc/dt without ν",
        signal: Sig::SocDot,
        start: Start::None,
        hev_only: true,
    },
    SigDef {
        name: "engine_speed",
        causality: Local,
        unit: "rad/s",
        description: "engine speed",
        signal: Sig::EngineSpeed,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "engine_torque",
        causality: Local,
        unit: "N·m",
        description: "engine brake torque",
        signal: Sig::EngineTorque,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "machine_speed",
        causality: Local,
        unit: "rad/s",
        description: "machine speed (gearbox input)",
        signal: Sig::MachineSpeed,
        start: Start::None,
        hev_only: true,
    },
    SigDef {
        name: "machine_torque",
        causality: Local,
        unit: "N·m",
        description: "machine torque",
        signal: Sig::MachineTorque,
        start: Start::None,
        hev_only: true,
    },
    SigDef {
        name: "battery_voltage",
        causality: Local,
        unit: "V",
        description: "pack terminal voltage",
        signal: Sig::BattV,
        start: Start::None,
        hev_only: true,
    },
    SigDef {
        name: "battery_current",
        causality: Local,
        unit: "A",
        description: "pack current, positive discharging",
        signal: Sig::BattI,
        start: Start::None,
        hev_only: true,
    },
    SigDef {
        name: "battery_power",
        causality: Local,
        unit: "W",
        description: "pack terminal power, positive discharging",
        signal: Sig::BattP,
        start: Start::None,
        hev_only: true,
    },
    SigDef {
        name: "brake_force",
        causality: Local,
        unit: "N",
        description: "friction brake force (signed, opposing motion)",
        signal: Sig::BrakeForce,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "accel_pedal",
        causality: Local,
        unit: "1",
        description: "accelerator pedal 0..1",
        signal: Sig::Accel,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "brake_pedal",
        causality: Local,
        unit: "1",
        description: "brake pedal 0..1",
        signal: Sig::BrakePedal,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "clutch_slip",
        causality: Local,
        unit: "rad/s",
        description: "engine minus gearbox input speed while not locked",
        signal: Sig::ClutchSlip,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "clutch_state",
        causality: Local,
        unit: "1",
        description: "0 open, 1 slipping, 2 locked",
        signal: Sig::ClutchState,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "road_load_force",
        causality: Local,
        unit: "N",
        description: "aero + rolling + grade + F_load",
        signal: Sig::RoadLoad,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "power_limited",
        causality: Local,
        unit: "1",
        description: "1 while the powertrain cannot deliver the driver's demand",
        signal: Sig::PowerLimited,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "fuel_mass",
        causality: Local,
        unit: "kg",
        description: "fuel burnt minus fuel added",
        signal: Sig::FuelMass,
        start: Start::None,
        hev_only: false,
    },
    SigDef {
        name: "distance",
        causality: Local,
        unit: "m",
        description: "distance travelled",
        signal: Sig::Acc(AccField::Distance),
        start: Start::None,
        hev_only: false,
    },
];

/// The energy accumulators (the electric ones only in the HEV).
const ACCOUNTS: [(&str, AccField, &str); 14] = [
    (
        "energy_fuel",
        AccField::EnergyFuel,
        "fuel chemical energy burnt (ṁ_f·LHV)",
    ),
    (
        "energy_battery",
        AccField::EnergyBattery,
        "battery chemical energy out (∫OCV·I)",
    ),
    (
        "loss_engine",
        AccField::LossEngine,
        "engine loss (fuel energy − brake work)",
    ),
    ("loss_machine", AccField::LossMachine, "machine + inverter loss"),
    ("loss_battery", AccField::LossBattery, "battery ohmic loss"),
    (
        "loss_gearbox",
        AccField::LossGearbox,
        "gearbox, final drive and synchroniser loss",
    ),
    (
        "loss_clutch",
        AccField::LossClutch,
        "clutch slip (or torque converter) loss",
    ),
    ("loss_brake", AccField::LossBrake, "friction brake loss"),
    ("work_aero", AccField::WorkAero, "aerodynamic drag work"),
    ("work_rolling", AccField::WorkRolling, "rolling resistance work"),
    (
        "work_grade",
        AccField::WorkGrade,
        "grade work (potential energy gained)",
    ),
    ("work_load", AccField::WorkLoad, "work against F_load"),
    ("energy_aux", AccField::EnergyAux, "accessory energy"),
    ("loss_starter", AccField::LossStarter, "starter loss"),
];

pub(super) fn signal_table(hev: bool, soc0: f64) -> (Vec<SignalInfo>, Vec<Sig>) {
    let mut v: Vec<(SignalInfo, Sig)> = Vec::new();
    for d in SIGNALS.iter().filter(|d| hev || !d.hev_only) {
        let info = SignalInfo::new(d.name, d.causality, d.unit, d.description);
        let info = match d.start {
            Start::None => info,
            Start::Value(x) => info.with_start(x),
            Start::SocInitial => info.with_start(soc0),
        };
        v.push((info, d.signal));
    }
    for (name, f, desc) in ACCOUNTS {
        let electric = matches!(
            f,
            AccField::EnergyBattery | AccField::LossMachine | AccField::LossBattery | AccField::LossStarter
        );
        if !hev && electric {
            continue;
        }
        v.push((SignalInfo::new(name, Local, "J", desc), Sig::Acc(f)));
    }
    v.push((
        SignalInfo::new(
            "kinetic_energy",
            Local,
            "J",
            "kinetic energy incl. rotating inertias, minus its value at reset",
        ),
        Sig::KineticEnergy,
    ));
    v.into_iter().unzip()
}

/// The roles a built-in model binds (identity spec).
pub(crate) fn roles(hev: bool) -> Vec<Role> {
    let mut r = vec![
        Role::SpeedRef,
        Role::SlopeRef,
        Role::WheelLoadForce,
        Role::GearRequest,
        Role::BrakeEnable,
        Role::FuelAdd,
        Role::WheelSpeed,
        Role::WheelForce,
        Role::FuelFlow,
        Role::Gear,
        Role::IceOn,
        Role::BrakesAvailable,
    ];
    if hev {
        r.extend([
            Role::IceEnable,
            Role::EmEnable,
            Role::SocDisturbance,
            Role::SplitCommandEnable,
            Role::SplitEmForce,
            Role::SocInitial,
            Role::EmOn,
            Role::Soc,
            Role::SocDot,
        ]);
    }
    r
}

fn flag(v: f64, name: &str) -> ModelResult<bool> {
    if v == 0.0 {
        Ok(false)
    } else if v == 1.0 {
        Ok(true)
    } else {
        Err(ModelError::new(format!("{name} must be 0 or 1, got {v}")))
    }
}

impl DynamicModel for Vehicle {
    fn identity(&self) -> ModelIdentity {
        ModelIdentity {
            name: self.name.clone(),
            fingerprint: self.fingerprint.clone(),
        }
    }

    fn signals(&self) -> &[SignalInfo] {
        &self.signals
    }

    fn reset(&mut self) -> ModelResult<()> {
        self.do_reset();
        Ok(())
    }

    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        let kind = *self
            .kinds
            .get(signal)
            .ok_or_else(|| ModelError::new(format!("no signal with index {signal}")))?;
        let info = &self.signals[signal];
        if !info.causality.settable() {
            return Err(ModelError::new(format!(
                "signal '{}' is {} and cannot be set",
                info.name, info.causality
            )));
        }
        if !value.is_finite() {
            return Err(ModelError::new(format!(
                "signal '{}' set to non-finite {value}",
                info.name
            )));
        }
        let name = info.name.as_str();
        let inp = &mut self.st.inp;
        match kind {
            Sig::SpeedRef => inp.speed_ref = value,
            Sig::SlopeRef => {
                if value.abs() > 0.6 {
                    return Err(ModelError::new(format!("slope_ref {value} rad is beyond ±0.6 rad")));
                }
                inp.slope = value;
                inp.sin_a = value.sin();
                inp.cos_a = value.cos();
            }
            Sig::WheelLoad => inp.f_load = value,
            Sig::GearReq => {
                let n = self.gearbox.n() as f64;
                if value < 0.0 || value > n || (value - value.round()).abs() > 1e-9 {
                    return Err(ModelError::new(format!(
                        "gear_request must be 0..={n} (integer), got {value}"
                    )));
                }
                inp.gear_req = value;
            }
            Sig::IceEn => inp.ice_en = flag(value, name)?,
            Sig::EmEn => inp.em_en = flag(value, name)?,
            Sig::BrkEn => inp.brk_en = flag(value, name)?,
            Sig::SocDist => inp.soc_dist = value,
            Sig::FuelAdd => inp.fuel_add = value,
            Sig::SplitEn => inp.split_en = flag(value, name)?,
            Sig::SplitF => inp.split_f = value,
            Sig::SocInit => {
                if !(0.0..=1.0).contains(&value) {
                    return Err(ModelError::new(format!("soc_initial must be in [0, 1], got {value}")));
                }
                inp.soc_initial = value;
                if self.st.t == 0.0 {
                    self.st.x.dy.soc = value;
                }
            }
            _ => return Err(ModelError::new(format!("signal '{name}' cannot be set"))),
        }
        Ok(())
    }

    fn get(&self, signal: usize) -> ModelResult<f64> {
        let kind = *self
            .kinds
            .get(signal)
            .ok_or_else(|| ModelError::new(format!("no signal with index {signal}")))?;
        Ok(self.value(kind))
    }

    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        self.do_step(dt_s)
    }

    fn time(&self) -> f64 {
        self.st.t
    }

    fn can_save_state(&self) -> bool {
        true
    }

    fn save_state(&mut self) -> ModelResult<SavedState> {
        Ok(SavedState(Box::new(self.st)))
    }

    fn restore_state(&mut self, state: &SavedState) -> ModelResult<()> {
        match state.0.downcast_ref::<St>() {
            Some(s) => {
                self.st = *s;
                Ok(())
            }
            None => Err(ModelError::new("state was not saved by a built-in vehicle model")),
        }
    }

    fn default_spec(&self) -> Option<InterfaceSpec> {
        Some(InterfaceSpec::identity(&roles(self.el.is_some())))
    }
}
