//! The components a vehicle is composed of. Each has a validated `Params` (serde, TOML
//! table of the vehicle file) and, where it has discrete state, a `State` with named fields;
//! its continuous states are fields of the vehicle's state (`vehicle::state`).
//!
//! | component | parameters | state |
//! |---|---|---|
//! | body and road load | [`body::BodyParams`] | speed (continuous) |
//! | engine | [`engine::EngineParams`] | [`engine::EngineState`]; speed, lagged torque |
//! | clutch | [`clutch::ClutchParams`] | [`clutch::CouplingState`] |
//! | torque converter with lock-up | [`torque_converter::TorqueConverterParams`] | [`clutch::CouplingState`] |
//! | ideal (lossless) launch, FASTSim's assumption | [`ideal_launch::IdealLaunchParams`] | [`clutch::CouplingState`] |
//! | gearbox (any number of gears) | [`gearbox::GearboxParams`] | [`gearbox::GearboxState`] |
//! | final drive | [`gearbox::FinalDriveParams`] | — |
//! | machine | [`machine::MachineParams`] | — |
//! | battery | [`battery::BatteryParams`] | soc (continuous) |
//! | accessories | [`accessories::AccessoriesParams`] | — |
//! | driver | [`driver::DriverParams`] | [`driver::DriverState`] (continuous) |
//! | HEV controller | [`hev::HevControlParams`] | engine on/off in [`engine::EngineState`] |

pub mod accessories;
pub mod battery;
pub mod body;
pub mod clutch;
pub mod driver;
pub mod engine;
pub mod gearbox;
pub mod hev;
pub mod ideal_launch;
pub mod machine;
pub mod torque_converter;
