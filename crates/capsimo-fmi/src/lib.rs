//! FMI 2.0 co-simulation: import any FMU as a `DynamicModel`, export built-in models as FMUs.
//!
//! All `unsafe` code of capsimo lives in this crate (the C interface in
//! [`ffi`], its use in [`import`] and, behind the `slave` feature, the
//! exported fmi2 entry points in `slave`); every block says why it is sound.

pub mod archive;
pub mod description;
mod error;
pub mod ffi;
pub mod import;

pub use description::{CoSimulation, FmiCausality, ModelDescription, VarType, Variability, Variable};
pub use error::{FmiError, Result};
pub use ffi::{LogCallback, LogRecord};
pub use import::{read_description, Fmu, FmuFactory, FmuInstance, InstanceOptions};
pub mod export;
pub mod models;
pub mod simulate;
#[cfg(feature = "slave")]
pub mod slave;
pub mod testmodel;
pub mod worker;
