//! The built-in dynamic vehicle, composed of the components in `crate::components`:
//! longitudinal dynamics with reflected rotating inertias, driver, engine, launch device
//! (clutch, torque converter with lock-up, or FASTSim's ideal launch), gearbox and final drive, friction brakes and,
//! for the parallel HEV, a machine on the gearbox input, a battery and the model's own
//! power-split controller; integrated by fixed-step RK4 or adaptive Dormand–Prince 5(4),
//! with discrete events between internal steps.
//!
//! Topology (parallel, "P2"): engine — launch clutch — [machine] — gearbox — final drive —
//! wheels. The conventional car is the same without machine and battery; with a torque
//! converter in place of the clutch it has an automatic gearbox.
//!
//! * `state`: the continuous state (named fields) and the solvers' field-wise arithmetic;
//! * `deriv`: the right-hand side, one function per stage of the power flow;
//! * `events`: gear, clutch/lock-up, engine on/off and fuel cut-off between steps;
//! * `solver`: RK4 and Dormand–Prince steps and the communication step;
//! * `signals`: the signal table and the `DynamicModel` implementation.

mod deriv;
mod events;
mod signals;
mod solver;
pub(crate) mod state;

use crate::components::battery::{Battery, Pack};
use crate::components::body::Body;
use crate::components::clutch::{CouplingMode, CouplingState};
use crate::components::driver::Driver;
use crate::components::engine::{Engine, EngineMode, EngineState};
use crate::components::gearbox::{Gearbox, GearboxLosses, GearboxState};
use crate::components::hev::HevControl;
use crate::components::machine::Machine;
use crate::components::torque_converter::TorqueConverter;
use crate::params::VehicleParams;
use capsimo::model::SignalInfo;
pub(crate) use signals::roles;
use signals::Sig;
use state::X;

/// Model version: part of the identity fingerprint.
pub const MODEL_VERSION: &str = "capsimo-vehicles/7";

/// Engine speed controller gain [N·m/(rad/s)] (idle, launch, synchronisation).
const K_GOV: f64 = 1.0;

/// Inputs as last set (SI).
#[derive(Debug, Clone, Copy)]
struct Inputs {
    speed_ref: f64,
    slope: f64,
    sin_a: f64,
    cos_a: f64,
    f_load: f64,
    gear_req: f64,
    ice_en: bool,
    em_en: bool,
    brk_en: bool,
    soc_dist: f64,
    fuel_add: f64,
    split_en: bool,
    split_f: f64,
    soc_initial: f64,
}

impl Inputs {
    /// Every input at its start value: at rest on a flat road, no load, everything enabled,
    /// the model's own shift schedule and split controller.
    fn start(soc_initial: f64) -> Self {
        Inputs {
            speed_ref: 0.0,
            slope: 0.0,
            sin_a: 0.0,
            cos_a: 1.0,
            f_load: 0.0,
            gear_req: 0.0,
            ice_en: true,
            em_en: true,
            brk_en: true,
            soc_dist: 0.0,
            fuel_add: 0.0,
            split_en: false,
            split_f: 0.0,
            soc_initial,
        }
    }
}

/// Everything the derivative computes on the way, for outputs and events.
#[derive(Debug, Clone, Copy, Default)]
struct Out {
    f_w: f64,
    f_road: f64,
    f_dem: f64,
    t_in_req: f64,
    te: f64,
    tm: f64,
    w_in: f64,
    fuel: f64,
    v_batt: f64,
    i_batt: f64,
    p_bus: f64,
    soc_dot: f64,
    f_brk: f64,
    accel: f64,
    brake_pedal: f64,
    slip: f64,
    power_limited: bool,
}

/// The discrete state (changes only between internal steps).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Disc {
    gearbox: GearboxState,
    coupling: CouplingState,
    engine: EngineState,
}

/// Everything that evolves: time, continuous and discrete state, inputs and caches.
#[derive(Debug, Clone, Copy)]
struct St {
    t: f64,
    x: X,
    d: Disc,
    inp: Inputs,
    a_ff: f64,
    v_ref_prev: f64,
    h: f64,
    out: Out,
    ke0: f64,
    /// The battery pack at the soc of the current internal step's start: frozen within a
    /// step (soc moves < 1e-4 in 10 ms), so each stage stays consistent.
    pack: Pack,
    /// Driver's road-load estimate at the reference [N]: depends on inputs only.
    f_est: f64,
}

/// The HEV's electric parts, present for the parallel model.
#[derive(Debug, Clone)]
struct Electric {
    machine: Machine,
    battery: Battery,
    hev: HevControl,
}

/// What couples the engine to the gearbox.
#[derive(Debug, Clone)]
enum Launch {
    /// A friction clutch (manual gearbox; the P2 HEV's clutch).
    Clutch(crate::components::clutch::ClutchParams),
    /// A torque converter with lock-up clutch (automatic gearbox).
    Converter(TorqueConverter),
    /// FASTSim's lossless launch (`crate::components::ideal_launch`).
    Ideal,
}

/// The parsed component data a vehicle is built from (see `crate::build`).
pub(crate) struct Parts {
    pub engine: Engine,
    pub losses: GearboxLosses,
    pub converter: Option<TorqueConverter>,
    pub electric: Option<(crate::tables::MachineTables, crate::tables::CellTables)>,
}

/// A built-in vehicle model (conventional, automatic or parallel HEV).
#[derive(Debug, Clone)]
pub struct Vehicle {
    name: String,
    fingerprint: String,
    params: VehicleParams,
    body: Body,
    driver: Driver,
    engine: Engine,
    launch: Launch,
    gearbox: Gearbox,
    el: Option<Electric>,
    /// Accessory power [W].
    aux_w: f64,
    signals: Vec<SignalInfo>,
    kinds: Vec<Sig>,
    st: St,
}

impl Vehicle {
    /// Compose the vehicle from its validated parameters and parsed data.
    pub(crate) fn new(name: &str, fingerprint: String, params: VehicleParams, parts: Parts) -> Self {
        let p = &params;
        let el = match (parts.electric, &p.machine, &p.battery, &p.hev) {
            (Some((mc, cell)), Some(m), Some(b), Some(h)) => Some(Electric {
                machine: Machine::new(mc, m),
                battery: Battery::new(cell, b),
                hev: HevControl::new(h),
            }),
            _ => None,
        };
        let body = Body::new(&p.body);
        let driver = Driver::new(&p.driver, &body);
        let mut engine = parts.engine;
        let (launch, j_turbine) = match parts.converter {
            Some(tc) => {
                // the impeller turns with the engine, the turbine with the gearbox input
                let tcp = p.torque_converter.clone().unwrap_or_default();
                engine.inertia_kg_m2 += tcp.impeller_inertia_kg_m2;
                engine.inv_je = 1.0 / engine.inertia_kg_m2;
                (Launch::Converter(tc), tcp.turbine_inertia_kg_m2)
            }
            None if p.ideal_launch.is_some() => (Launch::Ideal, 0.0),
            None => (
                Launch::Clutch(p.clutch.clone().unwrap_or_else(crate::params::default_clutch)),
                0.0,
            ),
        };
        let j_in = p.gearbox.input_inertia_kg_m2 + el.as_ref().map_or(0.0, |e| e.machine.inertia_kg_m2) + j_turbine;
        let gearbox = Gearbox::new(
            &p.gearbox,
            &p.final_drive,
            &parts.losses,
            p.body.wheel_radius_m,
            body.mass_kg + body.wheel_mass_kg,
            j_in,
            engine.inertia_kg_m2,
        );
        let soc0 = p.battery.as_ref().map_or(0.0, |b| b.soc_initial);
        let (signals, kinds) = signals::signal_table(el.is_some(), soc0);
        let st = St {
            t: 0.0,
            x: X::default(),
            d: Self::start_disc(false),
            inp: Inputs::start(soc0),
            a_ff: 0.0,
            v_ref_prev: 0.0,
            h: p.solver.step_s,
            out: Out::default(),
            ke0: 0.0,
            pack: Pack::IDLE,
            f_est: 0.0,
        };
        let mut v = Vehicle {
            name: name.to_string(),
            fingerprint,
            aux_w: p.accessories.power_w,
            params,
            body,
            driver,
            engine,
            launch,
            gearbox,
            el,
            signals,
            kinds,
            st,
        };
        v.do_reset();
        v
    }

    /// The parameters this instance was built with.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// The discrete state at reset: first gear, clutch open (a converter transmits), the
    /// engine running (conventional, hot start) or off (HEV).
    fn start_disc(hev: bool) -> Disc {
        Disc {
            gearbox: GearboxState {
                gear: 1,
                t_last_shift: -1e9,
            },
            coupling: CouplingState {
                mode: CouplingMode::Open,
                last_slip: 0.0,
                lockable_since: None,
            },
            engine: EngineState {
                mode: if hev { EngineMode::Off } else { EngineMode::Run },
                fuel_cut: false,
                t_mode_change: -1e9,
            },
        }
    }

    fn do_reset(&mut self) {
        let soc0 = self.params.battery.as_ref().map_or(0.0, |b| b.soc_initial);
        let hev = self.el.is_some();
        // a converter (or the ideal device) always couples: it starts slipping
        let converter = matches!(self.launch, Launch::Converter(_) | Launch::Ideal);
        let st = &mut self.st;
        st.t = 0.0;
        st.x = X::default();
        st.inp = Inputs::start(soc0);
        st.x.dy.soc = soc0;
        // hot start: the conventional engine idles; the HEV starts with the engine off
        st.x.dy.engine_rad_s = if hev { 0.0 } else { self.engine.w_idle };
        st.d = Self::start_disc(hev);
        if converter {
            st.d.coupling.mode = CouplingMode::Slip;
        }
        st.a_ff = 0.0;
        st.v_ref_prev = 0.0;
        st.h = self.params.solver.step_s;
        let x = st.x;
        let d = st.d;
        self.refresh_out();
        self.st.ke0 = self.kinetic(&x, &d);
    }

    /// Mass of everything that moves with the wheels (incl. reflected inertias).
    #[inline]
    fn m_eff(&self, d: &Disc) -> f64 {
        self.gearbox.gears[d.gearbox.gear - 1].m_eff[usize::from(d.coupling.mode == CouplingMode::Locked)]
    }

    /// Kinetic energy of the vehicle and every rotating part [J].
    fn kinetic(&self, x: &X, d: &Disc) -> f64 {
        let v = x.dy.v_mps;
        let we = x.dy.engine_rad_s;
        let mut ke = 0.5 * self.m_eff(d) * v * v;
        if d.coupling.mode != CouplingMode::Locked {
            ke += 0.5 * self.engine.inertia_kg_m2 * we * we;
        }
        ke
    }
}
