//! The engine: fuel model (a measured map, that map resized by displacement and peak power
//! on the Willans line, or FASTSim's 1-D efficiency over the fraction of peak power),
//! full-load and closed-throttle torque with a rev limiter, brake-torque lag, idle speed,
//! fuel cut-off on overrun, and the slot for a thermal model.

use crate::check::Check;
use crate::tables::{fclamp, fmax, Uniform1, Uniform2, UniformPair};
use crate::Error;
use serde::{Deserialize, Serialize};

/// rad/s per rpm.
pub const RPM: f64 = std::f64::consts::PI / 30.0;
/// Speed band below the engine map's top speed over which the rev limiter cuts the torque [rad/s].
pub const REV_BAND: f64 = 20.0;

/// Which closed-throttle (motoring) torque the engine has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClosedThrottle {
    /// Heywood's total friction mean effective pressure for SI engines plus closed-throttle pumping.
    HeywoodFmep,
    /// ADVISOR's JDMA correlation from the data file (reaches −150 N·m at 6000 rpm).
    AdvisorJdma,
}

/// Where the engine's fuel rate comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EngineModel {
    /// The fuel map and limits as measured, scaled in torque by `torque_scale`.
    #[default]
    Map,
    /// The map resized to `displacement_l` and `peak_power_kw` (see [`EngineParams`]).
    Willans,
    /// FASTSim's 1-D efficiency over the fraction of peak power (`efficiency_csv`).
    #[serde(rename = "fastsim_1d")]
    Fastsim1d,
}

/// Thermal state of the engine: the slot a warm-up model plugs into.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EngineThermal {
    /// Fully warm (the maps are hot-engine data): no thermal state.
    #[default]
    Hot,
}

/// Engine parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EngineParams {
    /// The fuel model.
    #[serde(default)]
    pub model: EngineModel,
    /// User fuel map CSV (columns as the bundled FC_SI95 file); `None` = bundled.
    pub fuel_map_csv: Option<String>,
    /// User torque-limit CSV; `None` = bundled.
    pub torque_limits_csv: Option<String>,
    /// Scale on torque and fuel rate [1] (> 0), `map` model only.
    pub torque_scale: f64,
    /// Displacement [l]: the closed-throttle (friction) torque, and for `willans` the size.
    pub displacement_l: f64,
    /// Displacement of the engine the map was measured on [l] (`willans`; 1.9 for the
    /// bundled Saturn map).
    #[serde(default = "default_map_displacement")]
    pub map_displacement_l: f64,
    /// Peak brake power [kW] (`willans` and `fastsim_1d`).
    #[serde(default)]
    pub peak_power_kw: Option<f64>,
    /// Efficiency-versus-power-fraction CSV (`fastsim_1d`); `None` = the bundled FASTSim file.
    #[serde(default)]
    pub efficiency_csv: Option<String>,
    /// Column of that file (`fastsim_1d`): `eff_SI_default_frac` (the default),
    /// `eff_Atkinson_2016_Prius_frac`, `eff_Atkinson_2022_Yaris_hybrid_frac`.
    #[serde(default = "default_efficiency_column")]
    pub efficiency_column: String,
    pub inertia_kg_m2: f64,
    pub idle_speed_rpm: f64,
    /// Fuel is cut on overrun (when off, the engine stays fuelled at closed throttle).
    #[serde(default = "default_true")]
    pub fuel_cut_off: bool,
    /// Fuel is cut on overrun only above this speed [rpm].
    pub fuel_cut_min_rpm: f64,
    /// First-order lag of the brake torque [s].
    pub torque_lag_s: f64,
    pub closed_throttle: ClosedThrottle,
    /// Closed-throttle pumping added to the friction MEP [bar] (HeywoodFmep only).
    pub pumping_mep_bar: f64,
    pub fuel_density_kg_l: f64,
    pub fuel_lhv_j_kg: f64,
    /// Thermal model (`hot`: a fully warm engine).
    #[serde(default)]
    pub thermal: EngineThermal,
}

fn default_map_displacement() -> f64 {
    1.9
}

fn default_efficiency_column() -> String {
    "eff_SI_default_frac".to_string()
}

fn default_true() -> bool {
    true
}

impl EngineParams {
    pub fn validate(&self, origin: &str) -> Result<(), Error> {
        let c = Check::new(origin, "engine");
        c.open("torque_scale", self.torque_scale, 0.0, 100.0)?;
        c.open("displacement_l", self.displacement_l, 0.0, 30.0)?;
        c.open("map_displacement_l", self.map_displacement_l, 0.0, 30.0)?;
        c.open("inertia_kg_m2", self.inertia_kg_m2, 0.0, 10.0)?;
        c.open("idle_speed_rpm", self.idle_speed_rpm, 300.0, 2000.0)?;
        c.open("fuel_cut_min_rpm", self.fuel_cut_min_rpm, self.idle_speed_rpm, 6000.0)?;
        c.open("torque_lag_s", self.torque_lag_s, 0.02, 2.0)?;
        c.from("pumping_mep_bar", self.pumping_mep_bar, 0.0, 5.0)?;
        c.open("fuel_density_kg_l", self.fuel_density_kg_l, 0.3, 1.5)?;
        c.open("fuel_lhv_j_kg", self.fuel_lhv_j_kg, 1e6, 2e8)?;
        match (self.model, self.peak_power_kw) {
            (EngineModel::Map, Some(_)) => Err(c.bad(
                "peak_power_kw",
                "applies to model = \"willans\" or \"fastsim_1d\"; the map model is scaled by torque_scale",
            )),
            (EngineModel::Willans | EngineModel::Fastsim1d, None) => Err(c.bad(
                "peak_power_kw",
                "model = \"willans\" and \"fastsim_1d\" need the peak power",
            )),
            (EngineModel::Willans | EngineModel::Fastsim1d, Some(p)) => {
                if self.torque_scale != 1.0 {
                    return Err(c.bad(
                        "torque_scale",
                        "only the map model is scaled by torque_scale; size this engine by peak_power_kw (and displacement_l)",
                    ));
                }
                c.open("peak_power_kw", p, 0.0, 2000.0)
            }
            (EngineModel::Map, None) => Ok(()),
        }?;
        if self.model != EngineModel::Fastsim1d && self.efficiency_csv.is_some() {
            return Err(c.bad("efficiency_csv", "applies to model = \"fastsim_1d\" only"));
        }
        Ok(())
    }
}

/// Where the fuel rate comes from, ready for the hot loop.
#[derive(Debug, Clone)]
pub enum FuelModel {
    /// Fuel mass rate [kg/s] over (ω [rad/s], T [N·m]), T from 0 (extrapolated) to the top.
    Map(Uniform2),
    /// Efficiency over the brake power's fraction of peak power: ṁ = P/(η(P/P_max)·LHV).
    PowerFraction {
        efficiency: Uniform1,
        inv_p_max_w: f64,
        inv_lhv: f64,
    },
}

/// The engine, built from its parameters and data.
#[derive(Debug, Clone)]
pub struct Engine {
    pub fuel: FuelModel,
    /// Wide-open-throttle torque [N·m] over ω.
    pub max_torque_nm: Uniform1,
    /// Closed-throttle torque over engine speed (negative, 0 for the 1-D model) [N·m].
    pub t_ct: Uniform1,
    /// Full-load and closed-throttle torque together, when both are on one grid.
    pub lim: Option<UniformPair>,
    pub speed_min_rad_s: f64,
    pub speed_max_rad_s: f64,
    /// Peak brake torque over the speed range [N·m].
    pub peak_torque_nm: f64,
    /// Rated engine power, max of T_max(ω)·ω [W]: the scale of the shift schedule's pedal.
    pub p_rated_w: f64,
    pub inertia_kg_m2: f64,
    pub inv_je: f64,
    pub inv_lag: f64,
    pub w_idle: f64,
    pub fuel_cut_off: bool,
    /// Fuel cut-off only above this speed [rad/s].
    pub fuel_cut_min_rad_s: f64,
    pub lhv_j_kg: f64,
    /// Zero-load fuel at idle [kg/s] (map models): the closed-throttle fuelling per cycle
    /// when fuel cut-off is off.
    pub idle_fuel_kg_s: f64,
}

/// The engine's torque limits at one speed [N·m].
#[derive(Debug, Clone, Copy)]
pub struct EngineLimits {
    /// Full load after the rev limiter (closed throttle when not running).
    pub t_max: f64,
    /// Closed-throttle torque (≤ 0).
    pub t_ct: f64,
    /// max(t_max, t_ct).
    pub t_top: f64,
}

/// Operating mode of the engine (a discrete state).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EngineMode {
    Off,
    Crank,
    Run,
}

/// The engine's discrete state (its speed and lagged brake torque are continuous states).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineState {
    pub mode: EngineMode,
    /// Fuel cut on overrun is active.
    pub fuel_cut: bool,
    /// When the engine last changed between off and on [s] (HEV dwell).
    pub t_mode_change: f64,
}

impl Engine {
    /// Heywood (1988) eq. 13.15, SI engines 0.85–2 L: tfmep [bar] = 0.97 + 0.15 N + 0.05 N²
    /// (N in 1000 rpm), plus closed-throttle pumping; torque = −mep·V_d/(4π)·`scale`.
    pub fn heywood_closed_throttle(displacement_l: f64, pumping_mep_bar: f64, scale: f64) -> Uniform1 {
        let vd = displacement_l * 1e-3;
        let ws: Vec<f64> = (0..=70).map(|k| k as f64 * 10.0).collect();
        let ts: Vec<f64> = ws
            .iter()
            .map(|w| {
                let n = w / RPM / 1000.0;
                let mep = 0.97 + 0.15 * n + 0.05 * n * n + pumping_mep_bar;
                -mep * 1e5 * vd / (4.0 * std::f64::consts::PI) * scale
            })
            .collect();
        Uniform1::resample(&ws, &ts, ws.len())
    }

    /// Assemble the engine from its fuel model, full-load curve and closed-throttle torque.
    pub fn assemble(
        p: &EngineParams,
        fuel: FuelModel,
        max_torque_nm: Uniform1,
        t_ct: Uniform1,
        limits: (f64, f64, f64),
    ) -> Self {
        let (speed_min_rad_s, speed_max_rad_s, peak_torque_nm) = limits;
        let p_rated_w = (0..=400)
            .map(|i| {
                let w = speed_min_rad_s + (speed_max_rad_s - speed_min_rad_s) * f64::from(i) / 400.0;
                max_torque_nm.eval(w) * w
            })
            .fold(1.0, f64::max);
        let lim = max_torque_nm
            .same_grid(&t_ct)
            .then(|| UniformPair::zip(&max_torque_nm, &t_ct));
        let w_idle = p.idle_speed_rpm * RPM;
        let idle_fuel_kg_s = match &fuel {
            FuelModel::Map(m) => m.eval(w_idle, 0.0),
            FuelModel::PowerFraction { .. } => 0.0,
        };
        Engine {
            fuel,
            max_torque_nm,
            t_ct,
            lim,
            speed_min_rad_s,
            speed_max_rad_s,
            peak_torque_nm,
            p_rated_w,
            inertia_kg_m2: p.inertia_kg_m2,
            inv_je: 1.0 / p.inertia_kg_m2,
            inv_lag: 1.0 / p.torque_lag_s,
            w_idle,
            fuel_cut_off: p.fuel_cut_off,
            fuel_cut_min_rad_s: p.fuel_cut_min_rpm * RPM,
            lhv_j_kg: p.fuel_lhv_j_kg,
            idle_fuel_kg_s,
        }
    }

    /// Closed-throttle torque at `we`, faded to zero below 10 rad/s.
    #[inline]
    pub fn closed_throttle(&self, we: f64) -> f64 {
        self.t_ct.eval(we) * fclamp(we * 0.1, 0.0, 1.0)
    }

    /// Torque limits at `we`; not running, the engine gives its closed-throttle torque only.
    /// The rev limiter fades full load to closed throttle over the last `REV_BAND` below the
    /// top of the map, so no load can hold the engine above it.
    #[inline(always)]
    pub fn limits(&self, we: f64, running: bool) -> EngineLimits {
        let (t_max, t_ct) = match (&self.lim, running) {
            (Some(lim), true) => {
                let (t_max, t_ct) = lim.eval(we);
                (t_max, t_ct * fclamp(we * 0.1, 0.0, 1.0))
            }
            _ => {
                let t_ct = self.closed_throttle(we);
                (if running { self.max_torque_nm.eval(we) } else { t_ct }, t_ct)
            }
        };
        let rev = fclamp((self.speed_max_rad_s - we) * (1.0 / REV_BAND), 0.0, 1.0);
        let t_max = t_ct + (t_max - t_ct) * rev;
        EngineLimits {
            t_max,
            t_ct,
            t_top: fmax(t_max, t_ct),
        }
    }

    /// The lowest brake torque the engine gives while fuelled at closed throttle (fuel
    /// cut-off off) at `we` with accessory torque `t_aux` on its shaft. Map engines: the
    /// closed throttle admits about the idle air per cycle, so the fuel is the idle fuelling
    /// scaled with speed, and the torque lies on the Willans line between the motoring torque
    /// (no fuel) and zero load. The 1-D model has no friction or pumping model (FASTSim's has
    /// none): fuelled, it drives its accessories and takes nothing from the driveline.
    #[inline]
    pub fn fired_floor(&self, we: f64, t_ct: f64, t_aux: f64) -> f64 {
        match &self.fuel {
            FuelModel::Map(m) => {
                let f0 = m.eval(we, 0.0);
                let f_floor = self.idle_fuel_kg_s * we / self.w_idle;
                if f0 > 0.0 && f_floor < f0 {
                    t_ct * (1.0 - f_floor / f0)
                } else {
                    0.0
                }
            }
            FuelModel::PowerFraction { .. } => t_aux,
        }
    }

    /// Fuel mass rate [kg/s] at speed `we` and brake torque `te` (`t_ct` the closed-throttle
    /// torque at `we`). Below zero brake torque it follows the Willans line: fuelling falls
    /// linearly from its zero-torque value to nothing at the closed-throttle torque, so any
    /// torque in [t_ct, t_max] has a fuel flow continuous in torque.
    #[inline(always)]
    pub fn fuel_rate(&self, we: f64, te: f64, t_ct: f64) -> f64 {
        match &self.fuel {
            FuelModel::Map(map) => {
                let f0 = map.eval(we, fmax(te, 0.0));
                if te < 0.0 && t_ct < 0.0 {
                    f0 * fclamp((te - t_ct) / -t_ct, 0.0, 1.0)
                } else {
                    f0
                }
            }
            FuelModel::PowerFraction {
                efficiency,
                inv_p_max_w,
                inv_lhv,
            } => {
                let p = fmax(te * we, 0.0);
                if p > 0.0 {
                    p / efficiency.eval(p * inv_p_max_w) * inv_lhv
                } else {
                    0.0
                }
            }
        }
    }
}
