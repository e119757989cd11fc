//! A small analytic parallel-HEV model that implements [`DynamicModel`] only
//! through the boundary, so the map generator can be tested against known
//! steady-state answers (fuel law, soc_dot law, force limits) without a real
//! vehicle model. Not part of the product: used by tests and benches.

use crate::model::{
    Causality, DynamicModel, InterfaceSpec, ModelError, ModelFactory, ModelIdentity, ModelResult, Role, SavedState,
    SignalInfo,
};

/// Parameters of the toy model. Forces in N at the wheels, speeds in m/s.
#[derive(Debug, Clone, PartialEq)]
pub struct ToyParams {
    pub mass_kg: f64,
    /// Road load F_road(v) = c0·tanh(v / 0.1 m/s) + c2·v·|v| [N].
    pub c0_n: f64,
    pub c2_n_s2_m2: f64,
    /// Total ratio engine/wheel speed per gear: ω = v·ratio / r_w.
    pub ratios: Vec<f64>,
    pub wheel_radius_m: f64,
    /// Engine: max torque [N·m], max speed [rad/s], idle speed [rad/s].
    pub ice_torque_max_nm: f64,
    pub ice_speed_max_rad_s: f64,
    pub ice_idle_rad_s: f64,
    /// Fuel law ṁ = a0·ω + a1·P + a2·P² for P = F·v ≥ 0, a0·ω otherwise [kg/s].
    pub fuel_a0: f64,
    pub fuel_a1: f64,
    pub fuel_a2: f64,
    /// Electric machine: torque limit [N·m] (both directions), power limit [W].
    pub em_torque_max_nm: f64,
    pub em_power_max_w: f64,
    /// Battery: soc_dot = −(P + k·(1 + (0.6 − soc))·P²) / E, E in J.
    pub battery_energy_j: f64,
    pub battery_loss_per_w: f64,
    /// Friction brake limit [N] (positive number).
    pub brake_max_n: f64,
    /// Driver PI gains (per unit mass) and actuator lag [s].
    pub kp_per_s: f64,
    pub ki_per_s2: f64,
    pub actuator_lag_s: f64,
    /// Internal Euler step [s].
    pub inner_step_s: f64,
    pub soc_initial: f64,
    /// Accessory power drawn from the battery whatever drives the car [W]
    /// (0: none, the toy's original behaviour).
    pub aux_power_w: f64,
    /// The battery's discharge power limit fading with soc: full power at and
    /// above `.1`, none at `.0`, linear between (None: full power at every soc).
    /// A soc level near `.0` then cannot hold the higher speeds on the machine
    /// alone, as a real pack near its voltage limit.
    pub discharge_soc_span: Option<(f64, f64)>,
    /// Make fuel_flow NaN while this gear is engaged (to test error handling).
    pub nan_in_gear: Option<u32>,
    /// Fingerprint salt so tests can make distinct identities.
    pub salt: u64,
}

impl Default for ToyParams {
    fn default() -> Self {
        ToyParams {
            mass_kg: 1500.0,
            c0_n: 150.0,
            c2_n_s2_m2: 0.4,
            ratios: vec![13.0, 8.0, 5.5, 4.2, 3.3],
            wheel_radius_m: 0.3,
            ice_torque_max_nm: 150.0,
            ice_speed_max_rad_s: 600.0,
            ice_idle_rad_s: 80.0,
            fuel_a0: 2.0e-6,
            fuel_a1: 6.0e-8,
            fuel_a2: 3.0e-13,
            em_torque_max_nm: 100.0,
            em_power_max_w: 20_000.0,
            battery_energy_j: 3.6e6 * 1.5,
            battery_loss_per_w: 4.0e-6,
            brake_max_n: 12_000.0,
            kp_per_s: 2.0,
            ki_per_s2: 1.0,
            actuator_lag_s: 0.2,
            inner_step_s: 0.01,
            soc_initial: 0.5,
            aux_power_w: 0.0,
            discharge_soc_span: None,
            nan_in_gear: None,
            salt: 0,
        }
    }
}

impl ToyParams {
    /// Road load at speed v [N].
    pub fn road_n(&self, v: f64) -> f64 {
        self.c0_n * (v / 0.1).tanh() + self.c2_n_s2_m2 * v * v.abs()
    }
    /// Engine speed in gear `g` (1-based) at wheel speed v [rad/s] (clutch slips below idle).
    pub fn ice_speed(&self, gear: u32, v: f64) -> f64 {
        (v * self.ratio(gear) / self.wheel_radius_m).max(self.ice_idle_rad_s)
    }
    fn ratio(&self, gear: u32) -> f64 {
        let i = (gear.max(1) as usize - 1).min(self.ratios.len() - 1);
        self.ratios[i]
    }
    /// Maximum engine force at the wheels [N] (0 above max engine speed).
    pub fn ice_force_max(&self, gear: u32, v: f64) -> f64 {
        if v * self.ratio(gear) / self.wheel_radius_m > self.ice_speed_max_rad_s {
            0.0
        } else {
            self.ice_torque_max_nm * self.ratio(gear) / self.wheel_radius_m
        }
    }
    /// Steady fuel flow for the engine alone delivering F at v in gear g [kg/s].
    pub fn fuel(&self, gear: u32, v: f64, f: f64) -> f64 {
        let w = self.ice_speed(gear, v);
        let p = (f * v).max(0.0);
        self.fuel_a0 * w + self.fuel_a1 * p + self.fuel_a2 * p * p
    }
    /// EM force limit magnitude at the wheels [N].
    pub fn em_force_max(&self, gear: u32, v: f64) -> f64 {
        if v * self.ratio(gear) / self.wheel_radius_m > self.ice_speed_max_rad_s {
            return 0.0;
        }
        let t = self.em_torque_max_nm * self.ratio(gear) / self.wheel_radius_m;
        if v.abs() > 1e-9 {
            t.min(self.em_power_max_w / v.abs())
        } else {
            t
        }
    }
    /// EM motoring force limit at the wheels at `soc` [N]: [`ToyParams::em_force_max`]
    /// within the discharge power the battery allows there (aux included).
    pub fn em_motor_force_max(&self, gear: u32, v: f64, soc: f64) -> f64 {
        let f = self.em_force_max(gear, v);
        match self.discharge_soc_span {
            Some((s0, s1)) if v.abs() > 1e-9 => {
                let share = ((soc - s0) / (s1 - s0)).clamp(0.0, 1.0);
                let p = (share * self.em_power_max_w - self.aux_power_w).max(0.0);
                f.min(p / v.abs())
            }
            _ => f,
        }
    }
    /// soc_dot for the EM alone delivering F at v [1/s] (the accessories included).
    pub fn soc_dot(&self, v: f64, f: f64, soc: f64) -> f64 {
        let p = f * v;
        -(p + self.battery_loss_per_w * (1.0 + (0.6 - soc)) * p * p + self.aux_power_w) / self.battery_energy_j
    }
    /// soc_dot with the machine idle (accessories only) [1/s].
    pub fn soc_dot_idle(&self) -> f64 {
        -self.aux_power_w / self.battery_energy_j
    }
    fn default_gear(&self, v: f64) -> u32 {
        // Shift up when the engine would exceed 60 % of max speed.
        for (i, r) in self.ratios.iter().enumerate() {
            if v * r / self.wheel_radius_m <= 0.6 * self.ice_speed_max_rad_s {
                return i as u32 + 1;
            }
        }
        self.ratios.len() as u32
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct ToyState {
    t: f64,
    v: f64,
    integ: f64,
    f_act: f64,
    soc: f64,
    // outputs held from the last inner step
    gear: u32,
    fuel: f64,
    soc_dot: f64,
}

const INPUTS: [Role; 8] = [
    Role::GearRequest,
    Role::IceEnable,
    Role::EmEnable,
    Role::BrakeEnable,
    Role::SocDisturbance,
    Role::WheelLoadForce,
    Role::SpeedRef,
    Role::SlopeRef,
];
const OUTPUTS: [Role; 9] = [
    Role::Gear,
    Role::IceOn,
    Role::EmOn,
    Role::BrakesAvailable,
    Role::Soc,
    Role::SocDot,
    Role::FuelFlow,
    Role::WheelSpeed,
    Role::WheelForce,
];

/// The toy model instance.
pub struct ToyModel {
    p: ToyParams,
    signals: Vec<SignalInfo>,
    inputs: [f64; INPUTS.len()],
    s: ToyState,
}

impl ToyModel {
    pub fn new(p: ToyParams) -> Self {
        let mut signals = Vec::new();
        let start = [0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
        for (r, s0) in INPUTS.iter().zip(start) {
            signals.push(SignalInfo::new(r.key(), Causality::Input, "", r.describe()).with_start(s0));
        }
        for r in OUTPUTS {
            signals.push(SignalInfo::new(r.key(), Causality::Output, "", r.describe()));
        }
        let s = ToyState {
            t: 0.0,
            v: 0.0,
            integ: 0.0,
            f_act: 0.0,
            soc: p.soc_initial,
            gear: 1,
            fuel: 0.0,
            soc_dot: 0.0,
        };
        let mut m = ToyModel {
            p,
            signals,
            inputs: start,
            s,
        };
        m.s.fuel = m.p.fuel(1, 0.0, 0.0);
        m
    }

    /// The spec binding every role the model has to the signal of the same name.
    pub fn spec() -> InterfaceSpec {
        let all: Vec<Role> = INPUTS.iter().chain(OUTPUTS.iter()).copied().collect();
        InterfaceSpec::identity(&all)
    }

    fn inner(&mut self, h: f64) {
        let p = &self.p;
        let [gear_req, ice_en, em_en, brk_en, nu, f_load, v_ref, slope] = self.inputs;
        let v = self.s.v;
        let gear = if gear_req >= 0.5 {
            (gear_req.round() as u32).clamp(1, p.ratios.len() as u32)
        } else {
            p.default_gear(v.max(0.0))
        };
        let ice = ice_en >= 0.5;
        let em = em_en >= 0.5;
        let brk = brk_en >= 0.5;
        let f_ice_max = if ice { p.ice_force_max(gear, v) } else { 0.0 };
        let f_em_max = if em { p.em_force_max(gear, v) } else { 0.0 };
        let f_em_motor = if em {
            p.em_motor_force_max(gear, v, self.s.soc)
        } else {
            0.0
        };
        let f_max = f_ice_max + f_em_motor;
        let f_min = -(f_em_max + if brk { p.brake_max_n } else { 0.0 });
        // PI driver on the speed error, with anti-windup by conditional integration.
        let e = v_ref - v;
        let f_req_raw = p.mass_kg * (p.kp_per_s * e + self.s.integ);
        let f_req = f_req_raw.clamp(f_min, f_max);
        if f_req == f_req_raw || (f_req_raw > f_max && e < 0.0) || (f_req_raw < f_min && e > 0.0) {
            self.s.integ += p.ki_per_s2 * e * h;
        }
        self.s.f_act += (f_req - self.s.f_act) * h / p.actuator_lag_s;
        let f_w = self.s.f_act;
        let a = (f_w - p.road_n(v) - f_load - p.mass_kg * 9.81 * slope.sin()) / p.mass_kg;
        // Split: the engine takes positive force first, the EM the rest; negative
        // force goes to the EM down to its limit, then to the brakes.
        let (f_ice, f_em) = if f_w >= 0.0 {
            let fi = f_w.min(f_ice_max);
            (fi, f_w - fi)
        } else {
            (0.0, f_w.max(-f_em_max))
        };
        self.s.fuel = if ice { p.fuel(gear, v, f_ice) } else { 0.0 };
        self.s.soc_dot = if em {
            p.soc_dot(v, f_em, self.s.soc)
        } else {
            p.soc_dot_idle()
        };
        self.s.soc += (self.s.soc_dot + nu) * h;
        self.s.v += a * h;
        // Brakes stop the car but do not drive it backwards.
        if brk && v >= 0.0 && self.s.v < 0.0 && f_w < 0.0 {
            self.s.v = 0.0;
        }
        self.s.t += h;
        self.s.gear = gear;
    }
}

impl DynamicModel for ToyModel {
    fn identity(&self) -> ModelIdentity {
        ModelIdentity {
            name: "toy:parallel".to_string(),
            fingerprint: format!("{:?}", self.p),
        }
    }
    fn signals(&self) -> &[SignalInfo] {
        &self.signals
    }
    fn reset(&mut self) -> ModelResult<()> {
        *self = ToyModel::new(self.p.clone());
        Ok(())
    }
    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        if signal < INPUTS.len() {
            self.inputs[signal] = value;
            Ok(())
        } else {
            Err(ModelError::new(format!("signal {signal} is not an input")))
        }
    }
    fn get(&self, signal: usize) -> ModelResult<f64> {
        if signal < INPUTS.len() {
            return Ok(self.inputs[signal]);
        }
        let s = &self.s;
        let out = match OUTPUTS.get(signal - INPUTS.len()) {
            Some(Role::Gear) => f64::from(s.gear),
            Some(Role::IceOn) => self.inputs[1].round(),
            Some(Role::EmOn) => self.inputs[2].round(),
            Some(Role::BrakesAvailable) => self.inputs[3].round(),
            Some(Role::Soc) => s.soc,
            Some(Role::SocDot) => s.soc_dot,
            Some(Role::FuelFlow) => match self.p.nan_in_gear {
                Some(g) if s.gear == g => f64::NAN,
                _ => s.fuel,
            },
            Some(Role::WheelSpeed) => s.v,
            Some(Role::WheelForce) => s.f_act,
            _ => return Err(ModelError::new(format!("no signal {signal}"))),
        };
        Ok(out)
    }
    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return Err(ModelError::new(format!("bad step {dt_s}")));
        }
        let n = (dt_s / self.p.inner_step_s).round().max(1.0) as usize;
        let h = dt_s / n as f64;
        for _ in 0..n {
            self.inner(h);
        }
        Ok(())
    }
    fn time(&self) -> f64 {
        self.s.t
    }
    fn can_save_state(&self) -> bool {
        true
    }
    fn save_state(&mut self) -> ModelResult<SavedState> {
        Ok(SavedState(Box::new((self.s, self.inputs))))
    }
    fn restore_state(&mut self, state: &SavedState) -> ModelResult<()> {
        match state.0.downcast_ref::<(ToyState, [f64; INPUTS.len()])>() {
            Some((s, i)) => {
                self.s = *s;
                self.inputs = *i;
                Ok(())
            }
            None => Err(ModelError::new("not a toy model state")),
        }
    }
    fn default_spec(&self) -> Option<InterfaceSpec> {
        Some(ToyModel::spec())
    }
}

/// Factory for [`ToyModel`]; `spec` may drop roles to test the requirement errors.
#[derive(Debug, Clone)]
pub struct ToyFactory {
    pub params: ToyParams,
    pub spec: InterfaceSpec,
}

impl ToyFactory {
    pub fn new(params: ToyParams) -> Self {
        ToyFactory {
            params,
            spec: ToyModel::spec(),
        }
    }
}

impl ModelFactory for ToyFactory {
    fn identity(&self) -> ModelIdentity {
        ToyModel::new(self.params.clone()).identity()
    }
    fn create(&self) -> ModelResult<Box<dyn DynamicModel>> {
        Ok(Box::new(ToyModel::new(self.params.clone())))
    }
    fn spec(&self) -> InterfaceSpec {
        self.spec.clone()
    }
}

/// Parameters of [`StartToy`]: a parallel HEV whose engine start, stop and gear shift cost
/// known amounts, for testing what is measured through the boundary (engine starts, the replay
/// of a multi-state plan). Forces at the wheels [N], speeds [m/s].
#[derive(Debug, Clone, PartialEq)]
pub struct StartToyParams {
    pub mass_kg: f64,
    /// Road load c0 + c2·v² for v > 0 [N].
    pub c0_n: f64,
    pub c2_n_s2_m2: f64,
    /// Total ratio (engine speed over wheel speed, ω = v·ratio / r_w) per gear.
    pub ratios: Vec<f64>,
    pub wheel_radius_m: f64,
    /// Running engine: ṁ = a0·ω + a1·P_ICE for P_ICE = F_ICE·v ≥ 0 [kg/s] (a0 in kg/rad).
    pub fuel_a0: f64,
    pub fuel_a1: f64,
    /// Largest engine force at the wheels [N].
    pub ice_force_max_n: f64,
    /// A start: cranking for `crank_s`, the engine giving no force while it burns
    /// `start_fuel_kg` and the starter draws `starter_power_w` from the battery.
    pub crank_s: f64,
    pub start_fuel_kg: f64,
    pub starter_power_w: f64,
    /// A stop: the engine burns `stop_fuel_kg` over `stop_s` after it is switched off.
    pub stop_s: f64,
    pub stop_fuel_kg: f64,
    /// A shift: the engine burns `shift_fuel_kg` beyond its running fuel over `shift_s`.
    pub shift_s: f64,
    pub shift_fuel_kg: f64,
    /// Lossless battery and machine: d soc/dt = −(F_EM·v + P_starter) / E; |F_EM| unlimited.
    pub battery_energy_j: f64,
    /// Driver: the road load at the present speed plus a proportional pull toward the reference,
    /// F_w = F_road(v) + m·kp·(v_ref − v): a first-order approach with time constant 1/kp, no
    /// integrator tail (so that a settled run is at its equilibrium to within what the detector
    /// lets through).
    pub kp_per_s: f64,
    /// Internal step [s]; crank, stop and shift times are multiples of it.
    pub inner_step_s: f64,
    pub soc_initial: f64,
}

impl Default for StartToyParams {
    fn default() -> Self {
        StartToyParams {
            mass_kg: 1400.0,
            c0_n: 120.0,
            c2_n_s2_m2: 0.4,
            ratios: vec![14.0, 8.5, 5.8, 4.4],
            wheel_radius_m: 0.3,
            fuel_a0: 2.0e-6,
            fuel_a1: 7.0e-8,
            ice_force_max_n: 4000.0,
            crank_s: 0.5,
            start_fuel_kg: 4.0e-4,
            starter_power_w: 3000.0,
            stop_s: 0.5,
            stop_fuel_kg: 5.0e-5,
            shift_s: 0.3,
            shift_fuel_kg: 2.0e-5,
            battery_energy_j: 3.6e6 * 1.5,
            kp_per_s: 5.0,
            inner_step_s: 0.01,
            soc_initial: 0.5,
        }
    }
}

impl StartToyParams {
    /// Road load at v [N].
    pub fn road_n(&self, v: f64) -> f64 {
        if v > 0.0 {
            self.c0_n + self.c2_n_s2_m2 * v * v
        } else {
            0.0
        }
    }
    /// Engine speed in gear g (1-based) at v [rad/s].
    pub fn ice_speed(&self, gear: u32, v: f64) -> f64 {
        let i = (gear.max(1) as usize - 1).min(self.ratios.len() - 1);
        v.max(0.0) * self.ratios[i] / self.wheel_radius_m
    }
    /// Steady fuel flow of the running engine giving F at v in gear g [kg/s].
    pub fn fuel(&self, gear: u32, v: f64, f_ice: f64) -> f64 {
        self.fuel_a0 * self.ice_speed(gear, v) + self.fuel_a1 * (f_ice * v).max(0.0)
    }
    /// d soc/dt with the machine giving F_EM at v and the starter drawing `p_start` [1/s].
    pub fn soc_dot(&self, v: f64, f_em: f64, p_start: f64) -> f64 {
        -(f_em * v + p_start) / self.battery_energy_j
    }
    /// The own schedule: the highest gear whose engine speed stays above 100 rad/s, else first.
    pub fn default_gear(&self, v: f64) -> u32 {
        let mut g = 1;
        for i in 0..self.ratios.len() {
            if self.ice_speed(i as u32 + 1, v) >= 100.0 {
                g = i as u32 + 1;
            }
        }
        g
    }
}

/// f_ICE of [`StartToy`], exactly (the quasi-static model of its running engine).
impl crate::quasistatic::FuelMap for StartToyParams {
    fn fuel_kg_s(&self, gear: u32, v_mps: f64, f_ice_n: f64) -> f64 {
        if gear == 0 || gear as usize > self.ratios.len() || !(-1e-9..=self.ice_force_max_n).contains(&f_ice_n) {
            return f64::NAN;
        }
        self.fuel(gear, v_mps, f_ice_n)
    }
    fn ice_force_limits_n(&self, gear: u32, _v_mps: f64) -> Option<(f64, f64)> {
        (gear > 0 && gear as usize <= self.ratios.len()).then_some((0.0, self.ice_force_max_n))
    }
}

/// f_EM of [`StartToy`], exactly (lossless; the machine's force limited to the engine's here
/// so that the DP's control grid stays finite).
impl crate::quasistatic::SocMap for StartToyParams {
    fn soc_dot_per_s(&self, gear: u32, v_mps: f64, f_em_n: f64, _soc: f64) -> f64 {
        if gear == 0 || f_em_n.abs() > self.ice_force_max_n {
            return f64::NAN;
        }
        self.soc_dot(v_mps, f_em_n, 0.0)
    }
    fn em_force_limits_n(&self, gear: u32, _v_mps: f64, _soc: f64) -> Option<(f64, f64)> {
        (gear > 0).then_some((-self.ice_force_max_n, self.ice_force_max_n))
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum StartEngine {
    Off,
    /// Cranking, seconds left.
    Crank(f64),
    Run,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct StartToyState {
    t: f64,
    v: f64,
    f_act: f64,
    soc: f64,
    engine: StartEngine,
    gear: u32,
    /// Seconds left of a stop's and of a shift's extra fuel.
    stop_left: f64,
    shift_left: f64,
    fuel: f64,
    soc_dot: f64,
}

const START_INPUTS: [Role; 7] = [
    Role::GearRequest,
    Role::IceEnable,
    Role::SplitCommandEnable,
    Role::SplitEmForce,
    Role::SocDisturbance,
    Role::SpeedRef,
    Role::SocInitial,
];
const START_OUTPUTS: [Role; 7] = [
    Role::Gear,
    Role::IceOn,
    Role::Soc,
    Role::SocDot,
    Role::FuelFlow,
    Role::WheelSpeed,
    Role::WheelForce,
];

/// The model of [`StartToyParams`]. The engine runs only while it is enabled and the split is
/// commanded (its own controller drives electrically); the machine gives whatever the engine does
/// not, so the car's speed is the same whatever the engine does and a switch's cost is exactly the
/// parameters' (see the tests of `optimize::switching`).
pub struct StartToy {
    p: StartToyParams,
    signals: Vec<SignalInfo>,
    inputs: [f64; START_INPUTS.len()],
    s: StartToyState,
}

impl StartToy {
    pub fn new(p: StartToyParams) -> Self {
        let start = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, p.soc_initial];
        let mut signals = Vec::new();
        for (r, s0) in START_INPUTS.iter().zip(start) {
            let c = if *r == Role::SocInitial {
                Causality::Parameter
            } else {
                Causality::Input
            };
            signals.push(SignalInfo::new(r.key(), c, "", r.describe()).with_start(s0));
        }
        for r in START_OUTPUTS {
            signals.push(SignalInfo::new(r.key(), Causality::Output, "", r.describe()));
        }
        let s = StartToyState {
            t: 0.0,
            v: 0.0,
            f_act: 0.0,
            soc: p.soc_initial,
            engine: StartEngine::Off,
            gear: 1,
            stop_left: 0.0,
            shift_left: 0.0,
            fuel: 0.0,
            soc_dot: 0.0,
        };
        StartToy {
            p,
            signals,
            inputs: start,
            s,
        }
    }

    /// The spec binding every role the model has to the signal of the same name.
    pub fn spec() -> InterfaceSpec {
        let all: Vec<Role> = START_INPUTS.iter().chain(START_OUTPUTS.iter()).copied().collect();
        InterfaceSpec::identity(&all)
    }

    fn inner(&mut self, h: f64) {
        let p = &self.p;
        let [gear_req, ice_en, split_en, split_f, nu, v_ref, _] = self.inputs;
        let v = self.s.v;
        let gear = if gear_req >= 0.5 {
            (gear_req.round() as u32).clamp(1, p.ratios.len() as u32)
        } else {
            p.default_gear(v)
        };
        if gear != self.s.gear {
            self.s.gear = gear;
            if self.s.engine == StartEngine::Run {
                self.s.shift_left = p.shift_s;
            }
        }
        let want = ice_en >= 0.5 && split_en >= 0.5;
        self.s.engine = match (self.s.engine, want) {
            // `Crank(left)`: this step cranks, `left` seconds of cranking follow it
            (StartEngine::Off, true) => StartEngine::Crank(p.crank_s - h),
            (StartEngine::Crank(left), true) => {
                if left <= 1e-12 {
                    StartEngine::Run
                } else {
                    StartEngine::Crank(left - h)
                }
            }
            (StartEngine::Run, true) => StartEngine::Run,
            (StartEngine::Run, false) => {
                self.s.stop_left = p.stop_s;
                StartEngine::Off
            }
            (_, false) => StartEngine::Off,
        };
        // the driver, no limits: the machine gives whatever the engine does not
        let f_w = p.road_n(v) + p.mass_kg * p.kp_per_s * (v_ref - v);
        self.s.f_act = f_w;
        let (_f_ice, f_em, p_start, mut fuel) = match self.s.engine {
            StartEngine::Run => {
                let fi = (f_w - split_f).clamp(0.0, p.ice_force_max_n);
                (fi, f_w - fi, 0.0, p.fuel(gear, v, fi))
            }
            StartEngine::Crank(_) => (0.0, f_w, p.starter_power_w, p.start_fuel_kg / p.crank_s),
            StartEngine::Off => (0.0, f_w, 0.0, 0.0),
        };
        if self.s.stop_left > 1e-12 {
            fuel += p.stop_fuel_kg / p.stop_s;
            self.s.stop_left -= h;
        }
        if self.s.shift_left > 1e-12 {
            fuel += p.shift_fuel_kg / p.shift_s;
            self.s.shift_left -= h;
        }
        self.s.fuel = fuel;
        self.s.soc_dot = p.soc_dot(v, f_em, p_start);
        self.s.soc += (self.s.soc_dot + nu) * h;
        let a = (f_w - p.road_n(v)) / p.mass_kg;
        self.s.v = (v + a * h).max(0.0);
        self.s.t += h;
    }
}

impl DynamicModel for StartToy {
    fn identity(&self) -> ModelIdentity {
        ModelIdentity {
            name: "toy:start".to_string(),
            fingerprint: format!("{:?}", self.p),
        }
    }
    fn signals(&self) -> &[SignalInfo] {
        &self.signals
    }
    fn reset(&mut self) -> ModelResult<()> {
        *self = StartToy::new(self.p.clone());
        Ok(())
    }
    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        if signal >= START_INPUTS.len() {
            return Err(ModelError::new(format!("signal {signal} is not an input")));
        }
        self.inputs[signal] = value;
        if START_INPUTS[signal] == Role::SocInitial {
            self.s.soc = value;
        }
        Ok(())
    }
    fn get(&self, signal: usize) -> ModelResult<f64> {
        if signal < START_INPUTS.len() {
            return Ok(self.inputs[signal]);
        }
        let s = &self.s;
        Ok(match START_OUTPUTS.get(signal - START_INPUTS.len()) {
            Some(Role::Gear) => f64::from(s.gear),
            Some(Role::IceOn) => f64::from(u8::from(s.engine == StartEngine::Run)),
            Some(Role::Soc) => s.soc,
            Some(Role::SocDot) => s.soc_dot,
            Some(Role::FuelFlow) => s.fuel,
            Some(Role::WheelSpeed) => s.v,
            Some(Role::WheelForce) => s.f_act,
            _ => return Err(ModelError::new(format!("no signal {signal}"))),
        })
    }
    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return Err(ModelError::new(format!("bad step {dt_s}")));
        }
        let n = (dt_s / self.p.inner_step_s).round().max(1.0) as usize;
        let h = dt_s / n as f64;
        for _ in 0..n {
            self.inner(h);
        }
        Ok(())
    }
    fn time(&self) -> f64 {
        self.s.t
    }
    fn default_spec(&self) -> Option<InterfaceSpec> {
        Some(StartToy::spec())
    }
}
