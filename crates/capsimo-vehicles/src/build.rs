//! Building a vehicle: validated parameters and the component data they name (bundled or
//! user files) parsed into the components, the model's identity fingerprint, and the list of
//! components with the signals and roles each provides (for `capsimo check-model`).

use crate::components::engine::{ClosedThrottle, Engine, EngineModel, FuelModel};
use crate::components::gearbox::{GearboxEfficiency, GearboxLosses};
use crate::components::torque_converter::TorqueConverter;
use crate::tables::{CellTables, Csv, EngineTables, GearboxTables, MachineTables, Uniform1};
use crate::vehicle::{roles, Parts, Vehicle, MODEL_VERSION};
use crate::{Error, VehicleParams};
use capsimo::model::{DynamicModel, Role};
use sha2::{Digest, Sha256};

pub(crate) const ENGINE_MAP: &str = include_str!("../data/engine_SI95_saturn19_fuel_map.csv");
pub(crate) const ENGINE_LIM: &str = include_str!("../data/engine_SI95_saturn19_torque_limits.csv");
pub(crate) const ENGINE_1D: &str = include_str!("../data/engine_fastsim_1d_eff_vs_power_fraction.csv");
pub(crate) const GEARBOX: &str = include_str!("../data/gearbox_5spd_saturn_eff_map.csv");
pub(crate) const CONVERTER: &str = include_str!("../data/torque_converter_ADVISOR_auto4.csv");
pub(crate) const MOTOR_MAP: &str = include_str!("../data/motor_PM49_honda_eff_map.csv");
pub(crate) const MOTOR_LIM: &str = include_str!("../data/motor_PM49_honda_torque_limits.csv");
const CELL: &str = include_str!("../data/battery_LI7_saft6Ah_cell_ocv_rint.csv");

/// The text of a user data file, or the bundled one; with the name errors give it.
fn load(path: &Option<String>, bundled: &'static str, bundled_name: &str) -> Result<(String, String), Error> {
    match path {
        None => Ok((bundled.to_string(), format!("bundled {bundled_name}"))),
        Some(p) => std::fs::read_to_string(p)
            .map(|t| (t, p.clone()))
            .map_err(|source| Error::Io {
                file: p.clone(),
                source,
            }),
    }
}

/// Build a built-in model. `name` is `conventional` or `parallel` (a `builtin:` prefix is
/// accepted); `params` overrides the defaults ([`VehicleParams::defaults_for`]) and must be
/// of the same kind (machine/battery present exactly for `parallel`).
pub fn builtin(name: &str, params: Option<&VehicleParams>) -> Result<Box<dyn DynamicModel>, Error> {
    Ok(Box::new(build(name, params)?))
}

/// Like [`builtin`], returning the concrete type.
pub fn build(name: &str, params: Option<&VehicleParams>) -> Result<Vehicle, Error> {
    let short = name.strip_prefix("builtin:").unwrap_or(name);
    let defaults = VehicleParams::defaults_for(short).ok_or_else(|| Error::UnknownModel(name.to_string()))?;
    let p = params.cloned().unwrap_or(defaults);
    let origin = format!("builtin:{short} parameters");
    p.validate(&origin)?;
    let hev = short == "parallel";
    if hev != p.machine.is_some() {
        return Err(Error::Param {
            file: origin,
            field: "machine".into(),
            message: if hev {
                "the parallel HEV needs [machine], [battery] and [hev]".into()
            } else {
                "the conventional car has no [machine], [battery] or [hev]".into()
            },
        });
    }
    let mut hasher = Sha256::new();
    hasher.update(MODEL_VERSION.as_bytes());
    hasher.update(short.as_bytes());
    hasher.update(toml::to_string(&p).unwrap_or_default().as_bytes());
    let engine = engine(&p, &mut hasher)?;
    let losses = gearbox_losses(&p, engine.speed_max_rad_s, &mut hasher)?;
    let converter = match &p.torque_converter {
        Some(tc) => {
            let (text, o) = load(&tc.characteristic_csv, CONVERTER, "torque_converter_ADVISOR_auto4.csv")?;
            hasher.update(text.as_bytes());
            Some(TorqueConverter::parse(&Csv::parse(&text, &o)?, tc)?)
        }
        None => None,
    };
    let electric = match (&p.machine, &p.battery) {
        (Some(m), Some(b)) => {
            let (mm, mm_o) = load(&m.efficiency_csv, MOTOR_MAP, "motor_PM49_honda_eff_map.csv")?;
            let (ml, ml_o) = load(&m.torque_limits_csv, MOTOR_LIM, "motor_PM49_honda_torque_limits.csv")?;
            let (bc, bc_o) = load(&b.cell_csv, CELL, "battery_LI7_saft6Ah_cell_ocv_rint.csv")?;
            for t in [&mm, &ml, &bc] {
                hasher.update(t.as_bytes());
            }
            let mc = MachineTables::parse(&Csv::parse(&mm, &mm_o)?, &Csv::parse(&ml, &ml_o)?, m.torque_scale)?;
            let cell = CellTables::parse(&Csv::parse(&bc, &bc_o)?, b.temperature_c)?;
            Some((mc, cell))
        }
        _ => None,
    };
    let fingerprint: String = hasher.finalize().iter().map(|b| format!("{b:02x}")).collect();
    let parts = Parts {
        engine,
        losses,
        converter,
        electric,
    };
    Ok(Vehicle::new(&format!("builtin:{short}"), fingerprint, p, parts))
}

/// The engine the parameters describe.
fn engine(p: &VehicleParams, hasher: &mut Sha256) -> Result<Engine, Error> {
    let e = &p.engine;
    let (fm, fm_o) = load(&e.fuel_map_csv, ENGINE_MAP, "engine_SI95_saturn19_fuel_map.csv")?;
    let (fl, fl_o) = load(
        &e.torque_limits_csv,
        ENGINE_LIM,
        "engine_SI95_saturn19_torque_limits.csv",
    )?;
    hasher.update(fm.as_bytes());
    hasher.update(fl.as_bytes());
    let map = Csv::parse(&fm, &fm_o)?;
    let lim = Csv::parse(&fl, &fl_o)?;
    let heywood = |scale: f64| Engine::heywood_closed_throttle(e.displacement_l, e.pumping_mep_bar, scale);
    let peak_w = e.peak_power_kw.unwrap_or(0.0) * 1e3;
    let (tables, fuel, t_ct) = match e.model {
        EngineModel::Map => {
            let t = EngineTables::parse(&map, &lim, e.torque_scale)?;
            let t_ct = match e.closed_throttle {
                ClosedThrottle::AdvisorJdma => t.advisor_closed_throttle_nm.clone(),
                ClosedThrottle::HeywoodFmep => heywood(e.torque_scale),
            };
            let fuel = FuelModel::Map(t.fuel_kg_s.clone());
            (t, fuel, t_ct)
        }
        EngineModel::Willans => {
            let t = EngineTables::parse_sized(&map, &lim, e.displacement_l / e.map_displacement_l, peak_w)?;
            let t_ct = match e.closed_throttle {
                ClosedThrottle::AdvisorJdma => t.advisor_closed_throttle_nm.clone(),
                ClosedThrottle::HeywoodFmep => heywood(1.0),
            };
            let fuel = FuelModel::Map(t.fuel_kg_s.clone());
            (t, fuel, t_ct)
        }
        EngineModel::Fastsim1d => {
            let (text, o) = load(
                &e.efficiency_csv,
                ENGINE_1D,
                "engine_fastsim_1d_eff_vs_power_fraction.csv",
            )?;
            hasher.update(text.as_bytes());
            let csv = Csv::parse(&text, &o)?;
            let efficiency = power_fraction_curve(&csv, &e.efficiency_column)?;
            // the full-load curve keeps the bundled (or given) shape, scaled to the peak power
            let t = EngineTables::parse_sized(&map, &lim, 1.0, peak_w)?;
            // no friction or pumping model in FASTSim's engine: no closed-throttle torque
            let t_ct = Uniform1::resample(&[0.0, t.speed_max_rad_s], &[0.0, 0.0], 2);
            let fuel = FuelModel::PowerFraction {
                efficiency,
                inv_p_max_w: 1.0 / peak_w,
                inv_lhv: 1.0 / e.fuel_lhv_j_kg,
            };
            (t, fuel, t_ct)
        }
    };
    let limits = (tables.speed_min_rad_s, tables.speed_max_rad_s, tables.peak_torque_nm);
    Ok(Engine::assemble(e, fuel, tables.max_torque_nm, t_ct, limits))
}

/// FASTSim's efficiency over the fraction of peak power from `power_out_frac_of_max` and
/// `column`, on a 0.001 grid (FASTSim interpolates it linearly; its knots are on the grid).
fn power_fraction_curve(csv: &Csv, column: &str) -> Result<Uniform1, Error> {
    let x = csv.col("power_out_frac_of_max")?;
    let y = csv.col(column)?;
    let bad = |m: String| Error::Param {
        file: "engine efficiency curve".into(),
        field: "engine.efficiency_column".into(),
        message: m,
    };
    if x.len() < 2 || x[0] != 0.0 || x[x.len() - 1] != 1.0 || x.windows(2).any(|w| w[1] <= w[0]) {
        return Err(bad("power_out_frac_of_max must rise strictly from 0 to 1".into()));
    }
    if y.iter().any(|e| !(*e > 0.0 && *e < 0.6)) {
        return Err(bad(format!("'{column}': efficiencies must be in (0, 0.6)")));
    }
    Ok(Uniform1::resample(&x, &y, 1001))
}

/// The gearbox loss coefficients the parameters describe.
fn gearbox_losses(p: &VehicleParams, w_in_max: f64, hasher: &mut Sha256) -> Result<GearboxLosses, Error> {
    let g = &p.gearbox;
    let n = g.ratios.len();
    Ok(match g.efficiency {
        GearboxEfficiency::Map => {
            let (gb, gb_o) = load(&g.efficiency_csv, GEARBOX, "gearbox_5spd_saturn_eff_map.csv")?;
            hasher.update(gb.as_bytes());
            let t = GearboxTables::parse(&Csv::parse(&gb, &gb_o)?, n)?;
            GearboxLosses {
                c0_nm: t.c0_nm,
                c1: t.c1,
                input_side: false,
            }
        }
        GearboxEfficiency::MeshDrag => {
            let overall: Vec<f64> = g.ratios.iter().map(|r| r * p.final_drive.ratio).collect();
            GearboxLosses::mesh_drag(g, &overall, w_in_max)
        }
        GearboxEfficiency::Constant => GearboxLosses::constant(g.constant_efficiency, n),
    })
}

/// One component of a vehicle: what it is, and the model signals it provides with the
/// paper's role each one binds (if any).
#[derive(Debug, Clone, PartialEq)]
pub struct ComponentInfo {
    pub component: &'static str,
    pub description: String,
    pub signals: Vec<(String, Option<Role>)>,
}

/// The signals each component provides, in the order `capsimo check-model` lists them.
const COMPONENT_SIGNALS: [(&str, &[&str]); 13] = [
    (
        "driver",
        &["speed_ref", "slope_ref", "accel_pedal", "brake_pedal", "power_limited"],
    ),
    (
        "body",
        &[
            "wheel_load_force",
            "wheel_speed",
            "wheel_force",
            "road_load_force",
            "distance",
            "work_aero",
            "work_rolling",
            "work_grade",
            "work_load",
            "kinetic_energy",
        ],
    ),
    (
        "brakes",
        &["brake_enable", "brakes_available", "brake_force", "loss_brake"],
    ),
    (
        "engine",
        &[
            "ice_enable",
            "fuel_add",
            "fuel_flow",
            "ice_on",
            "engine_speed",
            "engine_torque",
            "fuel_mass",
            "energy_fuel",
            "loss_engine",
        ],
    ),
    ("clutch", &["clutch_state", "clutch_slip", "loss_clutch"]),
    ("torque_converter", &["clutch_state", "clutch_slip", "loss_clutch"]),
    ("ideal_launch", &["clutch_state", "clutch_slip", "loss_clutch"]),
    ("gearbox", &["gear_request", "gear", "loss_gearbox"]),
    ("final_drive", &[]),
    (
        "machine",
        &["em_enable", "em_on", "machine_speed", "machine_torque", "loss_machine"],
    ),
    (
        "battery",
        &[
            "soc_disturbance",
            "soc_initial",
            "soc",
            "soc_dot",
            "soc_min",
            "soc_max",
            "battery_voltage",
            "battery_current",
            "battery_power",
            "energy_battery",
            "loss_battery",
        ],
    ),
    (
        "hev_controller",
        &["split_command_enable", "split_em_force", "loss_starter"],
    ),
    ("accessories", &["energy_aux"]),
];

fn on_off(b: bool) -> &'static str {
    if b {
        "on"
    } else {
        "off"
    }
}

/// What the engine is, in a line.
fn engine_description(e: &crate::params::EngineParams) -> String {
    let peak = e.peak_power_kw.unwrap_or(f64::NAN);
    match e.model {
        EngineModel::Map => format!(
            "fuel map {} × {} in torque, {} l, idle {} rpm, fuel cut-off {}",
            e.fuel_map_csv.as_deref().unwrap_or("bundled FC_SI95"),
            e.torque_scale,
            e.displacement_l,
            e.idle_speed_rpm,
            on_off(e.fuel_cut_off)
        ),
        EngineModel::Willans => format!(
            "fuel map resized on the Willans line to {} l and {peak} kW, idle {} rpm, fuel cut-off {}",
            e.displacement_l,
            e.idle_speed_rpm,
            on_off(e.fuel_cut_off)
        ),
        EngineModel::Fastsim1d => format!(
            "FASTSim 1-D efficiency over power fraction ({}), {peak} kW, fuel cut-off {}",
            e.efficiency_column,
            on_off(e.fuel_cut_off)
        ),
    }
}

/// What one component of `p` is, in a line; `None` when the vehicle does not have it.
fn description(component: &str, p: &VehicleParams) -> Option<String> {
    let hev = p.machine.is_some();
    let gb = &p.gearbox;
    Some(match component {
        "driver" => format!(
            "PI speed controller, k_p {} 1/s, k_i {} 1/s²",
            p.driver.kp_per_s, p.driver.ki_per_s2
        ),
        "body" => format!(
            "{} kg, c_d·A {:.3} m², c_rr {}",
            p.body.mass_kg,
            p.body.cd * p.body.frontal_area_m2,
            p.body.crr
        ),
        "brakes" => "friction brakes".into(),
        "engine" => engine_description(&p.engine),
        "clutch" => {
            let c = p.clutch.as_ref()?;
            format!("{} N·m, let fully in within {} s", c.max_torque_nm, c.engage_s)
        }
        "torque_converter" => {
            let tc = p.torque_converter.as_ref()?;
            format!(
                "{} characteristic, lock-up from gear {} above {} rpm",
                tc.characteristic_csv.as_deref().unwrap_or("ADVISOR TX_AUTO4"),
                tc.lockup_min_gear,
                tc.lockup_min_rpm
            )
        }
        "ideal_launch" => {
            p.ideal_launch.as_ref()?;
            "lossless (FASTSim's assumption): passes the demanded power with the engine at idle, locks at idle speed"
                .into()
        }
        "gearbox" => format!(
            "{} gears {:?}, losses {}",
            gb.ratios.len(),
            gb.ratios,
            match gb.efficiency {
                GearboxEfficiency::Map => "from an efficiency map".to_string(),
                GearboxEfficiency::MeshDrag => format!("mesh η {} + drag", gb.mesh_efficiency),
                GearboxEfficiency::Constant => format!("constant η {}", gb.constant_efficiency),
            }
        ),
        "final_drive" => format!("ratio {}", p.final_drive.ratio),
        "machine" if hev => "PM machine map scaled in torque, on the gearbox input".into(),
        "battery" if hev => "cells in series/parallel, OCV and resistance by soc".into(),
        "hev_controller" if hev => "own power split (electric launch, load-point shifting), starter".into(),
        "accessories" => format!(
            "{} W from the {}",
            p.accessories.power_w,
            if hev { "battery" } else { "engine shaft" }
        ),
        _ => return None,
    })
}

/// The components of the vehicle `model` with parameters `p`, and per component the signals
/// of `model` it provides with the roles they bind.
pub fn components_of(p: &VehicleParams, model: &dyn DynamicModel) -> Vec<ComponentInfo> {
    let bound = roles(p.machine.is_some());
    COMPONENT_SIGNALS
        .iter()
        .filter_map(|(component, names)| {
            let description = description(component, p)?;
            let signals = names
                .iter()
                .filter(|n| model.signal_index(n).is_some())
                .map(|n| (n.to_string(), bound.iter().copied().find(|r| r.key() == *n)))
                .collect();
            Some(ComponentInfo {
                component,
                description,
                signals,
            })
        })
        .collect()
}
