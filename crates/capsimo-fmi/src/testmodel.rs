//! A small reference vehicle (`test:first-order`) for testing FMU export and
//! import without the full built-in vehicles: one longitudinal mass with a
//! proportional driver, an engine or battery supplying the force, a gear
//! indicator, and an optional injected failure.

use capsimo::model::{Causality, DynamicModel, ModelError, ModelIdentity, ModelResult, SavedState, SignalInfo};

const RHO_AIR_KG_M3: f64 = 1.2;
const G_MPS2: f64 = 9.81;
/// Internal integration step [s]; a communication step is cut into pieces no longer than this.
const SUBSTEP_S: f64 = 0.01;

/// Signal indices (also the FMU value references of an exported one).
pub mod sig {
    pub const SPEED_REF: usize = 0;
    pub const WHEEL_LOAD_FORCE: usize = 1;
    pub const SLOPE_REF: usize = 2;
    pub const ICE_ENABLE: usize = 3;
    pub const MASS: usize = 4;
    pub const SOC_INITIAL: usize = 5;
    pub const FAULT_TIME: usize = 6;
    pub const WHEEL_SPEED: usize = 7;
    pub const WHEEL_FORCE: usize = 8;
    pub const FUEL_FLOW: usize = 9;
    pub const SOC: usize = 10;
    pub const GEAR: usize = 11;
    pub const SOC_DOT: usize = 12;
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    time_s: f64,
    v_mps: f64,
    soc: f64,
    fw_n: f64,
    fuel_kg_s: f64,
    soc_dot: f64,
}

/// The reference vehicle. Dynamics: m·dv/dt = F_w − F_load − ½ρ·CdA·v² − m·g·(sin α + c_r·cos α)
/// with F_w = clamp(k_p·m·(v_r − v), ±F_max); the engine (if enabled) or the battery supplies F_w·v.
/// Fault injection: when `fault_time_s` ≥ 0, a step that reaches it fails.
pub struct FirstOrderVehicle {
    signals: Vec<SignalInfo>,
    inputs: [f64; 7],
    s: State,
}

impl Default for FirstOrderVehicle {
    fn default() -> Self {
        Self::new()
    }
}

impl FirstOrderVehicle {
    pub fn new() -> Self {
        use Causality::*;
        let signals = vec![
            SignalInfo::new("speed_ref", Input, "m/s", "reference speed").with_start(0.0),
            SignalInfo::new("wheel_load_force", Input, "N", "external load force at the wheels").with_start(0.0),
            SignalInfo::new("slope_ref", Input, "rad", "road slope, positive uphill").with_start(0.0),
            SignalInfo::new("ice_enable", Input, "1", "1 = engine supplies the force, 0 = battery").with_start(1.0),
            SignalInfo::new("mass_kg", Parameter, "kg", "vehicle mass").with_start(1500.0),
            SignalInfo::new("soc_initial", Parameter, "1", "state of charge at reset").with_start(0.6),
            SignalInfo::new(
                "fault_time_s",
                Parameter,
                "s",
                "fail the step reaching this time (<0: never)",
            )
            .with_start(-1.0),
            SignalInfo::new("wheel_speed", Output, "m/s", "vehicle speed"),
            SignalInfo::new("wheel_force", Output, "N", "traction force at the wheels"),
            SignalInfo::new("fuel_flow", Output, "kg/s", "fuel mass flow"),
            SignalInfo::new("soc", Output, "1", "battery state of charge"),
            SignalInfo::new("gear", Output, "1", "gear indicator 1..5"),
            SignalInfo::new("soc_dot", Output, "1/s", "d soc/dt"),
        ];
        let mut m = FirstOrderVehicle {
            signals,
            inputs: [0.0, 0.0, 0.0, 1.0, 1500.0, 0.6, -1.0],
            s: State {
                time_s: 0.0,
                v_mps: 0.0,
                soc: 0.6,
                fw_n: 0.0,
                fuel_kg_s: 0.0,
                soc_dot: 0.0,
            },
        };
        m.reset_state();
        m
    }

    fn reset_state(&mut self) {
        self.s = State {
            time_s: 0.0,
            v_mps: 0.0,
            soc: self.inputs[sig::SOC_INITIAL],
            fw_n: 0.0,
            fuel_kg_s: 0.0,
            soc_dot: 0.0,
        };
    }

    /// (dv/dt, F_w, fuel flow, d soc/dt) at speed `v`.
    fn rates(&self, v: f64) -> (f64, f64, f64, f64) {
        let m = self.inputs[sig::MASS];
        let (vr, fl, alpha, ice) = (
            self.inputs[sig::SPEED_REF],
            self.inputs[sig::WHEEL_LOAD_FORCE],
            self.inputs[sig::SLOPE_REF],
            self.inputs[sig::ICE_ENABLE],
        );
        let f_max = 4.0 * m;
        let fw = (0.8 * m * (vr - v)).clamp(-f_max, f_max);
        let drag = 0.5 * RHO_AIR_KG_M3 * 0.7 * v * v.abs();
        let grade = m * G_MPS2 * (alpha.sin() + 0.01 * alpha.cos() * v.signum());
        let dv = (fw - fl - drag - grade) / m;
        let p_w = fw * v;
        let (fuel, soc_dot) = if ice >= 0.5 {
            ((p_w.max(0.0) + 500.0) / (0.3 * 43.0e6), 0.0)
        } else {
            (0.0, -p_w / 0.9 / (1.5e3 * 3600.0 * 10.0))
        };
        (dv, fw, fuel, soc_dot)
    }
}

impl DynamicModel for FirstOrderVehicle {
    fn identity(&self) -> ModelIdentity {
        ModelIdentity {
            name: "test:first-order".into(),
            fingerprint: "first-order-v1".into(),
        }
    }

    fn signals(&self) -> &[SignalInfo] {
        &self.signals
    }

    fn reset(&mut self) -> ModelResult<()> {
        for (i, s) in self.signals.iter().enumerate().take(self.inputs.len()) {
            self.inputs[i] = s.start.unwrap_or(0.0);
        }
        self.reset_state();
        Ok(())
    }

    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        if signal >= self.inputs.len() {
            return Err(ModelError::new(format!("signal {signal} is not settable")));
        }
        if !value.is_finite() {
            return Err(ModelError::new(format!(
                "{} = {value} is not finite",
                self.signals[signal].name
            )));
        }
        if signal == sig::MASS && value <= 0.0 {
            return Err(ModelError::new(format!("mass_kg = {value} must be positive")));
        }
        self.inputs[signal] = value;
        if signal == sig::SOC_INITIAL && self.s.time_s == 0.0 {
            self.s.soc = value;
        }
        Ok(())
    }

    fn get(&self, signal: usize) -> ModelResult<f64> {
        Ok(match signal {
            i if i < self.inputs.len() => self.inputs[i],
            sig::WHEEL_SPEED => self.s.v_mps,
            sig::WHEEL_FORCE => self.s.fw_n,
            sig::FUEL_FLOW => self.s.fuel_kg_s,
            sig::SOC => self.s.soc,
            sig::GEAR => (1.0 + (self.s.v_mps / 8.0).floor()).clamp(1.0, 5.0),
            sig::SOC_DOT => self.s.soc_dot,
            _ => return Err(ModelError::new(format!("signal index {signal} out of range"))),
        })
    }

    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(ModelError::new(format!("step {dt_s} s must be positive")));
        }
        let fault = self.inputs[sig::FAULT_TIME];
        if fault >= 0.0 && self.s.time_s + dt_s >= fault {
            return Err(ModelError::new(format!(
                "injected fault: fault_time_s = {fault} reached at t = {} s",
                self.s.time_s + dt_s
            )));
        }
        let n = (dt_s / SUBSTEP_S).ceil().max(1.0) as usize;
        let h = dt_s / n as f64;
        for _ in 0..n {
            // Classical RK4 on v; soc follows with the same stages.
            let v = self.s.v_mps;
            let (k1, _, _, s1) = self.rates(v);
            let (k2, _, _, s2) = self.rates(v + 0.5 * h * k1);
            let (k3, _, _, s3) = self.rates(v + 0.5 * h * k2);
            let (k4, _, _, s4) = self.rates(v + h * k3);
            self.s.v_mps = v + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            self.s.soc += h / 6.0 * (s1 + 2.0 * s2 + 2.0 * s3 + s4);
        }
        self.s.time_s += dt_s;
        let (_, fw, fuel, soc_dot) = self.rates(self.s.v_mps);
        self.s.fw_n = fw;
        self.s.fuel_kg_s = fuel;
        self.s.soc_dot = soc_dot;
        Ok(())
    }

    fn time(&self) -> f64 {
        self.s.time_s
    }

    fn can_save_state(&self) -> bool {
        true
    }

    fn save_state(&mut self) -> ModelResult<SavedState> {
        Ok(SavedState(Box::new((self.s, self.inputs))))
    }

    fn restore_state(&mut self, state: &SavedState) -> ModelResult<()> {
        let (s, inputs) = state
            .0
            .downcast_ref::<(State, [f64; 7])>()
            .ok_or_else(|| ModelError::new("saved state is not of test:first-order"))?;
        self.s = *s;
        self.inputs = *inputs;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracks_reference_and_restores_state() {
        let mut m = FirstOrderVehicle::new();
        m.set(sig::SPEED_REF, 10.0).unwrap();
        for _ in 0..200 {
            m.step(0.1).unwrap();
        }
        let v = m.get(sig::WHEEL_SPEED).unwrap();
        assert!((v - 10.0).abs() < 0.5, "v = {v}");
        assert!(m.get(sig::FUEL_FLOW).unwrap() > 0.0);
        let t = m.time();
        let snap = m.save_state().unwrap();
        m.step(1.0).unwrap();
        m.restore_state(&snap).unwrap();
        assert_eq!(m.get(sig::WHEEL_SPEED).unwrap(), v);
        assert_eq!(m.time(), t);
        m.set(sig::FAULT_TIME, 20.5).unwrap();
        assert!(m.step(1.0).unwrap_err().0.contains("injected fault"));
    }
}
