//! The shared library inside every FMU that capsimo exports. It only links
//! the fmi2 and fmi3 entry points of `capsimo_fmi::slave` and
//! `capsimo_fmi::slave3` (feature `slave`), which read
//! `resources/capsimo-model.toml` to build the model the FMU holds, so one
//! library serves every built-in vehicle and both FMI versions. No code, and
//! no unsafe, lives here.
#![forbid(unsafe_code)]

pub use capsimo_fmi::slave::fmi2DoStep;
pub use capsimo_fmi::slave3::fmi3DoStep;
