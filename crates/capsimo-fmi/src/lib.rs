//! FMI 2.0 and FMI 3.0: import any co-simulation or model-exchange FMU as a
//! `DynamicModel`, export built-in models as FMUs.
//!
//! All `unsafe` code of capsimo lives in this crate (the C interfaces in
//! [`ffi`], their calls in `abi`, their use in [`import`] and [`me`] and,
//! behind the `slave` feature, the exported fmi2/fmi3 entry points in
//! `slave` and `slave3`); every block says why it is sound.

mod abi;
pub mod archive;
pub mod description;
mod error;
pub mod ffi;
pub mod import;
pub mod me;
pub mod ode;

pub use description::{
    CoSimulation, FmiCausality, FmiVersion, ModelDescription, ModelExchange, VarType, Variability, Variable,
};
pub use error::{FmiError, Result};
pub use ffi::Interface;
pub use ffi::{LogCallback, LogRecord};
pub use import::{read_description, Fmu, FmuFactory, FmuInstance, InstanceOptions, OpenOptions};
pub use me::{MeInstance, SolverKind, SolverOptions};
pub mod export;
pub mod models;
pub mod simulate;
#[cfg(feature = "slave")]
pub mod slave;
#[cfg(feature = "slave")]
pub mod slave3;
pub mod testmodel;
pub mod worker;
