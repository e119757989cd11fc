//! The shared library inside every FMU that capsimo exports. It only links
//! the fmi2 entry points of `capsimo_fmi::slave` (feature `slave`), which read
//! `resources/capsimo-model.toml` to build the model the FMU holds, so one
//! library serves every built-in vehicle. No code, and no unsafe, lives here.
#![forbid(unsafe_code)]

pub use capsimo_fmi::slave::fmi2DoStep;
