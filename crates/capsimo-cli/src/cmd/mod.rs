//! One module per subcommand; each has an `Args` (clap) and a `run`.

pub mod cycles;
pub mod simplify;
pub mod fmu;
pub mod simulate;
pub mod check_model;
pub mod optimize;
pub mod run;
